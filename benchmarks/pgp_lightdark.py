"""PGP on light-dark, the full pipeline at default size, side by side with unguided POMCPOW (issue 6).

Runs ``selflearn.partB.pipeline.run_pipeline`` (collect unguided POMCPOW data, train PGP, SF-PGP and IGP,
evaluate the four planners at {1, 10, 20, 40, 60, 80, 100} simulations with 100 paired-seed episodes
per point, the data-size study, the report) and prints, from the results store:

* the sweep table (success %, mean steps of successes, planning seconds per step, simulations/s);
* per budget, the success of each learned planner against unguided POMCPOW and the cost of one of its
  simulations as a ratio to one unguided simulation (from the sweep's wall time, and like for like:
  CPU time with the planners taking turns on the same seeds in one process);
* the issue's targets and the slides' three claims, each with the measured numbers and a verdict;
* the pipeline's wall-clock time per phase.

    .venv/bin/python benchmarks/pgp_lightdark.py [--out results/pgp-bench] [--workers 2] [--copy-report docs/results/pgp]

Every option of ``selflearn pgp run`` is accepted through ``--episodes``, ``--data-sizes`` etc.; a rerun
reuses what is already in ``--out`` (pass ``--fresh`` to redo).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/pgp-bench")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=None, help="planning episodes of data (default: the pipeline's)")
    ap.add_argument("--data-sizes", default=None, help="comma list, e.g. 10,100,1000")
    ap.add_argument("--keep-failures", type=float, default=None)
    ap.add_argument("--eval-episodes", type=int, default=None)
    ap.add_argument("--sims", default=None, help="comma list of budgets")
    ap.add_argument("--steps", type=int, default=None, help="gradient steps per model")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--copy-report", default=None, help="copy report.md and its PNGs to this folder")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from selflearn.partB.pipeline import PipelineConfig, run_pipeline

    over = {}
    if args.episodes is not None:
        over["episodes"] = args.episodes
    if args.data_sizes:
        over["data_sizes"] = tuple(int(x) for x in args.data_sizes.split(","))
    if args.keep_failures is not None:
        over["keep_failures"] = args.keep_failures
    if args.eval_episodes is not None:
        over["eval_episodes"] = args.eval_episodes
    if args.sims:
        over["eval_sims"] = tuple(int(x) for x in args.sims.split(","))
    if args.steps is not None:
        over["train"] = {"steps": args.steps}
    cfg = PipelineConfig(out=args.out, workers=args.workers, fresh=args.fresh, progress=sys.stderr.isatty(), **over)
    command = "python benchmarks/pgp_lightdark.py " + " ".join(sys.argv[1:])
    start = time.perf_counter()
    result = run_pipeline(cfg, log=lambda m: print(m, flush=True), command=command.strip())
    wall = time.perf_counter() - start

    rows = result["rows"]
    by = {(r["planner"], r["sims"]): r for r in rows}
    print("\n== sweep (success %, steps of successes, s/step, sims/s) ==")
    print(f"{'planner':8s} {'sims':>5s} {'success':>12s} {'steps':>12s} {'s/step':>8s} {'sims/s':>8s}")
    for r in rows:
        print(f"{r['planner']:8s} {r['sims']:5d} {100 * r['success_rate']:6.0f} ± {100 * r['success_se']:3.0f} "
              f"{r['mean_steps']:6.1f} ± {r['steps_se']:3.1f} {r['plan_seconds_per_step']:8.4f} {r['sims_per_second']:8.0f}")
    print("\n== against unguided POMCPOW (peer): success difference (points) and cost of one simulation (ratio) ==")
    for s in sorted({r["sims"] for r in rows}):
        u = by.get(("pomcpow", s))
        if u is None:
            continue
        parts = []
        for g in ("igp", "sf-pgp", "pgp"):
            r = by.get((g, s))
            if r is None or r["sims_per_second"] <= 0:
                continue
            parts.append(f"{g}: {100 * (r['success_rate'] - u['success_rate']):+5.0f} pts, "
                         f"cost {u['sims_per_second'] / r['sims_per_second']:.2f}x")
        print(f"sims {s:4d}: " + "; ".join(parts))
    cost = result.get("guided_cost") or {}
    if cost.get("rows"):
        print(f"\n== cost of a guided simulation, like for like (CPU time, planners interleaved on {cost['episodes']} "
              "seeds per budget in one process) ==")
        for r in sorted(cost["rows"], key=lambda r: (r["sims"], r["planner"])):
            print(f"sims {r['sims']:4d} {r['planner']:8s} {r['cpu_us_per_sim']:8.0f} us/sim  {r['ratio']:.2f}x")
    print("\n== targets and the slides' claims ==")
    for c in result["claims"]:
        print(f"- {c['claim']}\n    measured: {c['measured']}\n    verdict:  {c['verdict']}")
    t = result["timings"]
    print(f"\n== time == collect {t['collect'] / 60:.1f} min, train {t['train'] / 60:.1f} min, evaluate "
          f"{t['evaluate'] / 60:.1f} min; pipeline {t['pipeline'] / 60:.1f} min; with report {wall / 60:.1f} min")
    if args.copy_report:
        dest = Path(args.copy_report)
        dest.mkdir(parents=True, exist_ok=True)
        src = Path(args.out)
        for f in ["report.md", "summary.json", *result["figures"], *(p.name for p in src.glob("training_*.png"))]:
            if (src / f).exists():
                shutil.copyfile(src / f, dest / f)
        print(f"report copied to {dest}")
    if any(not math.isfinite(r["success_rate"]) for r in rows):
        sys.exit(1)


if __name__ == "__main__":
    main()
