"""Rerun a sample of a stored lockstep grid's groups: are the cells reproducible, and what does the grid
cost on this machine now?

    python benchmarks/grid_rerun.py --store docs/results/partA-paper/partA-paper.sqlite [--groups 6]
        [--grid paper-faithful] [--seeds 3] [--workers 2] [--sample-seed 0] [--match LABEL] [--repeat N]

Picks ``--groups`` fully stored groups at random, one per (protocol, method) stratum first (timing
groups excluded: their result is a time), reruns them with the grid's own job
(``selflearn.partA.cells.group_job``) on ``--workers`` local processes, as ``selflearn evaluate`` does, into
memory (the store is only read), and prints per group:

* whether every cell's result equals the stored one, every number but the times (``*seconds*``,
  ``steps_per_second``, ``ms_per_step``): the issue's "the same seed and group give the same cell
  result on a rerun";
* the group's wall seconds now and as the store recorded them (the grid ran over several sessions at
  mixed load), and their ratio.

``--match LABEL`` reruns instead every stored group whose report label (``selflearn.partA.paper_report.group_label``,
e.g. ``"bitflip, dqn, pprop, None, 64, shaped"``) contains LABEL; ``--repeat N`` runs each chosen group N
times (are reruns in the same setup equal to each other?); ``--workers 1`` runs the groups in this process
instead of in worker processes.

With ``--compare RERUN_STORE`` nothing runs: the cells of a second store of the same preset (a whole
rerun from an empty store, resumable across sessions) are compared with ``--store``, and the rerun's
finished groups' seconds are added up (once every group is in, that is the measured time target).

Then an estimate, labelled as one, of the whole grid's wall time on ``--workers`` processes at the load
of this rerun: the sum of every stored group's recorded seconds (``selflearn.partA.paper_report.group_seconds``; the
timing groups included) times the sample's ratio (sum now / sum recorded), divided by the workers (the
least time the workers can take; the longest group bounds it from below too). Exit status 1 if any cell
differs.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time

import bench_args
from bench_args import positive_int

TIME_WORDS = ("second", "ms_per_step")


def strip_times(value):
    """The result without its time fields, recursively (what a rerun must reproduce exactly)."""
    if isinstance(value, dict):
        return {k: strip_times(v) for k, v in value.items() if not any(w in k for w in TIME_WORDS)}
    if isinstance(value, list):
        return [strip_times(v) for v in value]
    return value


def first_difference(a, b, path: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}{k}: present on one side only"
            d = first_difference(a[k], b[k], f"{path}{k}.")
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} against {len(b)} items"
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{path}[{i}].")
            if d:
                return d
        return None
    return None if a == b else f"{path.rstrip('.')}: {a!r} against {b!r}"


def compare_stores(args) -> None:
    """``--compare``: every cell of the rerun store against the main store (every number but the times),
    and the rerun's own time so far: its finished groups' seconds over the workers (what the time target
    reads once every group is in)."""
    from selflearn.partA.paper_report import group_seconds, time_target_line
    from selflearn.partA.presets import KIND, grid_configs, groups as lockstep_groups
    from selflearn.runs.store import ResultsStore, check_store, config_key

    rows = {}
    for path in (args.store, args.compare):
        check_store(path, must_exist=True)
        with ResultsStore(path, readonly=True) as store:
            rows[path] = {r["key"]: r for r in store.rows(KIND)}
    main, rerun = rows[args.store], rows[args.compare]
    groups = lockstep_groups(grid_configs(args.grid, args.seeds))
    done = [g for g in groups if all(config_key(c) in rerun for c in g)]
    keys = [config_key(c) for g in done for c in g]
    diffs = {k: first_difference(strip_times(main[k]["result"]), strip_times(rerun[k]["result"]))
             for k in keys if k in main}
    same = sum(d is None for d in diffs.values())
    seconds = sum(group_seconds([rerun[config_key(c)] for c in g]) for g in done)
    recorded = sum(group_seconds([main[config_key(c)] for c in g]) for g in done if all(config_key(c) in main for c in g))
    print(f"{len(done)} of {len(groups)} groups finished in {args.compare} ({len(keys)} cells)")
    print(f"{same} of {len(diffs)} of those cells identical to {args.store} (every number but the times)")
    for k, d in diffs.items():
        if d is not None:
            print(f"  differs: {main[k]['config']}: {d}")
    print(f"their group seconds: {seconds:.0f} in the rerun, {recorded:.0f} as {args.store} recorded them "
          f"(ratio {seconds / max(recorded, 1e-9):.2f}); so far {seconds / args.workers / 3600:.2f} h on {args.workers} workers")
    if len(done) == len(groups):
        print(time_target_line(seconds, args.seeds))
    if same != len(diffs):
        sys.exit(1)


def stratified_sample(groups: list, size: int, seed: int) -> list:
    """``size`` groups drawn with ``seed``: one per (protocol, method) stratum first, then at random."""
    rnd = random.Random(seed)
    strata: dict[tuple, list] = {}
    for g in groups:
        strata.setdefault((g[0]["protocol"], g[0].get("method", "")), []).append(g)  # the OU study has none
    sample = [rnd.choice(v) for _, v in sorted(strata.items())]
    rnd.shuffle(sample)
    rest = [g for g in groups if all(g is not s for s in sample)]
    return (sample + rnd.sample(rest, max(0, min(len(rest), size - len(sample)))))[:size]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--grid", default="paper-faithful")
    ap.add_argument("--seeds", type=positive_int, default=3)
    ap.add_argument("--groups", type=positive_int, default=6)
    ap.add_argument("--workers", type=positive_int, default=2)
    ap.add_argument("--sample-seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--match", default=None, metavar="LABEL",
                    help="rerun the stored groups whose report label contains LABEL (instead of a sample)")
    ap.add_argument("--repeat", type=positive_int, default=1, help="run every chosen group this many times")
    ap.add_argument("--compare", default=None, metavar="RERUN_STORE",
                    help="run nothing: compare the cells of a second store of the same preset (filled by "
                         "`selflearn evaluate ... --store RERUN_STORE`, resumable) with --store, and add up "
                         "its finished groups' seconds")
    args = ap.parse_args()
    if args.compare:
        return compare_stores(args)

    from selflearn.partA.cells import group_job
    from selflearn.partA.paper_report import group_label, group_seconds
    from selflearn.partA.presets import KIND, grid_configs, group_of, groups as lockstep_groups
    from selflearn.runs.executor import LocalExecutor
    from selflearn.runs.store import ResultsStore, check_store, config_key

    check_store(args.store, must_exist=True)
    with ResultsStore(args.store, readonly=True) as store:
        stored_rows = {r["key"]: r for r in store.rows(KIND)}
    stored = {k: r["result"] for k, r in stored_rows.items()}
    every = [g for g in lockstep_groups(grid_configs(args.grid, args.seeds)) if all(config_key(c) in stored for c in g)]
    groups = [g for g in every if g[0]["protocol"] != "timing"]
    if not groups:
        raise SystemExit(f"{args.store}: no fully stored {args.grid} group to rerun")
    recorded = {config_key(g[0]): group_seconds([stored_rows[config_key(c)] for c in g]) for g in groups}
    if args.match is not None:
        sample = [g for g in groups if args.match in group_label(g[0])]
        if not sample:
            raise SystemExit(f"no fully stored {args.grid} group's label contains {args.match!r}; labels look like "
                             f"{group_label(groups[0][0])!r}")
    else:
        sample = stratified_sample(groups, args.groups, args.sample_seed)

    start = time.perf_counter()
    rows, differing = [], 0
    runs: dict[str, list] = {}   # per group: every run's results without their times (for --repeat)
    jobs = [{"cells": g} for g in sample for _ in range(args.repeat)]
    for outcome in LocalExecutor(args.workers).map_unordered(group_job, jobs):
        members = outcome.config["cells"]
        if outcome.error is not None:
            raise SystemExit(f"group {group_of(members[0])[:5]} failed: {outcome.error.splitlines()[0]}")
        diffs = [first_difference(strip_times(stored[config_key(c)]), strip_times(r))
                 for c, r in zip(members, outcome.result["results"])]
        runs.setdefault(config_key(members[0]), []).append(strip_times(outcome.result["results"]))
        same = sum(d is None for d in diffs)
        differing += len(members) - same
        then = recorded[config_key(members[0])]
        rows.append(dict(group=str(group_of(members[0])[:5]), cells=len(members), identical=same,
                         first_difference=next((d for d in diffs if d), None),
                         seconds_now=outcome.seconds, seconds_recorded=then))
        print(f"{rows[-1]['group']}: {same}/{len(members)} cells identical; {outcome.seconds:.0f} s now, "
              f"{then:.0f} s recorded", flush=True)
    wall = time.perf_counter() - start
    now, then = sum(r["seconds_now"] for r in rows), sum(r["seconds_recorded"] for r in rows)
    total_recorded = sum(group_seconds([stored_rows[config_key(c)] for c in g]) for g in every)
    ratio = now / then
    estimate_h = total_recorded * ratio / args.workers / 3600
    summary = dict(groups_rerun=len(rows), cells_rerun=sum(r["cells"] for r in rows),
                   cells_identical=sum(r["identical"] for r in rows), rerun_wall_s=wall, ratio_now_to_recorded=ratio,
                   ratio_range=[min(r["seconds_now"] / r["seconds_recorded"] for r in rows),
                                max(r["seconds_now"] / r["seconds_recorded"] for r in rows)],
                   stored_groups=len(every), stored_group_seconds=total_recorded,
                   estimated_grid_hours=estimate_h, rows=rows)
    print(f"\n{summary['cells_identical']} of {summary['cells_rerun']} cells identical to the store "
          f"(every number but the times), {len(rows)} groups, rerun wall {wall / 60:.1f} min on {args.workers} workers")
    print(f"group seconds now / recorded: {ratio:.2f} (per group {summary['ratio_range'][0]:.2f}-"
          f"{summary['ratio_range'][1]:.2f})")
    print(f"estimate (not a measurement): the {len(every)} stored groups recorded "
          f"{total_recorded / 3600:.2f} group-hours; at this rerun's load that is about {estimate_h:.2f} h of wall "
          f"time on {args.workers} workers")
    if args.repeat > 1:
        unequal = [k for k, rs in runs.items() if any(first_difference(rs[0], r) for r in rs[1:])]
        summary["groups_whose_repeats_differ"] = len(unequal)
        print(f"repeats: {len(runs) - len(unequal)} of {len(runs)} groups gave the same cells in all {args.repeat} runs "
              f"({'this process' if args.workers == 1 else f'{args.workers} worker processes'})")
    if args.json:
        print(json.dumps(summary, indent=1))
    if differing or summary.get("groups_whose_repeats_differ"):
        sys.exit(1)


if __name__ == "__main__":
    bench_args.run(main)
