"""The lockstep paper grid runs the same on local processes and on a Ray instance, and resumes."""

from __future__ import annotations

import pytest

from selflearn.partA import lockstep_grid as P
from selflearn.runs.store import ResultsStore

TIMES = ("train_seconds", "wall_seconds", "group_wall_seconds", "steps_per_second")


@pytest.fixture
def tiny(monkeypatch):
    """A two-group preset small enough for a test: a bit-flip curriculum to n = 2 and a short pendulum run."""
    combos = (P.Combo("bitflip", "dqn", "expr", None, "eg", ("shaped",), (8,)),
              P.Combo("pendulum", "ddpg", "expr", None, "egc", ("shaped",), (8,)))
    preset = P.Preset("tiny", combos, ou_study=False, attempts=2, episodes=2, flips=20, max_n=2,
                      pendulum_episodes=2, pendulum_steps=20, test_every=1, test_episodes=1)
    monkeypatch.setitem(P.PRESETS, "tiny", preset)
    return "tiny"


def results(path) -> dict[str, dict]:
    with ResultsStore(path) as store:
        return {r["key"]: {k: v for k, v in r["result"].items() if k not in TIMES} for r in store.rows(P.KIND)}


@pytest.mark.slow
def test_ray_runs_the_lockstep_groups_like_local_processes(tiny, tmp_path):
    pytest.importorskip("ray")
    local, on_ray = tmp_path / "local.sqlite", tmp_path / "ray.sqlite"
    first = P.run_grid(tiny, seeds=2, workers=1, store_path=local, log=lambda *_: None)
    assert (first.total, first.ran, first.failed, first.groups) == (4, 4, 0, 2)
    ray_run = P.run_grid(tiny, seeds=2, ray_address="local", store_path=on_ray, log=lambda *_: None)
    assert (ray_run.ran, ray_run.failed) == (4, 0)
    assert results(local) == results(on_ray), "the same cells, the same numbers, whichever executor ran them"
    again = P.run_grid(tiny, seeds=2, workers=1, store_path=local, log=lambda *_: None)
    assert (again.skipped, again.ran, again.groups) == (4, 0, 0), "a finished grid resumes to nothing"
