"""benchmarks/auto.py's table: with its default 6 seeds a clear lead is a verdict ("supported"), and with 5,
where no exact sign-flip p is below 0.05, the table says that its "none worse" target cannot fail."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def load():
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location("auto_bench", BENCH / "auto.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


def run_main(bench, monkeypatch, *argv):
    """``benchmarks/auto.py``'s main with these arguments (its peers folder on the import path)."""
    monkeypatch.setattr(sys, "argv", ["auto.py", *argv])
    sys.path.insert(0, str(BENCH))
    try:
        bench.main()
    finally:
        sys.path.remove(str(BENCH))


def rows_for(seeds, lead):
    rows = {}
    for i, s in enumerate(seeds):
        for side, figure in (("auto", 400.0 + lead + i), ("paper", 200.0 + i), ("sb3-zoo", 300.0 + i)):
            rows[("cartpole", side, s, 50_000, 3)] = {"figure": figure, "mean_return": figure, "success_rate": None,
                                                      "wall_s": 1.0, "winner": "DDQN+PPROP+EG/b64"}
    return rows


def test_six_seeds_reach_a_verdict_and_five_say_they_cannot():
    bench = load()
    seeds6 = [100 * i for i in range(6)]
    lines = bench.summarise(rows_for(seeds6, 0.0), ["cartpole"], list(bench.MAIN_SIDES), seeds6, {"cartpole": 50_000}, 3)
    table = "\n".join(lines)
    assert "supported" in table and "cannot fail" not in table
    assert "supported by a paired interval on cartpole" in table
    seeds5 = seeds6[:5]
    lines = bench.summarise(rows_for(seeds5, 0.0), ["cartpole"], list(bench.MAIN_SIDES), seeds5, {"cartpole": 50_000}, 3)
    table = "\n".join(lines)
    row = next(line for line in lines if line.startswith("| cartpole"))
    assert "with 5 seeds the exact sign-flip p is never below 0.0625" in table
    assert "within noise" in row and "supported" not in row  # the same lead, unreachable as a verdict


def test_max_hours_starts_no_run_that_its_stored_twin_says_would_end_too_late(tmp_path, monkeypatch, capsys):
    """``--max-hours``: a run whose env and side took an hour on another seed is not started with 36 s left;
    it is counted, nothing is trained, the stored row stays, and the table is still printed."""
    bench = load()
    from selflearn.runs.store import ResultsStore

    out = tmp_path / "suite"
    out.mkdir()
    done = {"env": "cartpole", "side": "paper", "seed": 0, "budget": 50_000, "race": 3, "out": str(out)}
    with ResultsStore(out / "bench.sqlite") as store:
        store.put(bench.KIND, done, {"figure": 200.0, "mean_return": 200.0, "success_rate": None, "wall_s": 3600.0},
                  seconds=3600.0)
    trained = []
    monkeypatch.setattr(bench, "bench_job", lambda job: trained.append(job) or {})
    run_main(bench, monkeypatch, "--envs", "cartpole", "--sides", "paper", "--seeds", "2", "--out", str(out),
             "--max-hours", "0.01")
    printed = capsys.readouterr().out
    assert trained == []
    assert "1 runs not started: they would have ended after --max-hours 0.01" in printed
    assert "| cartpole" in printed   # the table of what is stored
    with ResultsStore(out / "bench.sqlite") as store:
        assert len(store.rows(bench.KIND)) == 1


def test_max_hours_must_be_a_positive_number(monkeypatch, capsys):
    bench = load()
    monkeypatch.setattr(sys, "argv", ["auto.py", "--max-hours", "-1", "--table-only"])
    import pytest

    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2
    assert "--max-hours must be a positive number of hours" in capsys.readouterr().err


