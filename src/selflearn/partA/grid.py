"""Part A's evaluation grid (paper section 5.3): run a preset into the results store, and the one-call main job.

``evaluate(grid, ...)`` runs a preset's cells (``selflearn.partA.presets``) through
``selflearn.runs.grid.run_grid``, the loop every grid uses (skip what is stored, leases shared with other
drivers on the same store, progress): the cells one job each (``cells.cell``), or, for a lockstep preset,
one job per lockstep group (``cells.group_job``) whose cells are stored one row each. Rerun the same
command after a crash or Ctrl-C to finish the rest; a lockstep group that was cut off runs again whole.

``run_quick_grid_and_report(out_dir, workers)`` is the README's main job: the quick grid and its report.
"""

from __future__ import annotations

import shlex
from pathlib import Path

from selflearn.core.errors import UserError
from selflearn.partA.cells import cell, group_job, group_members
from selflearn.partA.presets import KIND, LOCKSTEP, Preset, grid_configs, grid_keys, groups, preset

DEFAULT_STORE = Path("results") / "partA.sqlite"



def check_limit(p: Preset, limit: int | None) -> None:
    """Refuse a ``--limit`` the preset cannot take: a lockstep preset runs whole groups; else it must be >= 1."""
    if limit is None:
        return
    if p.engine == LOCKSTEP:
        raise UserError(f"--limit is for the quick and paper grids; {p.name} runs whole lockstep groups "
                        f"(stop it any time and rerun the same command to continue)")
    if limit < 1:
        raise UserError(f"--limit must be >= 1, got {limit}")


def evaluate(grid: str | Preset = "quick", seeds: int = 1, workers: int = 1, ray_address: str | None = None,
             store_path: str | Path = DEFAULT_STORE, show_progress: bool | None = None, limit: int | None = None):
    """Run a preset's grid into the store (skipping finished cells); returns the ``GridSummary`` (counts
    of cells). ``limit`` runs only the first cells of a grid whose cells run one by one."""
    from selflearn.runs.executor import make_executor
    from selflearn.runs.grid import run_grid
    from selflearn.runs.store import ResultsStore

    p = preset(grid)
    check_limit(p, limit)
    configs = grid_configs(p, seeds)
    if p.engine == LOCKSTEP:
        jobs, fn, members = [{"cells": g} for g in groups(configs)], group_job, group_members
    else:
        jobs, fn, members = configs[:limit], cell, None
    executor = make_executor(workers, ray_address)
    try:
        with ResultsStore(store_path) as store:
            return run_grid(store, KIND, jobs, fn, executor, description=f"part A {p.name} grid",
                            show_progress=show_progress, members=members)
    finally:
        close = getattr(executor, "close", None)
        if close:
            close()


def run_quick_grid_and_report(out_dir: str | Path, workers: int = 2, store_path: str | Path | None = None,
                              show_progress: bool | None = None) -> Path:
    """The README's main job: run the quick grid (resumable) and write the report; returns report.md."""
    from selflearn.partA.report import write_report

    out = Path(out_dir)
    store_path = Path(store_path) if store_path is not None else out / "partA.sqlite"
    evaluate("quick", seeds=1, workers=workers, store_path=store_path, show_progress=show_progress)
    command = (f"selflearn evaluate --grid quick --workers {workers} --store {shlex.quote(str(store_path))} "
               f"--report {shlex.quote(str(out))}")
    return write_report(store_path, out, command=command, keys=grid_keys("quick"), title="Part A, quick grid")
