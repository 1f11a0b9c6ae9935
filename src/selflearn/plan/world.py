"""The executing world of an episode: the protocol a simulator or a real robot implements (docs/planning.md,
"Writing a new domain", ``model.world(s)``; docs/fetching.md, "A world of your own (a real robot)").

A model may have ``world(s)``: the world that executes the episode's chosen actions instead of the
model's own ``step`` (object fetching: MuJoCo, or a world of the user's named ``module:Class``). The
episode runner (:mod:`selflearn.plan.episode`) talks to a world through these members only:

* ``observe(rng) -> o``: what the sensors show now (``obs_dim`` floats: the model's observation layout);
  ``rng`` is the episode's environment stream (a simulator draws its sensor noise from it; a real robot
  ignores it). Called once, before the first action.
* ``execute(a, rng) -> step``: carry out action ``a`` and say what followed, either as the model's
  transition ``(s', o, r, terminal)`` (a simulator that knows the state: MuJoCo), or as a
  :class:`WorldStep` (or a dict with its keys) that holds what the world knows: the observation, and,
  each when known, the reward, whether the episode ended (``done``), whether it succeeded
  (``success``), how it failed (``failure``, a kind the domain names) and the state (``state``).
  ``s'`` may be None in the tuple too (the state is unknown).
* ``state() -> s or None`` (optional): the true state now, when the world knows it.
* ``sets_state`` (optional class attribute, default True): False says the world is *not* set to the
  start state it is given (a real robot: the scene is what stands in front of it). The episode's first
  state is then ``state()``'s when it has one, else unknown.

A world is built by the domain for every episode, from the model and the problem's start state: as
``World(model, s)``, or, when the class has ``reset(model, s)``, as one instance per process
(``World()``, made on the first episode: a robot's connection is opened once) that is reset at the start
of every episode (:func:`open_world`).

What the episode records when the world does not know the state (``EpisodeResult``): the state's rows
are NaN where unknown (a domain may fill what it knows: fetching fills the held object, the status and
the failure kind from the reports), ``success`` is the world's report (False when it said nothing), the
rewards are the world's (a domain may fill a missing one from the reported outcome: fetching does);
the results store holds the same (its ``path`` with NaN entries). A world that says nothing of an
ending runs until the model's horizon.

A named world is resolved by :func:`load_world_class`; every mistake (a module that does not import, a
missing class, a class without a protocol method or a usable constructor) is one :class:`UserError`
line, and a world that returns values of the wrong shape is one
:class:`~selflearn.plan.contract.ContractError` line, naming the world.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.plan.contract import ContractError, call, check_observation, flag, real, shown

#: the methods every world has (``state()`` and ``reset(model, s)`` are optional)
WORLD_METHODS = ("observe", "execute")
WORLD_HELP = "docs/fetching.md, 'A world of your own (a real robot)'"
PROTOCOL = ("a world is a class with observe(rng) and execute(a, rng), built as World(model, s) or "
            "World() with reset(model, s)")

#: one instance per world class that has ``reset`` (made on its first episode in this process)
_INSTANCES: dict[type, Any] = {}


@dataclass(frozen=True)
class WorldStep:
    """What a world knows after executing an action; everything but the observation may be unknown (None).

    ``done``: the episode ended (implied by ``success=True`` or a ``failure``); ``success``: it ended in
    success (None: not known; then the model judges the state, when the state is known); ``failure``:
    how it failed, a kind the domain names (object fetching: 'infeasible', 'fell', 'rash fetch',
    'non-target in goal', or 'other'); ``state``: the true state, NaN where a part is unknown."""

    observation: Any
    reward: float | None = None
    done: bool | None = None
    success: bool | None = None
    failure: str | None = None
    state: Any = None


STEP_KEYS = tuple(f.name for f in fields(WorldStep))


def world_name(world: Any) -> str:
    """How messages name a world: its ``world_ref`` (the ``module:Class`` it was named by) or its class."""
    ref = getattr(world, "world_ref", None)
    if isinstance(ref, str) and ref:
        return ref
    cls = world if isinstance(world, type) else type(world)
    return f"{cls.__module__}:{cls.__qualname__}"


def load_world_class(ref: str, what: str = "--world") -> type:
    """The class named ``module:Class``, checked against the protocol (its methods and how it is built);
    one UserError line for each mistake."""
    module_name, _, attr = str(ref).rpartition(":")
    head = f"{what} {ref}"
    if not module_name or not attr:
        raise UserError(f"{head}: a world of your own is named module:Class (e.g. myrobot:MyRobot)")
    if module_name.startswith("."):
        raise UserError(f"{head}: cannot import module {module_name!r}: a relative module name has no package; "
                        f"give the full module path")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UserError(f"{head}: cannot import module {module_name!r} ({exc}); the module must be importable "
                        f"(installed, or its folder on PYTHONPATH)") from None
    except Exception as exc:  # noqa: BLE001 - the user's module raised while importing: one line still
        text = " ".join(str(exc).split())
        raise UserError(f"{head}: importing module {module_name!r} raised {type(exc).__name__}"
                        + (f": {text}" if text else "")) from None
    if not hasattr(module, attr):
        raise UserError(f"{head}: module {module_name!r} has no {attr!r}; {PROTOCOL}")
    cls = getattr(module, attr)
    problem = world_class_problem(cls)
    if problem:
        raise UserError(f"{head} is not a world: {problem}; {PROTOCOL} ({WORLD_HELP})")
    return cls


def world_class_problem(cls: Any) -> str | None:
    """What keeps ``cls`` from being a world class, in words, or None."""
    if not isinstance(cls, type):
        return f"it is a {type(cls).__name__}, not a class"
    missing = [m for m in WORLD_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        return f"{cls.__name__} has no {' and no '.join(missing)}"
    state = getattr(cls, "state", None)
    if state is not None and not callable(state):
        return f"{cls.__name__}.state is {shown(state)}; state() is optional, but when present it must be a method"
    reset = getattr(cls, "reset", None)
    if reset is not None:
        if not callable(reset):
            return f"{cls.__name__}.reset is {shown(reset)}; reset(model, s) is optional, but then a method"
        if not _binds(cls, ()):
            return f"{cls.__name__} has reset(model, s) but cannot be built as {cls.__name__}() (no arguments)"
        return None
    if not _binds(cls, ("model", "s")):
        return f"{cls.__name__} cannot be built as {cls.__name__}(model, s) and has no reset(model, s)"
    return None


def _binds(cls: type, args: tuple[str, ...]) -> bool:
    try:
        inspect.signature(cls).bind(*args)
    except TypeError:
        return False
    except ValueError:  # no signature to read: trust it
        return True
    return True


def open_world(cls: type, model: Any, s: np.ndarray) -> Any:
    """The world of one episode: ``cls(model, s)``, or this process's one instance of a class with
    ``reset`` (``cls()``, made once), reset to ``(model, s)``."""
    if getattr(cls, "reset", None) is None:
        return cls(model, s)
    world = _INSTANCES.get(cls)
    if world is None:
        world = _INSTANCES[cls] = cls()
    world.reset(model, s)
    return world


def sets_state(world: Any) -> bool:
    """Whether the world was set to the start state it was given (its ``sets_state``, default True)."""
    return bool(getattr(world, "sets_state", True))


def unknown_state(model: Any) -> np.ndarray:
    """A state of which nothing is known: ``state_dim`` NaNs."""
    return np.full(int(model.state_dim), np.nan)


def check_state(model: Any, s: Any, member: str, what: str = "the state") -> np.ndarray:
    """A world's state: ``state_dim`` floats, each finite or NaN (a NaN entry is unknown); ContractError otherwise."""
    shape = (int(model.state_dim),)
    try:
        a = np.asarray(s, dtype=float)
    except (TypeError, ValueError):
        raise ContractError(f"{call(member)} returned {shown(s)} as {what}, which is not an array of numbers; "
                            f"it must be {shape[0]} floats (state_dim), NaN where unknown, or None") from None
    if a.shape != shape:
        raise ContractError(f"{call(member)} returned {what} of shape {a.shape}; it must have shape "
                            f"(state_dim,) = {shape} (NaN where unknown), or be None when the state is unknown")
    if np.isinf(a).any():
        raise ContractError(f"{call(member)} returned {what} with infinity at {int(np.isinf(a).sum())} of {a.size} "
                            f"entries; its entries must be finite numbers (NaN where unknown)")
    return a


