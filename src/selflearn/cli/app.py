"""The ``selflearn`` Typer application; command modules add their commands to ``app``."""

import math
import time

import typer

app = typer.Typer(
    name="selflearn",
    help="Agents that learn from their own experience: Q-learning combinations (Part A) and PGP planning (Part B).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def deadline_from_hours(max_hours: float | None) -> float | None:
    """``--max-hours H`` as the ``time.time()`` instant H hours from now (None without it); H must be a
    positive finite number."""
    from selflearn.core.errors import UserError

    if max_hours is None:
        return None
    if not (math.isfinite(max_hours) and max_hours > 0):
        raise UserError(f"--max-hours must be a positive number of hours (for example 1.5), got {max_hours}")
    return time.time() + max_hours * 3600
