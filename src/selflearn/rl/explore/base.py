"""What every exploration shares (paper sections 2 and 4): the ``Exploration`` base class, the linear
schedule, and the Ornstein-Uhlenbeck process.

Explorations act in the *method's* action space: ``Discrete(n)`` for DQN/DDQN, the normalised box
[-1, 1]^d for DDPG (the run's action adapter maps that to the env). Every schedule runs on the global
env-step counter t, so a resumed run continues the same schedule.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def linear(t: int, start: float, end: float, steps: int) -> float:
    """start -> end by a fixed decrement per step over ``steps`` steps, then constant."""
    if steps <= 0:
        return end
    return max(end, start - t * (start - end) / steps) if start >= end else min(end, start + t * (end - start) / steps)


class OUProcess:
    """Ornstein-Uhlenbeck noise of dimension ``size`` (paper eq. 1), started at ``x0`` (0):

        x_{t+1} = x_t + theta * (mu - x_t) * dt + sigma * sqrt(dt) * N(0, 1)
    """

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
