"""Bit-flip and the paper's pendulum (paper section 5.1): spaces, rewards, targets, goal form, check_env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.pendulum import PendulumEnv, angle_normalize
from gymnasium.utils.env_checker import check_env

import selflearn  # noqa: F401  (registers the ids)
from selflearn.envs.bitflip import BitFlipEnv, bitflip_reward, table_target
from selflearn.envs.pendulum import PaperPendulumEnv
from selflearn.core.errors import UserError


@pytest.mark.parametrize("kwargs", [dict(), dict(goal_conditioned=True), dict(target="random", reward="shaped"),
                                    dict(n_bits=1), dict(end_on_success=True)])
def test_bitflip_passes_check_env(kwargs):
    check_env(BitFlipEnv(**kwargs), skip_render_check=True)


def test_pendulum_passes_check_env():
    check_env(PaperPendulumEnv(), skip_render_check=True)
    check_env(PaperPendulumEnv(reward="non-shaped"), skip_render_check=True)


def test_registered_ids():
    env = gym.make("selflearn/BitFlip-v0", n_bits=5)
    assert env.action_space == gym.spaces.Discrete(5)
    pend = gym.make("selflearn/Pendulum-v0")
    assert pend.spec.max_episode_steps == 300
    pend.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        *_, term, trunc, _ = pend.step(np.zeros(1, np.float32))
        if term or trunc:
            break
    assert steps == 300


def test_bitflip_spaces_and_flip():
    env = BitFlipEnv(n_bits=4)
    assert env.action_space == gym.spaces.Discrete(4)
    assert env.observation_space == gym.spaces.MultiBinary(4)
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [0, 0, 0, 0]
    obs, *_ = env.step(2)
    assert obs.tolist() == [0, 0, 1, 0]
    obs, *_ = env.step(2)
    assert obs.tolist() == [0, 0, 0, 0]


def test_table_target_is_fixed_per_n_and_never_zero():
    for n in (1, 2, 5, 8, 20):
        t = table_target(n)
        assert t.any() and t.shape == (n,)
        a, b = BitFlipEnv(n_bits=n), BitFlipEnv(n_bits=n)
        a.reset(seed=1)
        b.reset(seed=99)
        assert np.array_equal(a.goal, t) and np.array_equal(b.goal, t)
    assert not np.array_equal(table_target(8), table_target(9)[:8]) or not np.array_equal(table_target(10), table_target(11)[:10])


def test_random_target_varies_per_episode_and_is_seeded():
    env = BitFlipEnv(n_bits=10, target="random")
    env.reset(seed=3)
    goals = [env.goal.copy()] + [env.reset()[0] is not None and env.goal.copy() for _ in range(5)]
    assert all(g.any() for g in goals)
    assert len({g.tobytes() for g in goals}) > 1
    env2 = BitFlipEnv(n_bits=10, target="random")
    env2.reset(seed=3)
    assert np.array_equal(env2.goal, goals[0])


def _walk_to_target(env):
    """Flip the target's one bits in order; returns the rewards and infos."""
    env.reset(seed=0)
    out = []
    for k in np.flatnonzero(env.goal):
        _, r, term, trunc, info = env.step(int(k))
        out.append((r, term, trunc, info["is_success"]))
    return out


def test_non_shaped_reward():
    env = BitFlipEnv(n_bits=6)
    steps = _walk_to_target(env)
    assert [r for r, *_ in steps[:-1]] == [-1.0] * (len(steps) - 1)
    assert steps[-1][0] == 1.0 and steps[-1][3] is True


def test_shaped_reward_counts_equal_bits_over_n_minus_1():
    env = BitFlipEnv(n_bits=5, reward="shaped")
    env.reset(seed=0)
    goal = env.goal
    k = int(np.flatnonzero(goal == 0)[0]) if (goal == 0).any() else 0
    _, r, *_ = env.step(k)
    state = np.zeros(5, dtype=np.int8)
    state[k] ^= 1
    assert r == pytest.approx((state == goal).sum() / 4)
    assert BitFlipEnv(n_bits=1, reward="shaped").compute_reward(np.array([1]), np.array([1])) == 1.0


def test_training_episode_lasts_200_flips_unless_end_on_success():
    env = BitFlipEnv(n_bits=3)
    env.reset(seed=0)
    n = 0
    while True:
        n += 1
        *_, term, trunc, _ = env.step(0)
        if term or trunc:
            break
    assert n == 200 and trunc and not term
    env = BitFlipEnv(n_bits=3, end_on_success=True)
    steps = _walk_to_target(env)
    assert steps[-1][1] is True  # terminated on success


