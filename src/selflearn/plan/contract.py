"""The model protocol, enforced where a domain's values enter an episode (docs/planning.md, "What the
episode runner checks").

A domain is code the planner trusts: POMCPOW calls ``step`` and ``obs_lik`` thousands of times per
executed step, and checking every call would cost planning speed. So a domain's values are checked at
the boundaries of an episode instead, and never inside POMCPOW's simulations:

* once per problem (:func:`check_problem`, :func:`check_model`, :func:`probe_model`): what
  ``sample_problem`` returned (a ``(model, start state)`` pair), the model's attributes (dimensions,
  ``horizon``, ``discount``, ``goal``, the action box, every required method), the start state, and one
  call of each member on the start state (``initial_belief``, ``initial_observation``, ``sample_action``,
  ``step``, ``step_batch``, ``obs_loglik``, ``obs_lik``, ``is_terminal``, ``is_success``, and ``rollout``
  when present; two particles where a batch is asked for), made with a
  probe generator of its own, so the episode's random streams, and so its result, are the same as without it;
* per executed step (:func:`check_transition`, :func:`check_action`, and the particle filter's
  :func:`check_particles` / :func:`check_loglik`): the executed transition (s', o, r, terminal), the
  executed action, the filter's particles and log-likelihoods: a few numpy calls on arrays the episode
  holds anyway.

A value that breaks the protocol (a wrong shape, a NaN or infinity, None where a value belongs) is a
:class:`ContractError`: one line naming the protocol member and what it returned. It is a
:class:`~selflearn.core.errors.UserError`: the command line prints it and exits with status 2, and the
evaluator stores no row for the episode (a contract error is bad input, not a failed episode).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

from selflearn.core.errors import UserError

#: the methods every model has (``selflearn.plan.model.POMDPModel``)
REQUIRED_METHODS = ("initial_belief", "initial_observation", "step", "step_batch", "obs_loglik", "obs_lik",
                    "sample_action", "is_success", "is_terminal")
#: how the protocol writes each member's call, in messages
CALLS = {"sample_problem": "sample_problem(rng)", "initial_belief": "initial_belief(n, rng)",
         "initial_observation": "initial_observation(s, rng)", "step": "step(s, a, rng)",
         "step_batch": "step_batch(S, A, rng)", "obs_loglik": "obs_loglik(o, S, a, S')",
         "obs_lik": "obs_lik(o, s, a, s')", "sample_action": "sample_action(rng)", "is_success": "is_success(s)",
         "is_terminal": "is_terminal(s)", "rollout": "rollout(s, depth, rng)",
         "observation_proposal": "observation_proposal(o, n, rng)", "world.observe": "world.observe(rng)",
         "world.execute": "world.execute(a, rng)"}
GUIDE_ACTION = "the guide's propose_action(node, rng) (the planner's executed action)"
PROBE_PARTICLES = 2  # particles of the probe's step_batch / obs_loglik calls
HELP = "see docs/planning.md, 'Writing a new domain'"


class ContractError(UserError):
    """A domain (or a planner's guide) broke the model protocol: one line naming the member and what it returned."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))  # always one line


def call(member: str) -> str:
    return CALLS.get(member, member)


def shown(value: Any) -> str:
    """A returned value in a message: short, one line (an array by its shape, never its whole repr)."""
    if value is None:
        return "None"
    if isinstance(value, np.ndarray):
        odd = value.dtype.kind not in "fiub"
        return f"an array of shape {value.shape}" + (f" and dtype {value.dtype}" if odd else "")
    if isinstance(value, (bool, np.bool_, numbers.Number)):
        return repr(value.item() if isinstance(value, np.generic) else value)
    if isinstance(value, (list, tuple)):
        return f"a {type(value).__name__} of {len(value)} item(s)"
    text = repr(value)
    return f"a {type(value).__name__}" + (f" {text}" if len(text) <= 40 else "")


def _nonfinite(a: np.ndarray) -> str:
    """What is not finite in ``a``: 'NaN at 3 of 200 entries', 'inf at ...'."""
    nan = int(np.isnan(a).sum())
    inf = int(np.isinf(a).sum())
    parts = [f"NaN at {nan}" if nan else "", f"infinity at {inf}" if inf else ""]
    return f"{' and '.join(p for p in parts if p)} of {a.size} entries"


def _dims(names: tuple[str, ...] | str, shape: tuple[int, ...]) -> str:
    """A shape in the protocol's terms, e.g. ``'(state_dim,) = (2,)'`` (formatted only for a message)."""
    if isinstance(names, str):
        return names
    inner = ", ".join(names) + ("," if len(names) == 1 else "")
    return f"({inner}) = {shape}"


def array(value: Any, shape: tuple[int, ...], member: str, what: str, names: tuple[str, ...] | str,
          allow_neg_inf: bool = False) -> np.ndarray:
    """``value`` as a float array of ``shape`` with finite entries (``allow_neg_inf``: -inf allowed, for
    log-likelihoods); ContractError naming ``member`` otherwise. ``names`` says the shape in the protocol's
    terms, e.g. ``('n', 'state_dim')`` for the message (a few microseconds when the value is right)."""
    if value is None:
        raise ContractError(f"{call(member)} returned None as {what}; it must return {what}: an array of shape "
                            f"{_dims(names, shape)}")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ContractError(f"{call(member)} returned {shown(value)} as {what}, which is not an array of numbers; "
                            f"it must be a float array of shape {_dims(names, shape)}") from None
    if a.shape != shape:
        raise ContractError(f"{call(member)} returned {what} of shape {a.shape}; it must have shape "
                            f"{_dims(names, shape)}")
    if not np.isfinite(a).all():
        if allow_neg_inf and not np.isnan(a).any() and not (a == np.inf).any():
            return a
        allowed = " (-inf allowed: a zero likelihood)" if allow_neg_inf else ""
        raise ContractError(f"{call(member)} returned {what} with {_nonfinite(a)}; its entries must be finite "
                            f"numbers{allowed}")
    return a


def real(value: Any, member: str, what: str, nonnegative: bool = False) -> float:
    """``value`` as a finite float scalar (``nonnegative``: >= 0); ContractError naming ``member`` otherwise."""
    if value is None or isinstance(value, (bool, np.bool_)) or np.ndim(value) != 0:
        raise ContractError(f"{call(member)} returned {shown(value)} as {what}; it must be one finite number")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ContractError(f"{call(member)} returned {shown(value)} as {what}; it must be one finite number") from None
    if not math.isfinite(x) or (nonnegative and x < 0):
        need = "a finite number >= 0" if nonnegative else "a finite number"
        raise ContractError(f"{call(member)} returned {what} {x!r}; it must be {need}")
    return x


def flag(value: Any, member: str, what: str) -> bool:
    """``value`` as a bool (True/False, numpy bools, 0 or 1); ContractError naming ``member`` otherwise."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "biu" and value in (0, 1):
        return bool(value)
    raise ContractError(f"{call(member)} returned {shown(value)} as {what}; it must be True or False")


def _whole(model: Any, name: str, minimum: int = 1) -> int:
    v = getattr(model, name, None)
    if not isinstance(v, (int, np.integer)) or isinstance(v, (bool, np.bool_)) or v < minimum:
        raise ContractError(f"the model's {name} is {shown(v)}; it must be a whole number >= {minimum} ({HELP})")
    return int(v)


def check_problem(out: Any) -> tuple[Any, Any]:
    """What ``sample_problem(rng)`` returned, as the pair (model, start state)."""
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise ContractError(f"sample_problem(rng) returned {shown(out)}; it must return the pair (model, true start "
                            f"state) ({HELP})")
    if out[0] is None:
        raise ContractError("sample_problem(rng) returned None as the model; it must return (model, true start state)")
    if isinstance(out[0], type):
        raise ContractError(f"sample_problem(rng) returned the class {out[0].__qualname__} as the model; it must "
                            f"return a model instance ({out[0].__qualname__}(...)) and the true start state")
    return out[0], out[1]


def check_model(model: Any, s: Any) -> np.ndarray:
    """The model's attributes and the start state (returned as a float array); ContractError otherwise."""
    sdim, adim = _whole(model, "state_dim"), _whole(model, "action_dim")
    _whole(model, "obs_dim")
    _whole(model, "horizon")
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(model, m, None))]
    if missing:
        raise ContractError(f"the model ({type(model).__name__}) has no method {', '.join(missing)}; a model "
                            f"implements {', '.join(REQUIRED_METHODS)} ({HELP})")
    gamma = getattr(model, "discount", None)
    if gamma is None or isinstance(gamma, (bool, np.bool_)) or np.ndim(gamma) != 0 or not _in_unit(gamma):
        raise ContractError(f"the model's discount is {shown(gamma)}; it must be a number in [0, 1]")
    goal = getattr(model, "goal", None)
    try:
        g = np.asarray(goal, dtype=float)
    except (TypeError, ValueError):
        g = None
    if goal is None or g is None or g.ndim != 1 or not np.isfinite(g).all():
        raise ContractError(f"the model's goal is {shown(goal)}; it must be a 1-D array of finite numbers "
                            f"(what the agent knows of its task; may be empty)")
    low = array(getattr(model, "action_low", None), (adim,), "the model's action_low", "its value", ("action_dim",))
    high = array(getattr(model, "action_high", None), (adim,), "the model's action_high", "its value", ("action_dim",))
    if (low > high).any():
        raise ContractError(f"the model's action_low is above its action_high in {int((low > high).sum())} "
                            f"coordinate(s); they must bound a box containing every action")
    return array(s, (sdim,), "sample_problem", "the start state", ("state_dim",))


