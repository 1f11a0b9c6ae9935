"""The PGP report's cost check reads the like-for-like measurement, a resumed pipeline keeps the phase
times of the run that did the work, and the trajectory figures are drawn from the stored episodes."""

from __future__ import annotations

import pytest

from selflearn.partB import report as pgp_report
from selflearn.partB.pipeline import _phase_time


def _row(planner, sims, sps):
    return dict(planner=planner, sims=sims, sims_per_second=sps)


def _cost(ratios):
    return dict(episodes=10, seeds=[0, 9], seconds=12.0,
                rows=[dict(planner=p, sims=s, ratio=r, sims_total=100, cpu_us_per_sim=10.0) for (p, s), r in ratios.items()])


def test_the_cost_verdict_reads_the_interleaved_measurement_not_the_loaded_sweep():
    # the sweep under load says 5x (not met); the interleaved CPU measurement says 2.5x (met)
    rows = [_row("pomcpow", 10, 5000.0), _row("igp", 10, 1000.0), _row("pgp", 10, 2500.0)]
    cost = _cost({("pomcpow", 10): 1.0, ("igp", 10): 2.5, ("pgp", 10): 1.8})
    (claim,) = pgp_report.guided_simulation_cost(rows, [10], cost)
    assert claim["verdict"] == "met"
    assert "worst 2.50x (igp at 10 simulations)" in claim["measured"] and "5.00x" in claim["measured"]
    (claim,) = pgp_report.guided_simulation_cost(rows, [10], _cost({("pomcpow", 10): 1.0, ("igp", 10): 4.2}))
    assert claim["verdict"] == "not met"
    (claim,) = pgp_report.guided_simulation_cost(rows, [10])  # no measurement: the sweep decides
    assert claim["verdict"] == "not met" and claim["measured"].startswith("sweep")


def test_phase_time_keeps_the_stored_time_of_a_phase_that_only_reused():
    assert _phase_time({"train": 600.0}, "train", 0.5, did_work=False) == 600.0
    assert _phase_time({"train": 600.0}, "train", 100.0, did_work=True) == pytest.approx(700.0)  # resumed: summed
    assert _phase_time({}, "train", 3.0, did_work=False) == 3.0


def test_the_report_draws_its_trajectories_from_the_stored_episodes(tmp_path, monkeypatch):
    """The trajectory figures read the stored rows (path and beliefs); no episode is planned again."""
    from types import SimpleNamespace

    from selflearn.partB import evaluator as planning
    from selflearn.runs.executor import LocalExecutor
    from selflearn.runs.store import ResultsStore

    configs = planning.plan_configs("lightdark", "pomcpow", [6], 2, seed=0)
    cfg = SimpleNamespace(planners=("pomcpow",), trajectory_seeds=(0, 1), trajectory_sims=6, domain="lightdark")
    with ResultsStore(tmp_path / "results.sqlite") as store:
        planning.evaluate(store, configs, LocalExecutor(1), show_progress=False)
        monkeypatch.setattr(planning, "_episode_from_config", lambda *a, **k: pytest.fail("planned again"))
        names = pgp_report._trajectory_figures(tmp_path, cfg, store, configs)
    assert names == ["trajectory_pomcpow_seed0.png", "trajectory_pomcpow_seed1.png"]
    assert all((tmp_path / n).stat().st_size > 10_000 for n in names)


def test_the_training_paragraph_says_on_which_pairs_the_models_were_selected(tmp_path):
    """The report describes the selection the models' training recorded: non-terminal pairs (issue 28),
    all strict pairs for models trained before (no ``value_pairs`` recorded)."""
    from selflearn.partB.report import _training_lines

    def info(method, **kw):
        return dict(method=method, episodes=10, seconds=1.0, heldout={"acc": 0.7}, **kw)

    now = "\n".join(_training_lines(tmp_path, {"pgp": info("pgp", value_pairs="nonterminal"),
                                               "sf-pgp": info("sf-pgp", value_pairs="nonterminal"),
                                               "igp": info("igp", value_pairs="nonterminal")}))
    assert "neither node ends its history" in now and "all strict pairs;" not in now
    before = "\n".join(_training_lines(tmp_path, {"pgp": info("pgp"), "igp": info("igp")}))
    assert "PGP: accuracy on all strict pairs; SF-PGP" in before and "neither node" not in before
    mixed = "\n".join(_training_lines(tmp_path, {"pgp": info("pgp", value_pairs="all"),
                                                 "sf-pgp": info("sf-pgp", value_pairs="nonterminal")}))
    assert "selected on different pairs: pgp all, sf-pgp nonterminal" in mixed


def test_the_selection_paragraph_says_what_was_chosen_and_on_which_seeds(tmp_path):
    """Without --choose nothing is chosen on episodes and the page says so (with the settings used); with it,
    every candidate's validation figures and the chosen one."""
    from selflearn.partB.pipeline import PipelineConfig
    from selflearn.partB.report import _selection_lines

    import selflearn.envs  # noqa: F401  (registers the domains)

    cfg = PipelineConfig(out=str(tmp_path), domain="fetch-known")
    text = "\n".join(_selection_lines(cfg, {}))
    assert "No setting was chosen on episodes" in text and "policy phase on" in text
    assert "pgp c = 5" in text and "pomcpow c = 100" in text and "seeds 0..99 are used for this report only" in text
    choices = dict(seeds=[10000, 10049], sims=[10, 100], episodes=50, train_seeds=[0, 1, 2], c={"pgp": 100.0},
                   candidates={"pgp c": [dict(value=5.0, success=0.2, per_seed={"0": 0.2}),
                                         dict(value=100.0, success=0.3, per_seed={"0": 0.3})]})
    text = "\n".join(_selection_lines(cfg, choices))
    assert "seeds 10000..10049" in text and "| pgp c | 100 | 30.0 | 0: 30.0 | yes |" in text
    assert "| pgp c | 5 | 20.0 | 0: 20.0 |  |" in text
