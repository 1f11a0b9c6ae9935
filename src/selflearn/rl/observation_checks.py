"""Is this one observation of that space? ``observation_checker(space)`` gives ``check(obs, where)``, which
returns None for a valid observation and raises one UserError naming what is wrong and what would be
right otherwise: the wrong type, shape, a non-finite value, a value outside a Box's bounds, a non-integer
or out-of-range Discrete/MultiDiscrete entry, a MultiBinary entry other than 0/1, a goal dict's missing or
unknown keys. A few array comparisons per call (``Agent.predict`` runs it on every observation, ONNX
export's ``onnx_inputs`` on every row). numpy only: gymnasium is imported when a checker is built.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from selflearn.core.errors import UserError

_F32_MAX = float(np.finfo(np.float32).max)
_UNSIGNED = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}  # by item size
_GOAL_INPUT = ("observation", "desired_goal")  # what a goal-conditioned (HER) policy reads of the goal dict


# ``predict`` runs once per env step, so each check is a few whole-array comparisons on the success path;
# the details of a refusal (which element, which value) are worked out only when it fails.


def shown(x: Any) -> str:
    """``x`` in a few words for a message: its type and a short repr (or an array's shape and dtype)."""
    if isinstance(x, np.ndarray):
        return f"an array of shape {x.shape} and dtype {x.dtype}"
    text = repr(x)
    return f"{type(x).__name__} {text if len(text) <= 40 else text[:40] + '...'}"


def _index(a: np.ndarray, flat: int) -> str:
    idx = np.unravel_index(flat, a.shape)
    return str(int(idx[0])) if len(idx) == 1 else str(tuple(int(i) for i in idx))


def _numeric(x: Any, where: str, expects: str, kinds: str) -> np.ndarray:
    """``x`` as an array of one of the dtype ``kinds`` (numpy kind letters), or a UserError."""
    if isinstance(x, np.ndarray):
        a = x
    elif x is None or isinstance(x, (str, bytes, Mapping)):
        a = None
    else:
        try:
            a = np.asarray(x)
        except (ValueError, TypeError):  # a ragged list, say
            a = None
    if a is None or a.dtype.kind not in kinds:
        kind = "integers" if kinds == "iu" else "numbers"
        hint = "; a goal dict goes to an agent trained with memory='her'" if isinstance(x, Mapping) else ""
        raise UserError(f"{where} must be an array of {kind} of shape {expects}, got {shown(x)}{hint}")
    return a


def _check_shape(a: np.ndarray, shape: tuple[int, ...], where: str, expects: str) -> None:
    if a.shape == shape:
        return
    hint = ""
    if a.ndim == len(shape) + 1 and a.shape[1:] == shape:
        hint = f"; that is a batch of {a.shape[0]}, not one observation (pass them one at a time)"
    elif a.size == int(np.prod(shape)):
        hint = f"; reshape it to {shape}"
    elif a.ndim == 0:
        hint = f"; pass the whole observation, an array of shape {shape}"
    raise UserError(f"{where} has shape {a.shape}, the agent expects {expects}{hint}")


def _box_checker(space: Any) -> Callable[[Any, str], None]:
    shape, expects = tuple(space.shape), f"{tuple(space.shape)} ({space})"
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    # A finite bound is enforced, with one float32 step of slack so that a value computed in float64 that
    # rounds onto the bound passes; an infinite (unbounded) side admits any finite value the float32
    # network input can hold, so NaN, +-inf and overflowing values are refused everywhere.
    f32_low = np.asarray(space.low, np.float64).astype(np.float32)
    f32_high = np.asarray(space.high, np.float64).astype(np.float32)
    lo = np.where(np.isfinite(low), np.nextafter(f32_low, np.float32(-np.inf)).astype(np.float64), -_F32_MAX)
    hi = np.where(np.isfinite(high), np.nextafter(f32_high, np.float32(np.inf)).astype(np.float64), _F32_MAX)

    def check(x: Any, where: str) -> None:
        a = _numeric(x, where, expects, "biuf")
        if a.shape != shape:
            _check_shape(a, shape, where, expects)
        if not ((a >= lo) & (a <= hi)).all():
            bad = ~((a >= lo) & (a <= hi))
            i = int(np.flatnonzero(bad)[0])
            value, at = a.reshape(-1)[i], _index(a, i)
            if not np.isfinite(value):
                raise UserError(f"{where}[{at}] is {value}; the agent expects finite numbers ({space})")
            b_low, b_high = low.reshape(-1)[i], high.reshape(-1)[i]
            bounds = f"[{b_low:g}, {b_high:g}]" if np.isfinite(b_low) or np.isfinite(b_high) else "float32 range"
            raise UserError(f"{where}[{at}] = {value:g} is outside the agent's observation space: it must lie in "
                            f"{bounds} ({space})")
    return check


def _multibinary_checker(space: Any) -> Callable[[Any, str], None]:
    shape, expects = tuple(space.shape), f"{tuple(space.shape)} ({space})"

    def check(x: Any, where: str) -> None:
        a = _numeric(x, where, expects, "biuf")
        if a.shape != shape:
            _check_shape(a, shape, where, expects)
        kind = a.dtype.kind
        if kind == "b":
            return
        if kind in "iu" and a.dtype.isnative:  # seen unsigned, a negative integer is huge: one comparison
            ok = (a.view(_UNSIGNED[a.dtype.itemsize]) <= 1).all()
        else:
            ok = ((a == 0) | (a == 1)).all()  # NaN fails both
        if not ok:
            i = int(np.flatnonzero(~((a == 0) | (a == 1)))[0])
            raise UserError(f"{where}[{_index(a, i)}] is {a.reshape(-1)[i]}; the agent expects bits, 0 or 1 "
                            f"({space})")
    return check


def _multidiscrete_checker(space: Any) -> Callable[[Any, str], None]:
    shape, expects = tuple(space.shape), f"{tuple(space.shape)} ({space})"
    start = np.asarray(getattr(space, "start", np.zeros_like(space.nvec)), np.int64)
    end = start + np.asarray(space.nvec, np.int64)  # exclusive

    def check(x: Any, where: str) -> None:
        a = _numeric(x, where, expects, "iu")
        if a.shape != shape:
            _check_shape(a, shape, where, expects)
        if not ((a >= start) & (a < end)).all():
            i = int(np.flatnonzero(~((a >= start) & (a < end)))[0])
            raise UserError(f"{where}[{_index(a, i)}] is {a.reshape(-1)[i]}; it must be in "
                            f"{start.reshape(-1)[i]}..{end.reshape(-1)[i] - 1} ({space})")
    return check


def _discrete_checker(space: Any) -> Callable[[Any, str], None]:
    start, n = int(space.start), int(space.n)
    end = start + n  # exclusive

    def check(x: Any, where: str) -> None:
        if isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_)):
            v = int(x)
        elif isinstance(x, np.ndarray) and x.shape == () and x.dtype.kind in "iu":
            v = int(x)
        else:
            raise UserError(f"{where} must be one integer in {start}..{end - 1} ({space}), got {shown(x)}")
        if not start <= v < end:
            raise UserError(f"{where} {v} is outside the agent's observation space: it must be in {start}..{end - 1} "
                            f"({space})")
    return check


