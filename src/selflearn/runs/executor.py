"""Executors run many independent jobs (grid cells, planning episodes) and hand results back as they finish.

* ``LocalExecutor(workers=N)``: N worker processes on this machine (one torch thread each); ``workers=1``
  runs the jobs in this process, which is simplest to debug and profile.
  A worker that dies (killed, out of memory) breaks the pool: the unfinished jobs are rerun in a fresh
  pool, up to ``max_pool_restarts`` times, after which they come back as failed.
  Workers never outlive their driver: on Linux each one asks the kernel for SIGKILL when the driver
  dies (``prctl(PR_SET_PDEATHSIG)``), and everywhere a thread in each worker exits it within a second
  of its parent pid changing; the multiprocessing resource tracker then sees its pipe close and ends
  too. Ctrl-C is left to the driver (workers ignore SIGINT): it stops the workers at once, so an
  interrupted job is neither waited for nor recorded as failed.
  Configs are read lazily, one when a worker is free, so a caller may lease each job as it starts.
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
import signal
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from selflearn.core.errors import UserError

Job = Callable[[dict[str, Any]], dict[str, Any]]


@dataclass
class JobOutcome:
    config: dict[str, Any]
    result: dict[str, Any] | None
    error: str | None
    seconds: float


def _single_thread_worker() -> None:
    """One thread per worker: torch, if a job has already imported it, gets one thread now; a torch (or any
    OpenMP library) imported later reads ``OMP_NUM_THREADS`` (and the trainers set one thread themselves).
    Torch is not imported here, so that jobs that never need it (unguided planning) never load it."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:  # the inter-op pool was already started (parallel work has run): it stays
            pass


PR_SET_PDEATHSIG = 1  # linux/prctl.h
PARENT_POLL_S = 1.0  # how often a worker checks that its driver still lives (where prctl is not available)


def _die_with_parent(parent_pid: int, use_prctl: bool) -> None:
    """Make this worker end when its driver ``parent_pid`` dies, even by SIGKILL: on Linux the kernel sends
    the worker SIGKILL (``prctl(PR_SET_PDEATHSIG)``); everywhere a daemon thread also watches the parent pid
    and exits the worker once it has changed (the worker was reparented)."""
    if use_prctl and sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl: the thread below still works
            pass
    if os.getppid() != parent_pid:  # the driver died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="selflearn-parent-watch", daemon=True).start()


def _init_worker(parent_pid: int, use_prctl: bool) -> None:
    """Worker initializer: end with the driver, leave Ctrl-C to the driver (it stops the workers itself,
    so a cell is never recorded as failed because of the interrupt), one torch thread."""
    _die_with_parent(parent_pid, use_prctl)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _single_thread_worker()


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
        """Run ``fn`` on every config, yielding outcomes as they finish. ``configs`` is read lazily: a config
        is taken only when a worker is free for it (so a caller can lease each job just before it runs)."""
        source = iter(configs)
        if self.workers == 1:
            _single_thread_worker()
            for config in source:
                yield run_job(fn, config)
            return
        ctx = mp.get_context("spawn")  # no forked torch state; same behaviour on every OS
        # PR_SET_PDEATHSIG fires when the *thread* that started a worker ends: arm it only from the main thread
        initargs = (os.getpid(), threading.current_thread() is threading.main_thread())
        rerun: list[dict[str, Any]] = []  # jobs in flight when a worker died: run them first in the next pool
        breaks = 0
        while True:
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_init_worker,
                                       initargs=initargs)
            futures: dict[Any, dict[str, Any]] = {}
            broken = exhausted = finished = False

            def submit_more() -> None:
                nonlocal exhausted
                while len(futures) < self.workers and not exhausted:
                    if rerun:
                        config = rerun.pop(0)
                    else:
                        config = next(source, _END)
                        if config is _END:
                            exhausted = True
                            return
                    futures[pool.submit(run_job, fn, config)] = config

            try:
                submit_more()
                while futures and not broken:
                    done, _ = wait(set(futures), return_when=FIRST_COMPLETED)
                    for future in done:
                        try:
                            outcome = future.result()
                        except BrokenProcessPool:  # a worker died (killed, out of memory): every future fails
                            broken = True
                            continue
                        except Exception as exc:  # noqa: BLE001 - e.g. a result that does not unpickle
                            outcome = JobOutcome(futures[future], None, f"{type(exc).__name__}: {exc}", 0.0)
                        del futures[future]
                        yield outcome
                    if not broken:
                        submit_more()
                finished = not broken
            finally:
                for future in futures:
                    future.cancel()
                if finished:
                    pool.shutdown(wait=True)
                else:  # a dead worker, Ctrl-C, or the caller stopped early: stop the workers now
                    _terminate_workers(pool)
            if not broken:
                return
            rerun = list(futures.values()) + rerun
            breaks += 1
            if breaks > self.max_pool_restarts:  # a job that kills its worker every time: give up on the rest
                for config in rerun + list(source):
                    yield JobOutcome(config, None, f"BrokenProcessPool: worker processes died {breaks} times; "
                                                   f"this job was not finished", 0.0)
                return


_END = object()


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


RAY_CONNECT_TIMEOUT_S = 5.0
RAY_FIX = ("start one with 'ray start --head' and pass the address it prints, or use --ray-address local for a Ray "
           "on this machine")


def _check_reachable(address: str) -> None:
    """Fail fast, in one line, when a ``host:port`` (or ``ray://host:port``) Ray address does not answer:
    ``ray.init`` would otherwise retry for minutes. ``auto`` is left to Ray's own discovery."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"Ray address {address!r} must look like host:port (or ray://host:port, auto, local)")
    try:
        socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UserError(f"cannot reach the Ray cluster at {address!r} ({exc.strerror or exc}); {RAY_FIX}") from None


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
                _check_reachable(address)
                try:
                    ray.init(address=address, log_to_driver=False)
                except (ConnectionError, RuntimeError, ValueError) as exc:
                    raise UserError(f"cannot join the Ray cluster at {address!r} ({str(exc).splitlines()[0][:160]}); "
                                    f"{RAY_FIX}") from None
        self.max_in_flight = max_in_flight or max(2 * int(ray.cluster_resources().get("CPU", 1)), 1)

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r})"

    def map_unordered(self, fn: Job, configs: Iterable[dict[str, Any]]) -> Iterator[JobOutcome]:
        ray = self.ray

        @ray.remote(num_cpus=1)
        def remote(config: dict[str, Any]) -> JobOutcome:
            _single_thread_worker()
            return run_job(fn, config)

        source = iter(configs)  # read lazily, like LocalExecutor: a config is taken when a slot is free
        in_flight: dict[Any, dict[str, Any]] = {}
        exhausted = False
        try:
            while True:
                while not exhausted and len(in_flight) < self.max_in_flight:
                    config = next(source, _END)
                    if config is _END:
                        exhausted = True
                        break
                    in_flight[remote.remote(config)] = config
                if not in_flight:
                    return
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
