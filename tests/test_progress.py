"""The progress helper in a log (stderr not a terminal): plain lines on progress, and a heartbeat line
while nothing finishes, so a quiet log of a long grid still shows the run is alive."""

from __future__ import annotations

import io
import threading
import time

from selflearn.core.progress import progress


def test_plain_lines_come_on_progress_and_at_the_end():
    out = io.StringIO()
    with progress("grid", total=4, stream=out, every_s=0.0, heartbeat_s=0) as bar:
        bar.advance(1, info="failed 0")
        bar.advance(2)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("grid: 1/4 (25%) elapsed 0:00:00 eta ") and lines[0].endswith("failed 0")
    assert lines[-1].startswith("grid: 3/4 (75%)")
    assert [t.name for t in threading.enumerate()].count("progress-heartbeat") == 0


def test_a_heartbeat_line_comes_while_nothing_finishes_and_stops_with_the_bar():
    out = io.StringIO()
    with progress("grid", total=2, stream=out, every_s=3600.0, heartbeat_s=0.2):
        time.sleep(1.0)  # a long job: no advance
        quiet = out.getvalue().splitlines()
    assert len(quiet) >= 2 and all(line.startswith("grid: 0/2 (0%) elapsed 0:00:0") and "eta ?" in line
                                   for line in quiet)
    assert "progress-heartbeat" not in [t.name for t in threading.enumerate()]  # closed with the bar
    n = len(out.getvalue().splitlines())
    time.sleep(0.5)
    assert len(out.getvalue().splitlines()) == n  # nothing after the end


def test_disabled_prints_nothing_and_starts_no_thread():
    out = io.StringIO()
    with progress("grid", total=2, stream=out, enabled=False, heartbeat_s=0.1) as bar:
        time.sleep(0.3)
        bar.advance(2)
        assert "progress-heartbeat" not in [t.name for t in threading.enumerate()]
    assert out.getvalue() == ""


def test_a_callers_eta_replaces_the_extrapolation_where_it_answers():
    out = io.StringIO()
    answer = [3723.0]
    with progress("grid", total=4, stream=out, every_s=0.0, heartbeat_s=0, eta=lambda: answer[0]) as bar:
        bar.advance(1)
        answer[0] = None     # the caller does not know: back to elapsed per item x items left
        bar.advance(1)
    lines = out.getvalue().splitlines()
    assert "eta 1:02:03 (by recorded times)" in lines[0]
    assert " eta 0:00:0" in lines[1] and "recorded" not in lines[1]
