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

try:  # typer >= 0.26 vendors its own click: its exceptions are not click's
    import typer
    from typer._click.exceptions import UsageError as _TyperUsageError

    _USAGE_ERRORS: tuple[type[Exception], ...] = (click.exceptions.UsageError, _TyperUsageError)
    _EXITS: tuple[type[BaseException], ...] = (click.exceptions.Exit, typer.Exit)
    _ABORTS: tuple[type[BaseException], ...] = (click.exceptions.Abort, typer.Abort, KeyboardInterrupt)
except ImportError:  # pragma: no cover - older typer uses click itself
    _USAGE_ERRORS = (click.exceptions.UsageError,)
    _EXITS = (click.exceptions.Exit,)
    _ABORTS = (click.exceptions.Abort, KeyboardInterrupt)

EXIT_USAGE = 2
EXIT_NONFINITE = 3


def fail(message: str, code: int = EXIT_USAGE) -> None:
    print(f"selflearn: error: {message}", file=sys.stderr)
    sys.exit(code)


def main(argv: list[str] | None = None) -> None:
    try:
        result = app(args=argv, prog_name="selflearn", standalone_mode=False)
    except _USAGE_ERRORS as exc:  # unknown option, bad value type, missing argument
        if type(exc).__name__ == "NoArgsIsHelpError" and exc.ctx is not None:  # bare `selflearn`: show the help
            print(exc.ctx.get_help())
            sys.exit(0)
        hint = f" (see 'selflearn {exc.ctx.info_name} --help')" if exc.ctx and exc.ctx.info_name != "selflearn" else ""
        fail(exc.format_message().replace("\n", " ") + hint)
    except _EXITS as exc:
        sys.exit(exc.exit_code)
    except _ABORTS:
        print("selflearn: interrupted; finished work is kept, rerun the same command to resume", file=sys.stderr)
        sys.exit(130)
    except UserError as exc:
        fail(str(exc))
    except NonFiniteError as exc:
        fail(str(exc), EXIT_NONFINITE)
    if isinstance(result, int) and result:
        sys.exit(result)
