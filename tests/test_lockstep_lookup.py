"""The lookup table that says how sure it is (``partA.lookup``) and the faithful paper preset."""

from __future__ import annotations

import json

import numpy as np

from selflearn.partA.cells import timing_cell
from selflearn.partA import lookup as L
from selflearn.partA import presets as P
from selflearn.runs.store import config_key


def bit_row(method, memory, reward, seed, n, success=1.0, eps=5, base=None, batch=64, exploration=None, seconds=10.0):
    config = dict(protocol="bitflip", method=method, memory=memory, base=base, reward=reward, batch_size=batch,
                  exploration=exploration or P.PAPER_EXPLORE[method], seed=seed, attempts=5, episodes=50, flips=200,
                  max_n=30, run={}, engine="lockstep")
    per_n = [dict(n=i, successes=1, episodes_to_solve=[eps]) for i in range(1, n + 1)]
    return dict(key=f"{method}{memory}{reward}{seed}{batch}", config=config,
                result=dict(largest_n=n, success_rate=success, per_n=per_n, train_seconds=seconds, env_steps=1000))


def pend_row(method, memory, reward, seed, final, exploration=None):
    config = dict(protocol="pendulum", method=method, memory=memory, base=None, reward=reward, batch_size=64,
                  exploration=exploration or P.PAPER_EXPLORE[method], seed=seed, episodes=250, steps=300,
                  test_every=10, test_episodes=20, run={}, engine="lockstep")
    return dict(key=f"p{method}{memory}{reward}{seed}{config['exploration']}", config=config,
                result=dict(eval_episodes=[10, 20, 30], eval_mean=[final - 10, final, final], eval_std=[1, 1, 1],
                            train_seconds=5.0, env_steps=100))


def cell(doc, action, state, reward):
    return next(e for e in doc["table"] if (e["action_space"], e["state_space"], e["reward"]) == (action, state, reward))


def test_winner_seed_count_runner_up_and_noise():
    rows = []
    for s in range(3):
        rows.append(bit_row("ddqn", "pprop", "shaped", s, 12 + s))          # clearly best on every seed
        rows.append(bit_row("dqn", "expr", "shaped", s, 5))
        rows.append(bit_row("ddqn", "expr", "shaped", s, 9 if s else 14))    # beats the winner on seed 0
    doc = L.document(rows, "test.sqlite", "paper-faithful", 3)
    e = cell(doc, "discrete", "discrete", "shaped")
    assert e["winner"]["method"] == "DDQN" and e["winner"]["memory"] == "PPROP"
    assert (e["seeds"], e["seeds_picking_winner"]) == (3, 2)
    assert e["runner_up"]["memory"] == "EXPR" and e["runner_up"]["method"] == "DDQN"
    assert e["difference"]["criterion"] == "largest_n"
    assert np.isclose(e["difference"]["estimate"], 13 - 32 / 3)
    assert e["within_noise"]                                                 # 3 seeds: sign-flip p >= 0.25
    assert e["agreement"] == "agree"                                         # the paper's DDQN, PPROP
    assert cell(doc, "continuous", "continuous", "shaped")["agreement"] == "not measured"
    json.dumps(doc)                                                          # the package data is plain JSON
    ranked = doc["cells"]["discrete/discrete/shaped"]                        # what selflearn auto reads
    assert [(c["method"], c["memory"], c["base"]) for c in ranked][:2] == [("ddqn", "pprop", "pprop"), ("ddqn", "expr", "expr")]
    assert set(ranked[0]) == {"method", "memory", "base", "explore", "batch_size", "label", "score", "seeds", "note"}


def test_a_tie_at_the_cap_is_broken_by_episodes_to_solve_not_time():
    rows = []
    for s in range(3):
        rows.append(bit_row("dqn", "expr", "shaped", s, 30, eps=3, seconds=100.0))   # faster learner, slower clock
        rows.append(bit_row("dqn", "pprop", "shaped", s, 30, eps=9, seconds=1.0))
    e = cell(L.document(rows, "s", None, None), "discrete", "discrete", "shaped")
    assert e["winner"]["memory"] == "EXPR"
    assert e["difference"]["criterion"] == "episodes_to_solve"


