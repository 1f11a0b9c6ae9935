"""Run a list of job configs through an executor into the results store, skipping what is finished.

``run_grid`` is the one loop both parts use (Part A grid cells, Part B planning episodes): it drops the
configs whose key is already stored with status ok, runs the rest, and writes each outcome to the store
as soon as it arrives (driver only). Progress goes through :func:`selflearn.core.progress.progress`: a bar on
a terminal, a plain ``done/total ... eta`` line every 30 s in a log.

Several drivers may run overlapping grids on one store at once. Each job is leased in the store just
before it starts (:meth:`ResultsStore.try_lease`, renewed by a :class:`LeaseKeeper` thread while this
driver lives); a job leased by another live driver is skipped, and once this driver has run everything
else it waits for those jobs' rows, saying so. A job whose lease expired or whose owner died is run here.

With a ``deadline`` (a wall-clock instant, ``time.time()`` seconds) a job starts only if it would end by
then: before the executor takes the next job, the job is held back when the deadline has passed or when
``expected_seconds(job)`` (the caller's estimate, None for unknown) says it would end after it. The jobs
already running finish and are stored; the held-back ones are counted in the summary (``held_back``) and
run on the next call. So a batch scheduler's time limit or the end of a working session stops a grid
without losing a running job, which Ctrl-C or SIGTERM would lose. With ``expected_seconds`` (deadline or
not) the progress line's ETA is those estimates' (``remaining_seconds``), not an extrapolation of the
first jobs' pace: the jobs left are packed onto the workers in the order they are handed out, and those
the deadline will hold back are left out (``packed_seconds``), so with a deadline the ETA is when this call
will end.
"""

from __future__ import annotations

import math
import sqlite3
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from selflearn.runs.executor import Job, JobOutcome, LocalExecutor, RayExecutor
from selflearn.runs.store import LEASE_SECONDS, LeaseHolder, LeaseKeeper, ResultsStore, config_key
from selflearn.core.progress import progress

WAIT_POLL_S = 2.0  # how often a driver looks whether the jobs another driver computes have finished


Members = Callable[[dict[str, Any]], Sequence[dict[str, Any]]]


ETA_EVERY_S = 1.0  # the progress line's ETA is recomputed at most this often ...
ASK_EVERY_S = 10.0  # ... and the jobs' estimates asked again at most this often (a grid of many short jobs)


@dataclass
class GridSummary:
    """Counts of stored rows: a job of several members (``members``) counts each of them."""

    total: int
    skipped: int
    ran: int
    failed: int
    elsewhere: int = 0  # jobs another driver on the same store finished while this one ran
    held_back: int = 0  # rows of the jobs not started because they would have ended after the deadline

    def __str__(self) -> str:
        text = f"{self.total} jobs: {self.skipped} already finished, {self.ran} ran, {self.failed} failed"
        text += f", {self.elsewhere} finished by another process" if self.elsewhere else ""
        return text + (f", {self.held_back} held back by the deadline" if self.held_back else "")

    def __add__(self, other: "GridSummary") -> "GridSummary":
        return GridSummary(*(getattr(self, f) + getattr(other, f) for f in
                             ("total", "skipped", "ran", "failed", "elsewhere", "held_back")))


