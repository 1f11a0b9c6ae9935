"""The exploration of K lockstep agents in one call per env step (``selflearn.rl.lockstep.group``).

Every agent keeps its own exploration object and generator (``rl/explore/``); what is batched is the
bookkeeping around them, so that a step costs one Python pass over the agents' generators and at
most one greedy forward pass for the whole group:

* EG (``eg.py``) and EGC (``egc.py``), paper section 2 and eq. 2: agent k draws u_k ~ U[0, 1) from its
  generator; if u_k < eps_k(t) it also draws its random action (a uniform action index, or every
  component uniform in [-1, 1]), exactly the calls of ``select``; the greedy action argmax_a Q(x_k, a)
  / mu(x_k) is computed only when at least one agent keeps it, for all agents at once (the single agent
  likewise calls its network only when it does not explore).
* OU and OUA (``ou.py``, ``oua.py``, paper eqs. 1 and 3): every agent's OU process draws its noise
  x_k (times f_k(t) for OUA), then a = clip(mu(s_k) + x_k, -1, 1) for those agents in one array op.
* any other exploration: its own ``select``, agent by agent, on the group's greedy actions.

Each generator sees the same calls in the same order as in a single-agent run, so the actions are
those the agents would take alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from selflearn.rl.explore.eg import EpsilonGreedy
from selflearn.rl.explore.egc import EpsilonGreedyContinuous
from selflearn.rl.explore.ou import OrnsteinUhlenbeck


EPSILON, OU, OTHER = 0, 1, 2  # how an agent's exploration is applied (``_kind``)


def _kind(e) -> int:
    """How ``StackedExploration`` handles an exploration: by its rule when its class uses that rule's own
    ``select`` (OUA is OU with another factor f(t)), else through its ``select``."""
    if type(e) in (EpsilonGreedy, EpsilonGreedyContinuous):
        return EPSILON
    if isinstance(e, OrnsteinUhlenbeck) and type(e).select is OrnsteinUhlenbeck.select:
        return OU
    return OTHER


class StackedExploration:
    """The explorations of the active agents (in the group's order; a group may mix them, e.g. EGC, OU and
    OUA on the pendulum); ``select(t, greedy)`` returns every agent's action, ``greedy()`` being the
    group's greedy actions (called at most once, and not at all when every agent explores)."""

    def __init__(self, explorations: Sequence, action_dim: int | None):
        """``action_dim``: None for discrete methods (one action index per agent), else DDPG's action size."""
        self.explorations = list(explorations)
        self.kinds = [_kind(e) for e in self.explorations]
        self.discrete = action_dim is None
        self.action_dim = action_dim

    def keep(self, positions: Sequence[int]) -> None:
        self.explorations = [self.explorations[i] for i in positions]
        self.kinds = [self.kinds[i] for i in positions]

    def select(self, t: int, greedy: Callable[[], np.ndarray]) -> np.ndarray:
        k = len(self.explorations)
        out = np.empty(k, dtype=np.int64) if self.discrete else np.empty((k, self.action_dim), dtype=np.float32)
        keep: list[int] = []                      # agents that take the greedy action
        ou_rows: list[int] = []
        noise: list[np.ndarray] = []
        other: list[int] = []
        for i, (e, kind) in enumerate(zip(self.explorations, self.kinds)):
            if kind == EPSILON:
                # EG / EGC: with probability eps_t a random action (EG: a uniform index; EGC, paper eq. 2:
                # every component uniform in [a_min, a_max]), else the greedy one
                if e.rng.random() < e.level(t):
                    out[i] = (int(e.rng.integers(e.n_actions)) if self.discrete
                              else e.rng.uniform(e.low, e.high, size=e.action_dim).astype(np.float32))
                else:
                    keep.append(i)
            elif kind == OU:
                noise.append(e.process.sample() * e.factor(t))   # OU_t, times f(t) for OUA (paper eqs. 1, 3)
                ou_rows.append(i)
            else:
                other.append(i)
        if not (keep or ou_rows or other):
            return out
        g = greedy()
        if keep:
            out[keep] = g[keep]
        if ou_rows:                                               # a = clip(mu(s) + noise, -1, 1)
            out[ou_rows] = np.clip(g[ou_rows] + np.stack(noise), -1.0, 1.0).astype(np.float32)
        for i in other:
            gi = int(g[i]) if self.discrete else g[i]
            out[i] = self.explorations[i].select(lambda _x, gi=gi: gi, None, t)
        return out


__all__ = ["StackedExploration"]
