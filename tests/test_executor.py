"""Executors: local processes (1 = in process, N = spawned workers) and Ray on a local instance."""

import os

import pytest

from selflearn.core.errors import UserError
from selflearn.runs import testing_jobs
from selflearn.runs.executor import LocalExecutor, RayExecutor, make_executor, run_job


def _by_x(outcomes):
    return {o.config["x"]: o for o in outcomes}


def test_run_job_turns_an_exception_into_an_error_string():
    ok = run_job(testing_jobs.square, {"x": 3})
    assert ok.result["y"] == 9 and ok.error is None and ok.seconds >= 0
    bad = run_job(testing_jobs.square, {"x": 3, "fail": True})
    assert bad.result is None and bad.error.startswith("ValueError: cell x=3 was asked to fail")
    assert "Traceback" in bad.error


def test_local_in_process_runs_every_job_in_this_process():
    configs = [{"x": i, "fail": i == 2} for i in range(5)]
    out = _by_x(LocalExecutor(1).map_unordered(testing_jobs.square, configs))
    assert sorted(out) == list(range(5))
    assert out[2].error is not None and out[2].result is None
    assert {out[i].result["pid"] for i in (0, 1, 3, 4)} == {os.getpid()}
    assert all(out[i].result["y"] == i * i for i in (0, 1, 3, 4))


def test_local_processes_use_other_processes_and_survive_a_failing_job():
    configs = [{"x": i, "fail": i == 1} for i in range(6)]
    out = _by_x(LocalExecutor(2).map_unordered(testing_jobs.square, configs))
    assert sorted(out) == list(range(6))
    assert out[1].error.startswith("ValueError")
    pids = {out[i].result["pid"] for i in (0, 2, 3, 4, 5)}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2


def test_make_executor_and_bad_workers(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    ex = make_executor(3)
    assert isinstance(ex, LocalExecutor) and ex.workers == 3
    with pytest.raises(UserError, match="--workers"):
        make_executor(0)


@pytest.mark.slow
def test_ray_executor_on_a_local_instance():
    pytest.importorskip("ray")
    ex = RayExecutor("local")
    try:
        configs = [{"x": i, "fail": i == 3} for i in range(7)]
        out = _by_x(ex.map_unordered(testing_jobs.square, configs))
        assert sorted(out) == list(range(7))
        assert out[3].error.startswith("ValueError: cell x=3") and out[3].result is None
        assert all(out[i].result["y"] == i * i for i in out if i != 3)
        assert os.getpid() not in {out[i].result["pid"] for i in out if i != 3}  # ran in Ray workers
        # make_executor picks Ray from RAY_ADDRESS-style addresses; reuse the running instance
        again = make_executor(1, ray_address="local")
        assert isinstance(again, RayExecutor)
        assert [o.result["y"] for o in again.map_unordered(testing_jobs.square, [{"x": 5}])] == [25]
    finally:
        ex.close()


def test_a_dead_worker_breaks_the_pool_and_the_unfinished_jobs_rerun(tmp_path):
    marker = str(tmp_path / "died")
    configs = [{"x": i, "sleep": 0.05, "marker": marker, "die": i == 2} for i in range(8)]
    out = _by_x(LocalExecutor(2).map_unordered(testing_jobs.die_once, configs))
    assert sorted(out) == list(range(8)), "every job comes back exactly once"
    assert all(o.error is None and o.result["y"] == x * x for x, o in out.items())
    assert (tmp_path / "died").exists()


def test_a_job_that_always_kills_its_worker_ends_as_failed():
    configs = [{"x": i, "die": i == 0} for i in range(4)]
    outs = list(LocalExecutor(2, max_pool_restarts=1).map_unordered(testing_jobs.die_always, configs))
    assert sorted(o.config["x"] for o in outs) == [0, 1, 2, 3], "every job comes back exactly once, none raises"
    killer = next(o for o in outs if o.config["x"] == 0)
    assert killer.result is None and killer.error.startswith("BrokenProcessPool: worker processes died 2 times")
