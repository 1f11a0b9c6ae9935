"""Light-dark room (docs/planning.md): dynamics, quartic noise, reward, success test, sampler, rollout, Gym view."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.stats import multivariate_normal

import selflearn.envs  # noqa: F401  (registers the ids)
from selflearn.envs.lightdark import LightDark, LightDarkDomain, noise_var


def test_quartic_noise_hand_computed():
    assert noise_var(4.0) == pytest.approx(0.001)                   # at the light: std 0.0316
    assert math.sqrt(noise_var(0.0)) == pytest.approx(1.6, abs=1e-3)  # 0.01 * 256 + 0.001 = 2.561
    assert noise_var(2.0) == pytest.approx(0.01 * 16 + 0.001)
    assert noise_var(6.0) == pytest.approx(noise_var(2.0))          # symmetric about x = 4


def test_step_moves_without_noise_and_scales_long_actions():
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(0)
    sp, o, r, done = m.step(np.array([1.0, 1.0]), np.array([1.0, 0.0]), rng)
    assert np.allclose(sp, [2.0, 1.0]) and r == -1.0 and not done
    sp, _, _, _ = m.step(np.array([0.0, 0.0]), np.array([3.0, 4.0]), rng)   # length 5 -> length 2
    assert np.allclose(sp, [1.2, 1.6])


def test_entering_the_goal_gives_100_and_ends():
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(0)
    sp, _, r, done = m.step(np.array([-1.5, 1.0]), np.array([0.0, -0.9]), rng)
    assert np.allclose(sp, [-1.5, 0.1]) and r == 100.0 and done and m.is_success(sp)
    assert m.is_success(np.array([-1.5 + 0.25, 0.0]))          # on the rim counts (|s - g| <= 0.25)
    assert not m.is_success(np.array([-1.5 + 0.2501, 0.0]))


def test_observation_noise_comes_from_the_next_state():
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(1)
    S = np.tile([[-1.0, 0.0]], (40000, 1))
    SP, O, R, T = m.step_batch(S, np.array([1.0, 0.0]), rng)     # s' = (0, 0): std 1.6
    assert np.allclose(SP, [0.0, 0.0])
    assert (O - SP).std(axis=0) == pytest.approx([1.6, 1.6], rel=0.02)
    SP, O, _, _ = m.step_batch(np.tile([[3.0, 0.0]], (40000, 1)), np.array([1.0, 0.0]), rng)  # at the light
    assert (O - SP).std(axis=0) == pytest.approx([math.sqrt(0.001)] * 2, rel=0.02)


def test_likelihood_is_the_gaussian_density():
    m = LightDark(goal=(-1.5, 0.0))
    o = np.array([0.3, -0.2])
    SP = np.array([[0.0, 0.0], [2.0, 1.0], [4.0, -0.2]])
    for sp, ll in zip(SP, m.obs_loglik(o, SP, None, SP)):
        ref = multivariate_normal(sp, noise_var(sp[0]) * np.eye(2)).logpdf(o)
        assert ll == pytest.approx(ref)
        assert m.obs_lik(o, None, None, sp) == pytest.approx(math.exp(ref))


def test_step_batch_matches_step():
    m = LightDark(goal=(-1.0, 0.2))
    S = np.array([[0.5, 3.0], [-1.0, 0.5], [1.0, 4.0]])
    A = np.array([[1.0, -0.5], [0.0, -0.3], [5.0, 0.0]])
    SP, _, R, T = m.step_batch(S, A, np.random.default_rng(0))
    for s, a, sp, r, t in zip(S, A, SP, R, T):
        sp1, _, r1, t1 = m.step(s, a, np.random.default_rng(0))
        assert np.allclose(sp, sp1) and r == r1 and t == t1


def test_uniform_and_hinted_action_samplers():
    m = LightDark(goal=(-1.5, 0.0))
    rng = np.random.default_rng(0)
    A = np.array([m.sample_action(rng) for _ in range(4000)])
    lengths, angles = np.hypot(A[:, 0], A[:, 1]), np.arctan2(A[:, 1], A[:, 0])
    assert lengths.max() <= 2.0 and lengths.mean() == pytest.approx(1.0, abs=0.05)  # length U[0, 2]
    assert angles.min() < -3.0 and angles.max() > 3.0
    H = np.array([m.sample_action(rng, hint=True) for _ in range(4000)])
    lengths, angles = np.hypot(H[:, 0], H[:, 1]), np.arctan2(H[:, 1], H[:, 0])
    assert lengths.min() >= 1.0 and lengths.max() <= 2.0
    assert np.abs(angles).max() <= math.pi / 3 + 1e-12


def test_rollout_value_matches_its_trace():
    m = LightDark(goal=(0.5, 0.0))
    rng = np.random.default_rng(3)
    s = np.array([0.0, 0.0])
    seen_success = seen_failure = False
    for _ in range(300):
        ro = m.rollout(s, 12, rng, record=True)
        pos = s + np.cumsum(ro.actions, axis=0)
        assert ro.value == pytest.approx(ro.rewards.sum())          # discount 1
        assert len(ro.rewards) == ro.steps <= 12
        if ro.reached:
            seen_success = True
            assert m.is_success(pos[-1]) and not any(m.is_success(p) for p in pos[:-1])
            assert ro.value == 100.0 - (ro.steps - 1)
        else:
            seen_failure = True
            assert ro.steps == 12 and ro.value == -12.0
    assert seen_success and seen_failure
    assert m.rollout(s, 0, rng).value == 0.0


def test_domain_samples_start_and_goal_in_their_boxes():
    d = LightDarkDomain()
    rng = np.random.default_rng(0)
    for _ in range(200):
        m, s = d.sample_problem(rng)
        assert 0 <= s[0] <= 2 and 3 <= s[1] <= 5
        assert -2 <= m.goal[0] <= -1 and -0.5 <= m.goal[1] <= 0.5
        assert m.horizon == 30 and m.discount == 1.0
    B = m.initial_belief(1000, rng)
    assert B.shape == (1000, 2) and B[:, 0].min() >= 0 and B[:, 1].max() <= 5


def test_gymnasium_view():
    env = gym.make("selflearn/LightDark-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=5)
    assert obs.shape == (4,) and np.allclose(obs[2:], info["goal"])
    obs2, _ = env.reset(seed=5)
    assert np.array_equal(obs, obs2)                                 # same seed, same episode
    total, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(np.array([0.0, 0.0], dtype=np.float32))  # stand still
        total += r
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and steps == 30 and total == -30.0
    # drive straight into the goal from the true state
    obs, info = env.reset(seed=6)
    for _ in range(30):
        d = info["goal"] - info["state"]
        obs, r, term, trunc, info = env.step((d / max(1.0, np.linalg.norm(d) / 2.0)).astype(np.float32))
        if term:
            break
    assert term and r == 100.0 and info["is_success"]


def test_a_part_a_agent_trains_on_the_gymnasium_view(capsys):
    from selflearn.cli import main

    main(["train", "--env", "selflearn/LightDark-v0", "--method", "ddpg", "--memory", "expr", "--explore", "ou",
          "--episodes", "3", "--learning-starts", "10", "--batch-size", "16", "--seed", "1", "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 3 == len(out["metrics"])
    assert out["env_steps"] == sum(m["length"] for m in out["metrics"]) > 16
    assert out["updates"] > 0                          # the agent learned, not only acted
    assert all(np.isfinite(m["td_abs_mean"]) for m in out["metrics"][1:])
    assert np.isfinite(out["mean_return"]) and 0.0 <= out["success_rate"] <= 1.0


def test_the_domain_draws_an_episode_and_records_what_its_picture_needs(tmp_path):
    """plot_episode draws a run episode and the same episode rebuilt from drawing_record alike: the beliefs
    at BELIEF_STEPS evenly spaced steps, rounded like the stored path, as JSON."""
    from types import SimpleNamespace

    from selflearn.envs.lightdark import BELIEF_STEPS, drawn_beliefs
    from selflearn.plan.episode import run_episode
    from selflearn.plan.pomcpow import POMCPOWParams

    domain = LightDarkDomain()
    ep = run_episode(domain, 2, POMCPOWParams(sims=5), n_particles=30, keep_beliefs=True)
    record = json.loads(json.dumps(domain.drawing_record(ep)))
    steps = [int(t) for t in record["beliefs"]]
    assert len(steps) <= BELIEF_STEPS and steps[0] == 0 and steps[-1] == len(ep.beliefs) - 1
    stored = SimpleNamespace(seed=2, goal=ep.goal, states=ep.states, success=ep.success, steps=ep.steps,
                             beliefs={int(t): np.asarray(p) for t, p in record["beliefs"].items()})
    for (t, p), (u, q) in zip(drawn_beliefs(ep), drawn_beliefs(stored)):
        assert t == u and np.allclose(p, q, atol=1e-4) and q.shape == (30, 2)
    for name, episode in (("run.png", ep), ("stored.png", stored)):
        assert domain.plot_episode(episode, tmp_path / name).stat().st_size > 10_000
