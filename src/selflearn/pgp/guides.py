"""Learned guides for POMCPOW: PGP, SF-PGP and IGP (PGP slides 13-22), behind the planner's guide interface.

``LearnedGuide(checkpoint)`` answers POMCPOW's two questions with the trained ``GuideModel``:

* ``value(node, s')``: the node's history h_t is encoded *incrementally*: its parent's cached per-layer
  keys/values plus one token (a_t, o_t) (``HistoryNet.encode_step``), which equals encoding the whole
  history; the result is kept in ``node.cache`` for the node's own children and action proposals. The
  estimate is ``value_scale * sigmoid(a V(h) + b)`` with the checkpoint's monotone calibration (identity
  for IGP, whose V is trained as a success probability); ``value_scale`` defaults to 100, the goal
  reward. No rollout is run.
* ``propose_action(node)``: new actions come from the VAE policy, one decoder pass ``a = dec(z_h, u)``,
  ``u ~ N(0, I)``; ``proposals`` (default 8) are decoded in one batched call the first time a node is
  widened and kept in ``node.cache``. Every ``uniform_every``-th new action (ref: every 4th) is the
  model's uniform action instead. The decoder works in the action box's normalised units and
  ``FastEncoder.decode`` maps its output back to the domain's (``pgp.networks.ActionNorm``; identity for
  checkpoints saved without the box). Decoded actions are clipped to the domain (``model.clip_action`` if
  it has one, else the action box).
* ``begin_step(tree)``: encodes the executed prefix once per step (the root's cache), incrementally from
  the previous step's root when the episode grew by one executed step.

Inside the tree the network runs as ``FastEncoder``, a float32 numpy copy of the trained weights (one
node at a time, where torch's per-call overhead would dominate; equal to the torch model up to float
rounding). Random numbers come from the planner's numpy Generator, so the same seed gives the same
episode. ``use_value=False`` / ``use_policy=False`` turn either half off (ablations).

The factories ``igp``, ``sf-pgp`` and ``pgp`` register themselves in
:data:`selflearn.plan.registry.PLANNERS` (learned: they need ``--model DIR``, which ``validate_model``
checks in the driver, and their stored results are keyed by the hash of ``model_identity``: the
model's settings and weights, so that retraining the same model gives the same keys).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.pgp.checkpoint import CONFIG, WEIGHTS, Checkpoint, load_checkpoint, resolve_model_dir
from selflearn.pgp.checkpoint import model_identity as checkpoint_identity
from selflearn.pgp.networks import FastEncoder
from selflearn.plan.guide import random_rollout
from selflearn.plan.registry import PLANNERS

#: the calibrated logit a V(h) + b is clipped to +-LOGIT_CLIP before the sigmoid: sigmoid(60) = 1 - 9e-27
#: is 1 in float64 already, and the clip keeps math.exp from overflowing on a wild score
LOGIT_CLIP = 60.0
#: the guide values a node by VALUE_SCALE * p(success): light-dark's goal reward
VALUE_SCALE = 100.0
#: every UNIFORM_EVERY-th new action of a node is the model's uniform action (ref: every 4th)
UNIFORM_EVERY = 4
#: VAE actions decoded in one batched call the first time a node is widened
PROPOSALS = 8


class LearnedGuide:
    def __init__(self, checkpoint: Checkpoint, value_scale: float = VALUE_SCALE, uniform_every: int = UNIFORM_EVERY,
                 proposals: int = PROPOSALS, first_step_hint: bool = False, use_value: bool = True, use_policy: bool = True):
        self.ck = checkpoint
        self.method = checkpoint.method
        self.fast = FastEncoder(checkpoint.model.eval())  # numpy copy of the trained weights
        self.a = float(checkpoint.calibration.get("a", 1.0))
        self.b = float(checkpoint.calibration.get("b", 0.0))
        self.value_scale = float(value_scale)
        self.uniform_every = int(uniform_every)
        self.proposals = max(int(proposals), 1)
        self.first_step_hint = bool(first_step_hint)
        self.use_value, self.use_policy = use_value, use_policy
        self.latent = checkpoint.model.vae.latent_dim
        #: how often each part ran (encodings, values, decoder calls, uniform actions, rollouts): what a
        #: profile of the guide's cost reads, and how the tests see that a learned V replaced the rollouts
        self.calls = dict(encode=0, value=0, decode=0, uniform=0, rollout=0)
        self._executed = None  # (goal, actions, observations, encoding) of the last root, for begin_step

    # ---- encodings ----------------------------------------------------------------------------------
    def begin_step(self, tree: Any) -> None:
        """Encode the executed prefix (the root) once per step: one new token when the episode only grew by
        the last executed step since the previous call, the whole history otherwise."""
        acts, obs = tree.root.history()
        want = self.ck.model.cfg.obs_dim
        if obs.shape[-1] != want:
            raise UserError(f"the {self.method!r} model reads observations of {want} floats; this domain's have "
                            f"{obs.shape[-1]} (a model trained on another domain); train one on this domain")
        last = self._executed
        if (last is not None and len(acts) == len(last[1]) + 1 and np.array_equal(last[0], tree.goal)
                and np.array_equal(last[1], acts[:-1]) and np.array_equal(last[2], obs[:-1])):
            state = self.fast.step(last[3], acts[-1], obs[-1])
        else:
            state = self.fast.encode(tree.goal, acts, obs)
        self._executed = (np.array(tree.goal, copy=True), acts, obs, state)
        tree.root.cache["enc"] = state
        self.calls["encode"] += 1

    def encoding(self, node: Any):
        """The node's encoding state, from its parent's cached state plus one step (recursively if needed)."""
        enc = node.cache.get("enc")
        if enc is not None:
            return enc
        parent = node.parent_obs
        if parent is None:  # a root that begin_step did not see
            acts, obs = node.history()
            enc = self.fast.encode(node.tree.goal, acts, obs)
        else:
            enc = self.fast.step(self.encoding(parent), node.a, node.o)  # parent's keys/values + (a_t, o_t)
        self.calls["encode"] += 1
        node.cache["enc"] = enc
        return enc

    # ---- the guide interface ------------------------------------------------------------------------
    def value(self, node: Any, state: np.ndarray, rng: np.random.Generator):
        if not self.use_value:  # ablation: learned policy, random rollouts
            self.calls["rollout"] += 1
            return random_rollout(node.tree.model, state, node.steps_left, rng, node.tree.recording)
        v = self.fast.value(self.encoding(node)[0])
        self.calls["value"] += 1
        logit = max(min(self.a * v + self.b, LOGIT_CLIP), -LOGIT_CLIP)
        p = 1.0 / (1.0 + math.exp(-logit))  # calibrated success probability sigmoid(a V + b)
        return self.value_scale * p

    def propose_action(self, node: Any, rng: np.random.Generator) -> np.ndarray:
        k = node.cache.get("n_new", 0)
        node.cache["n_new"] = k + 1
        model = node.tree.model
        adapt = getattr(model, "node_action", None)  # a domain that decides which actions the policy may propose
        if not self.use_policy or (self.uniform_every > 0 and k % self.uniform_every == self.uniform_every - 1):
            self.calls["uniform"] += 1  # every 4th new action is uniform (ref)
            if adapt is not None:
                return adapt(node, rng, None)
            return model.sample_action(rng, hint=self.first_step_hint and node.step == 0)
        queue = node.cache.get("proposals")
        if not queue:
            queue = node.cache["proposals"] = self._decode(node, rng)
        a = queue.pop()
        return a if adapt is None else adapt(node, rng, a)

    def _decode(self, node: Any, rng: np.random.Generator) -> list[np.ndarray]:
        z = self.encoding(node)[0]
        acts = self.fast.decode(z, rng.standard_normal((self.proposals, self.latent))).astype(float)  # a = dec(z, u)
        self.calls["decode"] += 1
        model = node.tree.model
        clip = getattr(model, "clip_action", None)
        if clip is not None:
            out = [np.asarray(clip(a), dtype=float) for a in acts]
        else:
            low, high = np.asarray(model.action_low, float), np.asarray(model.action_high, float)
            out = [np.clip(a, low, high) for a in acts]
        return out[::-1]  # popped from the end: first decoded first


_CACHE: dict[tuple[str, str, int, int], Checkpoint] = {}


def load_guide_checkpoint(model_dir: str | Path, method: str) -> Checkpoint:
    """Load (once per process and file version) the checkpoint of ``method`` from ``model_dir`` (or
    ``model_dir/<method>``); a retrained model (new file times or sizes) is loaded again."""
    directory = Path(resolve_model_dir(model_dir, method))
    stamp = [os.stat(f) for f in (directory / CONFIG, directory / WEIGHTS) if f.exists()]
    key = (str(directory.resolve()), method, sum(st.st_mtime_ns for st in stamp), sum(st.st_size for st in stamp))
    if key not in _CACHE:
        _CACHE[key] = load_checkpoint(directory, method)
    return _CACHE[key]


def make_guide(method: str, model_dir: str | Path, params: Any = None, **options: Any) -> LearnedGuide:
    """The guide of ``method`` (``pgp``, ``sf-pgp``, ``igp``) from a checkpoint folder."""
    ck = load_guide_checkpoint(model_dir, method)
    hint = bool(getattr(params, "first_step_hint", False)) if params is not None else False
    return LearnedGuide(ck, first_step_hint=hint, **options)


def validate_model(name: str, model_dir: str) -> None:
    """Load the checkpoint once in the driver: a missing, corrupt or mismatched one is one UserError."""
    load_guide_checkpoint(model_dir, name)


def check_model_domain(name: str, model_dir: str, domain: str) -> None:
    """A model trained on one domain's histories, asked to plan on another, is one UserError."""
    trained_on = load_guide_checkpoint(model_dir, name).dataset.get("domain")
    if isinstance(trained_on, str) and trained_on != domain:
        raise UserError(f"the {name!r} model in {str(model_dir)!r} was trained on domain {trained_on!r}, not "
                        f"{domain!r}; train one on {domain!r} with 'selflearn pgp collect|train --domain {domain}'")


