"""One object-fetching problem as a POMDP model: ``FetchModel`` (docs/fetching.md).

The model glues the package's parts behind the protocol of :mod:`selflearn.plan.model`: the analytic
transition (:mod:`.transition`), the camera's render plus depth noise as the observation
(:mod:`.camera`), the likelihood (:mod:`.likelihood`), the prior b0 (:mod:`.start_scenes`), the
observation proposal (:mod:`.proposal`) and the random actions and rollouts (:mod:`.guide`). A domain
(:mod:`.domain`) builds it with the shape prior of its object classes and the factory of the world
that executes its episodes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.envs.fetch.camera import DEPTH_NOISE, IMAGE, MAX_DEPTH, render
from selflearn.envs.fetch.fast import (hausdorff1, hausdorff_batch, kernels_current, mirrors_transition,
                                      noisy_observation, pack_clouds, pack_observation, render1, transition1)
from selflearn.envs.fetch.guide import FetchGuide, place_candidates, policy_action, sample_place
from selflearn.envs.fetch.likelihood import LIK_FLOOR, SIGMA_H, log_likelihood, object_clouds, split_observation
from selflearn.envs.fetch.proposal import observation_proposal
from selflearn.envs.fetch.rejuvenation import rejuvenate
from selflearn.envs.fetch.scene import (DYAW_HALF, GOAL_C, GOAL_HALF, HORIZON, PICK, PLACE, RUNNING, SHELF_X1, SHELF_Y,
                                        SUCCESS, global_fields, state_dim, uniform_in)
from selflearn.envs.fetch.start_scenes import sample_scenes
from selflearn.envs.fetch.transition import transition
from selflearn.plan.model import Rollout


class FetchModel:
    """One fetching problem (a POMDP model, ``selflearn.plan.model``; the layouts: :mod:`.scene`).

    ``shapes_fn(rng, m, only=None) -> (m, n, 5)`` is the prior over every object's family and dimensions (fixed
    for known classes); the belief never sees the true state: ``initial_belief`` samples the prior with
    the reference's rejection rule, and ``observation_proposal`` fits visible objects to the image and
    samples hidden ones where the image allows. ``world_factory(model, s)`` builds the simulator that
    executes an episode from the true state s (the domain hands it in); without one the episode runs
    in this model itself.
    """

    discount = 1.0
    max_loglik = 0.0     # Z(o | s') <= 1 (a probability): lets the particle filter skip needless proposals
    action_dim = 4
    action_low = np.array([0.0, GOAL_C[0] - GOAL_HALF, -SHELF_Y, -DYAW_HALF])
    action_high = np.array([1.0, SHELF_X1, SHELF_Y, DYAW_HALF])

    def __init__(self, n_objects: int, shapes_fn, name: str, horizon: int = HORIZON, image: int = IMAGE,
                 world_factory: Callable[[FetchModel, np.ndarray], Any] | None = None):
        self.world_factory = world_factory
        if n_objects < 2:
            raise UserError(f"a fetch problem needs the target and at least one occluder; got {n_objects} objects")
        self.n_objects = int(n_objects)
        self.shapes_fn = shapes_fn
        self.name = name
        self.horizon = int(horizon)
        self.image = int(image)
        self.state_dim = state_dim(self.n_objects)
        self.obs_dim = 2 * self.image ** 2 + 1
        #: the observation starts with an image (depth, segmentation planes): learned guides encode it with a CNN
        self.observation_image = (2, self.image, self.image)
        self.goal = np.array([GOAL_C[0], GOAL_C[1], GOAL_HALF, GOAL_HALF])
        self._cache: tuple[Any, np.ndarray, np.ndarray] | None = None   # (states, depth, seg) last rendered
        self._clouds: tuple[Any, list] | None = None                     # (observation, its object clouds)

    def world(self, s: np.ndarray):
        """The simulator that executes the episode from true state s (``world_factory``'s), or None when
        the model has no world factory (the episode then runs in this model itself)."""
        if self.world_factory is None:
            return None
        return self.world_factory(self, self.check_state(s))

    # ---- generative model ------------------------------------------------------------------------
    def _observe(self, SP: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        if SP.shape == (1, self.state_dim) and SP.dtype == np.float64 and kernels_current():   # the compiled render
            depth, seg = render1(np.ascontiguousarray(SP[0]), self.image)
            self._cache = (SP, depth[None], seg[None])
            if rng is not None:                            # the same draws and operations as below
                return noisy_observation(rng.standard_normal((1, len(depth)))[0], depth, seg, SP[0, -3] >= 0)[None]
            depth, seg = depth[None], seg[None]
        else:
            depth, seg = render(SP, self.image)
        self._cache = (SP, depth, seg)
        B, R = depth.shape
        out = np.empty((B, 2 * R + 1))
        if rng is None:
            out[:, :R] = depth
        else:                                              # depth + N(0, DEPTH_NOISE), at most MAX_DEPTH
            noise = rng.standard_normal((B, R))
            noise *= DEPTH_NOISE
            noise += depth
            np.minimum(noise, MAX_DEPTH, out=out[:, :R])
        out[:, R:2 * R] = seg
        out[:, 2 * R] = global_fields(SP)[:, 0] >= 0
        return out

    def check_state(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if s.shape[-1] != self.state_dim:
            raise UserError(f"{self.name}: a state has {self.state_dim} floats ({self.n_objects} objects); got shape {s.shape}")
        return s

    def check_obs(self, o: np.ndarray) -> np.ndarray:
        split_observation(o, self.image)
        return np.asarray(o, dtype=float)

    def initial_belief(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """b0 from the prior only: scenes of the reference's sampler (target hidden), shapes from the prior."""
        return sample_scenes(rng, self.shapes_fn, self.n_objects, n)

    def initial_observation(self, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        s = self.check_state(s)
        return self._observe(s[None], rng)[0]

    def step(self, s, a, rng):
        s, a = np.asarray(s, dtype=float), np.asarray(a, dtype=float)
        if s.shape == (self.state_dim,) and a.shape == (4,) and mirrors_transition():
            sp, r = transition1(np.ascontiguousarray(s), np.ascontiguousarray(a))   # compiled, the same numbers
            SP = sp[None]
        else:
            SP, R = transition(s[None], a[None])
            sp, r = SP[0], R[0]
        o = self._observe(SP, rng)[0]
        self._cache = (sp, self._cache[1][0], self._cache[2][0])
        return sp, o, float(r), bool(sp[-2] != RUNNING)

    def step_batch(self, S, A, rng):
        S = np.asarray(S, dtype=float)
        SP, R = transition(S, np.broadcast_to(np.asarray(A, dtype=float), (len(S), 4)))
        O = self._observe(SP, rng)
        return SP, O, R, global_fields(SP)[:, 1] != RUNNING

    def outcomes(self, S, a) -> tuple[np.ndarray, np.ndarray]:
        """(rewards (m,), failed (m,)) of one action a in each state of S (m, D), without observations:
        the analytic transition only (compiled, row by row; ``transition`` when the mirror is stale).
        ``failed``: the transition ended the episode in a failure. For POMCPOW's ``belief_check``."""
        S, a = np.asarray(S, dtype=float), np.ascontiguousarray(np.asarray(a, dtype=float))
        if mirrors_transition():
            R, status = np.empty(len(S)), np.empty(len(S))
            for i, s in enumerate(S):
                sp, R[i] = transition1(np.ascontiguousarray(s), a)
                status[i] = global_fields(sp)[1]
        else:
            SP, R = transition(S, np.broadcast_to(a, (len(S), 4)))
            status = global_fields(SP)[:, 1]
        return R, (status != RUNNING) & (status != SUCCESS)

    def _rendered(self, SP: np.ndarray):
        c = self._cache
        if c is not None and c[0] is SP:
            d, g = c[1], c[2]
            return (d[None], g[None]) if SP.ndim == 1 else (d, g)
        return None

    def _clouds_of(self, o: np.ndarray, packed: bool = False):
        """o's object clouds (``pack_clouds``' form when ``packed``), made once per observation object: a
        search tree's nodes keep their labels, so each node's clouds are built once (at most 512 kept)."""
        c = self._clouds
        if not isinstance(c, dict):
            c = self._clouds = {}
        e = c.get(id(o))
        if e is None or e[0] is not o:
            self.check_obs(o)
            if len(c) >= 512:
                c.clear()
            e = c[id(o)] = [o, None, None]
        if packed:
            if e[2] is None:
                e[2] = pack_clouds(e[1]) if e[1] is not None else pack_observation(np.asarray(o, dtype=float),
                                                                                  self.n_objects, self.image)
            return e[2]
        if e[1] is None:
            e[1] = object_clouds(self.check_obs(o), self.n_objects, self.image)
        return e[1]

    def obs_loglik(self, o, S, a, SP) -> np.ndarray:
        SP2 = np.atleast_2d(SP)
        if SP2.ndim == 2 and SP2.shape[1] == self.state_dim and SP2.dtype == np.float64 and kernels_current():
            rendered = self._rendered(SP)
            depth, seg = rendered if rendered is not None else render(SP2, self.image)
            H = hausdorff_batch(self._clouds_of(o, packed=True), SP2, depth, seg, self.image)
            match = (global_fields(SP2)[:, 0] >= 0) == (float(o[-1]) > 0.5)    # log_likelihood's formula
            z = (1 - LIK_FLOOR) * match * np.exp(-0.5 * (H / SIGMA_H) ** 2) + LIK_FLOOR
            return np.log(z)
        clouds = self._clouds_of(o)
        return log_likelihood(o, SP, self.image, self._rendered(SP), clouds)

    def obs_lik(self, o, s, a, sp) -> float:
        if (isinstance(sp, np.ndarray) and sp.shape == (self.state_dim,) and sp.dtype == np.float64
                and kernels_current()):
            c = self._cache                               # one state: the compiled Hausdorff distance
            if c is not None and c[0] is sp:
                depth, seg = c[1], c[2]
            else:
                depth, seg = render1(np.ascontiguousarray(sp), self.image)
            H = hausdorff1(self._clouds_of(o, packed=True), np.ascontiguousarray(sp), depth, seg, self.image)
            match = (sp[-3] >= 0) == (float(o[-1]) > 0.5)   # log_likelihood's formula, in the same operations
            t = H / SIGMA_H
            z = (1 - LIK_FLOOR) * match * math.exp(-0.5 * (t * t)) + LIK_FLOOR
            return math.exp(math.log(z))
        clouds = self._clouds_of(o)
        return math.exp(float(log_likelihood(o, np.asarray(sp)[None], self.image, self._rendered(sp), clouds)[0]))

    def sample_action(self, rng: np.random.Generator, hint: bool = False) -> np.ndarray:
        """A state-free uniform action (kind 50/50; PICK uniform over the objects' region, PLACE of the
        reference's distribution, ``guide.sample_place``: 80 % shelf, 20 % the goal centre). The domain's
        guide (``FetchGuide``) is what POMCPOW uses: it draws against a particle of the node's belief."""
        if rng.random() < 0.5:
            x, y = uniform_in(rng, ((0.55, 0.2), (0.0, 0.2)), ())
            return np.array([PICK, x, y, 0.0])
        return sample_place(rng)

    def policy_proposes(self, actions: np.ndarray) -> np.ndarray:
        """Which actions (..., 4) are of the kind the learned policy proposes: PLACE only (reference; PICK
        stays the random guide's). The VAE learns at the decision points whose action was a PLACE."""
        return np.asarray(actions)[..., 0] > 0.5

    def sample_policy_actions(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n uniform actions of the kind the policy proposes (the reference's PLACE distribution,
        ``guide.place_candidates``: 80 % shelf, 20 % the goal centre; no state, so no feasibility retry),
        the candidates the Q-weighted VAE is trained on."""
        return place_candidates(rng, n) if n else np.zeros((0, 4))

    def node_action(self, node: Any, rng: np.random.Generator, proposal: np.ndarray | None = None) -> np.ndarray:
        """The action a learned guide adds at search node h (reference): with an empty hand a PICK from
        the domain's random guide (on the top face of an object present in a particle of h's belief, the
        hidden target included; the learned policy does not propose picks), while holding a PLACE at the
        learned ``proposal``'s (x, y, delta yaw), or, when there is no proposal, the random guide's PLACE
        (the reference's distribution retried until feasible in a particle of h's belief)."""
        r = self.image ** 2
        if node.o[2 * r] <= 0.5 or proposal is None:
            return FetchGuide().propose_action(node, rng)
        a = np.clip(np.asarray(proposal, dtype=float), self.action_low, self.action_high)
        a[0] = PLACE
        return a

    def is_success(self, s) -> bool:
        return bool(global_fields(np.asarray(s))[1] == SUCCESS)

    def is_terminal(self, s) -> bool:
        return bool(global_fields(np.asarray(s))[1] != RUNNING)

    def rollout(self, s, depth: int, rng: np.random.Generator, record: bool = False) -> Rollout:
        """Random rollout with the domain policy (``policy_action``: PICK on any present object's top face,
        PLACE as the reference), analytic transitions; observations rendered only when recording."""
        value, steps, reached = 0.0, 0, False
        acts, obs, rews = [], [], []
        s = np.asarray(s, dtype=float)
        fast = s.shape == (self.state_dim,) and mirrors_transition()    # compiled transitions, the same numbers
        if fast:
            s = np.ascontiguousarray(s)
        for _ in range(depth):
            if s[-2] != RUNNING:
                break
            a = policy_action(s, rng)
            if fast:
                s, r = transition1(s, np.ascontiguousarray(a, dtype=float))
            else:
                SP, R = transition(s[None], a[None])
                s, r = SP[0], float(R[0])
            value += r
            steps += 1
            if record:
                acts.append(a), rews.append(r), obs.append(self._observe(s[None], rng)[0])
            if s[-2] != RUNNING:
                reached = bool(global_fields(s)[1] == SUCCESS)
                break
        if not record:
            return Rollout(value, steps, reached)
        return Rollout(value, steps, reached, np.asarray(acts, dtype=float).reshape(steps, 4),
                       np.asarray(obs, dtype=float).reshape(steps, self.obs_dim), np.asarray(rews, dtype=float))

    # ---- beliefs from the image ----------------------------------------------------------------
    def observation_proposal(self, o: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """n states that could have produced o, from the prior and o only (never the true state):
        :func:`selflearn.envs.fetch.proposal.observation_proposal`."""
        return observation_proposal(self.check_obs(o), n, rng, self.shapes_fn, self.n_objects, self.image)

    def rejuvenate(self, particles: np.ndarray, a: np.ndarray | None, o: np.ndarray,
                   rng: np.random.Generator) -> np.ndarray:
        """The particle filter's hook after resampling: each particle moved by Metropolis-Hastings steps
        that leave pi(s) ∝ C(s) Z(o | s) invariant (resample-move, Gilks & Berzuini 2001; the prior's
        constraints C and the current image only): :mod:`selflearn.envs.fetch.rejuvenation`."""
        return rejuvenate(self, particles, self.check_obs(o), rng)
