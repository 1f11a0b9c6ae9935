"""Exploration functions (paper sections 2 and 4): EG, EGC, OU, OUA.

They act in the *method's* action space: ``Discrete(n)`` for DQN/DDQN, the normalised box [-1, 1]^d for
DDPG (the trainer's action adapter maps that to the env). Every schedule runs on the global env-step
counter t, so a resumed run continues the same schedule.

* **EG** (epsilon-greedy): a uniform random action with probability eps_t, else the greedy one;
  eps_t = max(eps_end, eps_start - t * (eps_start - eps_end) / decay_steps): a fixed decrement per step.
* **EGC** (epsilon-greedy continuous, paper eq. 2): with probability eps_t *every* action component is
  drawn uniformly from its own range [a_min, a_max] (here [-1, 1]), else the policy action mu(s).
* **OU** (Ornstein-Uhlenbeck, paper eq. 1, Lillicrap et al. 2015), discretised with step dt:
      x_{t+1} = x_t + theta * (mu - x_t) * dt + sigma * sqrt(dt) * N(0, 1),   x_0 = 0 (every episode)
  and the action is clip(mu(s) + x_t, -1, 1). Defaults theta = 0.15, sigma = 0.3, mu = 0, dt = 1.
* **OUA** (OU annealed, paper eq. 3): the OU output multiplied by f(t), a factor that decreases
  linearly from ``oua_start`` (1) to ``oua_end`` (0) over ``oua_decay_steps`` steps.

Validity (paper): EG needs discrete actions, so it goes with DQN and DDQN; EGC, OU and OUA perturb a
continuous action, so they go with DDPG.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from selflearn.errors import UserError, unknown

EXPLORATIONS = ("eg", "egc", "ou", "oua")
VALID_EXPLORATIONS = {"dqn": ("eg",), "ddqn": ("eg",), "ddpg": ("egc", "ou", "oua")}
DESCRIPTIONS = {
    "eg": "epsilon-greedy, epsilon decreased by a fixed step each env step (dqn, ddqn)",
    "egc": "epsilon-greedy continuous: with prob. epsilon every component uniform in its range (ddpg)",
    "ou": "Ornstein-Uhlenbeck noise added to the action (ddpg)",
    "oua": "Ornstein-Uhlenbeck noise scaled by a linearly decreasing factor (ddpg)",
}


def check_combination(method: str, explore: str) -> None:
    """Refuse an impossible method x exploration pair with the list of what would work."""
    if explore not in EXPLORATIONS:
        raise unknown("exploration", explore, EXPLORATIONS)
    if method in VALID_EXPLORATIONS and explore not in VALID_EXPLORATIONS[method]:
        users = [m for m, ex in VALID_EXPLORATIONS.items() if explore in ex]
        raise UserError(f"exploration {explore!r} does not work with method {method!r}: {method} takes "
                        f"--explore {' or '.join(VALID_EXPLORATIONS[method])}; {explore} goes with {', '.join(users)}")


def linear(t: int, start: float, end: float, steps: int) -> float:
    """start -> end by a fixed decrement per step over ``steps`` steps, then constant."""
    if steps <= 0:
        return end
    return max(end, start - t * (start - end) / steps) if start >= end else min(end, start + t * (end - start) / steps)


class OUProcess:
    """Ornstein-Uhlenbeck noise of dimension ``size`` (paper eq. 1), started at ``x0`` (0)."""

    def __init__(self, size: int, theta: float = 0.15, sigma: float = 0.3, mu: float = 0.0, dt: float = 1.0,
                 rng: np.random.Generator | None = None):
        self.size, self.theta, self.sigma, self.mu, self.dt = int(size), float(theta), float(sigma), float(mu), float(dt)
        self.rng = rng if rng is not None else np.random.default_rng()
        self._noise_scale = self.sigma * np.sqrt(self.dt)
        self.x = np.zeros(self.size)

    def reset(self) -> None:
        self.x = np.zeros(self.size)

    def sample(self) -> np.ndarray:
        # x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)
        self.x = self.x + self.theta * (self.mu - self.x) * self.dt + self._noise_scale * self.rng.standard_normal(self.size)
        return self.x


def ou_trace(steps: int, theta: float = 0.15, sigma: float = 0.3, mu: float = 0.0, dt: float = 1.0, seed: int = 0,
             anneal_steps: int | None = None, anneal_end: float = 0.0) -> np.ndarray:
    """The noise an OU (``anneal_steps=None``) or OUA process outputs over ``steps`` steps (1-D), for the
    paper's OU study (section 5.3.2)."""
    process = OUProcess(1, theta, sigma, mu, dt, np.random.default_rng(seed))
    out = np.empty(steps)
    for t in range(steps):
        factor = 1.0 if anneal_steps is None else linear(t, 1.0, anneal_end, anneal_steps)
        out[t] = process.sample()[0] * factor
    return out


