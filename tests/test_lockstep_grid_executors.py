"""The lockstep paper grid runs through the one grid loop (``runs.grid.run_grid``): one job per lockstep group,
one stored row per cell, with the leases, progress and resume of every grid; the same on local processes and
on a Ray instance."""

from __future__ import annotations

import sqlite3
import threading
import time

import pytest

from selflearn.partA import presets as P
from selflearn.partA.cells import group_job
from selflearn.partA.grid import evaluate
from selflearn.runs.store import ResultsStore, config_key

TIMES = ("train_seconds", "wall_seconds", "group_wall_seconds", "steps_per_second")


@pytest.fixture
def tiny(monkeypatch):
    """A two-group preset small enough for a test: a bit-flip curriculum to n = 2 and a short pendulum run."""
    combos = (P.Combo("bitflip", "dqn", "expr", None, "eg", ("shaped",), (8,)),
              P.Combo("pendulum", "ddpg", "expr", None, "egc", ("shaped",), (8,)))
    preset = P.Preset("tiny", combos=combos, engine=P.LOCKSTEP, ou_study=False, attempts=2, episodes=2, flips=20,
                      max_n=2, pendulum_episodes=2, pendulum_steps=20, test_every=1, test_episodes=1)
    monkeypatch.setitem(P.PRESETS, "tiny", preset)
    return "tiny"


def by_protocol(groups: list[list[dict]]) -> tuple[list[dict], list[dict]]:
    """The tiny grid's bit-flip group and its pendulum group, two cells each."""
    (bit,) = [g for g in groups if g[0]["protocol"] == "bitflip"]
    (pend,) = [g for g in groups if g[0]["protocol"] == "pendulum"]
    assert len(bit) == len(pend) == 2
    return bit, pend


def untimed(result: dict) -> dict:
    return {k: v for k, v in result.items() if k not in TIMES}


def results(path) -> dict[str, dict]:
    with ResultsStore(path) as store:
        return {r["key"]: untimed(r["result"]) for r in store.rows(P.KIND)}


def test_lockstep_groups_run_in_the_grid_loop_one_row_per_cell_and_resume(tiny, tmp_path, capsys):
    store = tmp_path / "r.sqlite"
    cells = P.grid_configs(tiny, 2)
    bit, pend = by_protocol(P.groups(cells))
    first = evaluate(tiny, seeds=2, workers=1, store_path=store)
    assert (first.total, first.skipped, first.ran, first.failed) == (4, 0, 4, 0)
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("part A tiny grid: 4 in all, 0 already finished, 4 to run (2 jobs, 2 to run) on 1 worker(s)")
    assert err[-1].startswith("part A tiny grid: 4/4 (100%) elapsed "), "progress counts the cells"
    with ResultsStore(store) as s:
        rows = {r["key"]: r for r in s.rows(P.KIND)}
        assert s.leases() == []
    assert set(rows) == {config_key(c) for c in cells}, "one row per cell, keyed by the cell's own config"
    for c in cells:
        row = rows[config_key(c)]
        assert row["config"] == c and row["result"]["lockstep_cells"] == 2
        assert row["seconds"] == row["result"]["train_seconds"], "a cell's seconds: its share of the group's time"
    again = [untimed(r) for r in group_job({"cells": bit})["results"]]
    assert again == [untimed(rows[config_key(c)]["result"]) for c in bit], "the group job's own results"

    assert (evaluate(tiny, seeds=2, workers=1, store_path=store).skipped, capsys.readouterr().err) == (4, ""), \
        "a finished grid resumes to nothing and says nothing"
    db = sqlite3.connect(store)  # a group cut off after one of its cells was stored
    with db:
        db.execute("DELETE FROM runs WHERE key = ?", (config_key(bit[1]),))
    db.close()
    cut = evaluate(tiny, seeds=2, workers=1, store_path=store, show_progress=False)
    assert (cut.total, cut.skipped, cut.ran) == (4, 2, 2), "the cut-off group runs again whole, the other is skipped"
    assert set(results(store)) == set(rows)


def test_a_group_with_a_cell_leased_by_another_driver_waits_for_it(tiny, tmp_path, capsys):
    store = tmp_path / "r.sqlite"
    cells = P.grid_configs(tiny, 2)
    _, pend = by_protocol(P.groups(cells))
    other = ResultsStore(store)  # another live driver computing the pendulum group: it holds its cells' leases
    for c in pend:
        assert other.try_lease(P.KIND, config_key(c)).status == "leased"

    def other_finishes():  # once the bit-flip group is stored here, the other driver stores the pendulum cells
        with ResultsStore(store) as late:
            deadline = time.time() + 120
            while len(late.finished_keys(P.KIND)) < 2 and time.time() < deadline:
                time.sleep(0.05)
            late.owner = other.owner
            for c in pend:
                late.put(P.KIND, c, {"by": "other"}, None, 1.0)

    thread = threading.Thread(target=other_finishes)
    thread.start()
    summary = evaluate(tiny, seeds=2, workers=1, store_path=store)
    thread.join()
    assert (summary.total, summary.ran, summary.elsewhere, summary.failed) == (4, 2, 2, 0)
    assert "1 skipped here because another selflearn process" in capsys.readouterr().err
    by_other = {r["key"] for r in ResultsStore(store, readonly=True).rows(P.KIND) if r["result"] == {"by": "other"}}
    assert by_other == {config_key(c) for c in pend}, "the leased group was not computed twice"
    with ResultsStore(store) as s:
        assert s.leases() == []
    other.close()


@pytest.mark.slow
def test_ray_runs_the_lockstep_groups_like_local_processes(tiny, tmp_path):
    pytest.importorskip("ray")
    local, on_ray = tmp_path / "local.sqlite", tmp_path / "ray.sqlite"
    first = evaluate(tiny, seeds=2, workers=1, store_path=local, show_progress=False)
    assert (first.total, first.ran, first.failed) == (4, 4, 0)
    ray_run = evaluate(tiny, seeds=2, ray_address="local", store_path=on_ray, show_progress=False)
    assert (ray_run.ran, ray_run.failed) == (4, 0)
    assert results(local) == results(on_ray), "the same cells, the same numbers, whichever executor ran them"
    again = evaluate(tiny, seeds=2, workers=1, store_path=local, show_progress=False)
    assert (again.skipped, again.ran) == (4, 0), "a finished grid resumes to nothing"
