"""``selflearn evaluate`` (Part A's grid into the results store) and ``selflearn report`` (the lookup table)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Optional

import typer

from selflearn.cli.app import app, deadline_from_hours
from selflearn.core.errors import UserError


#: seeds per setting at most: the paper grid has 600 settings, so 1000 seeds are 600,000 cells (weeks of CPU)
MAX_GRID_SEEDS = 1000


@app.command()
def evaluate(
    grid: str = typer.Option("quick", "--grid", help="quick (a subset, ~22 min on 2 cores), paper (the full grid), "
                             "paper-faithful / paper-extra (exactly the paper's combinations / the rest, trained "
                             "in lockstep groups), or paper-power (paper-faithful plus pendulum HER on seeds 0-2, then "
                             "every lookup candidate at its chosen setting on seeds 3 .. --seeds - 1)"),
    seeds: int = typer.Option(1, "--seeds", help=f"seeds per setting (1..{MAX_GRID_SEEDS})"),
    workers: int = typer.Option(2, "--workers", help="local worker processes (one torch thread each)"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="run the cells as Ray tasks on this cluster "
                                              "('local' starts a local Ray instance; RAY_ADDRESS works too)"),
    store: Path = typer.Option(Path("results") / "partA.sqlite", "--store", help="SQLite results store"),
    limit: Optional[int] = typer.Option(None, "--limit", help="run only the first N cells of the grid (ordered so "
                                        "that a partial grid fills the lookup table first)"),
    report: Optional[Path] = typer.Option(None, "--report", help="also write the report to this folder afterwards"),
    estimate: bool = typer.Option(False, "--estimate", help="run nothing: list the lockstep groups still to run and "
                                  "their wall time estimated from the per-cell wall times recorded in the store"),
    max_hours: Optional[float] = typer.Option(None, "--max-hours", help="finish within this many hours from now: "
                                              "start no cell or lockstep group that, by the wall times the store "
                                              "records, would end later (the running ones finish and are stored; "
                                              "rerun the same command to go on). Ctrl-C stops at once instead, "
                                              "losing the running ones"),
    max_group: Optional[int] = typer.Option(None, "--max-group", help="paper-power: a confirmation lockstep group "
                                            "holds at most this many cells (default: presets.MAX_GROUP); a group runs "
                                            "until its slowest cell ends, so smaller groups fit a shorter --max-hours, "
                                            "at some aggregate throughput"),
) -> None:
    """Run Part A's grid (paper section 5.3): every valid method x memory x exploration x reward x batch size x
    seed on bit-flip and pendulum, plus the OU study. Finished cells are skipped: rerun after a crash or Ctrl-C
    to finish the rest."""
    from selflearn.partA.grid import check_limit, check_max_group, evaluate as run
    from selflearn.partA.presets import MAX_GROUP, PRESETS

    from selflearn.runs.store import check_store
    from selflearn.core.fileio import check_output_dir

    if not 1 <= seeds <= MAX_GRID_SEEDS:   # the grid's cells are built in memory before any runs
        raise UserError(f"--seeds must be in 1..{MAX_GRID_SEEDS} (the paper ran 1; its faithful grid here runs 3), "
                        f"got {seeds}")
    if grid not in PRESETS:
        raise UserError(f"unknown grid {grid!r}; choose one of: {', '.join(PRESETS)}")
    check_limit(PRESETS[grid], limit)
    if max_group is not None and not PRESETS[grid].confirm:
        raise UserError(f"--max-group cuts the confirmation groups of a select-then-confirm grid (paper-power); "
                        f"{grid} has none")
    max_group = MAX_GROUP if max_group is None else max_group
    check_max_group(max_group)
    deadline = deadline_from_hours(max_hours)
    if estimate:
        _estimate(grid, seeds, store, workers, max_group)
        return
    check_store(store)  # every output path refused before any work: the store, then the report folder
    if report is not None:
        check_output_dir(report, "--report folder")
    summary = run(grid, seeds=seeds, workers=workers, ray_address=ray_address, store_path=store, limit=limit,
                  deadline=deadline, max_group=max_group)
    print(f"{grid} grid: {summary.total} cells, {summary.skipped} already finished, {summary.ran} run, "
          f"{summary.failed} failed; store {store}")
    if summary.held_back:
        print(f"{summary.held_back} cells not started: they would have ended after --max-hours {max_hours:g}; "
              f"rerun the same command to run them")
    if summary.failed:
        print(f"failed cells are kept with their error; rerun the same command to retry them", file=sys.stderr)
    if report is not None:
        _write(store, report, "selflearn " + " ".join(shlex.quote(a) for a in sys.argv[1:]), grid=grid, seeds=seeds)


def _estimate(grid: str, seeds: int, store: Path, workers: int, max_group: int) -> None:
    from selflearn.partA.grid import estimate, estimate_text
    from selflearn.partA.presets import KIND, LOCKSTEP, PRESETS
    from selflearn.runs.store import ResultsStore, inspect_store

    if PRESETS[grid].engine != LOCKSTEP:
        raise UserError(f"--estimate is for the lockstep presets (paper-faithful, paper-extra, paper-power), not {grid}")
    rows = []
    if inspect_store(store):
        with ResultsStore(store, readonly=True) as s:
            rows = s.rows(KIND)
    print(estimate_text(estimate(grid, seeds, rows, workers=max(1, workers), max_group=max_group)))


@app.command("report")
def report_command(
    store: Path = typer.Option(Path("results") / "partA.sqlite", "--store", help="SQLite results store"),
    out: Path = typer.Option(..., "--out", help="folder for report.md, the CSVs and the PNG figures"),
    no_figures: bool = typer.Option(False, "--no-figures", help="skip the PNG figures"),
    grid: Optional[str] = typer.Option(None, "--grid", help="report only the cells of this grid (quick or paper); "
                                       "default: every cell in the store"),
    seeds: Optional[int] = typer.Option(None, "--seeds", help="with --grid: the seeds the grid ran with (default 1)"),
    note: Optional[str] = typer.Option(None, "--note", help="a paragraph to put under the title (e.g. the evaluate "
                                       "command and the machine that produced the store)"),
    package_data: bool = typer.Option(False, "--package-data", help="with a lockstep --grid (paper-faithful, "
                                      "paper-power): also write the measured lookup table into the package (selflearn/data/lookup_table.json, "
                                      "what selflearn auto reads)"),
) -> None:
    """Write the Part A report: the lookup table (paper Table 1) computed from the store beside the paper's,
    every setting's figures, CSVs of all results, and PNG figures in the spirit of the paper's Figures 3-9."""
    if seeds is not None and grid is None:
        raise UserError("--seeds applies only with --grid (the seeds that grid ran with); a report without --grid "
                        "reads every cell of the store, whatever its seed")
    seeds = 1 if seeds is None else seeds
    command = f"selflearn report --store {shlex.quote(str(store))} --out {shlex.quote(str(out))}"
    if grid is not None:
        command += f" --grid {grid}" + (f" --seeds {seeds}" if seeds != 1 else "")
    if package_data:
        command += " --package-data"
    _write(store, out, command, figures=not no_figures, grid=grid, seeds=seeds, note=note, package_data=package_data)


def _write(store: Path, out: Path, command: str, figures: bool = True, grid: str | None = None, seeds: int = 1,
           note: str | None = None, package_data: bool = False) -> None:
    from selflearn.partA.paper_report import write_paper_report
    from selflearn.partA.presets import LOCKSTEP, PRESETS, grid_keys
    from selflearn.partA.report import write_report
    from selflearn.runs.store import inspect_store
    from selflearn.core.fileio import check_output_dir

    if not inspect_store(store):  # read-only check: a file that is not a store is refused unchanged
        raise UserError(f"results store {str(store)!r} does not exist or is empty; "
                        f"run 'selflearn evaluate --store {store}' first")
    check_output_dir(out, "--out folder")
    if grid in PRESETS and PRESETS[grid].engine == LOCKSTEP:  # the table with its certainty, the claims, every setting
        path = write_paper_report(store, out, grid, seeds, command, package_data=package_data, figures=figures,
                                  note=note)
        print(f"report written to {path}")
        return
    if package_data:
        raise UserError("--package-data needs a lockstep --grid (paper-faithful or paper-power): the lookup table "
                        "that ships is one of theirs")
    keys = None
    if grid is not None:
        if grid not in PRESETS:
            raise UserError(f"unknown grid {grid!r}; choose one of: {', '.join(PRESETS)}")
        keys = grid_keys(grid, seeds)
    path = write_report(store, out, command=command, figures=figures, keys=keys,
                        title=None if grid is None else f"Part A, {grid} grid", note=note)
    print(f"report written to {path}")