class Exploration:
    """Base: ``select(act, x, t)`` returns the action to execute given the greedy policy ``act``."""

    name = ""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def reset(self) -> None:
        """Called at the start of every episode."""

    def level(self, t: int) -> float:
        """The schedule's current value (epsilon or noise factor), for the per-episode metrics."""
        return 0.0

    def select(self, act: Callable[[np.ndarray], Any], x: np.ndarray, t: int) -> Any:
        raise NotImplementedError

    # -- resume: the generator and any process state as JSON ---------------------------------------
    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]


class EpsilonGreedy(Exploration):
    name = "eg"

    def __init__(self, n_actions: int, rng: np.random.Generator, start: float = 1.0, end: float = 0.05,
                 decay_steps: int = 5000):
        super().__init__(rng)
        self.n_actions, self.start, self.end, self.decay_steps = int(n_actions), start, end, int(decay_steps)

    def level(self, t: int) -> float:
        return linear(t, self.start, self.end, self.decay_steps)

    def select(self, act, x, t):
        if self.rng.random() < self.level(t):          # explore with probability eps_t
            return int(self.rng.integers(self.n_actions))
        return act(x)                                   # else argmax_a Q(s, a)


class EpsilonGreedyContinuous(Exploration):
    name = "egc"

    def __init__(self, action_dim: int, rng: np.random.Generator, start: float = 1.0, end: float = 0.05,
                 decay_steps: int = 5000, low: float = -1.0, high: float = 1.0):
        super().__init__(rng)
        self.action_dim, self.start, self.end, self.decay_steps = int(action_dim), start, end, int(decay_steps)
        self.low, self.high = low, high

    def level(self, t: int) -> float:
        return linear(t, self.start, self.end, self.decay_steps)

    def select(self, act, x, t):
        if self.rng.random() < self.level(t):          # paper eq. 2: random a in [a_min, a_max] per component
            return self.rng.uniform(self.low, self.high, size=self.action_dim).astype(np.float32)
        return act(x)                                   # else mu(s)


class OrnsteinUhlenbeck(Exploration):
    name = "ou"

    def __init__(self, action_dim: int, rng: np.random.Generator, theta: float = 0.15, sigma: float = 0.3,
                 mu: float = 0.0, dt: float = 1.0):
        super().__init__(rng)
        self.process = OUProcess(action_dim, theta, sigma, mu, dt, rng)

    def reset(self) -> None:
        self.process.reset()                            # x_0 = 0 at every episode start

    def factor(self, t: int) -> float:
        return 1.0

    def level(self, t: int) -> float:
        return self.factor(t)

    def select(self, act, x, t):
        noise = self.process.sample() * self.factor(t)  # OUA: f(t) * OU_t
        return np.clip(act(x) + noise, -1.0, 1.0).astype(np.float32)

    def state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "x": self.process.x.tolist()}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self.process.x = np.asarray(state["x"], dtype=np.float64)


class OrnsteinUhlenbeckAnnealed(OrnsteinUhlenbeck):
    name = "oua"

    def __init__(self, action_dim: int, rng: np.random.Generator, theta: float = 0.15, sigma: float = 0.3,
                 mu: float = 0.0, dt: float = 1.0, start: float = 1.0, end: float = 0.0, decay_steps: int = 10000):
        super().__init__(action_dim, rng, theta, sigma, mu, dt)
        self.start, self.end, self.decay_steps = start, end, int(decay_steps)

    def factor(self, t: int) -> float:
        return linear(t, self.start, self.end, self.decay_steps)   # f(t): linear decrease (paper eq. 3)


def build_exploration(name: str, method: str, action_size: int, rng: np.random.Generator, **p: Any) -> Exploration:
    """Build from a RunConfig's fields: ``epsilon_start/end/decay_steps``, ``ou_theta/sigma/mu/dt``,
    ``oua_start/end/decay_steps``."""
    check_combination(method, name)
    if name == "eg":
        return EpsilonGreedy(action_size, rng, p["epsilon_start"], p["epsilon_end"], p["epsilon_decay_steps"])
    if name == "egc":
        return EpsilonGreedyContinuous(action_size, rng, p["epsilon_start"], p["epsilon_end"], p["epsilon_decay_steps"])
    ou = dict(theta=p["ou_theta"], sigma=p["ou_sigma"], mu=p["ou_mu"], dt=p["ou_dt"])
    if name == "ou":
        return OrnsteinUhlenbeck(action_size, rng, **ou)
    return OrnsteinUhlenbeckAnnealed(action_size, rng, **ou, start=p["oua_start"], end=p["oua_end"],
                                     decay_steps=p["oua_decay_steps"])
