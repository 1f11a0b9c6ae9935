"""POMCPOW (Sunberg and Kochenderfer, ICAPS 2018) with pluggable guidance (docs/planning.md).

One simulation, in POMCPOW.jl's order (``simulate(h, s, d)``)::

    if d == 0 or s is terminal: return 0
    if |C(h)| <= k_a N(h)^alpha_a:  C(h) += guide.propose_action(h)          # action widening
    a  = argmax_{ha in C(h)} Q(ha) + c sqrt(log N(h) / N(ha))                  # UCB, unvisited first
    s', o, r = G(s, a)
    if |C(ha)| <= k_o N(ha)^alpha_o:                                           # observation widening
        new node hao with label o; B(hao) = {(s', r)} with weight Z(o | s, a, s')
        R = r + gamma * guide.value(hao, s')                                   # rollout or learned V
    else:
        hao = an existing child, picked in proportion to how often it was generated
        B(hao) += (s', r) with weight Z(o_hao | s, a, s')
        s', r ~ B(hao) by weight
        R = r + gamma * simulate(hao, s', d - 1)
    N(h) += 1;  N(ha) += 1;  Q(ha) += (R - Q(ha)) / N(ha)
    return R

Each simulation starts from s ~ b (the particle belief of the executed steps; the tree keeps b as
``tree.belief`` for guides). The executed action is the root's highest Q among the children that did not
fail at once in every simulation (``best_action``). Light-dark defaults are the reference's: c = 10,
k_a = alpha_a = 0.5, k_o = 2, alpha_o = 0.5, depth = the steps left in the 30-step episode, 100 simulations per step.

Recording (``record=True``): every simulation's history (executed prefix + tree path + rollout, each
step's reward, and whether it reached the goal) comes back in ``PlanResult.simulations`` as a
:class:`~selflearn.plan.history.HistoryBatch`, the padded arrays that learning reads.
"""

from __future__ import annotations

import math
import numbers
import sys
import time
from bisect import bisect_right
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.plan.budget import check_sims
from selflearn.plan.contract import ContractError
from selflearn.plan.guide import RandomGuide
from selflearn.plan.history import HistoryBatch, pack
from selflearn.plan.model import ExecutedHistory, Rollout

#: root states are drawn from the belief this many at a time (one numpy call per chunk, not per simulation)
BELIEF_DRAW_CHUNK = 64
#: the simulation count when only ``time_budget`` stops the search ("no limit")
UNLIMITED_SIMS = sys.maxsize


