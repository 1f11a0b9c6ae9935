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


__all__ = ["MAX_SEED", "available_memory_bytes", "check_memory", "check_number", "check_seed", "check_whole",
           "format_bytes"]
