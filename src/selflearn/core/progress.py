"""One progress helper for every long loop: a rich bar on a terminal, plain lines in a log.

``with progress("grid", total=54) as bar: bar.advance(1, info="failed 0")``. On a terminal (stderr is a
TTY) it draws a rich bar with elapsed time and ETA; otherwise it prints one plain line
``grid: 12/54 (22%) elapsed 0:01:10 eta 0:04:05 failed 0`` at most every ``every_s`` seconds (and at
the end), so a run under a scheduler or ``nohup`` still says how far it is. While nothing finishes (a
lockstep group of the paper grid runs for up to an hour), the same line comes again every
``heartbeat_s`` seconds, so a quiet log still shows that the run is alive and for how long it has run.
``enabled=False`` prints nothing at all.

The ETA is the elapsed time per finished item times the items left, unless the caller knows better:
``eta=fn`` (``fn() -> seconds or None``) replaces it where ``fn`` answers, and the line says
``eta ... (by recorded times)``. ``runs.grid.run_grid`` passes the stored wall times of similar jobs, so a
grid of jobs of very different lengths (the paper grid's groups run 2 minutes to 2 hours) is not
extrapolated from the first short ones.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from datetime import timedelta
from typing import Iterator, TextIO

PLAIN_EVERY_S = 30.0  # seconds between plain progress lines when stderr is not a terminal
HEARTBEAT_S = 300.0  # a plain line at least this often while nothing finishes


class _Bar:
    def __init__(self, description: str, total: int, completed: int, enabled: bool, every_s: float,
                 stream: TextIO, tty: bool, heartbeat_s: float = HEARTBEAT_S,
                 eta: Callable[[], float | None] | None = None):
        self.description, self.total, self.completed = description, total, completed
        self._eta = eta
        self.info = ""
        self.enabled, self.every_s, self.stream, self.tty = enabled, every_s, stream, tty
        self._start = time.monotonic()
        self._start_completed = completed
        self._last_line = self._start
        self._rich = None
        self._task = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._heart = None
        if enabled and not tty and heartbeat_s > 0:
            def beat() -> None:
                while not self._stop.wait(min(heartbeat_s, 5.0)):
                    if time.monotonic() - self._last_line >= heartbeat_s:
                        self._plain_line()

            self._heart = threading.Thread(target=beat, name="progress-heartbeat", daemon=True)
            self._heart.start()
        if enabled and tty:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            remaining = TimeRemainingColumn() if eta is None else TextColumn("{task.fields[eta]}")
            self._rich = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TextColumn("eta"),
                                  remaining, console=Console(file=stream), transient=False)
            self._rich.start()
            self._task = self._rich.add_task(description, total=total, completed=completed, info="",
                                             eta=self._eta_text())

    def update(self, completed: int | None = None, *, advance: int = 0, info: str | None = None) -> None:
        if completed is not None:
            self.completed = completed
        self.completed += advance
        if info is not None:
            self.info = info
        if not self.enabled:
            return
        if self._rich is not None:
            fields = {} if self._eta is None else {"eta": self._eta_text()}
            self._rich.update(self._task, completed=self.completed, info=self.info, **fields)
        elif time.monotonic() - self._last_line >= self.every_s:
            self._plain_line()

    def advance(self, n: int = 1, info: str | None = None) -> None:
        self.update(advance=n, info=info)

    def print(self, message: str) -> None:
        """A message line that does not break the bar."""
        if not self.enabled:
            return
        if self._rich is not None:
            self._rich.console.print(message, markup=False, highlight=False)
        else:
            print(message, file=self.stream, flush=True)

    def eta_seconds(self) -> float | None:
        """The caller's estimate where it answers (``eta=``), else elapsed per finished item x items left."""
        if self._eta is not None:
            known = self._eta()
            if known is not None:
                return known
        return self._linear_eta()

    def _eta_text(self) -> str:
        known = self._eta() if self._eta is not None else None
        eta = known if known is not None else self._linear_eta()
        if eta is None:
            return "?"
        return f"{timedelta(seconds=int(eta))}" + (" (by recorded times)" if known is not None else "")

    def _linear_eta(self) -> float | None:
        done = self.completed - self._start_completed
        if done <= 0 or self.total <= 0:
            return None
        elapsed = time.monotonic() - self._start
        return elapsed / done * max(self.total - self.completed, 0)

    def _plain_line(self) -> None:
        with self._lock:
            self._write_plain_line()

    def _write_plain_line(self) -> None:
        self._last_line = time.monotonic()
        elapsed = timedelta(seconds=int(self._last_line - self._start))
        pct = f" ({100 * self.completed / self.total:.0f}%)" if self.total else ""
        line = f"{self.description}: {self.completed}/{self.total}{pct} elapsed {elapsed} eta {self._eta_text()}"
        if self.info:
            line += f" {self.info}"
        print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self._heart is not None:
            self._stop.set()
            self._heart.join()
        if not self.enabled:
            return
        if self._rich is not None:
            self._rich.stop()
        else:
            self._plain_line()


@contextmanager
def progress(description: str, total: int, *, completed: int = 0, enabled: bool = True,
             every_s: float = PLAIN_EVERY_S, stream: TextIO | None = None,
             heartbeat_s: float = HEARTBEAT_S, eta: Callable[[], float | None] | None = None) -> Iterator[_Bar]:
    """A progress bar (terminal) or periodic plain lines (log) on stderr; see the module docstring."""
    stream = stream if stream is not None else sys.stderr
    tty = bool(getattr(stream, "isatty", lambda: False)())
    bar = _Bar(description, int(total), int(completed), enabled, every_s, stream, tty, heartbeat_s, eta)
    try:
        yield bar
    finally:
        bar.close()


__all__ = ["HEARTBEAT_S", "PLAIN_EVERY_S", "progress"]