def _dict_checker(space: Any) -> Callable[[Any, str], None]:
    subs = {key: observation_checker(sub) for key, sub in space.spaces.items()}
    # A goal-conditioned policy reads only observation and desired_goal: those two are checked;
    # achieved_goal may be left out and is not checked (it cannot change the action). Any other dict space
    # needs all its keys. A key the space does not have is refused (a misspelt one, say).
    goal = all(k in subs for k in _GOAL_INPUT) and "achieved_goal" in subs
    required = _GOAL_INPUT if goal else tuple(subs)
    checks = tuple((key, subs[key], f"{{}}[{key!r}]") for key in required)
    need = " and ".join(repr(k) for k in required)

    def check(x: Any, where: str) -> None:
        if not isinstance(x, (dict, Mapping)):
            kind = "this agent is goal-conditioned: " if goal else ""
            raise UserError(f"{where} must be a dict with keys {need} ({kind}the observations its env's reset/step "
                            f"return), got {shown(x)}")
        if len(x) != len(subs) or not all(k in subs for k in x):  # fast: the env's own dict has every key
            missing = [k for k in required if k not in x]
            unknown = [k for k in x if k not in subs]
            if missing or unknown:
                wrong = f"lacks {', '.join(map(repr, missing))}" if missing else f"has unknown key {unknown[0]!r}"
                raise UserError(f"{where} {wrong}; the agent expects a dict with keys {need}"
                                f"{' (achieved_goal may be left out)' if goal else ''}")
        for key, sub, at in checks:
            sub(x[key], at.format(where))
    return check


def observation_checker(space: Any) -> Callable[[Any, str], None]:
    """``check(obs, where)``: None for one observation of ``space``, else a UserError naming what is wrong."""
    from gymnasium import spaces

    if isinstance(space, spaces.Box):
        return _box_checker(space)
    if isinstance(space, spaces.MultiBinary):
        return _multibinary_checker(space)
    if isinstance(space, spaces.MultiDiscrete):
        return _multidiscrete_checker(space)
    if isinstance(space, spaces.Discrete):
        return _discrete_checker(space)
    if isinstance(space, spaces.Dict):
        return _dict_checker(space)

    def check(x: Any, where: str) -> None:  # other spaces: gymnasium's own (slower) test
        try:
            ok = bool(space.contains(x))
        except Exception:  # noqa: BLE001 - a malformed value may make contains itself fail
            ok = False
        if not ok:
            raise UserError(f"{where} is not in the agent's observation space {space}; got {shown(x)}")
    return check


__all__ = ["observation_checker", "shown"]
