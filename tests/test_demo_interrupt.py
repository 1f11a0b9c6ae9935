"""`selflearn demo` stopped by Ctrl-C (or SIGTERM) anywhere, then rerun with the same command: it says so in
one line, keeps what had finished, and the rerun ends with the results of a run that was never stopped.

Each case runs the (shrunk, see ``tiny_demo``) demo in a child process and delivers a real signal to it at
the N-th call of one function, the points where work is handed from one stage to the next: after a grid
cell is stored, after a collected episode is kept, in the middle of a model's training, just before and
just after a model is saved, during the planners' evaluation, before the PGP report, during the fetching
run. The rerun's stores, data files and model files are compared with those of an uninterrupted run,
value for value (only wall-clock figures may differ), and its reports line for line with the numbers
masked (so that a figure lost to the interrupt, an "n/a" for a number, shows)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from selflearn.runs.store import ResultsStore

TESTS = Path(__file__).resolve().parent
DRIVER = textwrap.dedent("""
    import importlib, os, signal, sys
    signal.signal(signal.SIGINT, signal.default_int_handler)   # a background launcher may leave it ignored
    sys.path.insert(0, sys.argv[2])
    from tiny_demo import shrink
    from selflearn.partB import fetch_demo
    shrink(setattr, lambda d, k, v: d.__setitem__(k, v))
    fetch_demo.EPISODES = 2                  # two fetching episodes, so that one can be stopped between them
    workers = sys.argv[3]
    if len(sys.argv) > 4:                    # "module:attr:N:before|after:SIGNAL", in this (the driver) process
        modname, attr, n, when, signame = sys.argv[4].split(":")
        owner = importlib.import_module(modname)
        if "." in attr:
            cls, attr = attr.split(".")
            owner = getattr(owner, cls)
        real, calls, sig = getattr(owner, attr), [0], getattr(signal, signame)

        def hooked(*args, **kwargs):
            calls[0] += 1
            if calls[0] == int(n) and when == "before":
                os.kill(os.getpid(), sig)
            out = real(*args, **kwargs)
            if calls[0] == int(n) and when == "after":
                os.kill(os.getpid(), sig)
            return out

        setattr(owner, attr, hooked)
    from selflearn.cli import main
    main(["demo", "--out", sys.argv[1], "--workers", workers])
""")

# (the function, its call, before or after it, the signal): 6 grid cells, 2 collected episodes, 3 models
# and 8 evaluation episodes of the PGP run, 2 fetching episodes, in that order; with one worker, so that
# every stage runs in the driver process where the stop is placed
STOPS = [
    "selflearn.runs.store:ResultsStore.put:2:after:SIGINT",             # in Part A's grid
    "selflearn.partB.pipeline:CollectionParts.keep:1:after:SIGINT",  # in the PGP collection
    "selflearn.pgp.train:_gradient_step:3:after:SIGTERM",                      # in a model's training
    "selflearn.pgp.train:save_checkpoint:1:before:SIGINT",                     # its curve written, not the model
    "selflearn.pgp.train:save_checkpoint:2:after:SIGINT",                      # a model saved, not yet reported back
    "selflearn.runs.store:ResultsStore.put:10:after:SIGINT",            # in the planners' evaluation
    "selflearn.partB.report:write_report:1:before:SIGINT",           # the PGP report not yet written
    "selflearn.runs.store:ResultsStore.put:15:after:SIGTERM",           # in the fetching run
]
# with the README's 2 workers the cells, episodes and trainings run in worker processes: the driver stops
# while they run and abandons them
STOPS_2_WORKERS = [
    "selflearn.runs.store:ResultsStore.put:2:after:SIGINT",             # in Part A's grid
    "selflearn.runs.store:ResultsStore.put:10:after:SIGTERM",           # in the planners' evaluation
]
EXIT = {"SIGINT": 130, "SIGTERM": 143}
STORES = ("partA/partA.sqlite", "pgp/results.sqlite", "fetch/fetch.sqlite")
REPORTS = ("README.md", "partA/report.md", "pgp/report.md", "fetch/report.md")
CLOCK = re.compile(r"seconds|per_second")  # result fields that are wall-clock measurements


def demo(out: Path, stop: str | None = None, workers: int = 1) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-c", DRIVER, str(out), str(TESTS), str(workers)] + ([stop] if stop else [])
    return subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=out.parent)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("whole") / "demo"
    done = demo(out)
    assert done.returncode == 0, done.stderr
    return out


def unclocked(table: dict) -> dict:
    return {k: v for k, v in table.items() if not CLOCK.search(k)}


def stored(out: Path, store: str) -> dict:
    with ResultsStore(out / store, readonly=True) as s:
        return {r["key"]: (r["status"], unclocked(r["result"]))
                for r in s.rows(status=None)}


def masked(out: Path, report: str) -> list[str]:
    text = (out / report).read_text().replace(str(out), "OUT")
    return [re.sub(r"\d+(\.\d+)?(e[-+]?\d+)?", "#", line) for line in text.splitlines()]


def files(out: Path) -> set[str]:
    return {str(p.relative_to(out)) for p in out.rglob("*")}


CASES = [(s, 1) for s in STOPS] + [(s, 2) for s in STOPS_2_WORKERS]


@pytest.mark.slow
@pytest.mark.parametrize("stop, workers", CASES,
                         ids=[f"{s.split(':')[1]}:{':'.join(s.split(':')[2:4])}-{w}w" for s, w in CASES])
def test_an_interrupted_demo_says_so_keeps_its_work_and_the_rerun_ends_as_an_uninterrupted_run(stop, workers, tmp_path,
                                                                                                uninterrupted):
    out = tmp_path / "demo"
    stopped = demo(out, stop, workers)
    signame = stop.rsplit(":", 1)[1]
    assert stopped.returncode == EXIT[signame], stopped.stderr
    last = stopped.stderr.strip().splitlines()[-1]
    assert last.startswith("selflearn: ") and "rerun the same command" in last, stopped.stderr
    assert "Traceback" not in stopped.stderr
    assert not (out / "README.md").exists()          # the demo had not finished
    rerun = demo(out, workers=workers)
    assert rerun.returncode == 0, rerun.stderr

    assert files(out) == files(uninterrupted)        # nothing missing, no leftover part or temporary file
    for store in STORES:
        assert stored(out, store) == stored(uninterrupted, store), store
    for a in sorted(uninterrupted.rglob("*.safetensors")):  # the same weights, byte for byte
        assert (out / a.relative_to(uninterrupted)).read_bytes() == a.read_bytes(), a.name
    for a in sorted(uninterrupted.rglob("*.npz")):           # the same collected histories
        x, y = np.load(a), np.load(out / a.relative_to(uninterrupted))
        assert x.files == y.files
        for name in x.files:
            if name == "meta":                                # JSON, with the collection's wall time
                assert unclocked(json.loads(str(x[name]))) == unclocked(json.loads(str(y[name]))), a.name
            else:
                assert np.array_equal(x[name], y[name]), (a.name, name)
    for report in REPORTS:
        assert masked(out, report) == masked(uninterrupted, report), report
