"""EG, EGC, OU, OUA: statistics and schedules (paper sections 2 and 4), and the validity rule."""

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.rl.explore import (EpsilonGreedy, EpsilonGreedyContinuous, OrnsteinUhlenbeck, OrnsteinUhlenbeckAnnealed,
                                  linear, ou_trace)
from selflearn.rl.rules import check_method_explore as check_combination

GREEDY_D = 3


def greedy_discrete(x):
    return GREEDY_D


def greedy_continuous(x):
    return np.full(2, 0.25, dtype=np.float32)


def test_linear_schedule_fixed_decrement():
    assert linear(0, 1.0, 0.1, 100) == 1.0
    assert linear(50, 1.0, 0.1, 100) == pytest.approx(0.55)
    assert linear(100, 1.0, 0.1, 100) == pytest.approx(0.1)
    assert linear(10_000, 1.0, 0.1, 100) == pytest.approx(0.1)
    steps = [linear(t, 1.0, 0.0, 10) for t in range(11)]
    assert np.allclose(np.diff(steps), -0.1)


def test_eg_random_share_follows_epsilon():
    eg = EpsilonGreedy(5, np.random.default_rng(0), start=1.0, end=0.2, decay_steps=1000)
    early = [eg.select(greedy_discrete, None, 0) for _ in range(5000)]
    counts = np.bincount(early, minlength=5)
    assert np.all(np.abs(counts / 5000 - 0.2) < 0.03)            # eps = 1: uniform over 5 actions
    late = np.array([eg.select(greedy_discrete, None, 10_000) for _ in range(10_000)])
    # eps = 0.2: non-greedy share = 0.2 * 4/5 = 0.16
    assert abs((late != GREEDY_D).mean() - 0.16) < 0.015
    eg0 = EpsilonGreedy(5, np.random.default_rng(0), start=0.0, end=0.0, decay_steps=1)
    assert all(eg0.select(greedy_discrete, None, t) == GREEDY_D for t in range(200))


def test_egc_draws_every_component_uniformly_with_probability_epsilon():
    egc = EpsilonGreedyContinuous(2, np.random.default_rng(1), start=0.5, end=0.5, decay_steps=1)
    acts = np.array([egc.select(greedy_continuous, None, 0) for _ in range(20_000)])
    is_policy = np.all(acts == 0.25, axis=1)
    assert abs(is_policy.mean() - 0.5) < 0.02
    rand = acts[~is_policy]
    assert rand.min() >= -1 and rand.max() <= 1
    assert np.allclose(rand.mean(axis=0), 0.0, atol=0.03)
    assert np.allclose(rand.var(axis=0), 1 / 3, atol=0.02)      # U(-1, 1) variance
    assert abs(np.corrcoef(rand.T)[0, 1]) < 0.05                 # components drawn independently
    assert egc.level(0) == 0.5


def test_ou_stationary_statistics_and_reset():
    theta, sigma = 0.15, 0.3
    x = ou_trace(200_000, theta=theta, sigma=sigma, seed=0)
    # discrete OU x' = (1 - theta) x + sigma N: stationary var sigma^2 / (1 - (1 - theta)^2), lag-1 corr 1 - theta
    assert x[10_000:].var() == pytest.approx(sigma ** 2 / (1 - (1 - theta) ** 2), rel=0.05)
    assert np.corrcoef(x[10_001:], x[10_000:-1])[0, 1] == pytest.approx(1 - theta, abs=0.01)
    assert abs(x[10_000:].mean()) < 0.05
    first = np.array([ou_trace(1, seed=s)[0] for s in range(4000)])  # x_0 = 0 -> x_1 ~ N(0, sigma^2)
    assert first.std() == pytest.approx(sigma, rel=0.05)
    ou = OrnsteinUhlenbeck(1, np.random.default_rng(0))
    for _ in range(10):
        ou.select(lambda x: np.zeros(1, np.float32), None, 0)
    ou.reset()
    assert ou.process.x.tolist() == [0.0]


def test_ou_theta_versus_sigma_changes_the_drift():
    slow = ou_trace(50_000, theta=0.15, sigma=0.3, seed=2)
    fast = ou_trace(50_000, theta=0.6, sigma=0.3, seed=2)
    assert np.corrcoef(fast[1:], fast[:-1])[0, 1] < np.corrcoef(slow[1:], slow[:-1])[0, 1]
    assert fast.var() < slow.var()


def test_ou_action_is_clipped_policy_plus_noise():
    ou = OrnsteinUhlenbeck(2, np.random.default_rng(0), sigma=5.0)
    a = np.array([ou.select(greedy_continuous, None, 0) for _ in range(100)])
    assert a.min() >= -1 and a.max() <= 1 and a.dtype == np.float32


def test_oua_is_ou_times_a_linear_factor():
    plain = ou_trace(1000, seed=3)
    annealed = ou_trace(1000, seed=3, anneal_steps=500)
    factor = np.array([linear(t, 1.0, 0.0, 500) for t in range(1000)])
    assert np.allclose(annealed, plain * factor)
    assert np.all(annealed[500:] == 0)
    oua = OrnsteinUhlenbeckAnnealed(1, np.random.default_rng(0), decay_steps=100)
    assert oua.level(0) == 1.0 and oua.level(50) == pytest.approx(0.5) and oua.level(200) == 0.0
    zero = lambda x: np.zeros(1, np.float32)  # noqa: E731
    assert oua.select(zero, None, 500).tolist() == [0.0]          # annealed away: greedy


def test_state_round_trip():
    a = OrnsteinUhlenbeck(2, np.random.default_rng(7))
    for _ in range(5):
        a.select(greedy_continuous, None, 0)
    b = OrnsteinUhlenbeck(2, np.random.default_rng(99))
    b.load_state(a.state())
    assert np.array_equal(a.select(greedy_continuous, None, 0), b.select(greedy_continuous, None, 0))


def test_validity_rule():
    for m in ("dqn", "ddqn"):
        check_combination(m, "eg")
        for e in ("egc", "ou", "oua"):
            with pytest.raises(UserError, match="goes with ddpg"):
                check_combination(m, e)
    for e in ("egc", "ou", "oua"):
        check_combination("ddpg", e)
    with pytest.raises(UserError, match="ddpg takes --explore egc or ou or oua"):
        check_combination("ddpg", "eg")
    with pytest.raises(UserError, match="unknown exploration"):
        check_combination("dqn", "boltzmann")