def test_goal_conditioned_observation_and_vectorised_compute_reward():
    env = BitFlipEnv(n_bits=4, goal_conditioned=True, target="random")
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert np.array_equal(obs["desired_goal"], env.goal)
    obs, r, *_ = env.step(1)
    assert np.array_equal(obs["achieved_goal"], obs["observation"])
    achieved = np.array([[0, 1, 0, 0], [1, 1, 1, 1]])
    desired = np.array([[0, 1, 0, 0], [0, 0, 0, 0]])
    assert env.compute_reward(achieved, desired, None).tolist() == [1.0, -1.0]
    shaped = BitFlipEnv(n_bits=4, goal_conditioned=True, reward="shaped")
    assert shaped.compute_reward(achieved, desired, None) == pytest.approx([4 / 3, 0.0])


def test_bitflip_reward_per_row_is_each_rows_env_reward():
    """``bitflip_reward``, the one bit-flip reward (the env's step and compute_reward, the lockstep vector env,
    HER's lockstep relabelling): with a reward mode per leading row (one per lockstep agent) every row is
    its own env's ``compute_reward``, and one mode for every row gives that mode's rewards."""
    rng = np.random.default_rng(0)
    n, modes = 5, ("shaped", "non-shaped", "shaped", "non-shaped")
    envs = [BitFlipEnv(n_bits=n, reward=m) for m in modes]
    achieved = rng.integers(0, 2, (4, 6, n)).astype(np.int8)
    desired = rng.integers(0, 2, (4, 6, n)).astype(np.int8)
    desired[:, 0] = achieved[:, 0]                                      # some goals reached
    shaped = np.array([m == "shaped" for m in modes])[:, None]
    divisor = np.array([e.shaping_divisor for e in envs])[:, None]
    rewards = bitflip_reward(achieved, desired, shaped, divisor)
    assert rewards.dtype == np.float64 and rewards.shape == (4, 6)
    for i, env in enumerate(envs):
        np.testing.assert_array_equal(rewards[i].astype(np.float32), env.compute_reward(achieved[i], desired[i]))
        assert [env.compute_reward(a, d) for a, d in zip(achieved[i], desired[i])] == rewards[i].tolist()
    assert rewards[0, 0] == n / (n - 1) and rewards[1, 0] == 1.0
    for mode in (True, False):
        np.testing.assert_array_equal(bitflip_reward(achieved, desired, mode, divisor),
                                      bitflip_reward(achieved, desired, np.full((4, 1), mode), divisor))


def test_bitflip_bad_options():
    for kw in (dict(n_bits=0), dict(target="x"), dict(reward="x")):
        with pytest.raises(UserError):
            BitFlipEnv(**kw)


def test_pendulum_torque_limited_to_one_and_gymnasium_physics():
    ours, ref = PaperPendulumEnv(), PendulumEnv()
    assert ours.action_space.low.tolist() == [-1.0] and ours.action_space.high.tolist() == [1.0]
    ours.reset(seed=5)
    ref.reset(seed=5)
    assert np.allclose(ours.state, ref.state)
    o1, r1, *_ = ours.step(np.array([2.0], np.float32))      # clipped to 1
    o2, r2, *_ = ref.step(np.array([1.0], np.float32))
    assert np.allclose(o1, o2) and r1 == pytest.approx(r2)


def test_pendulum_rewards():
    env = PaperPendulumEnv(reward="shaped")
    env.reset(seed=0)
    th, thdot = env.state
    u = 0.5
    _, r, *_ = env.step(np.array([u], np.float32))
    assert r == pytest.approx(-(angle_normalize(th) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2), rel=1e-5)
    assert -16.28 <= r <= 0
    env = PaperPendulumEnv(reward="non-shaped")
    env.reset(seed=0)
    env.state = np.array([np.deg2rad(0.5), 0.0])
    _, r, _, _, info = env.step(np.zeros(1, np.float32))
    assert r == 1.0 and info["is_success"]
    env.state = np.array([np.deg2rad(5.0), 0.0])
    _, r, *_ = env.step(np.zeros(1, np.float32))
    assert r == -1.0


def test_pendulum_random_start():
    env = PaperPendulumEnv()
    starts = [env.reset(seed=s)[0] for s in range(5)]
    assert len({tuple(np.round(s, 6)) for s in starts}) == 5
