"""Report: the lookup table follows from the rows by the one rule (``partA.lookup``), files are written."""

import csv

import pytest

from selflearn.partA import lookup, report
from selflearn.partA.ou_study import ou_cell, ou_configs
from selflearn.partA.presets import KIND
from selflearn.runs.store import ResultsStore


def bit(method, memory, reward, n, rate, secs, batch=64, seed=0, base=None, explore=None, eps=5):
    config = dict(protocol="bitflip", method=method, memory=memory, base=base or ("expr" if memory in ("her", "hergd") else None),
                  exploration=explore or ("egc" if method == "ddpg" else "eg"), reward=reward, batch_size=batch, seed=seed)
    per_n = [dict(n=i, successes=1, episodes_to_solve=[eps]) for i in range(1, n + 1)]
    return config, dict(largest_n=n, success_rate=rate, train_seconds=secs, attempts=5, successes=int(5 * rate), per_n=per_n)


def pend(method, memory, reward, curve, secs=10.0, batch=64, seed=0, explore=None):
    config = dict(protocol="pendulum", method=method, memory=memory, base=None,
                  exploration=explore or ("egc" if method == "ddpg" else "eg"), reward=reward, batch_size=batch, seed=seed)
    return config, dict(eval_episodes=[10 * (i + 1) for i in range(len(curve))], eval_mean=curve,
                        eval_std=[5.0] * len(curve), train_seconds=secs)


ROWS = [
    # disc. A x disc. S, non-shaped: DDQN+HERGD(PPROP) wins on n (agrees with the paper)
    bit("ddqn", "hergd", "non-shaped", 6, 0.5, 30.0, base="pprop"),
    bit("ddqn", "hergd", "non-shaped", 8, 0.7, 30.0, base="pprop", seed=1),  # mean n = 7
    bit("ddqn", "expr", "non-shaped", 5, 0.9, 5.0),
    bit("dqn", "pprop", "non-shaped", 3, 1.0, 2.0),
    bit("dqn", "pprop", "non-shaped", 3, 1.0, 2.0, seed=1),
    # disc. A x disc. S, shaped: a tie on n and success rate, decided by fewer episodes to solve (DQN+EXPR),
    # not by the shorter training time (DDQN+PPROP's)
    bit("ddqn", "pprop", "shaped", 9, 0.8, 2.0, eps=8),
    bit("dqn", "expr", "shaped", 9, 0.8, 40.0, eps=5),
    # ... and a candidate competes at its best setting (PRANK at batch 128, not 16), still behind both
    bit("dqn", "prank", "shaped", 2, 0.2, 1.0, batch=16),
    bit("dqn", "prank", "shaped", 4, 0.9, 3.0, batch=128),
    # cont. A x disc. S, non-shaped: DDPG only, HER(EXPR) beats EXPR; the paper's HERGD(PPROP) is not in the store
    bit("ddpg", "her", "non-shaped", 4, 0.6, 50.0, base="expr"),
    bit("ddpg", "expr", "non-shaped", 2, 0.6, 20.0),
    bit("ddpg", "pprop", "non-shaped", 1, 0.9, 20.0, explore="ou"),  # PPROP at its only setting (OU): behind
    # pendulum, shaped: DDPG+EXPR has the best *final* tests although DDPG+PPROP peaked higher
    pend("ddpg", "expr", "shaped", [-900, -600, -300, -200, -150]),  # last 3 mean: -216.7
    pend("ddpg", "pprop", "shaped", [-900, -100, -250, -250, -250]),  # last 3 mean: -250
    pend("ddqn", "expr", "shaped", [-1200, -1100, -1000, -900, -800]),
    pend("dqn", "pprop", "shaped", [-1200, -1000, -700, -650, -600]),  # disc. A winner: DQN, PPROP
    # pendulum, non-shaped: only DDQN measured for discrete actions
    pend("ddqn", "expr", "non-shaped", [-300, -280, -250, -200, -100]),
]


