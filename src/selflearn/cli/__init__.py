"""Command line: ``selflearn <command>``. Bad input is one line on stderr and exit status 2."""

from __future__ import annotations

import signal
import sys
import threading

import typer

from selflearn.cli.app import app
from selflearn.cli import rl as _rl  # noqa: F401  (train, list, demo)
from selflearn.cli import plan as _plan  # noqa: F401  (plan)
from selflearn.cli import pgp as _pgp  # noqa: F401  (pgp ...)
from selflearn.cli import evaluate as _evaluate  # noqa: F401  (evaluate, report)
from selflearn.cli import agent as _agent  # noqa: F401  (play, export)
from selflearn.cli import auto as _auto  # noqa: F401  (auto)
from selflearn.cli import fetch as _fetch  # noqa: F401  (fetch check)
from selflearn.core.errors import NonFiniteError, UserError


def _click_exceptions() -> tuple[tuple[type[BaseException], ...], ...]:
    """(usage errors, exits, aborts) of the click that typer runs on: typer >= 0.26 vendors its own copy
    (``typer._click``, and click itself may not be installed at all); older typer uses click."""
    usage: list[type[BaseException]] = []
    exits: list[type[BaseException]] = [typer.Exit]
    aborts: list[type[BaseException]] = [typer.Abort, KeyboardInterrupt]
    for module in ("typer._click.exceptions", "click.exceptions"):
        try:
            exceptions = __import__(module, fromlist=["UsageError"])
        except ImportError:
            continue
        usage.append(exceptions.UsageError)
        exits.extend(e for e in (getattr(exceptions, "Exit", None),) if e is not None)
        aborts.extend(e for e in (getattr(exceptions, "Abort", None),) if e is not None)
    return tuple(usage), tuple(exits), tuple(aborts)


_USAGE_ERRORS, _EXITS, _ABORTS = _click_exceptions()


def _one_line_summaries(group: typer.Typer) -> None:
    """Each command's line in its group's ``--help`` list: the first paragraph of its docstring with the
    source's line breaks joined (typer's command panel keeps them, so a wrapped docstring showed as
    ragged lines), unless the command sets ``short_help`` itself."""
    import inspect

    for command in group.registered_commands:
        if command.short_help is None and command.callback is not None:
            first = (inspect.getdoc(command.callback) or "").split("\n\n")[0]
            command.short_help = " ".join(first.split()) or None
    for sub in group.registered_groups:
        _one_line_summaries(sub.typer_instance)


_one_line_summaries(app)

EXIT_USAGE = 2
EXIT_NONFINITE = 3


def fail(message: str, code: int = EXIT_USAGE) -> None:
    print(f"selflearn: error: {message}", file=sys.stderr)
    sys.exit(code)


INTERRUPTED = ("selflearn: interrupted; finished work is kept (checkpoints, stored cells and episodes); "
               "rerun the same command to resume")


_terminated: list[int] = []  # SIGTERM received by a command that has no handler of its own


def _terminate(signum: int, _frame: object) -> None:
    """SIGTERM (``kill PID``, a batch scheduler's stop) ends a command as Ctrl-C does: at once, keeping
    what had finished (the grid's stored cells, the pipeline's stages), with one line and status 143. A
    command that handles SIGTERM itself (``train --save`` saves its last finished episode) installs its own
    handler for its run. A second SIGTERM while the first is being handled ends the process at once."""
    _terminated.append(signum)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    raise KeyboardInterrupt


def _interrupted(exit_code: int = 130) -> None:
    """Ctrl-C or SIGTERM: one line saying what was kept. A training run that saved its last finished episode
    raised ``TrainingInterrupted`` with its own line and status (typer reports any KeyboardInterrupt as a
    bare exit status 130, so the run's exception is looked up, not caught)."""
    from selflearn.rl.interrupt import last_interruption

    stopped = last_interruption()
    if stopped is not None:
        print(f"selflearn: {stopped}", file=sys.stderr)
        sys.exit(stopped.exit_code)
    print(INTERRUPTED, file=sys.stderr)
    sys.exit(143 if _terminated else exit_code)


def main(argv: list[str] | None = None) -> None:
    _terminated.clear()
    # only the main thread may set handlers; a SIGTERM someone chose to ignore stays ignored
    handle = (threading.current_thread() is threading.main_thread()
              and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)
    if handle:
        signal.signal(signal.SIGTERM, _terminate)
    try:
        _run(argv)
    finally:
        if handle:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _path_flags(argv: list[str]) -> set[str]:
    """The flags of the command ``argv`` names (``pgp run``, ``train``, ...) that take a file or folder."""
    import inspect

    group, commands = app, []
    for token in argv:
        sub = {g.name: g.typer_instance for g in group.registered_groups}
        if token in sub:
            group = sub[token]
            continue
        commands = [c for c in group.registered_commands if (c.name or c.callback.__name__.replace("_", "-")) == token]
        break
    flags = set()
    for command in commands:
        for name, param in inspect.signature(command.callback).parameters.items():
            if "Path" in str(param.annotation):
                flags.update(getattr(param.default, "param_decls", None) or (f"--{name.replace('_', '-')}",))
    return flags


def _empty_path(argv: list[str]) -> str | None:
    """The first path flag of ``argv`` given an empty value (``--save ""``, ``--out=``): ``Path("")`` is the
    current folder, which nobody means by it."""
    flags = _path_flags(argv)
    for i, token in enumerate(argv):
        flag, eq, value = token.partition("=")
        if flag in flags and (value == "" if eq else i + 1 < len(argv) and argv[i + 1] == ""):
            return flag
    return None


def _run(argv: list[str] | None) -> None:
    empty = _empty_path(sys.argv[1:] if argv is None else list(argv))
    if empty:
        fail(f"{empty} was given an empty path; give a file or folder name (. for the current folder)")
    try:
        result = app(args=argv, prog_name="selflearn", standalone_mode=False)
    except _USAGE_ERRORS as exc:  # unknown option, bad value type, missing argument
        if type(exc).__name__ == "NoArgsIsHelpError" and exc.ctx is not None:  # bare `selflearn`: show the help
            print(exc.ctx.get_help())
            sys.exit(0)
        # the whole command path (``selflearn pgp train``), so that the hint names a help that exists
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx and exc.ctx.parent is not None else ""
        fail(exc.format_message().replace("\n", " ") + hint)
    except _EXITS as exc:
        sys.exit(exc.exit_code)
    except _ABORTS:
        _interrupted()
    except UserError as exc:
        fail(str(exc))
    except NonFiniteError as exc:
        fail(str(exc), EXIT_NONFINITE)
    if result == 130:  # typer's answer to a KeyboardInterrupt (no command returns 130 itself)
        _interrupted()
    if isinstance(result, int) and result:
        sys.exit(result)
