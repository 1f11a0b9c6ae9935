"""Grid runner: skip finished cells, record failures and go on, survive SIGKILL mid-grid and resume."""

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

from selflearn.runs import testing_jobs
from selflearn.runs.executor import LocalExecutor
from selflearn.runs.grid import run_grid
from selflearn.runs.store import ResultsStore, config_key


def test_failing_cell_is_recorded_and_the_grid_goes_on_then_is_retried(tmp_path):
    configs = [{"x": i, "fail": i == 2} for i in range(5)]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", configs, testing_jobs.square, LocalExecutor(1), show_progress=False)
        assert (s.total, s.skipped, s.ran, s.failed) == (5, 0, 5, 1)
        failed = store.rows("g", status="failed")
        assert [r["config"]["x"] for r in failed] == [2] and "asked to fail" in failed[0]["error"]
        assert sorted(r["result"]["y"] for r in store.rows("g")) == [0, 1, 9, 16]
        # the same grid again: finished cells skipped, the failed one retried (and fails again)
        s = run_grid(store, "g", configs, testing_jobs.square, LocalExecutor(1), show_progress=False)
        assert (s.skipped, s.ran, s.failed) == (4, 1, 1)
        assert store.count("g") == 5


def test_duplicate_configs_run_once(tmp_path):
    log = tmp_path / "log.txt"
    configs = [{"x": i % 3, "log": str(log)} for i in range(9)]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(1), show_progress=False)
        assert (s.total, s.ran) == (3, 3)
        assert sorted(log.read_text().split("\n")[:-1]) == sorted([f"start {i}" for i in range(3)] + [f"end {i}" for i in range(3)])


DRIVER = textwrap.dedent("""
    import signal, sys
    # Ctrl-C as a terminal delivers it: a launcher in the background (a non-interactive shell's `cmd &`, as
    # CI may run the suite) leaves SIGINT ignored, and every child would inherit that
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from selflearn.runs import testing_jobs
    from selflearn.runs.executor import LocalExecutor
    from selflearn.runs.grid import run_grid
    from selflearn.runs.store import ResultsStore
    store_path, log, n, workers = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    configs = [{"x": i, "sleep": 0.15, "log": log} for i in range(n)]
    with ResultsStore(store_path) as store:
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(workers), show_progress=False)
    print(s.total, s.skipped, s.ran, s.failed)
""")


def _ok_count(path):
    try:
        db = sqlite3.connect(path, timeout=5)
        try:
            return db.execute("SELECT COUNT(*) FROM runs WHERE status = 'ok'").fetchone()[0]
        finally:
            db.close()
    except sqlite3.OperationalError:  # the table is not there yet
        return 0


def _started(log):
    lines = log.read_text().splitlines() if log.exists() else []
    return [int(line.split()[1]) for line in lines if line.startswith("start")]


