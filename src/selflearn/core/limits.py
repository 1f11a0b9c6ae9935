"""Checks of values that every command shares: seeds, finite numbers in a range, and memory that must fit.

* :func:`check_seed`: a seed (and the ``count - 1`` seeds after it, for commands that run paired seeds
  ``seed .. seed + count - 1``) must lie in ``0 .. 2**32 - 1``, the range every generator in the
  project accepts (numpy, torch, Gymnasium, Python's ``random``).
* :func:`check_whole`: a whole number (not a bool, a float or a string) at least some minimum.
* :func:`check_number`: a float that must be finite and inside an interval, e.g. ``0 < lr``,
  ``0 <= gamma <= 1``; NaN and infinities are refused by name.
* :func:`check_memory`: an estimate of the bytes a run will allocate, compared with the memory this
  machine has available (``MemAvailable``, and a cgroup limit when there is one) before anything is
  allocated; a run that cannot fit is one line naming what to make smaller.
* :func:`check_budget`: a budget of work (env steps, episodes) that must be a whole number from 1 to
  :data:`MAX_ENV_STEPS` (10**12: about 12 days at a million env steps a second, far beyond any run here),
  so that ``--steps 100000000000000000000`` is refused before any work instead of running for ever or
  planning with float rounding; :func:`parse_budget` reads such a number from the command line (``20000``,
  ``20_000``, ``2e4``), refusing a fraction, NaN, an infinity and anything beyond the limit.

Each refusal is one :class:`~selflearn.core.errors.UserError` saying what is wrong and what would be right.
"""

from __future__ import annotations

import math
import os

import numpy as np
from pathlib import Path

from selflearn.core.errors import UserError

MAX_SEED = 2**32 - 1
MEMORY_SHARE = 0.8  # a run may plan to use at most this share of the available memory
MAX_ENV_STEPS = 10**12  # a budget of env steps (or episodes, each at least one step) beyond any machine
STEPS_PER_SECOND = 1e6  # a generous speed, to say how long the limit would take


def check_seed(seed: object, what: str = "--seed", count: int = 1) -> int:
    """``seed`` as an int in ``0 .. MAX_SEED`` (with ``seed + count - 1`` too); UserError otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise UserError(f"{what} must be a whole number in 0..{MAX_SEED}, got {seed!r}")
    last = seed + max(int(count), 1) - 1
    if seed < 0 or last > MAX_SEED:
        span = f" (and with {count} paired seeds, {seed}..{last})" if count > 1 and seed >= 0 else ""
        fix = "seeds are not negative" if seed < 0 else "choose a smaller seed"
        raise UserError(f"{what} must be in 0..{MAX_SEED}, got {seed}{span}; {fix}")
    return seed


def check_whole(value: object, what: str, minimum: int = 1, hint: str = "") -> int:
    """``value`` as an int >= ``minimum`` (Python or numpy integers; bools, floats and strings refused);
    UserError naming ``what`` otherwise (``hint``: what the value means, added to the message)."""
    whole = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if not whole or value < minimum:  # type: ignore[operator]
        raise UserError(f"{what} must be a whole number >= {minimum}{hint}, got {value!r}")
    return int(value)  # type: ignore[arg-type]


def check_number(value: object, what: str, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as a finite float inside the interval (``low_open``: ``low`` itself excluded)."""
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UserError(f"{what} must be a number, got {value!r}") from None
    interval = _interval(low, high, low_open, high_open)
    if not math.isfinite(x):
        raise UserError(f"{what} must be a finite number{interval}, got {value!r}")
    below = low is not None and (x <= low if low_open else x < low)
    above = high is not None and (x >= high if high_open else x > high)
    if below or above:
        raise UserError(f"{what} must be{interval}, got {value!r}")
    return x


def limit_text(limit: int = MAX_ENV_STEPS, unit: str = "env steps") -> str:
    """``at most 10**12 = 1000000000000 env steps (about 12 days at a million env steps a second)``."""
    days = limit / STEPS_PER_SECOND / 86400
    power = f"10**{round(math.log10(limit))} = " if limit >= 1000 and 10 ** round(math.log10(limit)) == limit else ""
    each = "" if unit == "env steps" else ", each at least one env step"
    return f"at most {power}{limit} {unit}{each} (about {days:.0f} days at a million env steps a second)"