def model_files(name: str, model_dir: str) -> list[Path]:
    """The files of the model of ``name`` (its weights and config), whose hash keyed its stored results
    before ``model_identity``: ``partB.evaluator`` adopts the results a store holds under it."""
    directory = Path(resolve_model_dir(model_dir, name))
    return [directory / CONFIG, directory / WEIGHTS]


def model_identity(name: str, model_dir: str) -> bytes:
    """What the model of ``name`` is (its settings and weights, not the run that made it: see
    ``checkpoint.model_identity``); its stored results are keyed by this."""
    return checkpoint_identity(resolve_model_dir(model_dir, name))


_LEARNED = dict(needs_model=True, validate=validate_model, model_identity=model_identity, model_files=model_files,
                check_domain=check_model_domain)


@PLANNERS.register("igp", description="IGP: imitation VAE policy and a value regressed on episode outcomes", **_LEARNED)
def igp_guide(domain: Any, params: Any, model_dir: str | None) -> LearnedGuide:
    """Planner factory: IGP (imitation policy, regressed value)."""
    return make_guide("igp", model_dir, params)


@PLANNERS.register("sf-pgp", description="SF-PGP: PGP trained on success-vs-failure preferences only", **_LEARNED)
def sfpgp_guide(domain: Any, params: Any, model_dir: str | None) -> LearnedGuide:
    """Planner factory: SF-PGP (success-vs-failure preferences only)."""
    return make_guide("sf-pgp", model_dir, params)


@PLANNERS.register("pgp", description="PGP: Preference-V values new nodes, the Q-weighted VAE proposes actions",
                   **_LEARNED)
def pgp_guide(domain: Any, params: Any, model_dir: str | None) -> LearnedGuide:
    """Planner factory: PGP."""
    return make_guide("pgp", model_dir, params)