def test_sigkill_mid_grid_then_rerun_recomputes_nothing_and_duplicates_nothing(tmp_path):
    n = 16
    store_path, log = tmp_path / "r.sqlite", tmp_path / "cells.log"  # the log path is part of each config
    # the driver and its worker processes in a fresh process group, so SIGKILL takes them all (a crash)
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(store_path), str(log), str(n), "2"],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 90
    while _ok_count(store_path) < 5 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()

    with ResultsStore(store_path) as store:
        done_before = {r["config"]["x"] for r in store.rows("g")}
    assert 5 <= len(done_before) < n, "the kill must land mid-grid"
    started_first = _started(log)
    assert set(started_first) >= done_before

    rerun = subprocess.run([sys.executable, "-c", DRIVER, str(store_path), str(log), str(n), "2"],
                           capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    total, skipped, ran, failed = map(int, rerun.stdout.split())
    assert (total, skipped, ran, failed) == (n, len(done_before), n - len(done_before), 0)

    rerun_started = _started(log)[len(started_first):]
    assert not set(rerun_started) & done_before, "a finished cell was recomputed"
    assert sorted(rerun_started) == sorted(set(range(n)) - done_before)  # the rest ran, each once
    db = sqlite3.connect(store_path)
    keys = [k for (k,) in db.execute("SELECT key FROM runs WHERE kind = 'g'")]
    db.close()
    assert len(keys) == n == len(set(keys))  # complete, no duplicate
    assert set(keys) == {config_key({"x": i, "sleep": 0.15, "log": str(log)}) for i in range(n)}
    with ResultsStore(store_path) as store:
        assert sorted(r["result"]["y"] for r in store.rows("g")) == [i * i for i in range(n)]


def test_ctrl_c_stops_at_once_keeps_finished_cells_and_the_rerun_finishes(tmp_path):
    n = 10
    store_path, log = tmp_path / "r.sqlite", tmp_path / "cells.log"
    driver = DRIVER.replace('"sleep": 0.15', '"sleep": 3.0')
    proc = subprocess.Popen([sys.executable, "-c", driver, str(store_path), str(log), str(n), "2"],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 90

    def cells(word):  # the log, not the store, tells the progress (polling the store could race its writer)
        return log.read_text().split().count(word) if log.exists() else 0

    while (cells("end") < 2 or cells("start") < 4) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)  # two cells finished and two running now
    assert proc.poll() is None, "the grid ended before the test could interrupt it"
    os.kill(proc.pid, signal.SIGINT)  # Ctrl-C at the driver (its workers ignore SIGINT; the driver stops them)
    proc.wait(timeout=60)
    assert proc.returncode != 0
    # stopped at once: the cells running at Ctrl-C were abandoned (started, never ended), not awaited
    assert cells("start") > cells("end"), "Ctrl-C must not wait for the running cells"
    done = _ok_count(store_path)
    assert 1 <= done < n  # what had finished is kept (the last result may still have been on its way)
    rerun = subprocess.run([sys.executable, "-c", driver, str(store_path), str(log), str(n), "2"],
                           capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert list(map(int, rerun.stdout.split())) == [n, done, n - done, 0]


def test_progress_off_a_terminal_is_plain_lines(tmp_path, capsys):
    configs = [{"x": i, "fail": i == 1} for i in range(4)]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        run_grid(store, "g", configs, testing_jobs.square, LocalExecutor(1), description="cells")
        err = capsys.readouterr().err.splitlines()
        assert err[0].startswith("cells: 4 in all, 0 already finished, 4 to run on 1 worker(s); store ")
        assert any(line.startswith("failed ") and "asked to fail" in line for line in err)
        assert err[-1].startswith("cells: 4/4 (100%) elapsed ") and " eta " in err[-1] and "failed 1" in err[-1]
        assert not any("\x1b[" in line for line in err), "no terminal control codes in a log"
        run_grid(store, "g", configs[:1], testing_jobs.square, LocalExecutor(1), description="cells")
        assert capsys.readouterr().err == "", "nothing to run: nothing printed"
        run_grid(store, "g", configs, testing_jobs.square, LocalExecutor(1), show_progress=False)
        assert capsys.readouterr().err == ""


def test_sigterm_stops_selflearn_evaluate_like_ctrl_c_even_when_sigint_is_ignored(tmp_path):
    """A grid started in the background (``nohup selflearn evaluate ... &``) ignores SIGINT, so ``kill PID``
    (SIGTERM) is how it is stopped: one line, status 143, the finished cells kept and none marked failed."""
    store_path = tmp_path / "q.sqlite"

    def background():  # what a non-interactive shell's `cmd &` does to its child
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    proc = subprocess.Popen([sys.executable, "-c", "from selflearn.cli import main; main()", "evaluate", "--grid",
                             "quick", "--limit", "12", "--workers", "2", "--store", str(store_path)],
                            preexec_fn=background, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while _ok_count(store_path) < 1 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert proc.poll() is None, "the grid ended before the test could stop it: " + proc.communicate()[1][-500:]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("selflearn: interrupted; finished work is kept"), err
    db = sqlite3.connect(store_path)
    statuses = [s for (s,) in db.execute("SELECT status FROM runs")]
    db.close()
    assert 1 <= len(statuses) < 12 and set(statuses) == {"ok"}, statuses


# ---- jobs of several rows (``members``: Part A's lockstep groups) --------------------------------------
def _squares(job):
    """A job of several rows: one result per member cell, each with its own seconds."""
    if any(c.get("fail") for c in job["cells"]):
        raise RuntimeError("asked to fail")
    return {"results": [{"y": c["x"] ** 2} for c in job["cells"]], "seconds": [0.5 + c["x"] for c in job["cells"]]}


def _cells(job):
    return job["cells"]


def test_a_job_of_several_rows_stores_one_row_per_member_and_resumes_job_by_job(tmp_path):
    jobs = [{"cells": [{"x": 0}, {"x": 1}]}, {"cells": [{"x": 2}]}]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", jobs, _squares, LocalExecutor(1), show_progress=False, members=_cells)
        assert (s.total, s.skipped, s.ran, s.failed) == (3, 0, 3, 0), "counts are rows"
        rows = {r["key"]: r for r in store.rows("g")}
        assert set(rows) == {config_key({"x": i}) for i in range(3)}, "each row keyed by its member's own config"
        assert [(rows[config_key({"x": i})]["result"]["y"], rows[config_key({"x": i})]["seconds"]) for i in range(3)] == \
            [(0, 0.5), (1, 1.5), (4, 2.5)]
        s = run_grid(store, "g", jobs, _squares, LocalExecutor(1), show_progress=False, members=_cells)
        assert (s.skipped, s.ran) == (3, 0), "every member stored: the job is skipped"
        with store.db:  # the first job was cut off after one of its rows was written
            store.db.execute("DELETE FROM runs WHERE key = ?", (config_key({"x": 1}),))
        s = run_grid(store, "g", jobs, _squares, LocalExecutor(1), show_progress=False, members=_cells)
        assert (s.total, s.skipped, s.ran) == (3, 1, 2), "a job with a member missing runs again whole"
        assert store.count("g") == 3 and store.leases() == []


def test_a_failing_job_of_several_rows_fails_each_member_and_is_retried(tmp_path, capsys):
    jobs = [{"cells": [{"x": 0}, {"x": 1, "fail": True}]}, {"cells": [{"x": 2}]}]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", jobs, _squares, LocalExecutor(1), description="groups", members=_cells)
        assert (s.total, s.ran, s.failed) == (3, 3, 2)
        err = capsys.readouterr().err
        assert "groups: 3 in all, 0 already finished, 3 to run (2 jobs, 2 to run)" in err
        assert "(2 of 2 rows): RuntimeError: asked to fail" in err
        failed = store.rows("g", status="failed")
        assert sorted(r["config"]["x"] for r in failed) == [0, 1] and all("asked to fail" in r["error"] for r in failed)
        s = run_grid(store, "g", jobs, _squares, LocalExecutor(1), show_progress=False, members=_cells)
        assert (s.skipped, s.ran, s.failed) == (1, 2, 2), "the failed job is retried whole"


def _short(job):
    return {"results": [{"y": 0}]}


def test_a_job_that_returns_too_few_results_fails_its_members(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", [{"cells": [{"x": 0}, {"x": 1}]}], _short, LocalExecutor(1), show_progress=False,
                     members=_cells)
        assert (s.ran, s.failed) == (2, 2)
        assert all("returned 1 results for its 2 members" in r["error"] for r in store.rows("g", status="failed"))


def test_a_job_whose_member_another_driver_leased_waits_then_runs_whole(tmp_path, capsys):
    import threading

    path = tmp_path / "r.sqlite"
    jobs = [{"cells": [{"x": 0}, {"x": 1}]}, {"cells": [{"x": 2}]}]
    other = ResultsStore(path)  # another live driver, computing the cell x = 1
    assert other.try_lease("g", config_key({"x": 1})).status == "leased"
    me = ResultsStore(path)

    def other_finishes():  # once this driver has run the other job and waits, the other driver stores x = 1
        with ResultsStore(path) as late:
            deadline = time.time() + 60
            while config_key({"x": 2}) not in late.finished_keys("g") and time.time() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)
            late.owner = other.owner
            late.put("g", {"x": 1}, {"y": 1, "by": "other"})

    thread = threading.Thread(target=other_finishes)
    thread.start()
    summary = run_grid(me, "g", jobs, _squares, LocalExecutor(1), description="groups", wait_poll_s=0.1,
                       members=_cells)
    thread.join()
    assert "groups: 1 skipped here because another selflearn process" in capsys.readouterr().err
    # x = 0 was never stored, so once x = 1 is in, the job runs whole here (its row x = 1 written again)
    assert (summary.total, summary.ran, summary.elsewhere, summary.failed) == (3, 3, 0, 0)
    assert {r["config"]["x"]: r["result"]["y"] for r in me.rows("g")} == {0: 0, 1: 1, 2: 4}
    assert me.leases() == []
    me.close(), other.close()


def test_a_deadline_starts_only_jobs_that_fit_and_lets_the_running_ones_finish(tmp_path):
    """``deadline``: a job starts only if, by its expected seconds, it ends by then; one already running when
    the deadline passes finishes and is stored; the held-back jobs run on the next call (no deadline)."""
    log = tmp_path / "log.txt"
    configs = [{"x": i, "sleep": 0.4, "log": str(log)} for i in range(4)] + [{"x": 9, "sleep": 0.0, "log": str(log),
                                                                               "long": True}]
    expected = {True: 3600.0, False: 0.4}
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(1), show_progress=False,
                     deadline=time.time() + 0.6, expected_seconds=lambda c: expected[bool(c.get("long"))])
        # x=0 fits (0.4 s of 0.6), x=1 would end after the deadline, and so would the hour-long x=9
        assert (s.ran, s.failed, s.held_back) == (1, 0, 4)
        assert "held back by the deadline" in str(s)
        assert [r["config"]["x"] for r in store.rows("g")] == [0]
        # a job with no estimate starts while the deadline is ahead, and finishes after it
        s = run_grid(store, "g", configs[1:2], testing_jobs.logged_sleep, LocalExecutor(1), show_progress=False,
                     deadline=time.time() + 0.1)
        assert (s.ran, s.held_back) == (1, 0)
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(2), show_progress=False,
                     deadline=time.time() - 1)  # passed: nothing starts
        assert (s.ran, s.skipped, s.held_back) == (0, 2, 3)
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(2), show_progress=False)
        assert (s.ran, s.skipped, s.held_back) == (3, 2, 0)
        assert sorted(r["config"]["x"] for r in store.rows("g")) == [0, 1, 2, 3, 9]
    starts = [line for line in log.read_text().splitlines() if line.startswith("start")]
    assert sorted(starts) == sorted(f"start {x}" for x in (0, 1, 2, 3, 9))  # each ran once