@pytest.fixture
def store_path(tmp_path):
    path = tmp_path / "results.sqlite"
    with ResultsStore(path) as store:
        for config, result in ROWS:
            store.put(KIND, config, result, seconds=result["train_seconds"])
        store.put(KIND, dict(protocol="bitflip", method="ddqn", memory="pprop", base=None, exploration="eg",
                             reward="shaped", batch_size=64, seed=7), None, error="RuntimeError: exploded")
        for c in ou_configs(steps=300):
            store.put(KIND, c, ou_cell(c))
    return path


def rows_of(path):
    with ResultsStore(path) as store:
        return store.rows(KIND)


def test_memory_labels():
    assert lookup.memory_label("hergd", "pprop") == "HERGD(PPROP)"
    assert lookup.memory_label("her", None) == "HER(EXPR)"
    assert lookup.memory_label("pprop", None) == "PPROP"


def test_settings_average_over_seeds(store_path):
    sets = {(s["env"], s["reward"], s["method"], s["memory"], s["exploration"], s["batch_size"]): s
            for s in report.settings(rows_of(store_path))}
    hergd = sets[("bitflip", "non-shaped", "DDQN", "HERGD(PPROP)", "EG", 64)]
    assert hergd["seeds"] == 2 and hergd["largest_n"] == 7.0 and hergd["success_rate"] == pytest.approx(0.6)
    assert (hergd["largest_n_min"], hergd["largest_n_max"]) == (6, 8)
    assert sets[("pendulum", "shaped", "DDPG", "EXPR", "EGC", 64)]["final_return"] == pytest.approx(-650 / 3)
    assert ("bitflip", "shaped", "DQN", "PRANK", "EG", 128) in sets  # every setting is listed, picked or not
    assert not any(s["env"] == "ou-study" for s in sets.values())


def test_lookup_table_follows_from_the_rows_by_the_one_rule(store_path):
    rows = rows_of(store_path)
    table = report.lookup_table(rows)
    assert set(table) == {(a, s, r) for a, s in lookup.CELLS for r in lookup.REWARDS}
    shipped = {(e["action_space"], e["state_space"], e["reward"]): e for e in lookup.lookup_table(rows)}
    for cell, e in table.items():  # the shipped table's rule, cell by cell
        w = shipped[cell]["winner"]
        assert e["ours"] == (None if w is None else (w["method"], w["memory"]))
        assert (e["agreement"], e["paper_rank"], e["candidates"]) == \
            (shipped[cell]["agreement"], shipped[cell]["paper_rank"], shipped[cell]["candidates"])
    dd_ns = table[("discrete", "discrete", "non-shaped")]
    assert dd_ns["ours"] == ("DDQN", "HERGD(PPROP)") and dd_ns["agreement"] == "agree" and dd_ns["paper_rank"] == 1
    assert dd_ns["candidates"] == 3 and dd_ns["decided_by"] == "largest n"
    dd_s = table[("discrete", "discrete", "shaped")]
    assert dd_s["ours"] == ("DQN", "EXPR"), "a tie on n and success rate goes to fewer episodes to solve"
    assert dd_s["decided_by"] == "episodes to solve", "never to the training time"
    assert dd_s["agreement"] == "within noise", "one seed each: the paper's pick cannot be told from ours"
    assert dd_s["paper_rank"] == 2 and dd_s["candidates"] == 3, "PRANK competes at its best batch, 128"
    prank = next(c for c in lookup.ranked(rows)[("discrete", "discrete", "shaped")] if c["memory"] == "PRANK")
    assert prank["setting"] == ("eg", 128) and prank["settings"] == 2
    assert dd_s["within_noise"] and dd_s["lead"][1]["seeds"] == 1 and dd_s["lead"][1]["sample"] == "selection"
    assert (dd_s["best"]["exploration"], dd_s["best"]["batch_size"]) == ("EG", 64)
    cd_ns = table[("continuous", "discrete", "non-shaped")]
    assert cd_ns["ours"] == ("DDPG", "HER(EXPR)") and cd_ns["candidates"] == 3
    assert cd_ns["agreement"] == "paper's pick not measured" and cd_ns["paper_rank"] is None
    cc_s = table[("continuous", "continuous", "shaped")]
    assert cc_s["ours"] == ("DDPG", "EXPR") and cc_s["agreement"] == "agree", "final tests, not the peak, count"
    assert cc_s["decided_by"] == "final return"
    dc_s = table[("discrete", "continuous", "shaped")]
    assert dc_s["ours"] == ("DQN", "PPROP") and dc_s["agreement"] == "within noise" and dc_s["paper_rank"] == 2
    assert table[("discrete", "continuous", "non-shaped")]["agreement"] == "agree"
    assert table[("discrete", "continuous", "non-shaped")]["decided_by"] == "only one"
    assert table[("continuous", "continuous", "non-shaped")]["ours"] is None
    assert table[("continuous", "continuous", "non-shaped")]["agreement"] == "not measured"
    assert table[("continuous", "discrete", "shaped")]["agreement"] == "not measured"