@dataclass(frozen=True)
class POMCPOWParams:
    """Solver parameters. Defaults: light-dark settings of the PGP reference (docs/planning.md).

    ``max_depth`` None = the steps left in the episode (horizon - t). ``sims`` simulations per executed
    step; ``time_budget`` (seconds per step), when set, stops the search earlier (``sims`` None = until
    the time is up). ``first_step_hint`` is the (ref) first-step action hint of the default guide.
    ``terminal_outcomes``: a generated terminal transition backs up its own reward R = r instead of going
    on through an existing observation child (whose draw s', r ~ B(hao), weighted by that child's
    observation, repeats the outcomes of the few children made while the widening allowed it); off by
    default (POMCPOW.jl's rule), on in the fetch domains' defaults (docs/fetching.md).
    The discount gamma is the model's (``model.discount``; light-dark: 1), as in POMDPs.jl, so that the
    tree backups and the model's rollouts always agree.
    ``belief_check``: the executed action is chosen by each root child's value with its immediate
    failure share taken over the whole root belief instead of over the few simulations that visited it
    (``checked_values``; needs ``terminal_outcomes``); off by default (POMCPOW.jl's rule), on in the
    fetch domains' defaults (docs/fetching.md).
    POMCPOW.jl's defaults, for reference: 1000 queries, c = 1, k = 10, alpha = 0.5.
    """

    c: float = 10.0
    k_a: float = 0.5
    alpha_a: float = 0.5
    k_o: float = 2.0
    alpha_o: float = 0.5
    max_depth: int | None = None
    sims: int | None = 100
    time_budget: float | None = None
    first_step_hint: bool = False
    terminal_outcomes: bool = False
    belief_check: bool = False

    def __post_init__(self) -> None:
        if self.sims is None and self.time_budget is None:
            raise UserError("POMCPOW needs sims or time_budget; give e.g. sims=100")
        if self.sims is not None:
            _check_whole("sims", self.sims, "a positive whole number of simulations per step, e.g. sims=100 "
                                            "(None with a time_budget: until the time is up)")
            check_sims(self.sims, "POMCPOW parameter sims (--sims)")   # at most MAX_SIMS per step
        if self.max_depth is not None:
            _check_whole("max_depth", self.max_depth, "a whole number of steps >= 1, or None for the steps left "
                                                      "in the episode")
        if self.time_budget is not None:
            what = "a finite number of seconds > 0 (leave it out for no time limit)"
            if not _is_real(self.time_budget) or not (math.isfinite(self.time_budget) and self.time_budget > 0):
                raise UserError(f"POMCPOW parameter time_budget must be {what}, got {_shown(self.time_budget)}")
        for name in ("c", "k_a", "alpha_a", "k_o", "alpha_o"):
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v) or v < 0:
                raise UserError(f"POMCPOW parameter {name} must be a finite number >= 0, got {_shown(v)}")
        for name in ("first_step_hint", "terminal_outcomes", "belief_check"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise UserError(f"POMCPOW parameter {name} must be True or False, got {_shown(getattr(self, name))}")
        if self.belief_check and not self.terminal_outcomes:
            raise UserError("POMCPOW parameter belief_check=true needs terminal_outcomes=true (it separates the "
                            "returns of the simulations that failed at once, which only that rule backs up as "
                            "they are); give both, or belief_check=false")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "POMCPOWParams":
        """Build from strings or values (``{'c': '10', 'max_depth': 'none'}``); unknown keys are one error."""
        if isinstance(d, cls):
            return d
        if not isinstance(d, Mapping):
            raise UserError(f"POMCPOW parameters must be a mapping of name -> value (e.g. {{'sims': 100}}), "
                            f"got {type(d).__name__} {d!r}")
        known = {f.name: f for f in fields(cls)}
        out: dict[str, Any] = {}
        for k, v in d.items():
            if k not in known:
                raise UserError(f"unknown POMCPOW parameter {k!r}; choose from: {', '.join(known)}")
            out[k] = _parse_param(k, v)
        return cls(**out)

    def to_dict(self) -> dict[str, Any]:
        """The parameters by name; ``terminal_outcomes`` and ``belief_check`` only when on (so that the
        results stores' keys of the runs made before they existed, all with them off, stay valid)."""
        d = asdict(self)
        for name in ("terminal_outcomes", "belief_check"):
            if not d[name]:
                del d[name]
        return d


def _is_real(v: Any) -> bool:
    """A real number that is not a boolean (True is an int to Python, never a parameter value here)."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _shown(v: Any) -> str:
    """A value in an error, with a hint when it is a string or a boolean given where a number belongs."""
    if isinstance(v, str):
        return f"the string {v!r} (POMCPOWParams.from_dict parses strings)"
    if isinstance(v, (bool, np.bool_)):
        return f"the boolean {bool(v)}"
    return repr(v)


def _check_whole(name: str, v: Any, what: str) -> None:
    if not isinstance(v, (int, np.integer)) or isinstance(v, (bool, np.bool_)) or v < 1:
        raise UserError(f"POMCPOW parameter {name} must be {what}, got {_shown(v)}")


#: what a string value of each parameter may look like (for from_dict's errors)
_EXPECTED = {"max_depth": "a whole number or none", "sims": "a whole number or none",
             "time_budget": "a number of seconds or none", "first_step_hint": "true or false",
             "terminal_outcomes": "true or false", "belief_check": "true or false"}


def _parse_param(name: str, v: Any) -> Any:
    if not isinstance(v, str):
        return v
    s = v.strip().lower()
    try:
        if name in ("max_depth", "sims", "time_budget") and s in ("none", "null", ""):
            return None
        if name in ("first_step_hint", "terminal_outcomes", "belief_check"):
            if s in ("1", "true", "yes", "on"):
                return True
            if s in ("0", "false", "no", "off"):
                return False
            raise ValueError(v)
        if name in ("max_depth", "sims"):
            return int(s)
        return float(s)
    except ValueError:
        raise UserError(f"POMCPOW parameter {name}={v!r} is not a valid value; "
                        f"give {_EXPECTED.get(name, 'a number')}") from None


class ActionNode:
    """Node ha: action ``a``, visit count ``n``, value ``q``, observation children, generation list."""

    __slots__ = ("parent", "a", "n", "q", "children", "generated", "failures", "fail_return")

    def __init__(self, parent: "ObsNode", a: np.ndarray):
        self.parent = parent
        self.a = a
        self.n = 0
        self.q = 0.0
        self.children: list[ObsNode] = []
        self.generated: list[ObsNode] = []  # one entry per generation (a child may repeat)
        self.failures = 0                   # simulations whose generated transition was a terminal failure
        self.fail_return = 0.0              # the sum of their returns (with terminal_outcomes: their rewards r)


class ObsNode:
    """Node h (a belief node): label ``o``, its weighted belief B(h) of (s', r), action children, cache.

    See :mod:`selflearn.plan.guide` for what a guide may read. ``depth`` counts actions from the root;
    ``steps_left`` is the search depth left below the node.
    """

    __slots__ = ("tree", "parent", "o", "depth", "steps_left", "children", "total_n", "states", "rewards",
                 "cum", "cache")

    def __init__(self, tree: "SearchTree", parent: ActionNode | None, o: np.ndarray, depth: int, steps_left: int):
        self.tree = tree
        self.parent = parent
        self.o = o
        self.depth = depth
        self.steps_left = steps_left
        self.children: list[ActionNode] = []
        self.total_n = 0
        self.states: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.cum: list[float] = []  # cumulative weights of the belief B(h)
        self.cache: dict[str, Any] = {}

    # ---- belief B(h) ------------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """(s', r) drawn from B(h) by weight (uniformly if every weight underflowed to 0)."""
        cum = self.cum
        total = cum[-1]
        if total > 0.0:
            i = bisect_right(cum, rng.random() * total)
            if i >= len(cum):
                i = len(cum) - 1
        else:
            i = int(rng.integers(len(cum)))
        return self.states[i], self.rewards[i]

    def belief_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """(states (m, sdim), normalised weights (m,)) of B(h)."""
        w = np.diff(np.asarray([0.0] + self.cum))
        total = w.sum()
        return np.asarray(self.states), (w / total if total > 0 else np.full(len(w), 1.0 / len(w)))

    # ---- history ----------------------------------------------------------------------------------
    @property
    def a(self) -> np.ndarray | None:
        return None if self.parent is None else self.parent.a

    @property
    def parent_obs(self) -> "ObsNode | None":
        return None if self.parent is None else self.parent.parent

    @property
    def step(self) -> int:
        """t of h_t counted from the episode start (executed steps + depth in the tree)."""
        return self.tree.executed.step + self.depth

    def path(self) -> list["ObsNode"]:
        """Observation nodes from just below the root down to this one."""
        nodes, h = [], self
        while h.parent is not None:
            nodes.append(h)
            h = h.parent.parent
        return nodes[::-1]

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """(actions (t, adim), observations (t+1, odim)) from the episode start to this node."""
        a0, o0, _ = self.tree.executed.arrays()
        path = self.path()
        if not path:
            return a0, o0
        return (np.concatenate([a0, np.asarray([h.a for h in path], dtype=float)]),
                np.concatenate([o0, np.asarray([h.o for h in path], dtype=float)]))


class SearchTree:
    """The tree of one executed step: its root, the model, the executed prefix, the goal."""

    def __init__(self, model, executed: ExecutedHistory, max_depth: int, recording: bool):
        self.model = model
        self.executed = executed
        self.goal = executed.goal
        self.recording = recording
        o_root = executed.observations[-1] if executed.observations else np.zeros(model.obs_dim)
        self.root = ObsNode(self, None, o_root, 0, max_depth)

    def size(self) -> tuple[int, int]:
        """(observation nodes, action nodes) in the tree."""
        n_obs, n_act, stack = 0, 0, [self.root]
        while stack:
            h = stack.pop()
            n_obs += 1
            for ha in h.children:
                n_act += 1
                stack.extend(ha.children)
        return n_obs, n_act


@dataclass
class PlanResult:
    action: np.ndarray
    sims: int
    seconds: float
    tree: SearchTree | None
    #: every simulated history when recording (executed prefix + tree path + rollout), episode id 0
    simulations: HistoryBatch | None

    @property
    def sims_per_second(self) -> float:
        return self.sims / self.seconds if self.seconds > 0 else float("inf")


class POMCPOW:
    """``POMCPOW(params, guide).plan(model, belief, executed, rng) -> PlanResult``.

    ``belief`` is anything with ``sample_many(k, rng)`` (a :class:`~selflearn.plan.belief.ParticleBelief`).
    ``keep_tree`` hands back the search tree; ``record`` every simulated history.
    """

    def __init__(self, params: POMCPOWParams | None = None, guide=None):
        self.params = params or POMCPOWParams()
        self.guide = guide if guide is not None else RandomGuide(self.params.first_step_hint)

    def plan(self, model, belief, executed: ExecutedHistory, rng: np.random.Generator,
             record: bool = False, keep_tree: bool = False) -> PlanResult:
        p = self.params
        depth = p.max_depth if p.max_depth is not None else model.horizon - executed.step
        depth = max(int(depth), 1)
        executed = ExecutedHistory(executed.goal, executed.action_dim, executed.obs_dim, list(executed.actions),
                                   list(executed.observations), list(executed.rewards))  # this step's snapshot
        tree = SearchTree(model, executed, depth, record)
        tree.belief = belief          # the root's belief b: a guide may draw the root's states from it
        begin = getattr(self.guide, "begin_step", None)
        if begin is not None:
            begin(tree)
        self._model, self._rng, self._gamma = model, rng, float(model.discount)
        self._records: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]] | None = [] if record else None
        limit = p.sims if p.sims is not None else UNLIMITED_SIMS
        deadline = None if p.time_budget is None else time.perf_counter() + p.time_budget
        start = time.perf_counter()
        done = 0
        while done < limit:
            states = belief.sample_many(min(BELIEF_DRAW_CHUNK, limit - done), rng)  # s ~ b, drawn in batches
            for s in states:
                if record:
                    self._trace: list[tuple[np.ndarray, np.ndarray, float]] = []
                    self._rollout: Rollout | None = None
                    self._success = False
                self.simulate(tree.root, s, depth)
                if record:
                    self._store_record()
                done += 1
                if deadline is not None and time.perf_counter() >= deadline:
                    limit = done
                    break
        seconds = time.perf_counter() - start
        if tree.root.children:
            _check_root_values(tree.root, done)
            values = checked_values(tree.root, model, belief, rng) if p.belief_check else None
            action = best_action(tree.root, values)
        else:  # every sampled state was terminal (the belief thinks the goal is reached): the guide's action
            action = np.asarray(self.guide.propose_action(tree.root, rng), dtype=float)
        simulations = None
        if record:
            simulations = pack(*executed.arrays(), self._records, executed.goal)
        return PlanResult(action, done, seconds, tree if keep_tree else None, simulations)

    # ---- one simulation ---------------------------------------------------------------------------
    def simulate(self, h: ObsNode, s: np.ndarray, d: int) -> float:
        """One simulation from s at h, d steps deep; its return R (POMCPOW.jl's ``simulate``).

        The recursion of the module docstring, run as a loop: the descent goes down through existing
        observation children, remembering (h, ha, r) of each level, and stops at a new node (valued by
        the guide), a terminal state or the depth limit; the returns are then backed up bottom to top,
        R = r + gamma R, with the same updates in the same order as the recursive form, and the random
        draws in the same order. Everything the loop reads per level is bound to a local once.
        """
        model, p, rng, gamma, guide = self._model, self.params, self._rng, self._gamma, self.guide
        records = self._records is not None
        is_terminal, step, obs_lik = model.is_terminal, model.step, model.obs_lik
        k_a, alpha_a, k_o, alpha_o, c = p.k_a, p.alpha_a, p.k_o, p.alpha_o, p.c
        path: list[tuple[ObsNode, ActionNode, float]] = []   # the levels that descended: (h, ha, r)
        while True:
            if d <= 0 or is_terminal(s):
                if records:
                    self._success = bool(model.is_success(s))
                R = 0.0
                break
            children = h.children
            # action progressive widening: new action while |C(h)| <= k_a N(h)^alpha_a
            if len(children) <= k_a * h.total_n ** alpha_a:
                # the new action is the only unvisited one (every simulation backs up each action it
                # selects), so UCB, which tries unvisited actions first, picks it without a tie draw
                ha = ActionNode(h, np.asarray(guide.propose_action(h, rng), dtype=float))
                children.append(ha)
            else:
                ha = _ucb_choice(children, h.total_n, c, rng)  # argmax Q + c sqrt(log N(h) / N(ha))
            a = ha.a
            sp, o, r, terminal = step(s, a, rng)         # s', o, r ~ G(s, a)
            failed = terminal and not model.is_success(sp)
            if failed:
                ha.failures += 1                          # (for best_action: failed at once)
            if terminal and p.terminal_outcomes:          # a terminal transition is its own outcome (R = r),
                if records:                               # not replaced by a draw from an observation child
                    self._trace.append((a, o, r))
                    self._success = not failed
                R = r
                if failed:
                    ha.fail_return += r                   # (for checked_values: Q without the failures)
                _backup(h, ha, R)
                break
            obs_children = ha.children
            if len(obs_children) <= k_o * ha.n ** alpha_o:  # observation widening: new node hao
                hao = ObsNode(h.tree, ha, o, h.depth + 1, d - 1)
                hao.states.append(sp)                    # B(hao) = {s'} with weight Z(o | s, a, s')
                hao.rewards.append(r)
                hao.cum.append(0.0 + obs_lik(o, s, a, sp))
                obs_children.append(hao)
                ha.generated.append(hao)
                if records:
                    self._trace.append((a, o, r))
                if terminal or d - 1 <= 0:
                    if records:
                        self._success = bool(terminal and model.is_success(sp))
                    R = r
                else:
                    est = guide.value(hao, sp, rng)       # rollout or learned V of the new node
                    if isinstance(est, Rollout):
                        if records:
                            self._rollout = est
                            self._success = est.reached
                        est = est.value
                    try:                                  # (no cost unless it fails)
                        est = float(est)
                    except (TypeError, ValueError):
                        raise _bad_value(est) from None
                    R = r + gamma * est                   # R = r + gamma * estimate
                _backup(h, ha, R)
                break
            gen = ha.generated                            # existing child, by generation frequency
            hao = gen[int(rng.integers(len(gen)))]
            cum = hao.cum                                 # B(hao) += s' with weight Z(o | s, a, s')
            hao.states.append(sp)
            hao.rewards.append(r)
            cum.append(cum[-1] + obs_lik(hao.o, s, a, sp))
            sp, r = hao.sample(rng)                       # s', r ~ B(hao) by weight
            if records:
                self._trace.append((a, hao.o, r))
            path.append((h, ha, r))
            h, s, d = hao, sp, d - 1
        for h, ha, r in reversed(path):                   # back up: R = r + gamma * R(below)
            R = r + gamma * R
            _backup(h, ha, R)
        return R

    def _store_record(self) -> None:
        model, trace, ro = self._model, self._trace, self._rollout
        k = len(trace)
        extra = ro.steps if ro is not None and ro.actions is not None else 0
        acts = np.empty((k + extra, model.action_dim))
        obs = np.empty((k + extra, model.obs_dim))
        rews = np.empty(k + extra)
        for i, (a, o, r) in enumerate(trace):
            acts[i], obs[i], rews[i] = a, o, r
        if extra:
            acts[k:], obs[k:], rews[k:] = ro.actions, ro.observations, ro.rewards
        self._records.append((acts, obs, rews, k, bool(self._success)))  # a continuation of plan.history.pack


def _bad_value(est: Any) -> ContractError:
    from selflearn.plan.contract import shown

    return ContractError(f"the guide's value(node, state, rng) returned {shown(est)}; it must return a number "
                         f"(an estimate of the return from the node) or a selflearn.plan.model.Rollout")


def _check_root_values(root: ObsNode, sims: int) -> None:
    """Once per executed step (not per simulation): the root's action values must be finite. A NaN or an
    infinity there came from a reward the model's ``step`` returned inside the search or from an estimate
    of the guide's ``value``; best_action would otherwise pick an action by comparing NaNs."""
    bad = [ha.q for ha in root.children if not math.isfinite(ha.q)]
    if bad:
        raise _non_finite_values(len(bad), len(root.children), bad[0], f"after {sims} simulations the root's")


def _non_finite_values(bad: int, of: int, q: float, whose: str) -> ContractError:
    return ContractError(f"{whose} action values are not finite ({bad} of {of}, e.g. {q!r}): inside the search "
                         f"the model's step(s, a, rng) returned a non-finite reward, or the guide's value(node, "
                         f"state, rng) a non-finite estimate")


def _backup(h: ObsNode, ha: ActionNode, R: float) -> None:
    """N(h) += 1;  N(ha) += 1;  Q(ha) += (R - Q(ha)) / N(ha)  (the running mean of the returns)."""
    n = ha.n + 1
    ha.n = n
    h.total_n += 1
    ha.q += (R - ha.q) / n


def select_ucb(h: ObsNode, c: float, rng: np.random.Generator) -> ActionNode:
    """UCB1 over h's actions: Q + c sqrt(log N(h) / N(ha)); unvisited actions first; ties at random."""
    return _ucb_choice(h.children, h.total_n, c, rng)


def _ucb_choice(children: list[ActionNode], total_n: int, c: float, rng: np.random.Generator) -> ActionNode:
    """:func:`select_ucb` on a node's children list and visit count N(h)."""
    ltn = math.log(total_n) if total_n > 0 else 0.0
    best_val, best = -math.inf, None
    tied: list[ActionNode] | None = None
    sqrt, inf = math.sqrt, math.inf
    for ha in children:
        n = ha.n
        val = inf if n == 0 else ha.q + c * sqrt(ltn / n)
        if val > best_val:
            best_val, best, tied = val, ha, None
        elif val == best_val:
            if tied is None:
                tied = [best, ha]
            else:
                tied.append(ha)
    if tied is not None:
        return tied[int(rng.integers(len(tied)))]
    if best is None:  # every value NaN (no comparison is true): a non-finite reward or estimate came in
        raise _non_finite_values(len(children), len(children), children[0].q, "a search node's")
    return best


def always_failed(ha: ActionNode, model=None) -> bool:
    """Whether every simulation through ha ended at once in a terminal failure: its generated transition
    s' was terminal and not a success (the model's ``is_terminal`` / ``is_success``, counted in
    ``simulate`` as ``ha.failures``; domain-independent)."""
    return ha.n > 0 and ha.failures >= ha.n


def best_action(root: ObsNode, values: dict[int, float] | None = None) -> np.ndarray:
    """The executed action: among the root's visited children, those whose every simulation ended at
    once in a terminal failure (``always_failed``: in the fetching domains an action infeasible in every
    simulated state) are dropped when a child exists that did not; then the highest Q, the first of
    equals. (A feasible action followed by a failed rollout scores -101, below a certain failure's -100:
    without the drop the certain failure would be executed. A child that sometimes fails keeps its Q.)
    ``values``: the children's values to compare instead of Q, by ``id`` (``checked_values``)."""
    visited = [ha for ha in root.children if ha.n > 0] or root.children
    model = root.tree.model
    ok = [ha for ha in visited if not always_failed(ha, model)]
    if ok:
        visited = ok
    if values is None:
        return max(visited, key=lambda ha: ha.q).a.copy()
    return max(visited, key=lambda ha: values.get(id(ha), ha.q)).a.copy()


#: root states ``checked_values`` draws when the belief has no particle array of its own
CHECK_DRAWS = 100


def checked_values(root: ObsNode, model, belief, rng: np.random.Generator) -> dict[int, float]:
    """Each visited root child's value with its immediate failure share taken over the whole root belief
    b (``belief_check``), by ``id`` of the child::

        p(ha)  = sum_i w_i [G(s_i, a) fails at once]          (every particle s_i of b, weights w_i)
        r_f    = the mean reward of those failing transitions
        Q+(ha) = (N Q - F_ret) / (N - F)                       (the mean return of ha's simulations that
                                                                did not fail at once: F of N failed, with
                                                                returns summing to F_ret)
        V(ha)  = (1 - p) Q+(ha) + p r_f

    The search estimates p from the few simulations through ha, and the executed action is the maximum
    over many children: a child whose few draws all happened to be feasible wins with p under-counted.
    Its failure share over the belief is cheap to compute exactly (one transition per particle, no
    observation) and replaces that estimate (a Rao-Blackwellised first step). A child that failed in
    every simulation keeps Q (``best_action`` drops it when another did not). The transitions come from
    the model's ``outcomes(S, a) -> (rewards, failed)`` when it has one (no observation rendered), else
    from ``step_batch``."""
    S, w = _belief_states(belief, rng)
    outcomes = getattr(model, "outcomes", None)
    values: dict[int, float] = {}
    for ha in root.children:
        if ha.n == 0 or ha.failures >= ha.n:
            continue
        if outcomes is not None:
            R, failed = outcomes(S, ha.a)
        else:
            SP, _, R, terminal = model.step_batch(S, ha.a, rng)
            failed = np.asarray(terminal, dtype=bool) & ~np.array([model.is_success(sp) for sp in SP], dtype=bool)
        failed = np.asarray(failed, dtype=bool)
        p = float(w[failed].sum())
        r_f = float(np.dot(w[failed], np.asarray(R, dtype=float)[failed]) / p) if p > 0 else 0.0
        q_ok = (ha.n * ha.q - ha.fail_return) / (ha.n - ha.failures)
        values[id(ha)] = (1.0 - p) * q_ok + p * r_f
    return values


def _belief_states(belief, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(states, normalised weights) of the root belief: its particles when it has them, else
    ``CHECK_DRAWS`` equal-weight draws."""
    particles = getattr(belief, "particles", None)
    weights = getattr(belief, "weights", None)
    if particles is not None and weights is not None:
        w = np.asarray(weights, dtype=float)
        return np.asarray(particles, dtype=float), w / w.sum()
    S = np.asarray(belief.sample_many(CHECK_DRAWS, rng), dtype=float)
    return S, np.full(len(S), 1.0 / len(S))