def test_evaluate_max_hours_past_starts_nothing_and_says_to_rerun(tmp_path):
    """``selflearn evaluate --max-hours H`` with H already spent when the first cell would start (0.36 ms,
    less than building the grid takes): no cell runs, the store stays empty, and it says what to do."""
    from tests.clirun import run_cli

    store = tmp_path / "e.sqlite"
    code, out, err = run_cli(["evaluate", "--grid", "quick", "--workers", "1", "--store", str(store),
                              "--max-hours", "0.0000001"])
    assert code == 0, err
    assert "0 run, 0 failed" in out and "cells not started: they would have ended after --max-hours 1e-07" in out
    assert "rerun the same command" in out
    with ResultsStore(store, readonly=True) as s:
        assert s.count("partA") == 0


def test_seconds_of_similar_jobs_is_the_mean_over_other_seeds_of_the_same_config(tmp_path):
    from selflearn.runs.grid import seconds_of_similar_jobs

    with ResultsStore(tmp_path / "r.sqlite") as store:
        for seed, seconds in ((0, 2.0), (1, 4.0)):
            store.put("ep", {"planner": "a", "sims": 10, "seed": seed}, {"ok": True}, seconds=seconds)
        store.put("ep", {"planner": "a", "sims": 20, "seed": 0}, None, error="boom", seconds=99.0)  # failed: not counted
        store.put("other", {"planner": "a", "sims": 10, "seed": 5}, {"ok": True}, seconds=50.0)  # another kind
        expected = seconds_of_similar_jobs(store, "ep")   # reads the store when asked: while it is open
        assert expected({"planner": "a", "sims": 10, "seed": 7}) == 3.0
        assert expected({"planner": "a", "sims": 20, "seed": 7}) is None
        assert expected({"planner": "b", "sims": 10, "seed": 0}) is None
        store.put("ep", {"planner": "a", "sims": 20, "seed": 1}, {"ok": True}, seconds=6.0)
        assert expected({"planner": "a", "sims": 20, "seed": 7}) == 6.0   # a row stored since counts


