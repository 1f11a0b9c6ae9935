"""Ctrl-C and SIGTERM during a training run: finish the episode, save, say so, stop.

``with stop_signals() as stop:`` installs handlers for SIGINT and SIGTERM that only *ask* the run to
stop: ``stop.requested`` becomes the signal's number. The trainer looks at it after every episode, saves
a checkpoint of that last finished episode (when it has a folder to save to) and raises
:class:`TrainingInterrupted`, whose one-line message says what was kept and how to resume; the CLI
prints it and exits with 130 (SIGINT) or 143 (SIGTERM), the shell's codes for those signals. A second
signal while the episode is finishing stops at once (the default behaviour is restored), and so does
anything outside the ``with`` block. Handlers are installed only from the main thread; elsewhere (a
worker thread) nothing changes.

An episode that never ends (an env with no time limit) cannot hold a signal back: the trainer and the
greedy evaluation also look at ``stop.overdue()`` after every env step, which turns true once
:data:`STOP_GRACE_SECONDS` have passed since the signal; the training episode is then cut at that step
(and saved as the last one), an evaluation in progress is dropped. An episode that ends within the grace
(every env with a time limit of a normal length) is finished, so the resumed run is exactly the one that
was not stopped.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}
SIGNAL_NAMES = {signal.SIGINT: "Ctrl-C (SIGINT)", signal.SIGTERM: "SIGTERM"}
STOP_GRACE_SECONDS = 3.0  # after a signal, an episode still running this long is cut (it may never end)


class TrainingInterrupted(KeyboardInterrupt):
    """A run stopped by a signal; ``str()`` is the one line to print, ``exit_code`` the status to exit with."""

    def __init__(self, message: str, exit_code: int = 130):
        super().__init__(message)
        self.exit_code = exit_code
        _LAST[:] = [self]


_LAST: list[TrainingInterrupted] = []


def last_interruption() -> TrainingInterrupted | None:
    """The last ``TrainingInterrupted`` raised in this process, taken (None when there was none). Typer turns
    a KeyboardInterrupt into a bare exit status 130 and drops the exception; the CLI asks here instead."""
    return _LAST.pop() if _LAST else None


class StopRequest:
    def __init__(self) -> None:
        self.requested: int | None = None
        self.at: float | None = None  # time.monotonic() of the signal

    def ask(self, signum: int) -> None:
        self.requested, self.at = signum, time.monotonic()

    def overdue(self, grace: float | None = None) -> bool:
        """A stop was asked for more than ``grace`` (default :data:`STOP_GRACE_SECONDS`) seconds ago."""
        if self.at is None:
            return False
        return time.monotonic() - self.at >= (STOP_GRACE_SECONDS if grace is None else grace)

    def describe(self) -> str:
        return SIGNAL_NAMES.get(self.requested, f"signal {self.requested}") if self.requested else ""

    def exit_code(self) -> int:
        return EXIT_CODES.get(self.requested, 130)


@contextmanager
def stop_signals(enabled: bool = True) -> Iterator[StopRequest]:
    stop = StopRequest()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {sig: signal.getsignal(sig) for sig in EXIT_CODES}

    def ask_to_stop(signum: int, frame: object) -> None:
        if stop.requested is not None:  # a second signal: stop now
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            raise KeyboardInterrupt
        stop.ask(signum)

    for sig in EXIT_CODES:
        signal.signal(sig, ask_to_stop)
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


__all__ = ["STOP_GRACE_SECONDS", "StopRequest", "TrainingInterrupted", "last_interruption", "stop_signals"]
