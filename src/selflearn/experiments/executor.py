"""Executors run many independent jobs (grid cells, planning episodes) and hand results back as they finish.

* ``LocalExecutor(workers=N)``: N worker processes on this machine (one torch thread each); ``workers=1``
  runs the jobs in this process, which is simplest to debug and profile.
  A worker that dies (killed, out of memory) breaks the pool: the unfinished jobs are rerun in a fresh
  pool, up to ``max_pool_restarts`` times, after which they come back as failed.
* ``RayExecutor(address)``: the same jobs as Ray tasks on a cluster (``ray`` from the ``ray`` extra);
  ``address="local"`` starts a local Ray instance (``close()`` shuts it down again).

``make_executor(workers, ray_address)`` picks one; ``RAY_ADDRESS`` in the environment counts as an address.
A job is ``fn(config) -> dict`` with ``fn`` importable at module level (so that it pickles by name).
Exceptions inside a job come back as ``JobOutcome.error`` (one line plus the traceback), never raised,
so one failing cell does not stop a grid.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from selflearn.errors import UserError

Job = Callable[[dict[str, Any]], dict[str, Any]]


@dataclass
class JobOutcome:
    config: dict[str, Any]
    result: dict[str, Any] | None
    error: str | None
    seconds: float


def _single_thread_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
        torch.set_num_interop_threads(1)
    except (ImportError, RuntimeError):
        pass


def run_job(fn: Job, config: dict[str, Any]) -> JobOutcome:
    """Run one job, timing it and turning an exception into an error string."""
    start = time.perf_counter()
    try:
        result = fn(config)
        return JobOutcome(config, result, None, time.perf_counter() - start)
    except Exception as exc:  # noqa: BLE001 - a failing job is data, not a crash
        tb = traceback.format_exc(limit=8)
        return JobOutcome(config, None, f"{type(exc).__name__}: {exc}\n{tb}", time.perf_counter() - start)


class LocalExecutor:
    def __init__(self, workers: int = 1, max_pool_restarts: int = 2):
        if workers < 1:
            raise UserError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.max_pool_restarts = max_pool_restarts  # a dead worker breaks the pool: rerun the unfinished jobs

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"

    def close(self) -> None:
        """Nothing to release: the process pool lives only inside ``map_unordered``."""

    def map_unordered(self, fn: Job, configs: Iterable[dict[str, Any]]) -> Iterator[JobOutcome]:
        configs = list(configs)
        if self.workers == 1:
            _single_thread_worker()
            for config in configs:
                yield run_job(fn, config)
            return
        ctx = mp.get_context("spawn")  # no forked torch state; same behaviour on every OS
        todo, breaks = configs, 0
        while todo:
            broken = False
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_single_thread_worker)
            futures = {pool.submit(run_job, fn, c): c for c in todo}
            pending = set(futures)
            finished = False
            try:
                while pending and not broken:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        try:
                            outcome = future.result()
                        except BrokenProcessPool:  # a worker died (killed, out of memory): every future fails
                            broken = True
                            pending.add(future)
                            continue
                        except Exception as exc:  # noqa: BLE001 - e.g. a result that does not unpickle
                            outcome = JobOutcome(futures[future], None, f"{type(exc).__name__}: {exc}", 0.0)
                        yield outcome
                finished = True
            finally:
                for future in pending:
                    future.cancel()
                if finished:
                    pool.shutdown(wait=True)
                else:  # Ctrl-C, or the caller stopped early: stop the workers now instead of waiting for their jobs
                    _terminate_workers(pool)
            todo = [futures[f] for f in pending]
            if broken:
                breaks += 1
                if breaks > self.max_pool_restarts:  # a job that kills its worker every time: give up on the rest
                    for config in todo:
                        yield JobOutcome(config, None, f"BrokenProcessPool: worker processes died {breaks} times; "
                                                       f"this job was not finished", 0.0)
                    return


def _terminate_workers(pool: ProcessPoolExecutor) -> None:
    """Kill a pool's worker processes and shut it down without waiting. (A worker catches KeyboardInterrupt
    as a job's error and goes on to the next job, so Ctrl-C alone would leave the driver waiting.)"""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # private, but the only handle
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)


class RayExecutor:
    def __init__(self, address: str, max_in_flight: int | None = None):
        try:
            import ray
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise UserError("--ray-address needs Ray: pip install 'selflearn[ray]'") from exc
        self.ray = ray
        self.address = address
        self._started_local = False
        if not ray.is_initialized():
            if address in ("local", "auto-local"):
                ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
                self._started_local = True
            else:
                ray.init(address=address, log_to_driver=False)
        self.max_in_flight = max_in_flight or max(2 * int(ray.cluster_resources().get("CPU", 1)), 1)

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r})"

    def map_unordered(self, fn: Job, configs: Iterable[dict[str, Any]]) -> Iterator[JobOutcome]:
        ray = self.ray

        @ray.remote(num_cpus=1)
        def remote(config: dict[str, Any]) -> JobOutcome:
            _single_thread_worker()
            return run_job(fn, config)

        queue = list(reversed(list(configs)))  # pop() from the end = submission in the given order
        in_flight: dict[Any, dict[str, Any]] = {}
        try:
            while queue or in_flight:
                while queue and len(in_flight) < self.max_in_flight:
                    config = queue.pop()
                    in_flight[remote.remote(config)] = config
                done, _ = ray.wait(list(in_flight), num_returns=1)
                for ref in done:
                    config = in_flight.pop(ref)
                    try:
                        yield ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - a lost task (worker or node died)
                        yield JobOutcome(config, None, f"{type(exc).__name__}: {exc}", 0.0)
        finally:
            for ref in in_flight:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        """Shut Ray down if this executor started it (a local instance); leave a cluster connection alone."""
        if self._started_local and self.ray.is_initialized():
            self.ray.shutdown()


def make_executor(workers: int = 1, ray_address: str | None = None) -> LocalExecutor | RayExecutor:
    address = ray_address or os.environ.get("RAY_ADDRESS")
    if address:
        return RayExecutor(address)
    return LocalExecutor(workers)