def world_state(world: Any, model: Any, member: str = "world.state") -> np.ndarray | None:
    """The world's ``state()`` (checked), or None when it has none or returns None."""
    state = getattr(world, "state", None)
    if state is None:
        return None
    s = state()
    return None if s is None else check_state(model, s, member)


def as_world_step(out: Any, member: str) -> WorldStep:
    """What ``execute`` returned as a :class:`WorldStep`, unchecked: the 4-tuple ``(s', o, r, terminal)``, a
    WorldStep, or a dict with WorldStep's keys; ContractError for anything else."""
    if isinstance(out, WorldStep):
        return out
    if isinstance(out, Mapping):
        odd = sorted(str(k) for k in out if k not in STEP_KEYS)
        if odd or "observation" not in out:
            what = f"the key(s) {', '.join(odd)}" if odd else "no 'observation'"
            raise ContractError(f"{call(member)} returned a dict with {what}; its keys are {', '.join(STEP_KEYS)} "
                                f"(observation required)")
        return WorldStep(**out)
    if isinstance(out, (tuple, list)) and len(out) == 4:
        return WorldStep(observation=out[1], reward=out[2], done=out[3], state=out[0])
    raise ContractError(f"{call(member)} returned {shown(out)}; it must return (s', o, r, terminal) or a "
                        f"selflearn.plan.world.WorldStep (or a dict of its keys: {', '.join(STEP_KEYS)})")


