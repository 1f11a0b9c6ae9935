"""The shared value checks: seed range, finite numbers in an interval, memory that must fit."""

import math

import pytest

from selflearn.core.errors import UserError
from selflearn.core.limits import MAX_SEED, available_memory_bytes, check_memory, check_number, check_seed, format_bytes


def test_seeds_are_whole_numbers_in_range_including_paired_seeds():
    assert check_seed(0) == 0 and check_seed(MAX_SEED) == MAX_SEED
    assert check_seed(MAX_SEED - 9, count=10) == MAX_SEED - 9
    for bad in (-1, MAX_SEED + 1, 12345678901234567890, 1.5, "3", True, None):
        with pytest.raises(UserError, match="--seed must be"):
            check_seed(bad)
    with pytest.raises(UserError, match=r"with 10 paired seeds, 4294967290\.\.4294967299"):
        check_seed(MAX_SEED - 5, count=10)


@pytest.mark.parametrize("value, kw, ok", [
    (0.5, dict(low=0, high=1), True),
    (0.0, dict(low=0, low_open=True), False),
    (1.0, dict(low=0, high=1, high_open=True), False),
    (1.0, dict(low=0, high=1), True),
    (-0.1, dict(low=0), False),
    (math.nan, {}, False),
    (math.inf, dict(low=0), False),
    (-math.inf, {}, False),
    ("abc", {}, False),
])
def test_numbers_must_be_finite_and_in_their_interval(value, kw, ok):
    if ok:
        assert check_number(value, "lr", **kw) == float(value)
    else:
        with pytest.raises(UserError, match=r"^lr must be"):
            check_number(value, "lr", **kw)


def test_interval_is_named_in_the_message():
    with pytest.raises(UserError, match=r"gamma must be in \[0, 1\], got 1.5"):
        check_number(1.5, "gamma", low=0, high=1)
    with pytest.raises(UserError, match=r"tau must be a finite number in \(0, 1\], got nan"):
        check_number(math.nan, "tau", low=0, high=1, low_open=True)


def test_memory_that_cannot_fit_is_refused_before_allocation():
    check_memory(10 * 2**20, "a run", "reduce --capacity", available=2**30)
    with pytest.raises(UserError, match=r"a run needs about 2.0 GiB of memory but this machine has 1.0 GiB available; "
                                        r"reduce --capacity"):
        check_memory(2 * 2**30, "a run", "reduce --capacity", available=2**30)
    avail = available_memory_bytes()
    assert avail is None or avail > 0
    assert format_bytes(512) == "512 B" and format_bytes(3 * 2**40) == "3.0 TiB"


def test_a_run_that_cannot_fit_is_refused_from_its_estimate():
    import gymnasium as gym
    import numpy as np

    from selflearn.rl.footprint import check_run_fits, estimate_run_bytes, mlp_params

    assert mlp_params(3, 2, [4]) == 3 * 4 + 4 + 4 * 2 + 2
    env = gym.make("CartPole-v1")
    est = estimate_run_bytes(env, 100_000, [64, 64], 64, actor_critic=False, prioritized=False)
    assert 4e6 < est["replay"] < 2e7 and est["networks"] < 1e6  # 100k x (2x4 obs + ...) floats: a few MB
    check_run_fits(env, 100_000, [64, 64], 64, False, True, available=2**30)  # the defaults fit in 1 GiB
    with pytest.raises(UserError, match=r"the replay memory.*lower --capacity \(now 100000000000\)"):
        check_run_fits(env, 100_000_000_000, [64, 64], 64, False, False, available=2**34)
    with pytest.raises(UserError, match=r"the networks.*narrower --hidden layers \(now 200000,200000\)"):
        check_run_fits(env, 1000, [200000, 200000], 64, True, False, available=2**34)
    wide = gym.spaces.Box(0, 1, (100_000,), np.float32)
    big_obs = type("E", (), {"observation_space": wide, "action_space": gym.spaces.Discrete(4)})()
    with pytest.raises(UserError, match="replay memory"):
        check_run_fits(big_obs, 100_000, [64, 64], 64, False, False, available=2**34)
