"""One progress helper for every long loop: a rich bar on a terminal, plain lines in a log.

``with progress("grid", total=54) as bar: bar.advance(1, info="failed 0")``. On a terminal (stderr is a
TTY) it draws a rich bar with elapsed time and ETA; otherwise it prints one plain line
``grid: 12/54 (22%) elapsed 0:01:10 eta 0:04:05 failed 0`` at most every ``every_s`` seconds (and at
the end), so a run under a scheduler or ``nohup`` still says how far it is. While nothing finishes (a
lockstep group of the paper grid runs for up to an hour), the same line comes again every
``heartbeat_s`` seconds, so a quiet log still shows that the run is alive and for how long it has run.
``enabled=False`` prints nothing at all.
"""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager
from datetime import timedelta
from typing import Iterator, TextIO

PLAIN_EVERY_S = 30.0  # seconds between plain progress lines when stderr is not a terminal
HEARTBEAT_S = 300.0  # a plain line at least this often while nothing finishes


class _Bar:
    def __init__(self, description: str, total: int, completed: int, enabled: bool, every_s: float,
                 stream: TextIO, tty: bool, heartbeat_s: float = HEARTBEAT_S):
        self.description, self.total, self.completed = description, total, completed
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

            self._rich = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TextColumn("eta"),
                                  TimeRemainingColumn(), console=Console(file=stream), transient=False)
            self._rich.start()
            self._task = self._rich.add_task(description, total=total, completed=completed, info="")

    def update(self, completed: int | None = None, *, advance: int = 0, info: str | None = None) -> None:
        if completed is not None:
            self.completed = completed
        self.completed += advance
        if info is not None:
            self.info = info
        if not self.enabled:
            return
        if self._rich is not None:
            self._rich.update(self._task, completed=self.completed, info=self.info)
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
        eta = self.eta_seconds()
        pct = f" ({100 * self.completed / self.total:.0f}%)" if self.total else ""
        line = f"{self.description}: {self.completed}/{self.total}{pct} elapsed {elapsed}"
        line += f" eta {timedelta(seconds=int(eta))}" if eta is not None else " eta ?"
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
             heartbeat_s: float = HEARTBEAT_S) -> Iterator[_Bar]:
    """A progress bar (terminal) or periodic plain lines (log) on stderr; see the module docstring."""
    stream = stream if stream is not None else sys.stderr
    tty = bool(getattr(stream, "isatty", lambda: False)())
    bar = _Bar(description, int(total), int(completed), enabled, every_s, stream, tty, heartbeat_s)
    try:
        yield bar
    finally:
        bar.close()


__all__ = ["HEARTBEAT_S", "PLAIN_EVERY_S", "progress"]
