"""One error type for every input a user can get wrong.

A ``UserError`` carries one line that says what was wrong and what would be right. The CLI prints it
and exits with status 2; library callers can catch it like any ``ValueError``.
"""

from __future__ import annotations

from collections.abc import Iterable


class UserError(ValueError):
    """Bad input: an unknown name, an impossible combination, a malformed config or checkpoint."""


class NonFiniteError(RuntimeError):
    """A loss, observation or value stopped being finite; the run stops and keeps its last good state."""


def unknown(kind: str, name: object, choices: Iterable[str]) -> UserError:
    """``unknown('method', 'dqm', ['dqn', 'ddqn'])`` -> "unknown method 'dqm'; choose one of: dqn, ddqn"."""
    return UserError(f"unknown {kind} {name!r}; choose one of: {', '.join(sorted(choices))}")


def run_module(main, prog: str) -> None:
    """Run a ``python -m`` entry point as the selflearn command runs its own: bad input (a UserError) is one
    line naming ``prog`` and exit status 2."""
    import sys

    try:
        main()
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        sys.exit(2)