def check_world_step(model: Any, out: Any, member: str = "world.execute", reward_required: bool = True) -> WorldStep:
    """What ``execute`` returned, checked: the observation as ``obs_dim`` floats, the reward a finite number
    (None allowed only when not ``reward_required``: the episode runner requires it, so a domain whose worlds
    may not know it fills it in first, as object fetching does), ``done``, ``success`` (each
    None or a flag), ``failure`` (None or a string), the state (None, or ``state_dim`` floats with NaN where
    unknown); ``done`` is True whenever ``success`` is True or a failure is named."""
    step = as_world_step(out, member)
    o = check_observation(model, step.observation, member)
    if step.reward is None and reward_required:
        raise ContractError(f"{call(member)} returned no reward; a world of this model must report the reward")
    r = None if step.reward is None else real(step.reward, member, "the reward")
    done = False if step.done is None else flag(step.done, member, "the terminal flag")
    success = None if step.success is None else flag(step.success, member, "the success flag")
    failure = step.failure
    if failure is not None and not isinstance(failure, str):
        raise ContractError(f"{call(member)} returned {shown(failure)} as the failure; it must be None or the "
                            f"failure's kind (a string)")
    if success and failure is not None:
        raise ContractError(f"{call(member)} returned success=True and failure={failure!r}; an ending is one or "
                            f"the other")
    s = None if step.state is None else check_state(model, step.state, member, "the next state s'")
    return WorldStep(o, r, done or bool(success) or failure is not None,
                     False if failure is not None else success, failure, s)


__all__ = ["STEP_KEYS", "WORLD_METHODS", "WorldStep", "as_world_step", "check_state", "check_world_step",
           "load_world_class", "open_world", "sets_state", "unknown_state", "world_class_problem", "world_name",
           "world_state"]