def test_plan_max_hours_past_starts_no_episode_and_says_so(tmp_path):
    from tests.clirun import run_cli

    store = tmp_path / "p.sqlite"
    code, out, err = run_cli(["plan", "--domain", "lightdark", "--sims", "2", "--episodes", "3", "--store", str(store),
                              "--max-hours", "0.0000001"])
    assert code == 0, err
    assert "0 run now; 3 not started: they would have ended after --max-hours 1e-07" in out
    code, out, err = run_cli(["plan", "--domain", "lightdark", "--sims", "2", "--episodes", "3", "--store", str(store)])
    assert code == 0 and "3 run now" in out, err


def test_the_progress_eta_comes_from_the_recorded_times_not_the_first_jobs_pace(tmp_path, capsys, monkeypatch):
    """With ``expected_seconds`` the progress line's ETA is what those estimates leave (the jobs not stored,
    spread over the workers, no less than the longest): after a quick first job, an hour-long one still to
    run says about an hour, where the first job's pace would have said a second."""
    import functools

    import selflearn.runs.grid as grid_module

    monkeypatch.setattr(grid_module, "progress", functools.partial(grid_module.progress, every_s=0.0))
    monkeypatch.setattr(grid_module, "ETA_EVERY_S", 0.0)
    configs = [{"x": 0, "sleep": 0.0, "log": str(tmp_path / "log.txt")},
               {"x": 1, "sleep": 0.0, "log": str(tmp_path / "log.txt"), "long": True}]
    expected = {True: 3600.0, False: 1.0}
    with ResultsStore(tmp_path / "r.sqlite") as store:
        run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(1), description="jobs",
                 expected_seconds=lambda c: expected[bool(c.get("long"))])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("jobs: 1/2")]
    assert lines and "(by recorded times)" in lines[0]
    eta = lines[0].split(" eta ")[1].split(" (by")[0]
    h, m, s = (int(v) for v in eta.split(":"))
    assert 3590 <= 3600 * h + 60 * m + s <= 3600   # the long job's hour, less the moment it has run
    # with a deadline, a job not started that would end after it is not counted: only the short one is left
    log = str(tmp_path / "log.txt")
    jobs = [{"x": 20, "sleep": 0.0, "log": log}, {"x": 21, "sleep": 0.0, "log": log},
            {"x": 22, "sleep": 0.0, "log": log, "long": True}]
    with ResultsStore(tmp_path / "d.sqlite") as store:
        s = run_grid(store, "g", jobs, testing_jobs.logged_sleep, LocalExecutor(1), description="jobs",
                     deadline=time.time() + 600, expected_seconds=lambda c: expected[bool(c.get("long"))])
    assert s.held_back == 1
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("jobs: 1/3")]
    assert lines and " eta 0:00:01 (by recorded times)" in lines[0]   # 1 s left, not the held hour
    # without estimates the line extrapolates, as before
    with ResultsStore(tmp_path / "s.sqlite") as store:
        run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(1), description="jobs")
    lines = [line for line in capsys.readouterr().err.splitlines() if line.startswith("jobs: 1/2")]
    assert lines and "(by recorded times)" not in lines[0]


