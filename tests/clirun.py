"""Run the selflearn CLI in this process: exit status, stdout and stderr, with a time limit per call."""

from __future__ import annotations

import io
import signal
from contextlib import redirect_stderr, redirect_stdout

from selflearn.cli import main

CASE_SECONDS = 60  # a call still running after this is a missing check: fail it instead of waiting


class TooLong(Exception):
    pass


def run_cli(argv: list[str], limit_s: int = CASE_SECONDS) -> tuple[int, str, str]:
    """Run ``selflearn argv`` in this process; (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()

    def too_long(*_):
        raise TooLong(f"still running after {limit_s} s: the bad input was not refused up front")

    old = signal.signal(signal.SIGALRM, too_long)
    signal.alarm(limit_s)
    code = 0
    try:
        with redirect_stdout(out), redirect_stderr(err):
            main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return code, out.getvalue(), err.getvalue()