def test_changing_a_row_changes_the_table(tmp_path):
    rows = [dict(config=c, result=r) for c, r in ROWS]
    assert report.lookup_table(rows)[("discrete", "discrete", "non-shaped")]["ours"] == ("DDQN", "HERGD(PPROP)")
    better = bit("dqn", "her", "non-shaped", 12, 0.2, 2.0)
    rows.append(dict(config=better[0], result=better[1]))
    assert report.lookup_table(rows)[("discrete", "discrete", "non-shaped")]["ours"] == ("DQN", "HER(EXPR)")


def _seeds(method, memory, ns, reward="shaped"):
    return [dict(zip(("config", "result"), bit(method, memory, reward, n, 1.0, 5.0, seed=i))) for i, n in enumerate(ns)]


def test_a_lead_on_every_confirmation_seed_is_a_disagreement_not_noise():
    """Seeds 0-2 choose, seeds 3-12 confirm: a lead on all 10 confirmation seeds is measured."""
    rows = _seeds("dqn", "expr", [9, 10] * 6 + [9]) + _seeds("ddqn", "pprop", [6, 7] * 6 + [6])
    cell = report.lookup_table(rows)[("discrete", "discrete", "shaped")]
    assert cell["ours"] == ("DQN", "EXPR") and cell["agreement"] == "disagree"
    criterion, lead, label = cell["lead"]
    assert criterion == "largest n" and lead["seeds"] == 10 and lead["sample"] == "confirmation"
    assert lead["estimate"] == pytest.approx(3.0) and label == "supported" and not cell["within_noise"]
    rows = _seeds("ddqn", "expr", [9, 10] * 6 + [9]) + _seeds("ddqn", "pprop", [6, 7] * 6 + [6])
    assert report.lookup_table(rows)[("discrete", "discrete", "shaped")]["agreement"] == "disagree"


def test_a_lead_that_flips_sign_across_seeds_is_within_noise():
    rows = _seeds("dqn", "expr", [9, 9, 10, 6, 9, 7, 8, 9]) + _seeds("ddqn", "pprop", [6, 8, 7, 8, 6, 9, 8, 7])
    cell = report.lookup_table(rows)[("discrete", "discrete", "shaped")]
    assert cell["ours"] == ("DQN", "EXPR"), "chosen on seeds 0-2: mean n 9.33 against 7"
    assert cell["agreement"] == "within noise" and cell["within_noise"]
    lead = cell["lead"][1]
    assert cell["lead"][2] == "within noise" and lead["low"] <= 0 <= lead["high"] and lead["seeds"] == 5


