"""The ``selflearn`` Typer application; command modules add their commands to ``app``."""

import typer

app = typer.Typer(
    name="selflearn",
    help="Agents that learn from their own experience: Q-learning combinations (Part A) and PGP planning (Part B).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