def test_each_candidate_competes_at_its_best_setting_chosen_on_the_selection_seeds():
    """The paper's section 5.3.4 tunes batch size and exploration per problem: each (method, memory) enters
    at its best measured setting on seeds 0-2; a setting that is best only on the other seeds is not chosen."""
    rows = [bit_row("dqn", "expr", "shaped", s, 6) for s in range(3)]
    rows += [bit_row("dqn", "pprop", "shaped", s, 20, batch=128) for s in range(3)]   # its best batch: it wins
    rows += [bit_row("dqn", "pprop", "shaped", s, 3) for s in range(3)]
    rows += [bit_row("dqn", "pprop", "shaped", s, 29, batch=32) for s in range(3, 6)]  # confirmation seeds only
    rows += [pend_row("ddpg", "expr", "shaped", s, -150.0, exploration="ou") for s in range(3)]
    rows += [pend_row("ddpg", "expr", "shaped", s, -400.0) for s in range(3)]
    doc = L.document(rows, "s", None, None)
    w = cell(doc, "discrete", "discrete", "shaped")["winner"]
    assert (w["memory"], w["batch_size"], w["setting_choices"]) == ("PPROP", 128, 2)
    w = cell(doc, "continuous", "continuous", "shaped")["winner"]
    assert (w["exploration"], w["batch_size"]) == ("OU", 64)
    assert doc["cells"]["discrete/discrete/shaped"][0]["batch_size"] == 128          # what selflearn auto reads


def test_claims_are_paired_over_seeds():
    rows = []
    for s in range(6):                      # 6 seeds: the smallest sign-flip p is 2 / 64 < 0.05
        for memory in ("expr", "pprop"):
            rows.append(pend_row("ddpg", memory, "shaped", s, -200.0 + s))
            rows.append(pend_row("ddpg", memory, "shaped", s, -600.0 + s, exploration="ou"))
            rows.append(pend_row("ddpg", memory, "shaped", s, -610.0 - 5 * s, exploration="oua"))
    by = {c["claim"]: c for c in L.claims(rows)}
    egc = by["EGC beats OU on the pendulum (DDPG)"]
    assert np.isclose(egc["estimate"], 400.0) and egc["verdict"] == "supported" and egc["seeds"] == 6
    oua = by["OUA does not improve on OU (DDPG, pendulum)"]
    assert oua["estimate"] < 0 and oua["verdict"] == "supported"
    assert by["DDQN solves bit-flip more consistently than DQN"]["verdict"] == "not measured"


def test_paper_preset_is_what_the_paper_ran():
    cells = P.grid_configs("paper-faithful", seeds=1)
    train = [c for c in cells if c["protocol"] in ("bitflip", "pendulum")]
    bit = [c for c in train if c["protocol"] == "bitflip"]
    assert {c["exploration"] for c in bit if c["method"] == "ddpg"} == {"egc"}          # no DDPG+OU/OUA on bit-flip
    assert not [c for c in train if c["protocol"] == "pendulum" and c["memory"] in ("her", "hergd")
                and c["reward"] == "shaped"]                                             # discarded by the paper
    assert not [c for c in train if c["memory"] == "prank"]                              # introduced, not reported
    per_combo = {}
    for c in bit:
        per_combo.setdefault((c["method"], c["memory"], c["reward"]), set()).add(c["batch_size"])
    assert set(map(frozenset, per_combo.values())) == {frozenset(P.BATCH_SIZES)}         # same settings for all
    extra = P.grid_configs("paper-extra", seeds=1)
    assert not {config_key(c) for c in extra} & {config_key(c) for c in cells}
    assert {c["protocol"] for c in cells} == {"bitflip", "pendulum", "ou-study", "timing"}
    timing = [c for c in cells if c["protocol"] == "timing"]
    assert {(c["env"], c["method"], c["memory"]) for c in timing} == {
        (e, m, mem) for e in ("bitflip", "pendulum") for m in ("dqn", "ddqn", "ddpg") for mem in ("expr", "pprop")}
    assert all(c["engine"] == "single" and c["exploration"] == P.PAPER_EXPLORE[c["method"]] for c in timing)
    assert {c["seed"] for c in timing} == set(range(P.TIMING_SEEDS)), "8 seeds whatever --seeds is"
    assert len({P.group_of(c) for c in timing}) == P.TIMING_SEEDS, "one seed's timing cells run in one job"