def test_write_report_files(store_path, tmp_path):
    out = tmp_path / "report"
    md = report.write_report(store_path, out, command="selflearn report --out report")
    text = md.read_text()
    assert "Made by: `selflearn report --out report`" in text
    assert "**DDQN, HERGD(PPROP)** / DDQN, HERGD(PPROP): agree" in text
    assert "**DQN, EXPR** / DDQN, PPROP: within noise" in text
    assert "3 of 6 measured cells agree with the paper (method and memory both); 0 disagree" in text
    assert "within noise: episodes_to_solve +3.00 [n/a, n/a], 1 selection seeds" in text
    assert lookup.RULE in text                             # the one rule is stated in the report
    assert "paper's pick not measured" in text
    assert "exploded" in text and "Failed cells" in text
    assert "OU theta>sigma" in text
    with (out / "lookup.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == 8
    row = next(r for r in table if (r["action_space"], r["state_space"], r["reward"]) == ("discrete", "discrete", "shaped"))
    assert (row["ours_method"], row["ours_memory"], row["agreement"]) == ("DQN", "EXPR", "within noise")
    with (out / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(ROWS) + 1 + 4
    pngs = {p.name for p in out.glob("*.png")}
    assert {"bitflip_non-shaped_largest_n.png", "bitflip_shaped_success_rate.png", "bitflip_training_time.png",
            "ou_oua_traces.png", "pendulum_shaped_curves.png", "pendulum_non-shaped_curves.png"} <= pngs
    assert all((out / p).stat().st_size > 5000 for p in pngs)
    for p in pngs:
        assert f"]({p})" in text


def test_ou_study_shapes_of_the_processes():
    cells = {c["name"]: ou_cell(c) for c in ou_configs(steps=3000)}
    assert all(len(r["trace"]) == 3000 and max(map(abs, r["trace"])) <= 1.0 for r in cells.values())
    # theta > sigma keeps the output near zero; theta < sigma reaches the bounds far more often
    assert cells["OU theta>sigma"]["frac_near_zero"] > cells["OU theta<sigma"]["frac_near_zero"]
    assert cells["OU theta<sigma"]["frac_near_bounds"] > cells["OU theta>sigma"]["frac_near_bounds"]
    # OUA is annealed towards zero: its last tenth is much quieter than its first, unlike plain OU
    oua = cells["OUA theta<sigma"]
    assert oua["mean_abs_last"] < 0.25 * oua["mean_abs_first"]
    assert cells["OU theta<sigma"]["mean_abs_last"] > 0.5 * cells["OU theta<sigma"]["mean_abs_first"]
    # same config, same numbers
    c = ou_configs(steps=200)[0]
    assert ou_cell(c)["trace"] == ou_cell(c)["trace"]


def test_pendulum_tie_on_final_return_goes_to_the_better_curve():
    rows = [dict(config=c, result=r) for c, r in (
        pend("ddqn", "expr", "non-shaped", [-300, -300, -300, -300], secs=1.0),
        pend("ddqn", "pprop", "non-shaped", [-100, -300, -300, -300], secs=50.0),
        pend("dqn", "expr", "non-shaped", [-300, -300, -300, -300], secs=9.0))]
    cell = report.lookup_table(rows)[("discrete", "continuous", "non-shaped")]
    assert cell["ours"] == ("DDQN", "PPROP") and cell["decided_by"] == "curve mean"
    rows = rows[:1] + rows[2:]  # without it: a tie on both criteria, which the training time does not break
    cell = report.lookup_table(rows)[("discrete", "continuous", "non-shaped")]
    assert cell["decided_by"] == "tie" and cell["within_noise"]


def test_report_of_some_keys_only(store_path, tmp_path):
    from selflearn.runs.store import config_key

    keys = {config_key(ROWS[0][0]), config_key(ROWS[5][0])}
    md = report.write_report(store_path, tmp_path / "some", keys=keys, title="Two cells", figures=False, note="A note.")
    text = md.read_text()
    assert text.startswith("# Two cells") and "2 finished cells, 0 failed" in text and "\nA note.\n" in text
    assert "Failed cells" not in text and not list((tmp_path / "some").glob("*.png"))
    with (tmp_path / "some" / "results.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 2


def test_a_curriculum_that_reached_max_n_is_flagged():
    config, result = bit("ddqn", "pprop", "shaped", 12, 1.0, 3.0)
    rows = [dict(config=config, result={**result, "capped": True})]
    (s,) = report.settings(rows)
    assert s["capped"] is True
    assert "n=12.0 (reached max n)" in report.lookup_markdown(report.lookup_table(rows))