def _in_unit(v: Any) -> bool:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return False
    return 0.0 <= x <= 1.0


def probe_model(model: Any, s: np.ndarray, rng: np.random.Generator) -> None:
    """Call each generative member once on the start state ``s`` with the probe generator ``rng`` and check
    what it returns (shapes, finiteness, no None); ContractError naming the member otherwise."""
    sdim, adim, odim = int(model.state_dim), int(model.action_dim), int(model.obs_dim)
    n = PROBE_PARTICLES
    check_particles(model.initial_belief(n, rng), n, sdim, "initial_belief")
    check_observation(model, model.initial_observation(s, rng), "initial_observation")
    a = check_action_value(model.sample_action(rng), adim, "sample_action", "the action")
    sp, o, _, _ = check_transition(model, model.step(s, a, rng), "step")
    real(model.obs_lik(o, s, a, sp), "obs_lik", "the likelihood", nonnegative=True)
    S = np.repeat(s[None], n, axis=0)
    out = model.step_batch(S, a, rng)
    if not isinstance(out, (tuple, list)) or len(out) != 4:
        raise ContractError(f"step_batch(S, A, rng) returned {shown(out)}; it must return the four arrays "
                            f"(S', O, R, terminal) for the {n} particles of S")
    SP = check_particles(out[0], n, sdim, "step_batch", "the next states S'")
    array(out[1], (n, odim), "step_batch", "the observations O", ("n", "obs_dim"))
    array(out[2], (n,), "step_batch", "the rewards R", ("n",))
    if out[3] is None or np.shape(out[3]) != (n,):
        raise ContractError(f"step_batch(S, A, rng) returned {shown(out[3])} as the terminal flags; they must be "
                            f"an array of shape (n,) = ({n},)")
    check_loglik(model.obs_loglik(o, S, a, SP), n, "obs_loglik")
    flag(model.is_terminal(s), "is_terminal", "the terminal test")
    flag(model.is_success(s), "is_success", "the goal test")
    rollout = getattr(model, "rollout", None)
    if rollout is not None:
        ro = rollout(s, min(2, int(model.horizon)), rng, False)
        value = getattr(ro, "value", None)
        if value is None:
            raise ContractError(f"rollout(s, depth, rng) returned {shown(ro)}; it must return a "
                                f"selflearn.plan.model.Rollout (value, steps, reached)")
        real(value, "rollout", "the rollout value")


