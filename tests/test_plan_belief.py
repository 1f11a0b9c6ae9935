"""Particle belief and bootstrap filter: exact posterior on a linear Gaussian model, deprivation remedy."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from selflearn.envs.lightdark import LightDark
from selflearn.plan.belief import BootstrapFilter, ParticleBelief, systematic_resample


class LinearGaussian:
    """x' = x + a + N(0, q), o = x' + N(0, r), b0 = N(m0, p0): the Kalman filter's exact case (1-D)."""

    state_dim = action_dim = obs_dim = 1
    discount, horizon = 1.0, 10
    goal = np.zeros(0)

    def __init__(self, q=0.3, r=0.5, m0=1.0, p0=2.0):
        self.q, self.r, self.m0, self.p0 = q, r, m0, p0

    def initial_belief(self, n, rng):
        return self.m0 + np.sqrt(self.p0) * rng.standard_normal((n, 1))

    def step_batch(self, S, A, rng):
        SP = S + A + np.sqrt(self.q) * rng.standard_normal(S.shape)
        return SP, SP + np.sqrt(self.r) * rng.standard_normal(S.shape), np.zeros(len(S)), np.zeros(len(S), bool)

    def obs_loglik(self, o, S, a, SP):
        return -0.5 * np.sum((SP - o) ** 2, axis=1) / self.r - 0.5 * np.log(2 * np.pi * self.r)


def kalman(model, actions, observations):
    m, p = model.m0, model.p0
    m, p = m + p / (p + model.r) * (observations[0] - m), p * model.r / (p + model.r)   # o_0
    for a, o in zip(actions, observations[1:]):
        m, p = m + a, p + model.q                                                    # predict
        k = p / (p + model.r)
        m, p = m + k * (o - m), (1 - k) * p                                          # correct
    return m, p


def test_particle_filter_matches_the_kalman_posterior():
    model = LinearGaussian()
    rng = np.random.default_rng(0)
    actions = [0.5, -1.0, 0.2, 0.0, 1.0]
    x = np.array([1.7])
    observations = [x + np.sqrt(model.r) * rng.standard_normal(1)]
    for a in actions:
        x = x + a + np.sqrt(model.q) * rng.standard_normal(1)
        observations.append(x + np.sqrt(model.r) * rng.standard_normal(1))
    pf = BootstrapFilter(model, n_particles=40000)
    b = pf.initial(observations[0], rng)
    for a, o in zip(actions, observations[1:]):
        b = pf.update(b, np.array([a]), o, rng)
    m, p = kalman(model, actions, [float(o[0]) for o in observations])
    assert b.mean()[0] == pytest.approx(m, abs=4 * np.sqrt(p / 40000) + 0.01)
    assert b.cov()[0, 0] == pytest.approx(p, rel=0.05)
    assert b.recoveries == 0 and np.isclose(b.weights.sum(), 1.0)


def test_deprivation_recovers_instead_of_collapsing():
    """All particles at a wrong place; a precise observation elsewhere brings particles back near it."""
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(0)
    pf = BootstrapFilter(m, n_particles=100)
    wrong = ParticleBelief.uniform(np.tile([[3.0, 2.0]], (100, 1)))
    truth = np.array([4.0, 0.0])
    o = truth + np.sqrt(0.001) * rng.standard_normal(2)       # a precise observation at the light
    b = pf.update(wrong, np.array([1.0, 0.0]), o, rng)        # the particles predict (4, 2): 2 away
    assert b.recoveries == 1
    assert np.all(np.isfinite(b.weights)) and np.isclose(b.weights.sum(), 1.0)
    assert np.linalg.norm(b.mean() - truth) < 0.1


def test_without_a_proposal_log_weights_keep_the_best_particle():
    model = LinearGaussian(r=1e-4)
    pf = BootstrapFilter(model, n_particles=50)
    b = ParticleBelief.uniform(np.linspace(0, 1, 50)[:, None])
    b = pf.update(b, np.array([0.0]), np.array([40.0]), np.random.default_rng(0))  # likelihoods underflow
    assert np.all(np.isfinite(b.weights)) and np.isclose(b.weights.sum(), 1.0)
    assert b.mean()[0] > 0.5   # the particles nearest the observation won


def test_accurate_beliefs_are_not_replaced():
    """A belief that explains the observation is filtered normally (no recovery), even at the light."""
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(1)
    pf = BootstrapFilter(m, n_particles=100)
    truth = np.array([4.0, 0.0])
    for _ in range(20):
        prior = ParticleBelief.uniform(truth - [1.0, 0.0] + 0.3 * rng.standard_normal((100, 2)))
        o = truth + np.sqrt(0.001) * rng.standard_normal(2)
        b = pf.update(prior, np.array([1.0, 0.0]), o, rng)
        assert b.recoveries == 0
        assert np.linalg.norm(b.mean() - truth) < 0.3


@settings(max_examples=40, deadline=None)
@given(ox=st.floats(-50, 50), oy=st.floats(-50, 50), seed=st.integers(0, 2**16))
def test_weights_stay_normalised_for_any_observation(ox, oy, seed):
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(seed)
    pf = BootstrapFilter(m, n_particles=30)
    b = pf.initial(np.array([ox, oy]), rng)
    b = pf.update(b, np.array([1.0, -1.0]), np.array([oy, ox]), rng)
    assert b.particles.shape == (30, 2) and np.all(np.isfinite(b.particles))
    assert np.all(b.weights >= 0) and np.isclose(b.weights.sum(), 1.0)


def test_systematic_resampling_is_proportional():
    w = np.array([0.5, 0.25, 0.125, 0.125])
    idx = systematic_resample(w, 8, np.random.default_rng(0))
    assert np.bincount(idx, minlength=4).tolist() == [4, 2, 1, 1]
