"""Run a list of job configs through an executor into the results store, skipping what is finished.

``run_grid`` is the one loop both parts use (Part A grid cells, Part B planning episodes): it drops the
configs whose key is already stored with status ok, runs the rest, and writes each outcome to the store
as soon as it arrives (driver only). Progress goes through :func:`selflearn.core.progress.progress`: a bar on
a terminal, a plain ``done/total ... eta`` line every 30 s in a log.

Several drivers may run overlapping grids on one store at once. Each job is leased in the store just
before it starts (:meth:`ResultsStore.try_lease`, renewed by a :class:`LeaseKeeper` thread while this
driver lives); a job leased by another live driver is skipped, and once this driver has run everything
else it waits for those jobs' rows, saying so. A job whose lease expired or whose owner died is run here.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from selflearn.runs.executor import Job, LocalExecutor, RayExecutor
from selflearn.runs.store import LEASE_SECONDS, LeaseHolder, LeaseKeeper, ResultsStore, config_key
from selflearn.core.progress import progress

WAIT_POLL_S = 2.0  # how often a driver looks whether the jobs another driver computes have finished


@dataclass
class GridSummary:
    total: int
    skipped: int
    ran: int
    failed: int
    elsewhere: int = 0  # jobs another driver on the same store finished while this one ran

    def __str__(self) -> str:
        text = f"{self.total} jobs: {self.skipped} already finished, {self.ran} ran, {self.failed} failed"
        return text + (f", {self.elsewhere} finished by another process" if self.elsewhere else "")


def run_grid(store: ResultsStore, kind: str, configs: Sequence[dict[str, Any]], fn: Job,
             executor: LocalExecutor | RayExecutor, description: str = "jobs", show_progress: bool | None = None,
             lease_seconds: float = LEASE_SECONDS, wait_poll_s: float = WAIT_POLL_S) -> GridSummary:
    """Run the configs not yet stored with status ok; see the module docstring. ``show_progress=False``
    prints nothing; None or True print progress (a bar on a terminal, plain lines otherwise)."""
    finished = store.finished_keys(kind)
    unique: dict[str, dict[str, Any]] = {}
    for c in configs:
        unique.setdefault(config_key(c), c)
    todo = {k: c for k, c in unique.items() if k not in finished}
    skipped = len(unique) - len(todo)
    counts = {"ran": 0, "failed": 0, "elsewhere": 0}
    busy: dict[str, LeaseHolder] = {}  # key -> the other driver computing it
    enabled = show_progress is not False and bool(todo)
    workers = getattr(executor, "workers", None) or getattr(executor, "max_in_flight", 1)

    def leased(keys: list[str]) -> Iterator[dict[str, Any]]:
        """The configs of ``keys`` this driver may run now, leased one by one as the executor takes them."""
        for k in keys:
            answer = store.try_lease(kind, k, lease_seconds)
            if answer.status == "finished":  # another driver stored it since we looked
                counts["elsewhere"] += 1
                bar.advance(1, info=_info(counts))
            elif answer.status == "busy":
                busy[k] = answer.holder
            else:
                if answer.reclaimed:
                    bar.print(f"{description}: taking over {k[:8]}, whose driver stopped renewing its lease")
                yield todo[k]

    def run(keys: list[str]) -> None:
        for outcome in executor.map_unordered(fn, leased(keys)):
            store.put(kind, outcome.config, outcome.result, outcome.error, outcome.seconds)
            counts["ran"] += 1
            if outcome.error is not None:
                counts["failed"] += 1
                bar.print(f"failed {config_key(outcome.config)[:8]}: {outcome.error.splitlines()[0]}")
            bar.advance(1, info=_info(counts))

    with progress(description, total=len(todo), enabled=enabled) as bar, LeaseKeeper(store, lease_seconds):
        if todo:
            bar.print(f"{description}: {len(unique)} in all, {skipped} already finished, {len(todo)} to run "
                      f"on {workers} worker(s); store {store.path}")
        try:
            run(list(todo))
            announced = False
            while busy:
                waiting = list(busy)
                busy.clear()
                run(waiting)  # finished ones are counted, still-leased ones go back to ``busy``, dead ones run here
                if busy and not announced:
                    holders = sorted({h.describe() for h in busy.values()})
                    bar.print(f"{description}: {len(busy)} skipped here because another selflearn process "
                              f"({', '.join(holders[:3])}) is computing them on the same store; waiting for them")
                    announced = True
                if busy:
                    time.sleep(wait_poll_s)
                    bar.update(info=_info(counts) + f", waiting for {len(busy)} elsewhere")  # a plain line now and then
        finally:
            try:
                store.release_leases()  # Ctrl-C or an error: nothing of ours stays leased
            except sqlite3.Error:  # the store failed (full disk): the leases expire by themselves
                pass
    return GridSummary(total=len(unique), skipped=skipped, ran=counts["ran"], failed=counts["failed"],
                       elsewhere=counts["elsewhere"])


def _info(counts: dict[str, int]) -> str:
    text = f"failed {counts['failed']}"
    return text + (f", {counts['elsewhere']} by another process" if counts["elsewhere"] else "")
