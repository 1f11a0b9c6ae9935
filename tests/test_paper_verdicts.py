"""Issue 29: the lookup table can say agree, disagree and within noise; select, then confirm; the n cap;
the interval's coverage; the paper-power preset and its estimate; the generated headline."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from selflearn.partA import grid as G
from selflearn.partA import lookup as L
from selflearn.partA import presets as P
from selflearn.partA import report
from selflearn.runs import stats
from selflearn.runs.store import ResultsStore, config_key

ROOT = Path(__file__).resolve().parent.parent
STORE = ROOT / "docs" / "results" / "partA-paper" / "partA-paper.sqlite"
FAITHFUL = ROOT / "docs" / "results" / "partA-paper" / "faithful"


def bit_config(method, memory, seed, base=None, reward="shaped", batch=64, max_n=30):
    return dict(protocol="bitflip", method=method, memory=memory, base=base, reward=reward, batch_size=batch,
                exploration=P.PAPER_EXPLORE[method], seed=seed, attempts=5, episodes=50, flips=200, max_n=max_n,
                run={}, engine="lockstep")


def bit_result(n, capped=False, eps=5):
    per_n = [dict(n=i, successes=1, episodes_to_solve=[eps]) for i in range(1, n + 1)]
    return dict(largest_n=n, success_rate=1.0, attempts=5 * n, successes=n, per_n=per_n, train_seconds=1.0,
                env_steps=1000 * n, capped=capped)


def make_store(path, scores):
    """A tiny store through the project's store API: ``scores[(method, memory, base)]`` = largest n per seed
    (discrete actions, discrete states, shaped: the paper picks DDQN, PPROP)."""
    with ResultsStore(path) as store:
        for (method, memory, base), ns in scores.items():
            for seed, n in enumerate(ns):
                store.put(P.KIND, bit_config(method, memory, seed, base), bit_result(n), seconds=1.0)
    return path


def verdict_via_report(tmp_path, scores):
    path = make_store(tmp_path / "s.sqlite", scores)
    out = tmp_path / "report"
    report.write_report(path, out, figures=False)
    with (out / "lookup.csv").open() as f:
        row = next(r for r in csv.DictReader(f) if (r["action_space"], r["state_space"], r["reward"])
                   == ("discrete", "discrete", "shaped"))
    with ResultsStore(path, readonly=True) as store:
        doc = L.document(store.rows(P.KIND), path.name, None, None, generated="fixed")
    entry = next(e for e in doc["table"] if (e["action_space"], e["state_space"], e["reward"]) == ("discrete", "discrete", "shaped"))
    assert row["agreement"] == entry["verdict"]
    return entry, doc


SEEDS = 13  # 3 selection + 10 confirmation seeds


def test_each_verdict_is_reachable_through_the_report(tmp_path):
    rng = np.random.default_rng(0)
    # agree: the paper's DDQN + PPROP leads on every seed
    agree, _ = verdict_via_report(tmp_path / "a", {("ddqn", "pprop", None): [12] * SEEDS, ("ddqn", "expr", None): [8] * SEEDS})
    assert agree["verdict"] == "agree" and agree["lead_confirmed"]
    # disagree: DDQN + EXPR leads the paper's pick on all 10 confirmation seeds
    lead = [10 + int(x) for x in rng.integers(0, 3, SEEDS)]
    other = [n - 2 - int(x) for n, x in zip(lead, rng.integers(0, 3, SEEDS))]
    dis, _ = verdict_via_report(tmp_path / "d", {("ddqn", "expr", None): lead, ("ddqn", "pprop", None): other})
    assert dis["verdict"] == "disagree" and dis["paper_difference"]["sample"] == "confirmation"
    assert dis["paper_difference"]["seeds"] == 10 and dis["paper_difference"]["holm_p"] < 0.05
    assert dis["paper_difference"]["hedges_gz"] is not None
    # within noise: ahead on the selection seeds, a coin toss on the confirmation seeds
    noisy = [12, 12, 12] + [int(x) for x in rng.integers(5, 15, SEEDS - 3)]
    other = [8, 8, 8] + [int(x) for x in rng.integers(5, 15, SEEDS - 3)]
    wn, _ = verdict_via_report(tmp_path / "w", {("ddqn", "expr", None): noisy, ("ddqn", "pprop", None): other})
    assert wn["winner"]["memory"] == "EXPR" and wn["verdict"] == "within noise" and wn["within_noise"]


def test_the_seeds_paragraph_says_how_many_confirmation_seeds_each_winner_has(tmp_path):
    from selflearn.partA.paper_report import seeds_paragraph

    _, done = verdict_via_report(tmp_path / "a", {("ddqn", "pprop", None): [12] * SEEDS, ("ddqn", "expr", None): [8] * SEEDS})
    assert "10 confirmation seeds per winner; the smallest exact sign-flip p with 10 seeds is 0.002" in seeds_paragraph(done)
    won = next(e for e in done["table"] if e["winner"] is not None)
    doc = dict(done, table=[dict(won, confirmation_seeds=4), won])  # a second winner still being filled
    text = seeds_paragraph(doc)
    assert "from 4 to 10 (the store is not finished: 1 of 2 winners have 10)" in text and "p with 4 seeds is 0.12" in text


def test_the_headline_of_a_store_still_growing_says_which_winners_are_confirmed(tmp_path):
    _, done = verdict_via_report(tmp_path / "a", {("ddqn", "pprop", None): [12] * SEEDS, ("ddqn", "expr", None): [8] * SEEDS})
    won = next(e for e in done["table"] if e["winner"] is not None)
    doc = dict(done, table=[dict(won, confirmation_seeds=0), won])       # one winner with no confirmation seed yet
    text = L.headline(doc)
    assert "1 of 2 have their leads measured on 10 confirmation seeds, and the other 1, with none yet" in text
    assert "no confirmation seeds" not in text
    assert "and their leads measured on 10 confirmation seeds" in L.headline(dict(done, table=[won, won]))


def test_three_seeds_can_only_agree_or_be_within_noise(tmp_path):
    entry, doc = verdict_via_report(tmp_path, {("ddqn", "expr", None): [20, 21, 22], ("ddqn", "pprop", None): [1, 2, 3]})
    assert entry["verdict"] == "within noise" and entry["difference"]["sample"] == "selection"
    assert entry["min_attainable_p"] == 0.25 and entry["difference"]["p_value"] == 0.25
    assert "no verdict but agree or within noise is reachable" in doc["headline"] and "0.25" in doc["headline"]


def test_holm_is_applied_across_the_cells_two_comparisons(tmp_path):
    """Runner-up and paper's pick are different candidates: two comparisons, Holm doubles the smaller p."""
    scores = {("dqn", "expr", None): [12] * SEEDS, ("ddqn", "expr", None): [10] * SEEDS, ("ddqn", "pprop", None): [4] * SEEDS}
    entry, _ = verdict_via_report(tmp_path, scores)
    lead, paper = entry["difference"], entry["paper_difference"]
    assert entry["runner_up"]["method"] == "DDQN" and entry["paper_pick"]["memory"] == "PPROP"
    assert lead["p_value"] == paper["p_value"] == stats.min_attainable_p(10)
    assert sorted([lead["holm_p"], paper["holm_p"]]) == pytest.approx([2 * lead["p_value"]] * 2)
    assert entry["verdict"] == "disagree"


