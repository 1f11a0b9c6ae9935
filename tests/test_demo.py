"""The README's main job: `selflearn demo` runs Part A's quick grid, a small PGP run and a short fetching
run, resumably.

The presets are shrunk here (monkeypatched) so the test runs the real code paths in seconds."""

from __future__ import annotations

import pytest

from selflearn.experiments import partA
from selflearn.experiments import pgp_pipeline as pipeline

TINY_GRID = partA.Preset(name="tiny", methods=("dqn",), memories=(("expr", None),), batch_sizes=(8,),
                         explorations=("eg",), rewards=("shaped",), attempts=1, episodes=2, flips=4, max_n=2,
                         pendulum_episodes=2, pendulum_steps=5, test_every=1, test_episodes=1, ou_steps=20,
                         run=dict(learning_starts=4, hidden=(8,)))
TINY_TRAIN = dict(steps=4, eval_every=2, batch_pairs=16, value_batch=16, policy_batch=16, vae_histories=4,
                  vae_actions=4, heldout_pairs=32, net=dict(d_model=16, n_layers=1, n_heads=1, d_ff=32, head_hidden=16, vae_hidden=16, latent_dim=4))


@pytest.mark.slow
def test_demo_runs_both_halves_and_resumes(tmp_path, monkeypatch, capsys):
    from selflearn.cli import main

    monkeypatch.setitem(partA.PRESETS, "quick", TINY_GRID)
    real_quick = pipeline.PipelineConfig.quick

    def tiny_quick(out, **over):
        return real_quick(out=out, episodes=2, collect_sims=6, data_sizes=(2,), eval_sims=(3,), eval_episodes=2,
                          trajectory_sims=3, train=TINY_TRAIN, progress=False, **over)

    monkeypatch.setattr(pipeline.PipelineConfig, "quick", staticmethod(tiny_quick))
    from selflearn.experiments import fetch_demo
    monkeypatch.setattr(fetch_demo, "EPISODES", 1)
    monkeypatch.setattr(fetch_demo, "SIMS", 2)
    out = tmp_path / "demo"
    main(["demo", "--out", str(out), "--workers", "1"])
    index = (out / "README.md").read_text()
    assert "partA/report.md" in index and "pgp/report.md" in index and "fetch/report.md" in index
    fetch = (out / "fetch" / "report.md").read_text()
    assert "| pomcpow | 2 | 1 |" in fetch and (out / "fetch" / "episode.png").stat().st_size > 0
    part_a = (out / "partA" / "report.md").read_text()
    assert part_a.startswith("# Part A, quick grid") and "lookup" in part_a.lower()
    part_b = (out / "pgp" / "report.md").read_text()
    assert "| pgp | 3 |" in part_b and "| pomcpow | 3 |" in part_b
    with partA_store(out) as store:
        n_cells = store.count()
    main(["demo", "--out", str(out), "--workers", "1", "--no-part-b", "--no-fetch"])  # rerun: nothing recomputed
    with partA_store(out) as store:
        assert store.count() == n_cells


def partA_store(out):
    from selflearn.experiments.store import ResultsStore

    return ResultsStore(out / "partA" / "partA.sqlite")


def test_demo_with_nothing_to_run_is_one_line(capsys):
    from selflearn.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["demo", "--no-part-a", "--no-part-b", "--no-fetch"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nothing to run" in err
