"""The POMDP model interface: what POMCPOW, the particle filter and the episode runner ask of a domain.

A model is a handful of methods over numpy arrays, in the spirit of POMDPs.jl's generative interface.
One model instance is one *problem* (for light-dark: one goal); a *domain* samples problems.
States, actions and observations are 1-D float arrays of fixed length (``state_dim``, ``action_dim``,
``obs_dim``); batched forms take a leading axis.

Required (``POMDPModel``):

==============================================  =====================================================
``state_dim, action_dim, obs_dim``              ints
``discount``, ``horizon``                       float gamma, max executed steps of an episode
``goal``                                        what the agent knows of its task (array, may be empty)
``action_low, action_high``                     a box containing every action (for learned policies)
``initial_belief(n, rng) -> (n, state_dim)``    particles of the initial belief b0
``initial_observation(s, rng) -> o``            o_0, the observation before the first action
``step(s, a, rng) -> (s', o, r, terminal)``     the generative model G(s, a)
``step_batch(S, A, rng) -> (S', O, R, T)``      the same for many particles at once
``obs_loglik(o, S, a, S') -> (n,)``             log Z(o | s, a, s') for a batch of transitions
``obs_lik(o, s, a, s') -> float``               Z(o | s, a, s') for one transition (tree beliefs)
``sample_action(rng, hint=False) -> a``         a uniform action (``hint``: the first-step hint, if any)
``is_success(s) -> bool``, ``is_terminal(s)``   goal test on a (true or simulated) state
==============================================  =====================================================

Optional, used when present:

* ``rollout(s, depth, rng, record=False) -> Rollout``: a fast random rollout (light-dark vectorises it
  over time). Without it, :func:`selflearn.plan.guide.random_rollout` loops over ``step``.
* ``observation_proposal(o, n, rng) -> (n, state_dim)``: states that could have produced ``o``; the
  particle filter draws from it to recover from particle deprivation (see ``belief.py``).
* ``rejuvenate(particles, a, o, rng) -> (n, state_dim)``: a move of resampled particles that keeps the
  posterior of ``o`` (resample-move, Gilks & Berzuini 2001); the filter calls it after every resampling
  so that copies of one particle spread out again (the fetch domains: ``envs/fetch/rejuvenation.py``).
* ``max_loglik``: an upper bound of ``obs_loglik`` over all states (0 when the likelihood is a
  probability); the filter then skips the proposal when it could not trigger a recovery.
* ``observation_image = (channels, height, width)``: the observation starts with an image of that
  shape; learned guides then encode each observation token with a CNN (``pgp.networks.ImageEncoder``).

A new domain is one small file: subclass nothing, implement the methods, and register a
``Domain`` (an object with ``name`` and ``sample_problem(rng, **options) -> (model, true_start_state)``)
in :data:`selflearn.plan.DOMAINS`. ``docs/planning.md`` walks through one.

The episode runner holds a domain to this protocol at an episode's boundaries (once per problem, then
per executed step; never inside the search): :mod:`selflearn.plan.contract`. A value that breaks it (a
wrong shape, a NaN, None) is one ContractError naming the member and what it returned.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass
class Rollout:
    """The value of a random continuation from a state, plus its trace when ``record`` was asked.

    ``value`` = sum_k gamma^k r_k over the rollout; ``steps`` actions were taken; ``reached`` tells whether
    the goal was entered (then at the last step). ``actions`` (steps, adim), ``observations``
    (steps, odim) and ``rewards`` (steps,) are filled only when recording (else None).
    """

    value: float
    steps: int
    reached: bool
    actions: np.ndarray | None = None
    observations: np.ndarray | None = None
    rewards: np.ndarray | None = None


@runtime_checkable
class POMDPModel(Protocol):
    state_dim: int
    action_dim: int
    obs_dim: int
    discount: float
    horizon: int
    goal: np.ndarray
    action_low: np.ndarray
    action_high: np.ndarray

    def initial_belief(self, n: int, rng: np.random.Generator) -> np.ndarray: ...

    def initial_observation(self, s: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...

    def step(self, s: np.ndarray, a: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float, bool]: ...

    def step_batch(self, S: np.ndarray, A: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...

    def obs_loglik(self, o: np.ndarray, S: np.ndarray, a: np.ndarray, SP: np.ndarray) -> np.ndarray: ...

    def obs_lik(self, o: np.ndarray, s: np.ndarray, a: np.ndarray, sp: np.ndarray) -> float: ...

    def sample_action(self, rng: np.random.Generator, hint: bool = False) -> np.ndarray: ...

    def is_success(self, s: np.ndarray) -> bool: ...

    def is_terminal(self, s: np.ndarray) -> bool: ...


class Domain(Protocol):
    """A family of problems: ``sample_problem(rng, **options)`` gives ``(model, true start state)``.

    Optional: ``rules() -> dict``, the domain's settings that change its episodes but are not planner
    parameters (fetching: the action samplers' constants); the results store keys every episode by them,
    so that a store made under other rules is run again rather than resumed."""

    name: str

    def sample_problem(self, rng: np.random.Generator, **options: Any) -> tuple[POMDPModel, np.ndarray]: ...


@dataclass
class ExecutedHistory:
    """What has happened in the episode so far (the executed prefix of every tree history).

    ``observations`` has one row more than ``actions``: o_0 came before the first action.
    """

    goal: np.ndarray
    action_dim: int
    obs_dim: int
    actions: list[np.ndarray] = field(default_factory=list)
    observations: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)

    @property
    def step(self) -> int:
        """Number of executed actions t (the tree root is h_t)."""
        return len(self.actions)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions (t, adim), observations (t+1, odim), rewards (t,)) as float arrays."""
        a = np.asarray(self.actions, dtype=float).reshape(len(self.actions), self.action_dim)
        o = np.asarray(self.observations, dtype=float).reshape(len(self.observations), self.obs_dim)
        return a, o, np.asarray(self.rewards, dtype=float)