def test_the_eta_packs_the_jobs_onto_the_workers_and_leaves_out_what_the_deadline_holds_back():
    from selflearn.runs.grid import packed_seconds

    assert packed_seconds([], [], 2) == 0.0
    assert packed_seconds([], [3.0, 3.0, 3.0], 1) == 9.0
    assert packed_seconds([], [3.0, 3.0, 3.0], 2) == 6.0          # not 9/2: a job is not split across workers
    assert packed_seconds([5.0], [1.0, 1.0, 1.0], 2) == 5.0       # the short ones go to the free worker
    assert packed_seconds([5.0, 2.0], [4.0, 1.0], 2) == 6.0       # 4 after the 2, then 1 after the 5
    # a deadline 5 s away: the 4 would end at 6 behind the 2 and is held back; the 1 still fits
    assert packed_seconds([5.0, 2.0], [4.0, 1.0], 2, until=5.0) == 5.0
    # the paper-power grid's shape: two long groups running, shorter ones waiting, 1.6 h left to the deadline
    assert packed_seconds([5300.0, 1800.0], [3656.0, 2002.0, 2124.0, 1899.0], 2, until=5760.0) == 5456.0
    assert packed_seconds([5300.0], [], 2, until=10.0) == 5300.0   # a running job is never held back


def test_a_deadline_learns_from_the_jobs_stored_by_the_same_call(tmp_path):
    """``seconds_of_similar_jobs`` reads the store again once it holds more rows: in a fresh store the first
    job (no estimate yet) starts, and its 0.5 s then holds back the similar jobs that would end after the
    deadline, within the same call."""
    from selflearn.runs.grid import seconds_of_similar_jobs

    log = tmp_path / "log.txt"
    configs = [{"x": i, "sleep": 0.5, "log": str(log)} for i in range(3)]
    with ResultsStore(tmp_path / "r.sqlite") as store:
        s = run_grid(store, "g", configs, testing_jobs.logged_sleep, LocalExecutor(1), show_progress=False,
                     deadline=time.time() + 0.8, expected_seconds=seconds_of_similar_jobs(store, "g", ignore=("x",)))
        assert (s.ran, s.held_back) == (1, 2)
        assert [r["config"]["x"] for r in store.rows("g")] == [0]
