"""Guidance for POMCPOW: the small interface every guide implements, and the default random guide.

A guide answers POMCPOW's two questions (POMCPOW.jl's order; docs/planning.md)::

    propose_action(node, rng) -> action          # action progressive widening at observation node `node`
    value(node, state, rng)   -> float | Rollout # estimate of the return from a *new* observation node
    begin_step(tree)          -> None            # optional: called once before each executed step's search

``node`` is a :class:`selflearn.plan.pomcpow.ObsNode`. What a learned guide can read from it:

* ``node.history()`` -> ``(actions (t, adim), observations (t+1, odim))``: the action-observation
  history h_t = (o_0, a_1, o_1, ..., a_t, o_t) from the *episode start* to this node (executed prefix +
  tree path). ``node.o`` / ``node.a`` are its last observation / the action that led to it (``a`` is None
  at the root), ``node.parent_obs`` the observation node above (None at the root), ``node.step`` = t.
* ``node.tree.goal`` (the task the agent knows), ``node.tree.model``, ``node.steps_left`` (search depth
  left below the node), ``node.tree.executed`` (the :class:`~selflearn.plan.model.ExecutedHistory`),
  ``node.tree.belief`` (the executed steps' :class:`~selflearn.plan.belief.ParticleBelief` the search
  starts from; the fetch guide draws its root PICK and PLACE particles from it).
* ``node.cache``: a dict owned by the guide, empty on creation. Use it to keep a node's history encoding
  so a child is encoded incrementally from ``node.parent_obs.cache`` plus one step, instead of the whole
  history again.
* ``node.children``: the action nodes tried so far (``.a``, ``.n``, ``.q``).

``state`` (in ``value``) is the simulated state s' the node was created with; a learned V ignores it, the
random guide rolls out from it. ``value`` returns a float, or a :class:`~selflearn.plan.model.Rollout`
when the estimate is a simulated continuation (POMCPOW then records its trace as part of the simulated
history when recording is on: check ``node.tree.recording`` to know whether the trace is wanted).

Batching: the planner asks one node at a time, but a guide may batch behind the interface. Examples:
draw K actions for a node in one network call the first time it is widened and keep the rest in
``node.cache`` (widening asks again for the same node as N(h) grows); encode a node's history once and
reuse it for the value and for later proposals; precompute the executed prefix's encoding in
``begin_step`` (the root's cache survives only for the step's search). The planner imports no torch:
a learned guide is just an object with these methods.

A planner is a guide factory registered in :data:`selflearn.plan.registry.PLANNERS`; this module
registers ``pomcpow`` (:func:`random_guide`).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from selflearn.plan.model import Rollout
from selflearn.plan.registry import PLANNERS


class Guide(Protocol):
    def propose_action(self, node: Any, rng: np.random.Generator) -> np.ndarray: ...

    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator) -> float | Rollout: ...


def random_rollout(model, s: np.ndarray, depth: int, rng: np.random.Generator, record: bool = False) -> Rollout:
    """Uniform random actions from s until terminal or ``depth`` steps; the model's own fast version if any.

    value = sum_k gamma^k r_k. The loop binds the model's methods once; with gamma = 1 it adds r_k
    directly (1.0 * r is r, so the sum is bit for bit the discounted form's).
    """
    fast = getattr(model, "rollout", None)
    if fast is not None:
        return fast(s, depth, rng, record)
    if record:
        return _recorded_rollout(model, s, depth, rng)
    sample_action, step, gamma = model.sample_action, model.step, model.discount
    value = 0.0
    if gamma == 1.0:
        for k in range(depth):
            s, _, r, done = step(s, sample_action(rng), rng)
            value += r
            if done:
                return Rollout(value, k + 1, bool(model.is_success(s)))
        return Rollout(value, max(depth, 0), False)
    discount = 1.0
    for k in range(depth):
        s, _, r, done = step(s, sample_action(rng), rng)
        value += discount * r
        discount *= gamma
        if done:
            return Rollout(value, k + 1, bool(model.is_success(s)))
    return Rollout(value, max(depth, 0), False)


def _recorded_rollout(model, s: np.ndarray, depth: int, rng: np.random.Generator) -> Rollout:
    """:func:`random_rollout` keeping its trace (actions, observations, rewards)."""
    value, discount, steps, reached = 0.0, 1.0, 0, False
    acts, obs, rews = [], [], []
    for _ in range(depth):
        a = model.sample_action(rng)
        s, o, r, done = model.step(s, a, rng)
        value += discount * r
        discount *= model.discount
        steps += 1
        acts.append(a), obs.append(o), rews.append(r)
        if done:
            reached = bool(model.is_success(s))
            break
    return Rollout(value, steps, reached,
                   np.asarray(acts, dtype=float).reshape(steps, model.action_dim),
                   np.asarray(obs, dtype=float).reshape(steps, model.obs_dim), np.asarray(rews, dtype=float))


class RandomGuide:
    """Unguided POMCPOW (the baseline of PGP slides 17-22): uniform new actions, random rollouts to value a new node.

    ``first_step_hint`` (ref, off by default): at the root of the first executed step, actions come from
    the model's hinted sampler (light-dark: towards the light) instead of the uniform one.
    """

    def __init__(self, first_step_hint: bool = False):
        self.first_step_hint = bool(first_step_hint)

    def begin_step(self, tree: Any) -> None:
        pass

    def propose_action(self, node: Any, rng: np.random.Generator) -> np.ndarray:
        hint = self.first_step_hint and node.step == 0
        return node.tree.model.sample_action(rng, hint=hint)

    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator) -> Rollout:
        return random_rollout(node.tree.model, state, node.steps_left, rng, node.tree.recording)


@PLANNERS.register("pomcpow", description="unguided POMCPOW: uniform actions, random rollouts")
def random_guide(domain: Any, params: Any, model_dir: str | None) -> RandomGuide:
    """Planner factory of unguided POMCPOW (``params.first_step_hint`` turns the first-step hint on).
    A domain whose uniform actions depend on the belief (object fetching) offers its own random guide
    as ``domain.random_guide(params)``; it is used instead."""
    own = getattr(domain, "random_guide", None)
    if own is not None:
        return own(params)
    return RandomGuide(first_step_hint=bool(getattr(params, "first_step_hint", False)))
