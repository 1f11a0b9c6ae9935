"""`selflearn plan` on the fetching domains: the reference's POMCPOW settings, MuJoCo as the world, pictures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
from selflearn.envs.fetch.known import FetchKnownDomain
from selflearn.envs.fetch.scene import (FAILURE, FAIL_FELL, FAIL_INFEASIBLE, FAIL_NONE, FAIL_RASH, PICK, PLACE, RUNNING,
                                        SUCCESS, global_fields, objects, state_dim)
from selflearn.envs.fetch.transition import transition


def test_plan_command_runs_a_fetch_episode_with_pictures(tmp_path, capsys):
    from selflearn.cli import main

    main(["plan", "--domain", "fetch-known", "--planner", "pomcpow", "--sims", "3", "--episodes", "1",
          "--particles", "20", "--store", str(tmp_path / "s.sqlite"), "--plot", str(tmp_path / "plots"), "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 1 and out["domain"] == "fetch-known"
    assert out["params"]["c"] == POMCPOW_DEFAULTS["c"] and out["params"]["k_a"] == POMCPOW_DEFAULTS["k_a"]
    pictures = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert any(p.startswith("trajectory_fetch-known") for p in pictures) and any(p.startswith("plan_") for p in pictures)


def test_episode_executes_in_mujoco_and_the_filter_follows():
    from selflearn.plan.episode import run_episode
    from selflearn.plan.guide import random_guide
    from selflearn.plan.pomcpow import POMCPOWParams

    dom = FetchKnownDomain()
    params = POMCPOWParams(**{**POMCPOW_DEFAULTS, "sims": 5})
    ep = run_episode(dom, 3, params, random_guide(dom, params, None), n_particles=20, keep_beliefs=True)
    assert 1 <= ep.steps <= 8 and len(ep.observations) == ep.steps + 1
    for t, a in enumerate(ep.actions):                        # every action is the kind the hand allowed
        holding = ep.observations[t][-1] > 0.5
        assert (a[0] >= 0.5) == holding or global_fields(ep.states[t + 1])[2] == FAIL_INFEASIBLE
    for b in ep.beliefs:
        assert np.all(np.isfinite(b.weights)) and abs(b.weights.sum() - 1) < 1e-9


def test_world_option_chooses_where_executed_actions_run(tmp_path, capsys):
    """--world analytic: every executed step is the analytic model's transition; the default (mujoco,
    also when named) keeps the store keys of earlier runs and executes in MuJoCo; light-dark refuses mujoco."""
    from selflearn.cli import main
    from selflearn.core.errors import UserError
    from selflearn.partB import evaluator as P

    (analytic,) = P.plan_configs("fetch-known", "pomcpow", [3], 1, 4, P.parse_params(P.domain_defaults("fetch-known")),
                                 n_particles=20, world="analytic")
    assert analytic["problem_options"] == {"world": "analytic"}
    (default,) = P.plan_configs("fetch-known", "pomcpow", [3], 1, 4, n_particles=20)
    (named,) = P.plan_configs("fetch-known", "pomcpow", [3], 1, 4, n_particles=20, world="mujoco")
    assert "problem_options" not in default and named == default
    ep = P._episode_from_config(analytic)
    for t, a in enumerate(ep.actions):
        sp, _ = transition(ep.states[t][None], a[None])
        assert np.array_equal(sp[0], ep.states[t + 1])
    mj = P._episode_from_config(dict(analytic, params=analytic["params"], problem_options={}))
    assert any(not np.array_equal(transition(mj.states[t][None], a[None])[0][0], mj.states[t + 1])
               for t, a in enumerate(mj.actions))                       # MuJoCo's physics, read back
    main(["plan", "--domain", "fetch-known", "--sims", "3", "--episodes", "1", "--particles", "20", "--world",
          "analytic", "--store", str(tmp_path / "s.sqlite"), "--json"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 1
    with pytest.raises(UserError, match="applies to .*fetch-known.*fetch-unknown"):
        P.plan_configs("lightdark", "pomcpow", [3], 1, world="mujoco")


def test_report_reads_how_episodes_ended():
    from selflearn.partB.fetch_report import ending, format_outcomes, outcome_rows

    def row(seed, status, failure, steps=3):
        last = [0.0] * (state_dim(3) - 3) + [-1.0, float(status), float(failure)]
        return {"config": {"domain": "fetch-known", "planner": "pomcpow", "params": {"sims": 10}, "seed": seed},
                "result": {"path": [last], "steps": steps, "plan_seconds_per_step": 0.5}}

    rows = [row(0, SUCCESS, FAIL_NONE, 4), row(1, FAILURE, FAIL_RASH), row(2, FAILURE, FAIL_RASH),
            row(3, FAILURE, FAIL_INFEASIBLE), row(4, RUNNING, FAIL_NONE, 8)]
    assert [ending(r["result"]) for r in rows] == ["success", "rash fetch", "rash fetch", "infeasible", "out of actions"]
    (out,) = outcome_rows(rows, "fetch-known")
    assert out["success"] == 0.2 and out["steps"] == 4 and out["rash_share"] == 0.5
    assert "| pomcpow | 10 | 5 |" in format_outcomes([out])
    assert outcome_rows(rows, "fetch-unknown") == []


def test_rash_share_per_planner_counts_rash_fetches_among_failures(tmp_path):
    """A tiny synthetic set: per planner and budget, rash fetches / failures with both counts; the four
    planners in the order pomcpow, igp, sf-pgp, pgp; the section reads only the episodes of its configs."""
    from selflearn.partB.fetch_report import format_outcomes, outcome_rows, outcomes_section
    from selflearn.partB.evaluator import KIND
    from selflearn.runs.store import ResultsStore

    def row(planner, seed, status, failure, sims=10):
        last = [0.0] * (state_dim(3) - 3) + [-1.0, float(status), float(failure)]
        return {"config": {"domain": "fetch-known", "planner": planner, "params": {"sims": sims}, "seed": seed},
                "result": {"path": [last], "steps": 3, "plan_seconds_per_step": 0.5}}

    ok, rash, inf, fell = (SUCCESS, FAIL_NONE), (FAILURE, FAIL_RASH), (FAILURE, FAIL_INFEASIBLE), (FAILURE, FAIL_FELL)
    ends = {"pgp": [ok, ok, ok, ok], "igp": [rash, rash, inf, fell, ok],           # igp: 2 rash of 4 failures
            "sf-pgp": [rash, ok, (RUNNING, FAIL_NONE)], "pomcpow": [inf, inf, ok]}
    rows = [row(p, i, *e) for p, es in ends.items() for i, e in enumerate(es)] + [row("igp", 0, *rash, sims=100)]
    out = {(r["planner"], r["sims"]): r for r in outcome_rows(rows, "fetch-known")}
    assert [k for k in out] == [("pomcpow", 10), ("igp", 10), ("igp", 100), ("sf-pgp", 10), ("pgp", 10)]
    igp = out[("igp", 10)]
    assert (igp["failures"], igp["rash"], igp["rash_share"]) == (4, 2, 0.5)
    assert out[("sf-pgp", 10)]["rash_share"] == 0.5                # the 8 actions used up count as a failure
    assert out[("pomcpow", 10)]["rash_share"] == 0.0 and out[("igp", 100)]["rash_share"] == 1.0
    assert np.isnan(out[("pgp", 10)]["rash_share"])
    table = format_outcomes(list(out.values()))
    assert "| 2 / 4 = 50 % |" in table and "| 0 / 2 = 0 % |" in table and "- (no failures)" in table
    with ResultsStore(tmp_path / "s.sqlite") as st:
        for r in rows:
            st.put(KIND, r["config"], r["result"])
        section = outcomes_section(st, [r["config"] for r in rows if r["config"]["planner"] == "igp"], "fetch-known")
        assert "| igp | 10 | 5 |" in "\n".join(section) and "pgp" not in "\n".join(section)
        assert outcomes_section(st, [r["config"] for r in rows], "lightdark") == []


def test_learned_guides_propose_only_places_and_picks_stay_uniform():
    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    rng = np.random.default_rng(1)

    class Node:
        def __init__(self, o):
            self.o, self.states, self.cache = o, [], {}
            self.tree = type("T", (), {"model": m})()

    empty = Node(m.initial_observation(s, rng))
    a = m.node_action(empty, rng, np.array([1.0, 0.5, 0.1, 0.3]))     # a proposed PLACE with an empty hand
    assert a[0] == PICK                                                  # becomes the domain's uniform PICK
    held, _ = transition(s[None], np.array([[PICK, *objects(s)[2, :2], 0.0]]))
    full = Node(m.initial_observation(held[0], rng))
    assert full.o[-1] == 1.0
    a = m.node_action(full, rng, np.array([0.0, 0.45, -0.2, 0.3]))      # kind forced to PLACE, the rest kept
    assert a[0] == PLACE and np.allclose(a[1:], (0.45, -0.2, 0.3))
    assert m.node_action(full, rng, None)[0] == PLACE


def test_report_states_the_claims_as_paired_verdicts():
    from selflearn.partB.fetch_report import paired_claims

    def row(planner, seed, ok):
        last = [0.0] * (state_dim(3) - 3) + [-1.0, float(SUCCESS if ok else FAILURE), float(FAIL_NONE if ok else FAIL_RASH)]
        return {"config": {"domain": "fetch-known", "planner": planner, "params": {"sims": 100}, "seed": seed},
                "result": {"path": [last], "steps": 4 if ok else 2, "plan_seconds_per_step": 0.1}}

    rows = [row("pgp", i, True) for i in range(20)] + [row("igp", i, i < 2) for i in range(20)]
    claims = paired_claims(rows, "fetch-known", 100)  # no POMCPOW episodes: no claim against it
    assert len(claims) == 2, claims
    assert claims[0].startswith("target: at 100 simulations PGP succeeds at least as often as IGP "
                                "(pgp@100 100 %, igp@100 10 % (20 paired seeds)): supported"), claims[0]
    assert claims[1].startswith("target: at 100 simulations PGP needs no more steps than IGP"), claims[1]
    assert "on the 2 of 20 paired seeds where both succeeded" in claims[1] and "within noise" in claims[1], claims[1]
    assert paired_claims(rows, "fetch-known", 10) == [] == paired_claims(rows, "fetch-unknown", 100)