def test_auto_rows_of_older_choice_rules_are_made_again_and_charged_the_runs_they_reuse(tmp_path, monkeypatch, capsys):
    """A change to how the race chooses (``CHOICE_RULES``) makes auto's rows again: an auto row stored under
    older rules is left out of the table and its job reruns, keyed by the new rules; the paper side's row
    stays. The rerun's wall time counts the stored seconds of the runs it reused."""
    bench = load()
    from selflearn.partA.auto.race import CHOICE_RULES, run_auto
    from selflearn.runs.store import ResultsStore

    out = tmp_path / "suite"
    out.mkdir()
    base = {"env": "cartpole", "seed": 0, "budget": 50_000, "race": 3, "out": str(out)}
    row = {"figure": 200.0, "mean_return": 200.0, "success_rate": None, "wall_s": 10.0, "winner": "DDQN+EXPR+EG/b64"}
    with ResultsStore(out / "bench.sqlite") as store:
        store.put(bench.KIND, {**base, "side": "auto"}, row, seconds=10.0)           # made under older rules
        store.put(bench.KIND, {**base, "side": "paper"}, row, seconds=10.0)
    trained = []
    monkeypatch.setattr(bench, "bench_job", lambda job: trained.append(job) or {**row, "figure": 300.0})
    monkeypatch.setattr(sys, "argv", ["auto.py", "--envs", "cartpole", "--sides", "auto,paper,auto-order-ties",
                                      "--seeds", "1", "--out", str(out)])
    sys.path.insert(0, str(BENCH))
    try:
        bench.main()
    finally:
        sys.path.remove(str(BENCH))
    assert [(j["side"], j.get("choice")) for j in trained] == [("auto", CHOICE_RULES), ("auto-order-ties", 1)]
    table = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("| cartpole"))
    assert "| 300.00 (1) | 200.00 (1) | 300.00 (1) |" in table
    trained.clear()
    monkeypatch.setattr(sys, "argv", ["auto.py", "--envs", "cartpole", "--sides", "paper", "--seeds", "2",
                                      "--seed-start", "10000", "--out", str(out)])   # validation seeds
    sys.path.insert(0, str(BENCH))
    try:
        bench.main()
    finally:
        sys.path.remove(str(BENCH))
    assert [j["seed"] for j in trained] == [10000, 10100]

    keys = {"env": "bitflip", "n_bits": 3, "reward": "shaped"}
    folder = tmp_path / "race"
    first = run_auto(keys, folder, budget=8000, race=2, log=lambda m: None)
    assert bench._finished_jobs(tmp_path / "none") == set()
    before = bench._finished_jobs(folder)
    again = run_auto(keys, folder, budget=8000, race=2, log=lambda m: None)   # everything reused
    assert again["final"] == first["final"]
    with ResultsStore(folder / "auto.sqlite") as store:
        spent = sum(r["seconds"] for r in store.rows() if r["kind"] in ("auto-run", "auto-final"))
    assert spent > 0 and bench._reused_seconds(folder, before, again) == spent
    assert bench._reused_seconds(folder, set(), again) == 0.0


def test_seed_start_must_not_be_negative(monkeypatch, capsys):
    bench = load()
    monkeypatch.setattr(sys, "argv", ["auto.py", "--seed-start", "-5", "--table-only"])
    import pytest

    with pytest.raises(SystemExit) as exc:
        bench.main()
    assert exc.value.code == 2 and "--seed-start must be >= 0, got -5" in capsys.readouterr().err


def test_the_wide_arm_rows_are_auto_wide_and_not_auto(tmp_path, monkeypatch, capsys):
    """A row of auto's race with the wide-network arm (side ``auto``, ``wide`` 1) is the ``auto-wide`` side's,
    one without (``choice`` 2) is auto's, one of other choice rules is neither; nothing is trained to print
    the table."""
    bench = load()
    from selflearn.runs.store import ResultsStore

    out = tmp_path / "suite"
    out.mkdir()
    common = {"env": "cartpole", "seed": 0, "budget": 50_000, "race": 3, "out": str(out), "side": "auto", "choice": 2}
    with ResultsStore(out / "bench.sqlite") as store:
        for extra, value in (({}, 111.0), ({"wide": 1}, 333.0)):
            store.put(bench.KIND, {**common, **extra}, {"figure": value, "mean_return": value, "success_rate": None,
                                                       "wall_s": 1.0, "winner": "DDQN+EXPR+EG/b64"}, seconds=1.0)
        store.put(bench.KIND, {**common, "choice": 1}, {"figure": 555.0, "mean_return": 555.0, "success_rate": None,
                                                      "wall_s": 1.0, "winner": "DDQN+EXPR+EG/b64"}, seconds=1.0)
    monkeypatch.setattr(bench, "bench_job", lambda job: pytest.fail("nothing is trained"))
    run_main(bench, monkeypatch, "--envs", "cartpole", "--sides", "auto,auto-wide", "--seeds", "1", "--out", str(out),
             "--table-only")
    printed = capsys.readouterr().out
    row = next(line for line in printed.splitlines() if line.startswith("| cartpole"))
    cells = [c.strip() for c in row.split("|")]
    assert cells[3] == "111.00 (1)" and cells[4] == "333.00 (1)" and "555" not in row
