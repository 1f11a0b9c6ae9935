"""``selflearn auto``'s race: TPE proposals that learn from the finished rung-0 waves and are the same on
resume, the winner continued from its race checkpoint, the per-rung progress lines and the closing table,
and a race interrupted in its second wave that resumes to the numbers of an uninterrupted one."""

from __future__ import annotations

import pytest

from clirun import run_cli
from selflearn.partA.auto import race as auto

KEYS = {"env": "bitflip", "n_bits": 3, "reward": "shaped"}   # greedy tests of 3 flips: cheap
LABELS = ["DDQN+EXPR+EG/b64", "DDQN+PPROP+EG/b64"]
HISTORY = [(LABELS[0], {"gamma": 0.99, "tau": 0.005, "lr": 1e-3, "width": 64}, -3.0),
           (LABELS[1], {"gamma": 0.95, "tau": 0.01, "lr": 3e-4, "width": 128}, -1.0)]


def test_proposals_are_deterministic_and_depend_on_what_they_were_told():
    first = auto.propose(HISTORY, LABELS, seed=0, wave=1)
    assert first == auto.propose(HISTORY, LABELS, seed=0, wave=1)   # a resumed race proposes the same
    assert len(first) == 2 and all(set(p) == {"gamma", "tau", "lr", "width"} for p in first)
    lo, hi = auto.SEARCH_SPACE["gamma"]
    assert all(lo <= p["gamma"] <= hi and p["width"] in auto.SEARCH_SPACE["width"] for p in first)
    told_otherwise = [(c, p, -v) for c, p, v in HISTORY]
    assert auto.propose(told_otherwise, LABELS, seed=0, wave=1) != first   # the scores steer the proposals
    assert auto.propose(HISTORY, LABELS, seed=0, wave=2) != first