def _beyond(what: str, shown: object, limit: int, unit: str) -> UserError:
    return UserError(f"{what} {shown} is more than any machine can run: a run may take {limit_text(limit, unit)}; "
                     f"give a smaller number")


def check_budget(value: object, what: str, unit: str = "env steps", limit: int = MAX_ENV_STEPS,
                 minimum: int = 1, shown: str | None = None) -> int:
    """``value`` as an int in ``minimum .. limit`` (Python or numpy integers; bools, floats and strings
    refused); one UserError naming ``what``, the limit and why otherwise (``shown``: the value as the user
    wrote it). Used for every budget of work: ``train --steps/--episodes/--eval-episodes``, ``auto
    --budget``, ``RunConfig`` and the greedy tests."""
    whole = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if not whole:
        raise UserError(f"{what} must be a whole number of {unit} from {minimum} to {limit}, got {value!r}")
    if value < minimum:  # type: ignore[operator]
        raise UserError(f"{what} must be a whole number of {unit} >= {minimum}, got {shown or value}")
    if value > limit:  # type: ignore[operator]
        raise _beyond(what, shown or value, limit, unit)
    return int(value)  # type: ignore[arg-type]


_EXACT = 2**53  # floats are whole numbers exactly up to here


def parse_budget(text: object, what: str, unit: str = "env steps", limit: int = MAX_ENV_STEPS,
                 minimum: int = 1) -> int:
    """A budget written on the command line (``20000``, ``20_000``, ``2e4``) as an int checked by
    :func:`check_budget`. A fraction (``1.5``), NaN, an infinity or text is refused by name, and so is a
    float notation too large to be exact (``1e20`` is beyond the limit anyway): nothing is rounded."""
    if isinstance(text, (int, np.integer)) and not isinstance(text, (bool, np.bool_)):
        return check_budget(text, what, unit, limit, minimum)
    raw = str(text).strip()
    digits = raw.replace("_", "")
    if digits.lstrip("+-").isdigit():
        return check_budget(int(digits), what, unit, limit, minimum, shown=raw)
    try:
        x = float(digits)
    except ValueError:
        raise UserError(f"{what} must be a whole number of {unit} such as 20000 or 2e4, got {raw!r}") from None
    if math.isinf(x) and "inf" not in digits.lower():  # 1e400: a finite number too large for a float
        raise _beyond(what, raw, limit, unit)
    if not math.isfinite(x):
        raise UserError(f"{what} must be a finite whole number of {unit} (at most {limit}), got {raw!r}")
    if x != math.floor(x):
        raise UserError(f"{what} must be a whole number of {unit}, got {raw!r}, which has a fraction")
    if abs(x) > _EXACT:
        raise _beyond(what, raw, limit, unit)
    return check_budget(int(x), what, unit, limit, minimum, shown=raw)


def _interval(low: float | None, high: float | None, low_open: bool, high_open: bool) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>' if low_open else '>='} {low:g}"
    if low is None:
        return f" {'<' if high_open else '<='} {high:g}"
    return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def available_memory_bytes() -> int | None:
    """The memory this process may still allocate: MemAvailable, capped by a cgroup limit; None if unknown."""
    candidates = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                candidates.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            if limit != "max" and int(limit) < 2**60:
                candidates.append(int(limit) - int(Path(usage_file).read_text().strip()))
        except (OSError, ValueError):
            continue
    if not candidates and hasattr(os, "sysconf"):
        try:
            candidates.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError):
            pass
    return max(min(candidates), 0) if candidates else None


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover


def check_memory(need_bytes: float, what: str, fix: str, available: int | None = None) -> None:
    """Refuse a plan to allocate ``need_bytes`` that will not fit; ``what`` names it, ``fix`` says what to reduce."""
    available = available_memory_bytes() if available is None else available
    if available is None:
        return
    if need_bytes > MEMORY_SHARE * available:
        raise UserError(f"{what} needs about {format_bytes(need_bytes)} of memory but this machine has "
                        f"{format_bytes(available)} available; {fix}")


__all__ = ["MAX_ENV_STEPS", "MAX_SEED", "available_memory_bytes", "check_budget", "check_memory", "check_number",
           "check_seed", "check_whole", "format_bytes", "limit_text", "parse_budget"]