def check_action_value(a: Any, adim: int, member: str, what: str = "the action") -> np.ndarray:
    return array(a, (adim,), member, what, ("action_dim",))


def check_action(model: Any, a: Any) -> np.ndarray:
    """The executed action the planner chose: ``action_dim`` finite numbers (it came from the guide's
    ``propose_action``, or the model's ``sample_action`` for unguided POMCPOW)."""
    return array(a, (model.action_dim,), GUIDE_ACTION, "the action", ("action_dim",))


def check_transition(model: Any, out: Any, member: str) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """``(s', o, r, terminal)`` of ``step`` or ``world.execute``, checked (s' and o as float arrays)."""
    if not isinstance(out, (tuple, list)) or len(out) != 4:
        raise ContractError(f"{call(member)} returned {shown(out)}; it must return the four values "
                            f"(s', o, r, terminal)")
    sp = array(out[0], (model.state_dim,), member, "the next state s'", ("state_dim",))
    o = check_observation(model, out[1], member)
    r = real(out[2], member, "the reward")
    done = flag(out[3], member, "the terminal flag")
    return sp, o, r, done


def check_observation(model: Any, o: Any, member: str) -> np.ndarray:
    return array(o, (model.obs_dim,), member, "the observation", ("obs_dim",))


def check_particles(P: Any, n: int, sdim: int, member: str, what: str = "the particles") -> np.ndarray:
    return array(P, (n, sdim), member, what, ("n", "state_dim"))


def check_loglik(L: Any, n: int, member: str = "obs_loglik") -> np.ndarray:
    return array(L, (n,), member, "the log-likelihoods", ("n",), allow_neg_inf=True)


def is_guide(obj: Any) -> bool:
    """Whether ``obj`` has the guide interface: ``propose_action(node, rng)`` and ``value(node, state, rng)``."""
    return obj is not None and callable(getattr(obj, "propose_action", None)) and callable(getattr(obj, "value", None))


def check_guide(guide: Any, planner: str) -> Any:
    """What a planner factory returned: a guide, else ContractError (never unguided POMCPOW under its name)."""
    if isinstance(guide, type):
        raise ContractError(f"planner {planner!r}: its factory(domain, params, model_dir) returned the class "
                            f"{guide.__qualname__}, not a guide; return an instance ({guide.__qualname__}(...))")
    if is_guide(guide):
        begin = getattr(guide, "begin_step", None)
        if begin is None or callable(begin):
            return guide
        raise ContractError(f"planner {planner!r}: its factory returned a guide whose begin_step is {shown(begin)}; "
                            f"begin_step(tree) is optional, but when present it must be callable")
    missing = [m for m in ("propose_action", "value") if not callable(getattr(guide, m, None))]
    what = "None" if guide is None else f"{shown(guide)} without {' and '.join(missing)}"
    raise ContractError(f"planner {planner!r}: its factory(domain, params, model_dir) returned {what}; it must "
                        f"return a guide, an object with propose_action(node, rng) and value(node, state, rng) "
                        f"(for unguided POMCPOW use --planner pomcpow)")


__all__ = ["ContractError", "check_action", "check_guide", "check_loglik", "check_model", "check_observation",
           "check_particles", "check_problem", "check_transition", "is_guide", "probe_model"]