def two_wave_plan(budget, combinations, seeds, episode_limit=None, race_fraction=auto.RACE_FRACTION, **_):
    """2 combinations x 2 sets: rung 0 in two waves (the second proposed by TPE told the first), 4 -> 2 -> 1."""
    r0 = 300
    race = seeds * r0 * (4 + 2)
    return auto.RacePlan(combinations, 2, seeds, r0, [4, 2], race, budget)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (not an Exception, so the executor does not store it as a failed job)."""


def test_two_wave_race_resumes_to_the_uninterrupted_numbers(tmp_path, monkeypatch):
    monkeypatch.setattr(auto, "plan_race", two_wave_plan)
    calls, real, armed = [], auto.race_job, [True]

    def interrupted(job):
        calls.append(job)
        if armed[0] and len(calls) == 6:   # in the second wave of rung 0
            raise Interrupted
        return real(job)

    monkeypatch.setattr(auto, "race_job", interrupted)
    lines: list[str] = []
    with pytest.raises(Interrupted):
        auto.run_auto(KEYS, tmp_path / "a", budget=6000, race=2, log=lines.append)
    assert any(line.startswith("interrupted: every finished run is kept") for line in lines)
    calls.clear()
    armed[0] = False
    lines.clear()
    resumed = auto.run_auto(KEYS, tmp_path / "a", budget=6000, race=2, log=lines.append)
    # wave 1's two unfinished runs (plus the one cut off), rung 1 (2 arms x 2 seeds) and the winner, nothing twice
    assert len(calls) == 3 + 4 + 1
    monkeypatch.setattr(auto, "race_job", real)
    fresh = auto.run_auto(KEYS, tmp_path / "b", budget=6000, race=2, log=lambda m: None)
    assert [a["params"] for a in resumed["race"]] == [a["params"] for a in fresh["race"]]
    assert [a["scores"] for a in resumed["race"]] == [a["scores"] for a in fresh["race"]]
    assert resumed["winner"]["arm"] == fresh["winner"]["arm"]
    assert resumed["final"]["mean_return"] == fresh["final"]["mean_return"]
    sources = [a["source"] for a in resumed["race"]]
    assert sources[:2] == ["adapted defaults"] * 2 and sources[2:] == ["TPE wave 1, told 2 scores"] * 2
    # the proposals are those TPE makes when told wave 0's rung-0 scores
    told = [(a["combination"], a["params"], a["scores"]["0"]) for a in resumed["race"][:2]]
    labels = [c for c, _, _ in told]
    assert auto.propose(told, labels, seed=0, wave=1) == [a["params"] for a in resumed["race"][2:]]
    # the winner continued its race checkpoint: its final run starts where its last rung ended
    winner = resumed["winner"]
    assert winner["run"]["steps"] == 600 + (6000 - 2 * 300 * 6) and resumed["final"]["env_steps"] == winner["run"]["steps"]
    # a progress line per rung (wave) and the closing table
    done = [line for line in lines if " done: " in line]
    assert [line.split(" done:")[0] for line in done] == ["rung 0 wave 0 (adapted defaults)",
                                                         "rung 0 wave 1 (TPE wave 1, told 2 scores)", "rung 1"]
    assert "what the race tried:" in lines and any(line.startswith(f"why arm {winner['arm']} won: best mean greedy")
                                                   for line in lines)
    assert all(a["status"] in ("winner", "dropped at rung 0", "dropped at rung 1") for a in resumed["race"])


def test_cli_prints_adaptations_progress_and_the_table_and_saves_a_playable_agent(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(["auto", "--env", "bitflip", "--n-bits", "3", "--reward", "shaped", "--budget", "8000",
                              "--race", "2", "--out", "au", "--save", "agent", "--no-adapt", "exploration"])
    assert code == 0, err
    assert "adaptation discount: gamma" in out and "adaptation exploration schedule: off (--no-adapt)" in out
    assert "rung 0 done: 2 arms x 2 seeds" in out and "what the race tried:" in out and "why arm" in out
    assert "watch it: selflearn play --load agent" in out
    code, _, err = run_cli(["play", "--load", "agent", "--episodes", "1"])
    assert code == 0, err
    code, _, err = run_cli(["auto", "--env", "bitflip", "--no-adapt", "gamma"])
    assert code == 2 and "unknown adaptation gamma" in err


def test_the_final_test_seeds_are_never_used_to_choose(tmp_path, monkeypatch):
    """Selection apart from evaluation: every greedy test that chooses (the rungs' judging, the winner's
    best-of-K tests during its final training, its end-of-run test that the best is compared with) starts
    from a seed that the final agent's own greedy test never uses, and the final test's seed is used once."""
    from selflearn.rl import trainer as trainer_module

    monkeypatch.setattr(auto, "plan_race", two_wave_plan)
    seeds: list[tuple[int, int]] = []   # (first reset's seed, episodes) of every greedy test, in order
    real = trainer_module.evaluate_greedy

    def recorded(agent, env, episodes, max_steps, seed=None, stop=None):
        seeds.append((seed, episodes))
        return real(agent, env, episodes, max_steps, seed=seed, stop=stop)

    monkeypatch.setattr(trainer_module, "evaluate_greedy", recorded)
    summary = auto.run_auto(KEYS, tmp_path / "a", budget=6000, race=2, log=lambda m: None)
    final_seed = trainer_module.eval_seed(summary["winner"]["seed"], -2)
    assert seeds[-1] == (final_seed, auto.FINAL_TEST_EPISODES)      # the last test is the final agent's own
    choosing = [s for s, _ in seeds[:-1]]
    assert len(choosing) > auto.FINAL_TESTS and None not in choosing  # rungs, best-of-K and end-of-run tests
    assert final_seed not in choosing
    # only the first reset is seeded (the rest follow the env's generator), so distinct first seeds give
    # distinct episode streams: the race's tags (episodes done, -1 at the end of a run) never reach -2


def test_training_return_counts_the_rungs_own_finished_episodes():
    result = {"env_steps": 1000, "curve": [(400, -400.0), (800, -400.0), (900, -100.0), (1000, -100.0)]}
    assert auto.training_return(result, 0) == pytest.approx(-300.0)      # the last episode, cut by the budget, left out
    assert auto.training_return(result, 500) == pytest.approx(-250.0)    # only the episodes after the earlier rung
    assert auto.training_return({"env_steps": 500, "curve": [(500, -500.0)]}, 0) is None
    assert auto.training_return({"env_steps": 1000, "curve": [(999, -7.0)]}, 0) == -7.0


def test_equal_greedy_scores_are_ranked_by_training_return_then_order():
    ranked = sorted([(-500.0, None, 0), (-500.0, -480.0, 1), (-500.0, -495.0, 2), (-400.0, -500.0, 3), (-500.0, -480.0, 4)],
                    key=lambda t: auto.rank_key(*t))
    assert [t[2] for t in ranked] == [3, 1, 4, 2, 0]   # a better greedy score wins whatever its training return
    earlier = sorted([(-500.0, None, 0), (-500.0, -480.0, 1), (-400.0, -500.0, 3)], key=lambda t: auto.rank_key(*t, rules=1))
    assert [t[2] for t in earlier] == [3, 0, 1]


def test_a_race_whose_greedy_tests_all_tie_picks_the_arm_and_seed_that_reached_the_payoff(tmp_path, monkeypatch):
    """Every rung-0 greedy test scores the floor (as on Acrobot-v1 at 2,500 steps): the arm whose training
    reached the payoff wins over the table's first combination, and its seed that did continues; an episode
    the budget cut short (a partial return that looks good) is not taken as evidence."""
    from pathlib import Path

    def one_rung(budget, combinations, seeds, episode_limit=None, race_fraction=auto.RACE_FRACTION, **_):
        return auto.RacePlan(combinations, 1, seeds, 300, [combinations], seeds * 300 * combinations, budget)

    monkeypatch.setattr(auto, "plan_race", one_rung)
    curves = {"arm00-s0": [(150, -150.0), (300, -150.0)], "arm00-s1": [(150, -150.0), (300, -150.0)],
              "arm01-s0": [(150, -150.0), (300, -150.0)], "arm01-s1": [(100, -100.0), (250, -150.0), (300, -50.0)],
              "arm02-s0": [(150, -150.0), (290, -140.0), (300, -10.0)], "arm02-s1": [(150, -150.0), (300, -150.0)]}
    jobs: list[dict] = []

    def fake(job):
        jobs.append(job)
        steps = int(job["run"]["steps"])
        curve = [] if job.get("final") else curves[Path(job["checkpoint"]).name]
        return {"mean_return": -150.0, "std_return": 0.0, "success_rate": None, "env_steps": steps, "episodes": len(curve),
                "seconds": 0.0, "score": -150.0, "curve": curve, "kept": "last", "kept_env_steps": steps,
                "last_policy_score": -150.0, "best_tested_score": None}

    monkeypatch.setattr(auto, "race_job", fake)
    summary = auto.run_auto({"env": "bitflip", "n_bits": 3, "reward": "non-shaped"}, tmp_path / "a", budget=6000,
                            race=3, log=lambda m: None)
    assert summary["plan"]["arms"] == 3
    assert summary["winner"]["arm"] == 1 and summary["winner"]["seed"] == 1
    assert jobs[-1]["start_from"].endswith("arm01-s1")
    assert "tied on the greedy tests, so ranked by the rung's mean training return: -137.500 against -147.500" \
        in summary["winner"]["why"]
    assert [a["status"] for a in summary["race"]] == ["dropped at rung 0", "winner", "dropped at rung 0"]
    report = (tmp_path / "a" / "report.md").read_text()
    assert "rung 0 score (training return)" in report and "| -150.000 (-137.5) | winner |" in report
    earlier = auto.run_auto({"env": "bitflip", "n_bits": 3, "reward": "non-shaped"}, tmp_path / "b", budget=6000,
                            race=3, log=lambda m: None, choice_rules=1)   # the earlier rules: the table's order
    assert earlier["winner"]["arm"] == 0 and earlier["winner"]["seed"] == 0 and earlier["plan"]["choice_rules"] == 1
    assert earlier["winner"]["why"].endswith("tied on the greedy tests, so ranked by the table's order (choice rules 1)")


def test_the_first_wave_adds_the_top_combination_at_a_wide_network_and_each_race_keeps_its_own_checkpoints(
        tmp_path, monkeypatch):
    """With ``wide`` and two or more combinations, rung 0's first wave runs each at the adapted defaults and
    the top one also at ``WIDE_PARAMS``; the wide arm can win and its seed continues. Each race's checkpoints
    lie in a folder of its own id, so a race with other settings in the same --out folder never continues
    another race's runs; the default (no wide arm) is another race, with its own id."""
    from pathlib import Path

    jobs: list[dict] = []

    def fake(job):   # the wide arm's seed 1 scores best at every rung
        jobs.append(job)
        steps, run = int(job["run"]["steps"]), job["run"]
        score = -1.0 if run["hidden"] == [256, 256] and run["seed"] == 1 else -3.0
        return {"mean_return": score, "std_return": 0.0, "success_rate": None, "env_steps": steps, "episodes": 2,
                "seconds": 0.0, "score": score, "curve": [(steps // 2, score), (steps, score)], "kept": "last",
                "kept_env_steps": steps, "last_policy_score": score, "best_tested_score": None}

    monkeypatch.setattr(auto, "race_job", fake)
    keys = {"env": "bitflip", "n_bits": 3, "reward": "shaped"}
    summary = auto.run_auto(keys, tmp_path / "a", budget=20_000, race=2, log=lambda m: None, wide=True)
    plan = summary["plan"]
    assert plan["wide_arms"] == 1 and plan["arms"] == 3 and plan["rungs"][0] == 3
    wave0 = [a for a in summary["race"] if a["wave"] == 0]
    assert [a["source"] for a in wave0] == ["adapted defaults", "adapted defaults", "wide network"]
    assert wave0[2]["combination"] == wave0[0]["combination"]            # the top combination, wide
    assert {k: wave0[2]["params"][k] for k in auto.WIDE_PARAMS} == auto.WIDE_PARAMS
    assert wave0[0]["params"]["width"] == auto.DEFAULT_PARAMS["width"]
    assert summary["winner"]["arm"] == 2 and summary["winner"]["seed"] == 1
    final = jobs[-1]
    assert final["final"] and final["run"]["hidden"] == [256, 256]
    race_runs = tmp_path / "a" / "runs" / plan["race_id"]
    assert Path(final["start_from"]) == race_runs / "arm02-s1"
    assert all(Path(j["checkpoint"]).parent == race_runs for j in jobs if not j.get("final"))
    jobs.clear()
    before = auto.run_auto(keys, tmp_path / "a", budget=20_000, race=2, log=lambda m: None)
    assert before["plan"]["wide_arms"] == 0 and before["plan"]["arms"] == 2
    assert before["plan"]["race_id"] != plan["race_id"]
    assert all(Path(j["checkpoint"]).parent == tmp_path / "a" / "runs" / before["plan"]["race_id"]
               for j in jobs if not j.get("final"))
    assert before["winner"]["params"]["width"] == auto.DEFAULT_PARAMS["width"]


def test_cli_wide_flag_reaches_the_race_and_is_off_by_default(tmp_path, monkeypatch):
    """``selflearn auto --wide`` races the wide-network arm; without the flag the race has none."""
    seen: list[bool] = []

    def fake_run_auto(env_keys, out, **kw):
        seen.append(kw["wide"])
        raise auto.UserError("stopped by the test")

    monkeypatch.setattr(auto, "run_auto", fake_run_auto)
    monkeypatch.chdir(tmp_path)
    for flags in ([], ["--wide"], ["--no-wide"]):
        code, _, err = run_cli(["auto", "--env", "bitflip", "--n-bits", "3", "--reward", "shaped", "--budget", "12000",
                                "--race", "2", "--out", "au", *flags])
        assert code == 2 and "stopped by the test" in err
    assert seen == [False, True, False]
    code, _, err = run_cli(["auto", "--env", "bitflip", "--wide"])   # no race: the flag is refused, not ignored
    assert code == 2 and "--wide applies only to a race: add --budget STEPS" in err