def run_grid(store: ResultsStore, kind: str, configs: Sequence[dict[str, Any]], fn: Job,
             executor: LocalExecutor | RayExecutor, description: str = "jobs", show_progress: bool | None = None,
             lease_seconds: float = LEASE_SECONDS, wait_poll_s: float = WAIT_POLL_S,
             members: Members | None = None, deadline: float | None = None,
             expected_seconds: Callable[[dict[str, Any]], float | None] | None = None) -> GridSummary:
    """Run the configs not yet stored with status ok; see the module docstring. ``show_progress=False``
    prints nothing; None or True print progress (a bar on a terminal, plain lines otherwise). With
    ``members`` each config is a job of several stored rows; with ``deadline`` (and ``expected_seconds``)
    no job starts that would end after it (module docstring)."""
    finished = store.finished_keys(kind)
    unique: dict[str, dict[str, Any]] = {}
    for c in configs:
        unique.setdefault(config_key(c), c)
    rows_of = {k: [k] if members is None else [config_key(m) for m in members(c)]  # job key -> its rows' keys
               for k, c in unique.items()}
    todo = {k: c for k, c in unique.items() if any(m not in finished for m in rows_of[k])}
    total = sum(len(v) for v in rows_of.values())
    to_run = sum(len(rows_of[k]) for k in todo)
    skipped = total - to_run
    counts = {"ran": 0, "failed": 0, "elsewhere": 0}
    held: set[str] = set()  # jobs held back by the deadline
    started: dict[str, float] = {}  # job key -> when this driver handed it to the executor
    estimates: dict[str, float | None] = {}  # job key -> expected_seconds, asked in this (the driver's) thread

    asked = [-math.inf]

    def ask_estimates(force: bool = False) -> None:
        """``estimates`` again, at most every ``ASK_EVERY_S`` (a store-based estimate learns from the jobs
        this call has stored); only the driver's thread asks, as the store's connection is its own, and the
        progress thread only reads."""
        if expected_seconds is None or (not force and time.monotonic() - asked[0] < ASK_EVERY_S):
            return
        asked[0] = time.monotonic()
        estimates.update({k: expected_seconds(job) for k, job in todo.items() if k not in done})

    eta_cache: dict[str, Any] = {"at": None, "value": None}
    done: set[str] = set()  # jobs whose rows are stored (here or by another driver)
    ask_estimates(force=True)
    busy: dict[str, LeaseHolder] = {}  # job key -> the other driver computing it
    enabled = show_progress is not False and bool(todo)
    workers = getattr(executor, "workers", None) or getattr(executor, "max_in_flight", 1)

    def leased(keys: list[str]) -> Iterator[dict[str, Any]]:
        """The jobs of ``keys`` this driver may run now, leased one by one as the executor takes them."""
        for k in keys:
            if deadline is not None and not _fits(todo[k], deadline, expected_seconds):
                held.add(k)
                continue
            taken, holder, reclaimed, stored = [], None, False, 0
            for m in rows_of[k]:
                answer = store.try_lease(kind, m, lease_seconds)
                if answer.status == "busy":
                    holder = answer.holder
                    break
                if answer.status == "finished":
                    stored += 1
                else:
                    taken.append(m)
                    reclaimed = reclaimed or answer.reclaimed
            if holder is not None:
                if taken:
                    store.release_leases(set(taken))
                busy[k] = holder
            elif stored == len(rows_of[k]):  # another driver stored it since we looked
                done.add(k)
                counts["elsewhere"] += stored
                bar.advance(stored, info=_info(counts))
            else:
                if reclaimed:
                    bar.print(f"{description}: taking over {k[:8]}, whose driver stopped renewing its lease")
                started[k] = time.time()
                yield todo[k]

    def remaining_seconds() -> float | None:
        """The wall time left by ``expected_seconds``: the jobs not stored nor held back (a running one less
        the time it has run) packed onto the workers as they will be (``packed_seconds``: each in turn to the
        first worker free, one that would end after the deadline held back); None while some job has no
        estimate."""
        if expected_seconds is None:
            return None
        now = time.time()
        if eta_cache["at"] is not None and now - eta_cache["at"] < ETA_EVERY_S:   # a bar redraws often
            return None if eta_cache["value"] is None else max(0.0, eta_cache["value"] - (now - eta_cache["at"]))
        running: list[float] = []
        pending: list[float] = []
        value: float | None = None
        for k in todo:
            if k in done or k in held:
                continue
            e = estimates[k]
            if e is None:
                break
            if k in started:
                running.append(max(0.0, e - (now - started[k])))
            else:
                pending.append(e)
        else:
            value = packed_seconds(running, pending, workers, None if deadline is None else deadline - now)
        eta_cache.update(at=now, value=value)
        return value

    def run(keys: list[str]) -> None:
        for outcome in executor.map_unordered(fn, leased(keys)):
            done.add(config_key(outcome.config))
            rows = [(outcome.config, outcome.result, outcome.error, outcome.seconds)] if members is None else \
                _rows(outcome, members)
            for config, result, error, seconds in rows:
                store.put(kind, config, result, error, seconds)
            ask_estimates()
            errors = [error for _, _, error, _ in rows if error is not None]
            counts["ran"] += len(rows)
            if errors:
                counts["failed"] += len(errors)
                cells = f" ({len(errors)} of {len(rows)} rows)" if members is not None else ""
                bar.print(f"failed {config_key(outcome.config)[:8]}{cells}: {errors[0].splitlines()[0]}")
            bar.advance(len(rows), info=_info(counts))

    with progress(description, total=to_run, enabled=enabled,
                  eta=remaining_seconds if expected_seconds is not None else None) as bar, \
            LeaseKeeper(store, lease_seconds):
        if todo:
            jobs = "" if members is None else f" ({len(unique)} jobs, {len(todo)} to run)"
            bar.print(f"{description}: {total} in all, {skipped} already finished, {to_run} to run{jobs} "
                      f"on {workers} worker(s); store {store.path}")
        try:
            run(list(todo))
            announced = False
            while busy and not (deadline is not None and time.time() >= deadline):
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
            held.update(busy)  # the deadline came while other drivers still computed these
        finally:
            try:
                store.release_leases()  # Ctrl-C or an error: nothing of ours stays leased
            except sqlite3.Error:  # the store failed (full disk): the leases expire by themselves
                pass
    return GridSummary(total=total, skipped=skipped, ran=counts["ran"], failed=counts["failed"],
                       elsewhere=counts["elsewhere"], held_back=sum(len(rows_of[k]) for k in held))