def test_the_winner_is_chosen_on_the_selection_seeds_and_scored_on_the_others(tmp_path):
    # EXPR best on seeds 0-2, PPROP best on every confirmation seed: EXPR is the winner, and the note says the
    # selection did not hold up; the paper's pick (PPROP) is the confirmation best
    scores = {("ddqn", "expr", None): [15, 15, 15] + [5] * 10, ("ddqn", "pprop", None): [10, 10, 10] + [9] * 10}
    entry, _ = verdict_via_report(tmp_path, scores)
    assert entry["winner"]["memory"] == "EXPR" and entry["verdict"] == "within noise"
    assert entry["confirmation_best"]["memory"] == "PPROP" and "did not hold up" in entry["note"]
    assert entry["difference"]["estimate"] == pytest.approx(-4.0)
    with pytest.raises(Exception):
        stats.split_select_confirm({"a": {0: 1.0}, "b": {0: 0.0}}, [0], [0])  # the two halves must be disjoint


def test_interval_coverage_at_nominal_95_percent():
    """The report's interval (expanded BCa over 10 seeds) covers a known mean >= 90% of the time."""
    gen = np.random.default_rng(29)
    for draw, mean in ((lambda: gen.normal(1.0, 2.0, 10), 1.0), (lambda: gen.exponential(1.0, 10), 1.0)):
        hits = 0
        reps = 300
        for r in range(reps):
            iv = stats.bca_interval(draw(), L.LEVEL, 2000, r, expand=True)
            hits += iv.low <= mean <= iv.high
        assert hits / reps >= 0.90, hits / reps


