"""Grid scaling: Part A cells per minute with 1 and 2 local worker processes, and with Ray on a local instance.

    python benchmarks/grid_scaling.py [--cells 12] [--episodes 60] [--no-ray]

Every executor runs the same real Part A cells (pendulum protocol, DDQN + EXPR + EG, shaped reward,
batch 64, one seed per cell) through ``run_grid`` into a fresh results store, so the figure includes
process start-up, the store writes and the driver loop. Target (issue 4): 2 local workers give at
least 1.8x the cells per minute of 1 worker on 2 cores. Ray's start-up (``ray.init``) is timed apart.
The machine's other load counts too: run it on an otherwise idle machine for clean figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from selflearn.partA.cells import cell
from selflearn.runs.executor import LocalExecutor, RayExecutor
from selflearn.runs.grid import run_grid
from selflearn.runs.store import ResultsStore


def cells(n: int, episodes: int) -> list[dict]:
    base = dict(protocol="pendulum", method="ddqn", memory="expr", base=None, exploration="eg", reward="shaped",
                batch_size=64, run={"learning_starts": 100}, episodes=episodes, steps=200, test_every=max(episodes // 2, 1),
                test_episodes=2)
    return [{**base, "seed": s} for s in range(n)]


def timed(executor, configs, label: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        with ResultsStore(Path(tmp) / "bench.sqlite") as store:
            start = time.perf_counter()
            summary = run_grid(store, "bench", configs, cell, executor, show_progress=False)
            seconds = time.perf_counter() - start
    assert summary.ran == len(configs) and summary.failed == 0, summary
    per_min = 60.0 * len(configs) / seconds
    print(f"{label:<28} {len(configs)} cells in {seconds:7.1f} s = {per_min:6.1f} cells/min", flush=True)
    return per_min


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=12)
    ap.add_argument("--episodes", type=int, default=60, help="training episodes of 200 steps per cell")
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args(argv)
    configs = cells(args.cells, args.episodes)
    print(f"machine: {os.cpu_count()} CPUs; python {sys.version.split()[0]}; {args.cells} pendulum cells of "
          f"{args.episodes} x 200 steps (DDQN, EXPR, EG, batch 64)")
    one = timed(LocalExecutor(1), configs, "local, 1 worker (in process)")
    two = timed(LocalExecutor(2), configs, "local, 2 worker processes")
    print(f"speed-up 2 workers / 1 worker: {two / one:.2f}x (target >= 1.8x)")
    if not args.no_ray:
        start = time.perf_counter()
        ray = RayExecutor("local")
        print(f"ray.init (local instance): {time.perf_counter() - start:.1f} s")
        try:
            r = timed(ray, configs, f"ray, local instance ({int(ray.ray.cluster_resources().get('CPU', 0))} CPUs)")
            print(f"speed-up ray / 1 worker: {r / one:.2f}x; ray / 2 local workers: {r / two:.2f}x")
        finally:
            ray.close()


if __name__ == "__main__":
    main()
