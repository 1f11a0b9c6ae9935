"""Faults around the grid runner: a driver SIGKILLed mid-grid leaves no worker behind and its rerun duplicates
nothing; two drivers on one store share the work through leases instead of both computing every cell."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from selflearn.runs.store import ResultsStore, config_key

DRIVER = textwrap.dedent("""
    import sys
    from selflearn.runs import testing_jobs
    from selflearn.runs.executor import LocalExecutor
    from selflearn.runs.grid import run_grid
    from selflearn.runs.store import ResultsStore
    store_path, log, n, workers, sleep = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
    configs = [{"x": i, "sleep": sleep, "log": log} for i in range(n)]
    with ResultsStore(store_path) as store:
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(workers), description="cells",
                     show_progress=True, wait_poll_s=0.2)
    print(s.total, s.skipped, s.ran, s.failed, s.elsewhere)
""")


def _driver(store, log, n, workers, sleep, **kw):
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(store), str(log), str(n), str(workers), str(sleep)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _query(path, sql):
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
        try:
            return db.execute(sql).fetchall()
        finally:
            db.close()
    except sqlite3.OperationalError:  # not created yet
        return []


def _started(log: Path) -> list[int]:
    lines = log.read_text().splitlines() if log.exists() else []
    return [int(line.split()[1]) for line in lines if line.startswith("start")]


def _children(pid: int) -> set[int]:
    """Live (not zombie) processes whose parent is ``pid``."""
    out = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.add(int(entry.name))
    return out


def _alive(pids: set[int]) -> set[int]:
    left = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            left.add(pid)
    return left


def _wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def _kill_driver_and_check_workers_end(proc: subprocess.Popen, workers: int) -> set[int]:
    """SIGKILL the driver alone (not its process group), then wait for every child it had to end."""
    children: set[int] = set()
    assert _wait_for(lambda: len(children.update(_children(proc.pid)) or children) >= workers + 1, 120), \
        "the workers (and the resource tracker) never started"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    try:
        assert _wait_for(lambda: not _alive(children), 10), f"left behind: {sorted(_alive(children))}"
    finally:
        for pid in _alive(children):  # never leave a stray process, even when the test fails
            os.kill(pid, signal.SIGKILL)
    return children


pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc (Linux)")


def test_sigkill_of_the_driver_ends_its_workers_and_the_rerun_duplicates_nothing(tmp_path):
    n = 12
    store, log = tmp_path / "r.sqlite", tmp_path / "cells.log"
    proc = _driver(store, log, n, 2, 0.4)
    assert _wait_for(lambda: len(_query(store, "SELECT key FROM runs WHERE status = 'ok'")) >= 3, 120)
    _kill_driver_and_check_workers_end(proc, workers=2)
    done_before = {x for (x,) in _query(store, "SELECT json_extract(config, '$.x') FROM runs WHERE status = 'ok'")}
    assert 3 <= len(done_before) < n, "the kill must land mid-grid"
    dead_leases = _query(store, "SELECT pid FROM leases")
    assert dead_leases and {pid for (pid,) in dead_leases} == {proc.pid}, "the cells in flight were leased"
    started_first = _started(log)

    rerun = _driver(store, log, n, 2, 0.4)
    out, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    total, skipped, ran, failed, elsewhere = map(int, out.split())
    assert (total, skipped, ran, failed, elsewhere) == (n, len(done_before), n - len(done_before), 0, 0)
    assert "taking over" in err, "the dead driver's leases are reclaimed at once, and it says so"
    rerun_started = _started(log)[len(started_first):]
    assert sorted(rerun_started) == sorted(set(range(n)) - done_before), "nothing finished ran again"
    keys = [k for (k,) in _query(store, "SELECT key FROM runs")]
    assert len(keys) == n == len(set(keys))
    assert set(keys) == {config_key({"x": i, "sleep": 0.4, "log": str(log)}) for i in range(n)}
    assert _query(store, "SELECT * FROM leases") == []


@pytest.mark.slow
def test_sigkill_of_selflearn_evaluate_leaves_no_process(tmp_path):
    store = tmp_path / "partA.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", "from selflearn.cli import main; main()", "evaluate", "--grid",
                             "quick", "--workers", "2", "--limit", "2", "--store", str(store)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    children = _kill_driver_and_check_workers_end(proc, workers=2)
    assert len(children) >= 3  # two workers and the resource tracker, all gone
    with ResultsStore(store, readonly=True) as st:
        assert st.count() == 0  # killed before any cell finished: nothing half-written


def test_two_drivers_on_one_store_compute_each_cell_once_and_say_so(tmp_path):
    n = 10
    store, log = tmp_path / "r.sqlite", tmp_path / "cells.log"
    ResultsStore(store).close()
    first = _driver(store, log, n, 1, 0.8)  # started together: each alone would need 8 s of cells
    second = _driver(store, log, n, 1, 0.8)
    out1, err1 = first.communicate(timeout=120)
    out2, err2 = second.communicate(timeout=120)
    assert first.returncode == 0 and second.returncode == 0, err1 + err2
    s1, s2 = list(map(int, out1.split())), list(map(int, out2.split()))
    assert s1[0] == s2[0] == n and s1[3] == s2[3] == 0
    assert s1[2] + s2[2] == n, "between them the two drivers ran every cell once"
    assert s1[2] >= 1 and s2[2] >= 1, "the second driver took a share instead of waiting for everything"
    assert sorted(_started(log)) == list(range(n)), "no cell was computed twice"
    assert len(_query(store, "SELECT key FROM runs WHERE status = 'ok'")) == n
    assert _query(store, "SELECT * FROM leases") == []


def test_a_cell_leased_by_another_live_driver_is_skipped_then_waited_for_with_a_message(tmp_path, capsys):
    import threading

    from selflearn.runs import testing_jobs
    from selflearn.runs.executor import LocalExecutor
    from selflearn.runs.grid import run_grid

    path = tmp_path / "r.sqlite"
    configs = [{"x": i} for i in range(3)]
    other = ResultsStore(path)  # another driver (a second owner; this live process is its pid)
    assert other.try_lease("g", config_key(configs[1])).status == "leased"
    me = ResultsStore(path)

    def other_finishes():  # once this driver has done the rest and waits, the other driver stores its cell
        with ResultsStore(path) as late:  # its own connection, as the other driver's would be
            mine = {config_key(configs[0]), config_key(configs[2])}
            assert _wait_for(lambda: late.finished_keys("g") >= mine, 60)
            time.sleep(0.5)
            late.owner = other.owner
            late.put("g", configs[1], {"y": 1, "by": "other"})

    thread = threading.Thread(target=other_finishes)
    thread.start()
    summary = run_grid(me, "g", configs, testing_jobs.square, LocalExecutor(1), description="cells", wait_poll_s=0.1)
    thread.join()
    err = capsys.readouterr().err
    assert (summary.total, summary.ran, summary.elsewhere, summary.failed) == (3, 2, 1, 0)
    assert f"cells: 1 skipped here because another selflearn process (pid {os.getpid()} on " in err
    assert "is computing them on the same store; waiting for them" in err
    rows = {r["config"]["x"]: r["result"] for r in me.rows("g")}
    assert rows[1] == {"y": 1, "by": "other"} and rows[0]["y"] == 0 and rows[2]["y"] == 4  # not computed twice
    assert me.leases() == []
    me.close(), other.close()
