"""benchmarks/auto.py's table: with its default 6 seeds a clear lead is a verdict ("supported"), and with 5,
where no exact sign-flip p is below 0.05, the table says that its "none worse" target cannot fail."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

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