def test_the_n_cap_is_a_compute_bound_counted_in_the_report_and_raised_on_confirmation_seeds():
    rows = [dict(key=str(s), config=bit_config("ddqn", "expr", s), result=bit_result(30, capped=True)) for s in range(3)]
    rows += [dict(key=f"p{s}", config=bit_config("ddqn", "pprop", s), result=bit_result(12)) for s in range(3)]
    cap = L.capped_runs(rows)
    assert (cap["capped"], cap["runs"], cap["max_n"]) == (3, 6, [30])
    assert "3 of 6 bit-flip runs" in L.markdown(L.document(rows, "s", None, None, generated="x"))
    # a run at the bound: the estimate extends it, a run that failed earlier is not
    assert G.extension_factor(rows[0]["result"], 60, 5, 50, 200) > 1.0
    assert G.extension_factor(rows[3]["result"], 60, 5, 50, 200) == 1.0
    # the committed paper-faithful cells keep max n 30 (the store's rows stay the record); paper-power's
    # confirmation cells go to 60
    assert {c["max_n"] for c in P.grid_configs("paper-faithful", 3) if c["protocol"] == "bitflip"} == {30}
    assert P.CONFIRM_MAX_N == 60 and P.PAPER_POWER.confirm_max_n == 60


def test_paper_power_builds_on_the_faithful_cells_and_confirms_at_the_chosen_settings():
    faithful = {config_key(c) for c in P.grid_configs("paper-faithful", 3)}
    power = P.grid_configs("paper-power", P.CONFIRM_SEEDS)
    assert faithful <= {config_key(c) for c in power}, "the same rows: paper-power resumes the committed store"
    her = [c for c in power if c["protocol"] == "pendulum" and c["memory"] == "her"]
    assert her and {c["run"]["env"] for c in her} == {"pendulum-goal"} and {c["reward"] for c in her} == {"non-shaped"}
    with pytest.raises(Exception):
        P.grid_configs("paper-power", 3)
    # selection rows: batch 128 best for DQN+EXPR shaped; confirmation cells at that setting, seeds 3-12, n <= 60
    rows = []
    for c in power:
        if c["protocol"] == "bitflip" and c["method"] == "dqn" and c["memory"] == "expr" and c["reward"] == "shaped":
            rows.append(dict(key=config_key(c), config=c, result=bit_result(10 + c["batch_size"] // 16)))
    more, pending = G.confirmation_configs("paper-power", P.CONFIRM_SEEDS, rows)
    dqn = [c for c in more if c["method"] == "dqn" and c["memory"] == "expr" and c["reward"] == "shaped"]
    assert {c["batch_size"] for c in dqn} == {128} and {c["seed"] for c in dqn} == set(range(3, 13))
    assert {c["max_n"] for c in dqn} == {60} and len(dqn) == 10
    assert pending, "candidates whose selection cells are not stored wait"
    # adding confirmation rows never changes the choice
    rows += [dict(key=config_key(c), config=c, result=bit_result(1)) for c in dqn]
    again, _ = G.confirmation_configs("paper-power", P.CONFIRM_SEEDS, rows)
    assert {config_key(c) for c in again} == {config_key(c) for c in more}
    assert all(len(g) <= P.MAX_GROUP for g in G.confirmation_groups(again))


def test_the_estimate_of_paper_power_from_the_committed_selection_cells():
    """From the selection seeds' cells of the committed store (what the power run starts from, however
    far the committed store has gone since): every group of both phases listed, hours on two workers in
    a sane range. (Its 3-6 h ran low: the finished confirmation groups took 1.2-3.5x their prediction,
    which ``confirmation_scale`` now feeds back.)"""
    with ResultsStore(STORE, readonly=True) as store:
        rows = [r for r in store.rows(P.KIND) if int(r["config"].get("seed", 0)) < P.SELECTION_SEEDS]
    e = G.estimate("paper-power", P.CONFIRM_SEEDS, rows, workers=2)
    assert e["cells"] > 500 and 3.0 < e["hours"] <= 12.0, e["hours"]
    assert {j["phase"] for j in e["groups"]} == {"selection", "confirmation"}
    assert "h of wall time on 2 workers" in G.estimate_text(e)


def test_the_deadline_estimates_each_group_as_the_estimate_lists_it():
    """``evaluate --max-hours``'s per-group estimate (``group_seconds_estimate``) is ``estimate``'s, group by
    group, on the committed store's selection cells; a protocol with nothing recorded is unknown (None)."""
    with ResultsStore(STORE, readonly=True) as store:
        rows = [r for r in store.rows(P.KIND) if int(r["config"].get("seed", 0)) < P.SELECTION_SEEDS]
    e = G.estimate("paper-power", P.CONFIRM_SEEDS, rows, workers=2)
    more, _ = G.confirmation_configs("paper-power", P.CONFIRM_SEEDS, rows)
    seconds = G.group_seconds_estimate("paper-power", rows)
    listed = sorted(j["seconds"] for j in e["groups"] if j["phase"] == "confirmation")
    ours = sorted(seconds({"cells": g}) for g in G.confirmation_groups(more))
    assert not e["pending"] and len(ours) >= 20 and np.allclose(ours, listed)
    bitflip = [r for r in rows if r["config"]["protocol"] == "bitflip"]
    only_bitflip = G.group_seconds_estimate("paper-power", bitflip)
    pendulum = next(g for g in G.confirmation_groups(more) if g[0]["protocol"] == "pendulum")
    assert only_bitflip({"cells": pendulum}) is None and seconds({"cells": pendulum}) > 0
    assert 0 < seconds(pendulum[0]) < seconds({"cells": pendulum})  # one cell's config alone (the one-by-one grids)


def test_finished_confirmation_groups_scale_the_estimate_of_the_rest(tmp_path):
    """``confirmation_scale``: a finished confirmation group that ran twice its prediction from the selection
    cells scales every confirmation group of its protocol by 2 (the other protocol too, having none of its
    own), in ``estimate``, in ``--max-hours``' per-group figure and in the printed estimate."""
    with ResultsStore(STORE, readonly=True) as store:
        rows = [r for r in store.rows(P.KIND) if int(r["config"].get("seed", 0)) < P.SELECTION_SEEDS]
    assert G.confirmation_scale("paper-power", rows)["all"] == (1.0, 0)
    more, _ = G.confirmation_configs("paper-power", P.CONFIRM_SEEDS, rows)
    groups = G.confirmation_groups(more)
    before = G.group_seconds_estimate("paper-power", rows)
    done, rest = groups[0], groups[1:]
    wall = 2.0 * before({"cells": done})
    finished = [dict(key=config_key(c), config=c, result=dict(bit_result(5), group_wall_seconds=wall,
                                                              lockstep_cells=len(done)), seconds=wall / len(done))
                for c in done]
    scales = G.confirmation_scale("paper-power", rows + finished)
    other = "pendulum" if done[0]["protocol"] == "bitflip" else "bitflip"
    assert scales[done[0]["protocol"]] == pytest.approx((2.0, 1)) and scales[other] == pytest.approx((2.0, 1))
    after = G.group_seconds_estimate("paper-power", rows + finished)
    for g in rest[:5]:
        assert after({"cells": g}) == pytest.approx(2.0 * before({"cells": g}))
    e = G.estimate("paper-power", P.CONFIRM_SEEDS, rows + finished, workers=2)
    listed = sorted(j["seconds"] for j in e["groups"] if j["phase"] == "confirmation")
    assert np.allclose(listed, sorted(2.0 * before({"cells": g}) for g in rest))
    assert f"{done[0]['protocol']} x2.00 (1 group)" in G.estimate_text(e)


def test_a_smaller_max_group_cuts_the_confirmation_groups_and_the_report_adds_up_their_jobs(tmp_path):
    """``--max-group``: the confirmation groups of the committed selection cells cut into jobs of at most 5
    cells, the same cells in all, listed so by ``estimate`` with the same total; the report's wall time of a
    group run as two jobs is the two jobs' clocks added; a size below 1, one line and exit 2."""
    from selflearn.partA.paper_report import group_seconds
    from tests.clirun import run_cli

    with ResultsStore(STORE, readonly=True) as store:
        rows = [r for r in store.rows(P.KIND) if int(r["config"].get("seed", 0)) < P.SELECTION_SEEDS]
    more, _ = G.confirmation_configs("paper-power", P.CONFIRM_SEEDS, rows)
    whole, small = G.confirmation_groups(more), G.confirmation_groups(more, max_group=5)
    assert max(len(g) for g in whole) == 20 and max(len(g) for g in small) == 5 and len(small) > len(whole)
    assert sorted(config_key(c) for g in small for c in g) == sorted(config_key(c) for g in whole for c in g)
    e, e5 = (G.estimate("paper-power", P.CONFIRM_SEEDS, rows, workers=2, max_group=k) for k in (P.MAX_GROUP, 5))
    assert len(e5["groups"]) > len(e["groups"]) and e5["group_hours"] == pytest.approx(e["group_hours"])
    assert max(j["cells"] for j in e5["groups"] if j["phase"] == "confirmation") == 5
    # a group of 10 cells run as two jobs of 5: the report adds the two clocks
    members = [dict(config={}, result=dict(group_wall_seconds=100.0 if i < 5 else 70.0, lockstep_cells=5), seconds=9.0)
               for i in range(10)]
    assert group_seconds(members) == pytest.approx(170.0)
    assert group_seconds(members[:5]) == pytest.approx(100.0)
    code, out, err = run_cli(["evaluate", "--grid", "paper-power", "--seeds", "13", "--max-group", "0",
                              "--store", str(tmp_path / "s.sqlite")])
    assert code == 2 and "--max-group must be >= 1 (default 20), got 0" in err + out
    assert not (tmp_path / "s.sqlite").exists()
    code, out, err = run_cli(["evaluate", "--grid", "quick", "--max-group", "5", "--store", str(tmp_path / "q.sqlite")])
    assert code == 2 and "--max-group cuts the confirmation groups" in err + out and "quick has none" in err + out
    assert not (tmp_path / "q.sqlite").exists()


def test_the_goal_pendulum_trains_her_in_a_lockstep_group():
    from selflearn.partA.cells import group_job

    c = next(c for c in P.grid_configs("paper-power", P.CONFIRM_SEEDS) if c["protocol"] == "pendulum"
             and c["memory"] == "her" and c["method"] == "ddqn")
    cells = [dict(c, seed=s, episodes=2, steps=30, test_every=1, test_episodes=1) for s in range(2)]
    out = group_job({"cells": cells})
    assert len(out["results"]) == 2 and all(len(r["eval_mean"]) == 2 for r in out["results"])


def test_the_readme_quotes_the_headline_the_report_generates():
    headline = (FAITHFUL / "headline.md").read_text().strip()
    keys = P.grid_keys("paper-faithful", 3)
    with ResultsStore(STORE, readonly=True) as store:
        rows = [r for r in store.rows(P.KIND) if r["key"] in keys]
    assert L.document(rows, STORE.name, "paper-faithful", 3, generated="x")["headline"] == headline
    assert json.loads((FAITHFUL / "lookup_table.json").read_text())["headline"] == headline
    for doc in (ROOT / "README.md", ROOT / "docs" / "benchmarks.md"):
        assert headline in " ".join(doc.read_text().split()), f"{doc.name} quotes headline.md word for word"
