"""Weighted particle beliefs and the bootstrap particle filter for the executed steps (docs/planning.md).

``BootstrapFilter.update(b, a, o, rng)`` is sequential importance resampling (Gordon et al. 1993):

    s'_i ~ T(. | s_i, a)                         (model.step_batch: each particle moves itself)
    w'_i  ∝ w_i * Z(o | s_i, a, s'_i)            (model.obs_loglik: the noise of the particle's own s'_i)
    resample (systematic) when ESS = 1 / sum w'^2 < resample_threshold * n

Particle deprivation (no particle explains o; the reference code lets every weight underflow and then
crashes) is handled in two documented steps, so the filter never collapses to nothing:

1. Weights live in log space and are normalised with log-sum-exp, so they never all underflow to 0:
   the best-explaining particles always keep their weight.
2. Recovery: when the model offers ``observation_proposal(o, n, rng)`` (states that could have produced
   o), the filter compares the belief's predictive likelihood p(o | b) = sum_i w_i Z_i with that of n
   proposal particles, p(o | q) = mean_j Z(o | q_j). If p(o | b) < ``deprivation_ratio`` * p(o | q), the
   belief cannot explain o: the proposal particles join the weighted particle set (weight Z / n each) and
   n particles are resampled from the union, so particles near the truth come back. ``b.recoveries``
   counts these events. When the model declares ``max_loglik`` (an upper bound of log Z over all
   states, 0 for a likelihood that is a probability), the proposal is drawn only when it could change the
   outcome: p(o | q) <= exp(max_loglik), so p(o | b) >= deprivation_ratio * exp(max_loglik) already
   passes the test and the proposal (the costly part of an update on image domains) is skipped; the
   result is the same as drawing it. A model without a proposal keeps step 1 only (and, if even that fails because
   every likelihood is exactly zero, keeps the predicted particles with uniform weights and counts it).

Rejuvenation (optional model hook): resampling copies particles, and a deterministic transition keeps the
copies equal. When the model offers ``rejuvenate(particles, a, o, rng)``, the filter calls it on the
particles right after every resampling (the ESS one and the recovery's), so that each copy moves on: the
*resample-move* algorithm (Gilks & Berzuini 2001), whose move must be a Markov kernel that leaves the
model's posterior invariant (the model documents the density its kernel keeps). The moved particles keep
the uniform weights of the resampled set. A model without the hook behaves exactly as before.

The model's arrays are checked as they enter the filter (``selflearn.plan.contract``): particles of shape
(n, state_dim) with finite entries, log-likelihoods of shape (n,) without NaN or +inf (-inf is a zero
likelihood); a wrong one is a ContractError naming the member. One update checks each array once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selflearn.plan.contract import ContractError, check_loglik, check_particles, shown


@dataclass
class ParticleBelief:
    """Particles (n, state_dim) with normalised weights (n,); ``recoveries`` counts deprivation recoveries."""

    particles: np.ndarray
    weights: np.ndarray
    recoveries: int = 0

    @classmethod
    def uniform(cls, particles: np.ndarray) -> "ParticleBelief":
        n = len(particles)
        return cls(np.asarray(particles, dtype=float), np.full(n, 1.0 / n))

    def __len__(self) -> int:
        return len(self.particles)

    @property
    def ess(self) -> float:
        """Effective sample size 1 / sum w_i^2."""
        return float(1.0 / np.sum(self.weights ** 2))

    def mean(self) -> np.ndarray:
        return self.weights @ self.particles

    def cov(self) -> np.ndarray:
        d = self.particles - self.mean()
        return (self.weights[:, None] * d).T @ d

    def sample_many(self, k: int, rng: np.random.Generator) -> np.ndarray:
        """k states drawn i.i.d. by weight (rows of a new array)."""
        cum = np.cumsum(self.weights)
        idx = np.searchsorted(cum, rng.random(k) * cum[-1], side="right")
        return self.particles[np.minimum(idx, len(cum) - 1)]

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return self.sample_many(1, rng)[0]


def systematic_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of n draws by systematic resampling (one uniform offset, n evenly spaced pointers)."""
    cum = np.cumsum(weights)
    cum /= cum[-1]
    positions = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(cum, positions, side="right"), len(weights) - 1)


def _normalise(logw: np.ndarray) -> np.ndarray:
    w = np.exp(logw - np.max(logw))
    return w / w.sum()


def _logsumexp(x: np.ndarray) -> float:
    m = float(np.max(x))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(x - m))))


