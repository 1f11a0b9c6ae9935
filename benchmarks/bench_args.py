"""Argument types shared by the benchmark scripts: a malformed value is one argparse line (usage and
``error: argument --x: ...``, exit 2), never a Python traceback from deep inside a run."""

from __future__ import annotations

import argparse


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def _int_list(text: str, example: str) -> list[int]:
    """'1,4,8' -> [1, 4, 8], or the argparse error for a part that is not a whole number."""
    try:
        return [int(p) for p in (p.strip() for p in text.split(",")) if p]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of whole numbers, e.g. {example}") from None


def positive_int_list(text: str) -> list[int]:
    """'1,4,8' -> [1, 4, 8]: whole numbers >= 1, at least one."""
    values = _int_list(text, "1,4,8")
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give one or more whole numbers >= 1, e.g. 1,4,8")
    return values


def seed_list(text: str) -> list[int]:
    """'0,1,2' -> [0, 1, 2]: non-negative whole numbers, at least one, none repeated."""
    seeds = _int_list(text, "0,1,2")
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: give one or more distinct seeds >= 0, e.g. 0,1,2")
    return seeds


def planning_domain(text: str) -> str:
    """A registered planning domain (light-dark, the fetching domains, any plugin)."""
    from selflearn.core.errors import UserError
    from selflearn.plan import DOMAINS

    DOMAINS.discover("selflearn.envs")
    try:
        DOMAINS.get(text)
    except UserError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def run(main) -> None:
    """Run a benchmark's ``main``: a library UserError (a missing or corrupt data file, a setting the
    library refuses) is one line on stderr and exit 2, as the CLI gives it; Ctrl-C is one line and exit 130
    (a benchmark prints its figures as it goes; a store it writes keeps what finished, as the CLI's do)."""
    import sys
    from pathlib import Path

    from selflearn.core.errors import UserError

    try:
        main()
    except UserError as exc:
        print(f"{Path(sys.argv[0]).name}: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print(f"{Path(sys.argv[0]).name}: interrupted; the figures printed above are complete", file=sys.stderr)
        sys.exit(130)
