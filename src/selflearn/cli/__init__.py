"""Command line: ``selflearn <command>``. Bad input is one line on stderr and exit status 2."""

from __future__ import annotations

import sys

import click

from selflearn.cli.app import app
from selflearn.cli import rl as _rl  # noqa: F401  (train, list, demo)
from selflearn.cli import plan as _plan  # noqa: F401  (plan)
from selflearn.cli import pgp as _pgp  # noqa: F401  (pgp ...)
from selflearn.cli import evaluate as _evaluate  # noqa: F401  (evaluate, report)
from selflearn.errors import NonFiniteError, UserError

EXIT_USAGE = 2
EXIT_NONFINITE = 3


def fail(message: str, code: int = EXIT_USAGE) -> None:
    print(f"selflearn: error: {message}", file=sys.stderr)
    sys.exit(code)


def main(argv: list[str] | None = None) -> None:
    try:
        result = app(args=argv, prog_name="selflearn", standalone_mode=False)
    except click.exceptions.UsageError as exc:  # unknown option, bad value type, missing argument
        hint = f" (see 'selflearn {exc.ctx.info_name} --help')" if exc.ctx and exc.ctx.info_name != "selflearn" else ""
        fail(exc.format_message().replace("\n", " ") + hint)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except (click.exceptions.Abort, KeyboardInterrupt):
        print("selflearn: interrupted; finished work is kept, rerun the same command to resume", file=sys.stderr)
        sys.exit(130)
    except UserError as exc:
        fail(str(exc))
    except NonFiniteError as exc:
        fail(str(exc), EXIT_NONFINITE)
    if isinstance(result, int) and result:
        sys.exit(result)
