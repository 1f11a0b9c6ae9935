"""Run a list of job configs through an executor into the results store, skipping what is finished.

``run_grid`` is the one loop both parts use (Part A grid cells, Part B planning episodes): it drops the
configs whose key is already stored with status ok, runs the rest, and writes each outcome to the store
as soon as it arrives (driver only). A progress bar shows done / running / failed and the ETA.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from selflearn.experiments.executor import Job, LocalExecutor, RayExecutor
from selflearn.experiments.store import ResultsStore, config_key


@dataclass
class GridSummary:
    total: int
    skipped: int
    ran: int
    failed: int


def run_grid(store: ResultsStore, kind: str, configs: Sequence[dict[str, Any]], fn: Job,
             executor: LocalExecutor | RayExecutor, description: str = "jobs", show_progress: bool | None = None) -> GridSummary:
    finished = store.finished_keys(kind)
    unique: dict[str, dict[str, Any]] = {}
    for c in configs:
        unique.setdefault(config_key(c), c)
    todo = [c for k, c in unique.items() if k not in finished]
    skipped = len(unique) - len(todo)
    failed = 0
    if show_progress is None:
        show_progress = sys.stderr.isatty()
    running_slots = getattr(executor, "workers", None) or getattr(executor, "max_in_flight", 1)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("running {task.fields[running]}  failed {task.fields[failed]}"),
                  TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                  disable=not show_progress, transient=False) as progress:
        task = progress.add_task(description, total=len(todo), running=min(running_slots, len(todo)), failed=0)
        done = 0
        for outcome in executor.map_unordered(fn, todo):
            store.put(kind, outcome.config, outcome.result, outcome.error, outcome.seconds)
            done += 1
            if outcome.error is not None:
                failed += 1
                first_line = outcome.error.splitlines()[0]
                progress.console.print(f"[red]failed[/red] {config_key(outcome.config)[:8]}: {first_line}")
            progress.update(task, advance=1, failed=failed, running=min(running_slots, len(todo) - done))
    return GridSummary(total=len(unique), skipped=skipped, ran=len(todo), failed=failed)