class BootstrapFilter:
    """Bootstrap particle filter over a :class:`~selflearn.plan.model.POMDPModel` (see module docstring).

    Defaults: 100 particles (docs/planning.md), resampling below ESS = n/2, deprivation ratio 1e-5.
    """

    def __init__(self, model, n_particles: int = 100, resample_threshold: float = 0.5,
                 deprivation_ratio: float = 1e-5, recover: bool = True):
        if n_particles < 1:
            raise ValueError(f"n_particles must be >= 1, got {n_particles}")
        self.model = model
        self.n = int(n_particles)
        self.resample_threshold = float(resample_threshold)
        self.log_ratio = float(np.log(deprivation_ratio))
        self.recover = recover and hasattr(model, "observation_proposal")

    def initial(self, o0: np.ndarray | None, rng: np.random.Generator) -> ParticleBelief:
        """b0 from the model, conditioned on o_0 when there is one (weights Z(o_0 | s))."""
        sdim = self.model.state_dim
        belief = ParticleBelief.uniform(check_particles(self.model.initial_belief(self.n, rng), self.n, sdim,
                                                        "initial_belief"))
        if o0 is None:
            return belief
        P = belief.particles
        return self._correct(belief, P, check_loglik(self.model.obs_loglik(o0, P, None, P), self.n), o0, rng, None)

    def update(self, belief: ParticleBelief, a: np.ndarray, o: np.ndarray, rng: np.random.Generator) -> ParticleBelief:
        P = belief.particles
        out = self.model.step_batch(P, np.asarray(a, dtype=float), rng)         # s'_i ~ T(. | s_i, a)
        n = len(P)
        if not isinstance(out, (tuple, list)) or len(out) != 4:
            raise ContractError(f"step_batch(S, A, rng) returned {shown(out)}; it must return the four arrays "
                                f"(S', O, R, terminal) for the {n} particles of S")
        SP = check_particles(out[0], n, self.model.state_dim, "step_batch", "the next states S'")  # per executed step
        loglik = check_loglik(self.model.obs_loglik(o, P, a, SP), n)              # log Z(o | s_i, a, s'_i)
        prior = ParticleBelief(SP, belief.weights, belief.recoveries)
        return self._correct(prior, SP, loglik, o, rng, a)

    def _correct(self, prior: ParticleBelief, SP: np.ndarray, loglik: np.ndarray, o: np.ndarray,
                 rng: np.random.Generator, a: np.ndarray | None = None) -> ParticleBelief:
        recoveries = prior.recoveries
        with np.errstate(divide="ignore"):
            logw = np.log(prior.weights) + loglik                                 # w'_i ∝ w_i Z_i
        log_pred = _logsumexp(logw)                                               # log p(o | b)
        bound = getattr(self.model, "max_loglik", None)
        surely_explained = bound is not None and np.isfinite(log_pred) and log_pred >= bound + self.log_ratio
        if self.recover and not surely_explained:
            Q = check_particles(self.model.observation_proposal(o, self.n, rng), self.n, self.model.state_dim,
                                "observation_proposal", "the proposed states")
            logq = check_loglik(self.model.obs_loglik(o, Q, None, Q), self.n)
            log_pred_q = _logsumexp(logq) - np.log(self.n)                        # log p(o | proposal)
            if not np.isfinite(log_pred) or log_pred < log_pred_q + self.log_ratio:
                union = np.concatenate([SP, Q])
                union_logw = np.concatenate([logw, logq - np.log(self.n)])
                idx = systematic_resample(_normalise(union_logw), self.n, rng)
                return ParticleBelief(self._moved(union[idx].copy(), a, o, rng), np.full(self.n, 1.0 / self.n),
                                      recoveries + 1)
        if not np.isfinite(log_pred):  # every likelihood exactly zero and nothing to recover from
            return ParticleBelief(SP, np.full(len(SP), 1.0 / len(SP)), recoveries + 1)
        w = _normalise(logw)
        if 1.0 / np.sum(w ** 2) < self.resample_threshold * len(w):
            idx = systematic_resample(w, self.n, rng)
            return ParticleBelief(self._moved(SP[idx].copy(), a, o, rng), np.full(self.n, 1.0 / self.n), recoveries)
        return ParticleBelief(SP, w, recoveries)

    def _moved(self, particles: np.ndarray, a, o: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Resampled particles after the model's ``rejuvenate`` hook (resample-move), or as they are."""
        move = getattr(self.model, "rejuvenate", None)
        if move is None:
            return particles
        # s_i <- s'_i ~ K(s_i, .), a kernel with  integral pi(s) K(s, s') ds = pi(s')  (resample-move)
        return check_particles(move(particles, a, o, rng), self.n, self.model.state_dim, "rejuvenate",
                               "the rejuvenated particles")