def test_time_claims_are_not_judged_on_lockstep_cells_but_are_on_single_runs():
    rows = []
    for s in range(3):
        rows.append(bit_row("ddqn", "pprop", "shaped", s, 8, seconds=30.0))
        rows.append(bit_row("ddqn", "expr", "shaped", s, 8, seconds=10.0))
    by_claim = {c["claim"]: c for c in L.claims(rows)}
    timing = by_claim["PPROP costs more training time than EXPR"]
    assert timing["verdict"] == "not measured" and timing["text"] == L.LOCKSTEP_TIME_NOTE
    for r in rows:  # the same cells trained one agent at a time: the time claim is judged
        r["config"]["engine"] = "single"
    timing = {c["claim"]: c for c in L.claims(rows)}["PPROP costs more training time than EXPR"]
    assert timing["verdict"] != "not measured" and timing["estimate"] is not None and timing["estimate"] > 0


def timing_row(env, method, memory, seed, ms):
    c = dict(protocol="timing", env=env, method=method, memory=memory, base=None, exploration=P.PAPER_EXPLORE[method],
             reward="shaped", batch_size=64, seed=seed, steps=4000, engine="single")
    return dict(config=c, result=dict(train_seconds=4.0 * ms, env_steps=4000, ms_per_step=ms))


def test_time_claims_come_from_the_single_agent_timing_study():
    rows = [bit_row("ddqn", "pprop", "shaped", s, 8, seconds=30.0) for s in range(3)]  # lockstep cells: ignored
    for s in range(6):
        for env in ("bitflip", "pendulum"):
            for method in ("dqn", "ddqn", "ddpg"):
                base = {"dqn": 0.5, "ddqn": 0.55, "ddpg": 0.9}[method] + 0.01 * s
                rows.append(timing_row(env, method, "expr", s, base))
                rows.append(timing_row(env, method, "pprop", s, base + 0.3 + 0.02 * s))
    by = {c["claim"]: c for c in L.claims(rows)}
    pprop = by["PPROP costs more training time than EXPR"]
    assert pprop["verdict"] == "supported" and pprop["seeds"] == 6 and pprop["budgets"] == 6
    assert np.isclose(pprop["estimate"], 0.3 + 0.02 * 2.5)
    ddpg = by["DDPG costs more training time than DDQN"]
    assert ddpg["verdict"] == "supported" and np.isclose(ddpg["estimate"], 0.9 - 0.55) and ddpg["budgets"] == 4
    assert "single agents trained alone" in pprop["measure"]
    # with the timing cells at the same cost, the claim is within noise, not supported
    flat = [timing_row(e, m, mem, s, 0.5 + (0.01 if (s + (mem == "pprop")) % 2 else -0.01))
            for s in range(6) for e in ("bitflip", "pendulum") for m in ("dqn", "ddqn", "ddpg") for mem in ("expr", "pprop")]
    assert {c["claim"]: c for c in L.claims(flat)}["PPROP costs more training time than EXPR"]["verdict"] == "within noise"


def test_timing_cell_trains_one_agent_alone():
    c = timing_row("bitflip", "ddqn", "pprop", 0, 0.0)["config"]
    c.update(steps=300, n_bits=4)
    r = timing_cell(c)
    assert r["env_steps"] == 300 and r["train_seconds"] > 0 and np.isclose(r["ms_per_step"], 1000 * r["train_seconds"] / 300)


def test_within_noise_until_the_confirmation_seeds_can_show_more():
    def doc_for(seeds):
        rows = []
        for s in range(seeds):
            rows.append(bit_row("ddqn", "pprop", "shaped", s, 12 + s % 2))
            rows.append(bit_row("ddqn", "expr", "shaped", s, 8))
        return cell(L.document(rows, "t.sqlite", "paper-faithful", seeds), "discrete", "discrete", "shaped")
    three = doc_for(3)
    assert three["difference"]["low"] > 0 and three["difference"]["sample"] == "selection", "in sample ..."
    assert three["within_noise"] and three["min_attainable_p"] == 0.25, "... and with 3 seeds p >= 0.25"
    six = doc_for(6)  # 3 confirmation seeds: still p >= 0.25
    assert six["difference"]["sample"] == "confirmation" and six["within_noise"]
    ten = doc_for(10)  # 7 confirmation seeds: p = 2 / 128
    d = ten["difference"]
    assert d["seeds"] == 7 and d["low"] > 0 and d["p_value"] < 0.05 and not ten["within_noise"] and ten["lead_confirmed"]


def test_the_time_target_is_judged_on_the_groups_wall_time_over_two_workers():
    from selflearn.partA.paper_report import time_target_line

    assert time_target_line(7.9 * 3600, 3).endswith("at least 3.95 hours at the loads they ran under: met.")
    line = time_target_line(9.0 * 3600, 3)
    assert "add to 9.00 group-hours" in line and line.endswith("at least 4.50 hours at the loads they ran under: not met.")
