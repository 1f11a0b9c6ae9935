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
