"""The PGP pipeline's data step: a data-size study beyond the main models' episodes extends the file."""

from __future__ import annotations

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.partB.pipeline import COLLECT_SEED, PipelineConfig, collect, collect_step


def test_a_study_size_above_the_episodes_extends_the_histories_by_the_next_seeds(tmp_path):
    data = tmp_path / "data" / "histories.npz"
    data.parent.mkdir()
    first = collect(data, 2, sims=6, workers=1, progress=False)
    cfg = PipelineConfig(out=str(tmp_path), episodes=2, collect_sims=6, data_sizes=(1, 3), workers=1, progress=False)
    cfg.check()
    assert cfg.data_episodes == 3
    # the file records no wall-clock time (a resumed collection writes the same bytes): the pipeline passes
    # the earlier part's time, kept in its timings.json
    ds = collect_step(cfg, data, log=lambda *_: None, seconds_before=first.meta["collect_seconds"])
    assert ds.n_episodes == 3 and list(ds.episode_ids()) == [COLLECT_SEED, COLLECT_SEED + 1, COLLECT_SEED + 2]
    assert ds.meta["episodes"] == 3 and ds.meta["collect_seconds"] > first.meta["collect_seconds"]
    from selflearn.plan.history import HistoryBatch

    assert "collect_seconds" not in HistoryBatch.load(data).meta
    # the first two episodes are the file's, unchanged; the main models read exactly them
    head = ds.subset_episodes(2)
    assert len(head) == len(first) and np.array_equal(head.success, first.success)
    assert sorted(p.name for p in data.parent.iterdir()) == ["histories.npz"]  # the extra part is folded in
    again = collect_step(cfg, data, log=lambda *_: None)  # enough now: reused
    assert again.n_episodes == 3


def test_a_data_size_below_one_is_refused(tmp_path):
    with pytest.raises(UserError, match="--data-sizes 0 must be >= 1"):
        PipelineConfig(out=str(tmp_path), data_sizes=(0, 10)).check()


def test_the_pipeline_plans_with_the_domains_own_pomcpow_settings(tmp_path):
    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    from selflearn.partB.evaluator import with_domain_defaults

    assert with_domain_defaults("lightdark", {}) == {}, "light-dark keeps the library defaults (and its store keys)"
    assert with_domain_defaults("fetch-known", {"c": 5.0})["c"] == 5.0, "the user's settings win"
    cfg = PipelineConfig(out=str(tmp_path / "run"), domain="fetch-known")
    params = cfg.episode_configs("pomcpow", [10], tmp_path / "models", episodes=1)[0]["params"]
    assert params["sims"] == 10 and all(params[k] == v for k, v in POMCPOW_DEFAULTS.items() if k != "sims")
    ds = collect(tmp_path / "h.npz", 1, sims=3, workers=1, domain="fetch-known", keep_failures=0.1, progress=False)
    assert ds.meta["params"]["c"] == POMCPOW_DEFAULTS["c"] and ds.meta["params"]["k_a"] == POMCPOW_DEFAULTS["k_a"]


def test_an_interrupted_collection_keeps_its_episodes_and_the_rerun_writes_the_same_file(tmp_path, monkeypatch):
    """Ctrl-C after two of four episodes: the two stay in OUT.parts/, the same call again runs only the
    other two, and the file equals an uninterrupted collection's; a rerun with other settings is refused."""
    from selflearn.core.errors import UserError
    from selflearn.partB import evaluator as planning
    from selflearn.partB.pipeline import collect
    from selflearn.plan.history import ARRAYS

    whole = collect(tmp_path / "whole.npz", episodes=4, sims=5, seed=300, workers=1, progress=False)
    real_job, ran = planning.collect_job, []

    def stop_at_the_third(config):
        if len(ran) == 2:
            raise KeyboardInterrupt
        ran.append(config["seed"])
        return real_job(config)

    out = tmp_path / "cut.npz"
    monkeypatch.setattr(planning, "collect_job", stop_at_the_third)
    with pytest.raises(KeyboardInterrupt):
        collect(out, episodes=4, sims=5, seed=300, workers=1, progress=False)
    parts = tmp_path / "cut.npz.parts"
    assert not out.exists() and sorted(p.name for p in parts.glob("*.npz")) == ["300.npz", "301.npz"]
    with pytest.raises(UserError, match="holds episodes of a collection with other settings"):
        collect(out, episodes=4, sims=6, seed=300, workers=1, progress=False)
    ran.clear()
    monkeypatch.setattr(planning, "collect_job", lambda config: ran.append(config["seed"]) or real_job(config))
    resumed = collect(out, episodes=4, sims=5, seed=300, workers=1, progress=False)
    assert ran == [302, 303] and not parts.exists()
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(resumed, name), getattr(whole, name), err_msg=name)
    drop = ("collect_seconds", "format", "summary")
    assert {k: v for k, v in resumed.meta.items() if k not in drop} == {k: v for k, v in whole.meta.items() if k not in drop}
