"""The PGP verdicts read paired episodes from the store and never call a tie supported."""

from __future__ import annotations

import numpy as np

from selflearn.partB import verdicts as V
from selflearn.partB.evaluator import KIND
from selflearn.runs.store import config_key


class FakeStore:
    def __init__(self, results: dict[str, dict]):
        self.results = results

    def rows(self, kind: str):
        assert kind == KIND
        return [{"key": k, "result": r} for k, r in self.results.items()]


def _configs_and_store(rates: dict[tuple[str, int], float], n: int = 100, seed: int = 0):
    rng = np.random.default_rng(seed)
    configs, results = [], {}
    for (planner, sims), p in rates.items():
        wins = rng.random(n) < p
        for i in range(n):
            c = {"domain": "lightdark", "planner": planner, "params": {"sims": sims}, "model": None, "n_particles": 100,
                 "seed": i}
            configs.append(c)
            results[config_key(c)] = {"success": bool(wins[i]), "steps": int(10 + rng.integers(10)),
                                      "return": 100.0 if wins[i] else -30.0}
    return configs, FakeStore(results)


def test_outcomes_are_keyed_by_planner_budget_and_seed():
    configs, store = _configs_and_store({("pgp", 10): 0.5, ("pomcpow", 100): 0.5}, n=20)
    table = V.outcomes(store, configs)
    assert set(table) == {("pgp", 10), ("pomcpow", 100)}
    assert sorted(table[("pgp", 10)]) == list(range(20))


def test_a_tie_is_within_noise_and_a_large_gap_is_supported():
    rates = {("pgp", 10): 0.5, ("pomcpow", 100): 0.5, ("igp", 10): 0.1, ("pgp", 100): 0.9, ("igp", 100): 0.2,
             ("sf-pgp", 10): 0.5, ("sf-pgp", 100): 0.9, ("pomcpow", 10): 0.05}
    configs, store = _configs_and_store(rates)
    claims = {c["claim"].split(" (")[0]: c for c in V.paired_claims(V.outcomes(store, configs))}
    target = claims["target: PGP with 10 simulations at least as successful as POMCPOW with 100"]
    assert target["verdict"].startswith("within noise") and "CI" in target["verdict"]
    igp = claims["target: PGP's success rate >= IGP's at every budget from 10 up, and fewer steps"]
    assert "success over budgets: supported" in igp["verdict"]
    highest = claims["slides: PGP has the highest success rate"]
    assert highest["verdict"].startswith("within noise")  # tied with SF-PGP


def test_every_data_size_of_the_study_gets_its_paired_comparison():
    """The smallest size carries the slides' claim; each larger one its own paired row, with the interval."""
    small_c, small_s = _configs_and_store({("pgp", 40): 0.8, ("igp", 40): 0.15}, seed=1)
    large_c, large_s = _configs_and_store({("pgp", 40): 0.6, ("igp", 40): 0.6}, seed=2)
    claims = V.paired_claims({}, {10: V.outcomes(small_s, small_c), 1000: V.outcomes(large_s, large_c)})
    by = {c["claim"]: c for c in claims}
    slide = by["slides: preference learning is more robust than regression with little data (10 planning episodes, "
               "40 simulations)"]
    assert slide["verdict"].startswith("supported")
    large = by["data-size study: PGP against IGP with 1000 planning episodes (40 simulations)"]
    assert "95% CI" in large["verdict"] and not large["verdict"].startswith("supported")


def test_the_fetching_targets_compare_pgp_with_igp_and_pomcpow_at_the_top_budget():
    """At the largest budget: PGP's success against IGP's and POMCPOW's, and PGP's steps against IGP's on the
    seeds where both succeeded. A large success gap is supported, a tie is within noise."""
    rates = {("pgp", 10): 0.5, ("pgp", 100): 0.8, ("igp", 100): 0.2, ("pomcpow", 100): 0.78}
    configs, store = _configs_and_store(rates)
    by = {c["claim"]: c for c in V.top_budget_claims(V.outcomes(store, configs))}
    assert by["target: at 100 simulations PGP succeeds at least as often as IGP"]["verdict"].startswith("supported")
    assert by["target: at 100 simulations PGP succeeds at least as often as POMCPOW"]["verdict"].startswith("within noise")
    steps = by["target: at 100 simulations PGP needs no more steps than IGP"]
    assert "where both succeeded" in steps["measured"] and "CI" in steps["verdict"]
    assert steps["verdict"].startswith("within noise")  # the steps are drawn alike for every planner


def test_the_pipeline_time_target_is_the_domains():
    from selflearn.partB import report as pgp_report

    import selflearn.envs  # noqa: F401  (registers the domains)

    assert pgp_report.domain_targets("lightdark") == dict(minutes=60.0, at_top=False)
    assert pgp_report.domain_targets("fetch-known") == dict(minutes=90.0, at_top=True)
    slow = pgp_report.pipeline_time(dict(pipeline=75 * 60.0), pgp_report.domain_targets("fetch-unknown")["minutes"])
    assert "90 minutes" in slow[0]["claim"] and slow[0]["verdict"] == "met"
    assert pgp_report.pipeline_time(dict(pipeline=75 * 60.0), 60)[0]["verdict"] == "not met"
    from selflearn.envs.lightdark import PIPELINE_MINUTES
    assert PIPELINE_MINUTES == 60 and not hasattr(pgp_report, "PIPELINE_MINUTES"), "one declaration, the domain's"
    # a domain that declares no target (a user's module:Class) gets no time claim
    assert pgp_report.domain_targets("no_such_module:Domain")["minutes"] is None
    assert pgp_report.pipeline_time(dict(pipeline=75 * 60.0), None) == []


def test_a_quick_pipeline_is_judged_against_the_quick_target_not_the_domains():
    from selflearn.partB import report as pgp_report
    from selflearn.partB.pipeline import QUICK_MINUTES, PipelineConfig

    import selflearn.envs  # noqa: F401  (registers the domains)

    quick, full = PipelineConfig.quick(domain="fetch-known"), PipelineConfig(domain="fetch-known")
    assert quick.minutes_target == QUICK_MINUTES == 10 and full.minutes_target is None
    timings = dict(pipeline=12 * 60.0)  # 12 minutes: within fetching's 90, over the quick run's 10
    for cfg, words, verdict in ((quick, "10 minutes", "not met"), (full, "90 minutes", "met")):
        time_claim = pgp_report.claims([], timings, {}, domain=cfg.domain, minutes=cfg.minutes_target)[-1]
        assert words in time_claim["claim"] and time_claim["verdict"] == verdict, time_claim