def seconds_of_similar_jobs(store: ResultsStore, kind: str, ignore: Sequence[str] = ("seed",)
                            ) -> Callable[[dict[str, Any]], float | None]:
    """A job's expected seconds for ``run_grid``'s deadline: the mean stored seconds of the finished jobs of
    ``kind`` whose config equals the job's but for the fields ``ignore`` (the same planner and budget on
    other episode seeds); None when none is stored. The means are read again whenever the store holds
    more rows of ``kind`` than at the last reading, so jobs stored by the same grid call count."""
    import json

    def same(config: dict[str, Any]) -> str:
        return json.dumps({k: v for k, v in config.items() if k not in ignore}, sort_keys=True, default=str)

    state: dict[str, Any] = {"count": None, "means": {}}

    def expected(config: dict[str, Any]) -> float | None:
        count = store.count(kind)
        if count != state["count"]:
            seconds: dict[str, list[float]] = {}
            for r in store.rows(kind):
                if r.get("seconds") is not None:
                    seconds.setdefault(same(r["config"]), []).append(float(r["seconds"]))
            state.update(count=count, means={k: sum(v) / len(v) for k, v in seconds.items()})
        return state["means"].get(same(config))

    return expected


def packed_seconds(running: Sequence[float], pending: Sequence[float], workers: int,
                   until: float | None = None) -> float:
    """Seconds from now until the last job ends: the ``running`` jobs' remaining seconds on their workers,
    then each of the ``pending`` jobs' expected seconds, in the order they will be handed out, on the first
    worker free (list scheduling, as the executor takes them); a pending job that would end more than
    ``until`` seconds from now is held back, as ``run_grid``'s deadline does, and its worker stays free."""
    free = [0.0] * max(1, workers)   # seconds from now until each worker is free
    for seconds, may_hold in [(r, False) for r in running] + [(p, True) for p in pending]:
        i = min(range(len(free)), key=free.__getitem__)
        if may_hold and until is not None and free[i] + seconds > until:
            continue
        free[i] += seconds
    return max(free)


def _fits(job: dict[str, Any], deadline: float, expected_seconds: Callable[[dict[str, Any]], float | None] | None
          ) -> bool:
    """Whether ``job``, started now, ends by ``deadline``: now is before it and, where the estimate knows the
    job, now plus its expected seconds is too."""
    now = time.time()
    if now >= deadline:
        return False
    expected = expected_seconds(job) if expected_seconds is not None else None
    return expected is None or now + expected <= deadline


def _rows(outcome: JobOutcome, members: Members) -> list[tuple[dict[str, Any], dict[str, Any] | None, str | None, float]]:
    """The stored rows of a job of several members: (config, result, error, seconds) per member."""
    cells = list(members(outcome.config))
    error = outcome.error
    if error is None:
        results = (outcome.result or {}).get("results")
        if not isinstance(results, list) or len(results) != len(cells):
            got = len(results) if isinstance(results, list) else "no"
            error = f"ValueError: the job returned {got} results for its {len(cells)} members"
    if error is not None:
        return [(c, None, error, outcome.seconds) for c in cells]
    seconds = outcome.result.get("seconds")
    if not isinstance(seconds, list) or len(seconds) != len(cells):
        seconds = [None] * len(cells)
    return [(c, r, None, outcome.seconds if s is None else float(s)) for c, r, s in zip(cells, results, seconds)]


def _info(counts: dict[str, int]) -> str:
    text = f"failed {counts['failed']}"
    return text + (f", {counts['elsewhere']} by another process" if counts["elsewhere"] else "")
