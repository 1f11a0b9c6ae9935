"""HER and HERGD: relabelled rewards, relabel fraction, where virtual goals come from, goal discovery."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.numpy import load as st_load
from safetensors.numpy import save as st_save
from scipy import stats

from selflearn.envs.bitflip import BitFlipEnv
from selflearn.core.errors import UserError
from selflearn.rl.memory import (MEMORIES, GoalDiscoveryMemory, HindsightMemory, ReplayMemory, base_names,
                                 build_memory, transform_names)
from selflearn.rl.rules import check_memory_env

BASE_MEMORIES = tuple(base_names())


def memory_fits(name, env):
    try:
        check_memory_env(name, env)
        return True
    except UserError:
        return False


class ClockGoalEnv(gym.Env):
    """A goal env whose achieved goal after a step is that step's global counter: a goal names its t'."""

    def __init__(self, episode_length=5):
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(-np.inf, np.inf, (1,), np.float32),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (1,), np.float32),
            "desired_goal": spaces.Box(-np.inf, np.inf, (1,), np.float32)})
        self.action_space = spaces.Discrete(2)
        self.episode_length = episode_length
        self.clock = -1  # the achieved goal of the state reached by global step t is t
        self.steps = 0

    def compute_reward(self, achieved_goal, desired_goal, info):
        return -(np.abs(np.asarray(achieved_goal) - np.asarray(desired_goal)) > 0.5).any(axis=-1).astype(np.float32)

    def _obs(self):
        v = np.array([self.clock], np.float32)
        return {"observation": v, "achieved_goal": v.copy(), "desired_goal": np.array([-1000.0], np.float32)}

    def reset(self, *, seed=None, options=None):
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        self.clock += 1
        self.steps += 1
        return self._obs(), -1.0, False, self.steps >= self.episode_length, {}


def run_episodes(env, memory, episodes, rng, end_last=True):
    for e in range(episodes):
        obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
        done = False
        while not done:
            action = int(rng.integers(env.action_space.n))
            next_obs, reward, terminated, truncated, _ = env.step(action)
            memory.add(obs, action, reward, next_obs, terminated, {})
            obs, done = next_obs, terminated or truncated
        if end_last or e < episodes - 1:
            memory.end_episode()


# -- HER ---------------------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(n_bits=st.integers(1, 12), base=st.sampled_from(BASE_MEMORIES), strategy=st.sampled_from(["future", "final", "episode", "random"]),
       reward=st.sampled_from(["non-shaped", "shaped"]), seed=st.integers(0, 2**31 - 1))
def test_her_relabelled_rewards_equal_compute_reward(n_bits, base, strategy, reward, seed):
    env = BitFlipEnv(n_bits, target="random", reward=reward, goal_conditioned=True, max_steps=n_bits + 1)
    memory = build_memory("her", env, 500, base=base, seed=seed, her_strategy=strategy)
    assert isinstance(memory, HindsightMemory)
    run_episodes(env, memory, 6, np.random.default_rng(seed))
    batch = memory.sample(64)
    state = batch.obs[:, :n_bits]
    next_state = batch.next_obs[:, :n_bits]
    np.testing.assert_array_equal(batch.obs[:, n_bits:], batch.goal)  # the goal is part of the input
    np.testing.assert_array_equal(batch.next_obs[:, n_bits:], batch.goal)
    np.testing.assert_allclose(batch.reward, env.compute_reward(next_state, batch.goal), rtol=1e-6)
    # the samples that kept their goal kept the env's own goal and reward
    keep = ~batch.relabelled
    np.testing.assert_array_equal(batch.goal[keep], memory.storage.data["desired_goal"][batch.indices[keep]])
    np.testing.assert_array_equal(batch.reward[keep], memory.storage.data["reward"][batch.indices[keep]])
    assert np.all(np.abs(next_state - state).sum(axis=1) == 1)  # one flip per step: real transitions


@pytest.mark.parametrize("k", [0, 1, 4, 8])
def test_her_relabelled_fraction_is_k_over_k_plus_1(k):
    env = BitFlipEnv(6, target="random", goal_conditioned=True, max_steps=8)
    memory = build_memory("her", env, 1000, seed=k, her_k=k)
    run_episodes(env, memory, 10, np.random.default_rng(0))
    relabelled = sum(int(memory.sample(128).relabelled.sum()) for _ in range(100))
    n = 100 * 128
    if k == 0:
        assert relabelled == 0
    else:
        assert stats.binomtest(relabelled, n, k / (k + 1)).pvalue > 1e-3
        assert abs(relabelled / n - k / (k + 1)) < 0.02


@pytest.mark.parametrize("strategy", ["future", "final", "episode", "random"])
@pytest.mark.parametrize("capacity", [1000, 23])  # 23: the ring buffer has overwritten old episodes
def test_virtual_goals_come_from_the_right_steps_of_the_same_episode(strategy, capacity):
    env = ClockGoalEnv(episode_length=5)
    memory = HindsightMemory(env.observation_space, env.action_space, capacity, env.compute_reward,
                             strategy=strategy, k=4, seed=1)
    run_episodes(env, memory, 12, np.random.default_rng(0), end_last=False)  # last episode still running
    st_ = memory.storage
    oldest_alive = st_.total_added - min(st_.total_added, capacity)
    for _ in range(20):
        batch = memory.sample(64)
        for i, relabelled, goal in zip(batch.indices, batch.relabelled, batch.goal[:, 0]):
            if not relabelled:
                assert goal == -1000.0
                continue
            t = st_.absolute[i]
            start = st_.episode_start[i]
            end = st_.episode_end[i] if st_.episode_end[i] >= 0 else st_.total_added
            t_goal = int(goal)  # the clock: goal achieved after global step t_goal
            assert oldest_alive <= t_goal < st_.total_added
            if strategy == "random":
                continue
            assert start <= t_goal < end, "virtual goals come from the same episode"
            if strategy == "future":
                assert t_goal >= t, "future goals are achieved at or after the transition"
            elif strategy == "final":
                assert t_goal == end - 1
        # rewards of the relabelled samples: 0 exactly where the transition itself achieved its goal
        at_goal = batch.goal[:, 0] == batch.next_obs[:, 0]
        assert np.all(batch.reward[batch.relabelled & at_goal] == 0.0)
        assert np.all(batch.reward[batch.relabelled & ~at_goal] == -1.0)


def test_future_reaches_every_later_step_uniformly():
    env = ClockGoalEnv(episode_length=4)
    memory = HindsightMemory(env.observation_space, env.action_space, 100, env.compute_reward, k=10**6, seed=2)
    run_episodes(env, memory, 1, np.random.default_rng(0))
    counts = {}
    for _ in range(300):
        batch = memory.sample(32)
        for i, goal in zip(batch.indices, batch.goal[:, 0]):
            counts.setdefault(int(i), []).append(int(goal))
    for i, goals in counts.items():  # transition i (global step i) -> goals uniform over i..3
        observed = np.bincount(goals, minlength=4)[i:]
        assert observed.sum() == len(goals) and np.all(observed > 0)
        if observed.size > 1:
            assert stats.chisquare(observed).pvalue > 1e-4


def test_her_policy_input_is_observation_then_goal():
    env = BitFlipEnv(5, target="random", goal_conditioned=True)
    memory = build_memory("her", env, 10)
    obs, _ = env.reset(seed=0)
    x = memory.policy_input(obs)
    assert x.dtype == np.float32 and x.shape == (memory.input_dim,) == (10,)
    np.testing.assert_array_equal(x, np.concatenate([obs["observation"], obs["desired_goal"]]).astype(np.float32))


def test_her_terminates_relabelled_samples_on_success_when_env_does():
    env = BitFlipEnv(3, target="random", goal_conditioned=True, max_steps=6, end_on_success=True)
    memory = build_memory("her", env, 200, seed=0)
    assert memory.terminate_on_success
    run_episodes(env, memory, 20, np.random.default_rng(1))
    for _ in range(5):
        b = memory.sample(64)
        hit = np.all(b.next_obs[:, :3] == b.goal, axis=1)
        np.testing.assert_array_equal(b.done[b.relabelled], hit[b.relabelled].astype(np.float32))


@pytest.mark.parametrize("name", ["her", "hergd"])
def test_hindsight_state_dict_round_trip_through_safetensors(name):
    env = BitFlipEnv(4, target="random" if name == "her" else "table", goal_conditioned=name == "her", max_steps=30)
    a = build_memory(name, env, 64, base="pprop", seed=5)
    run_episodes(env, a, 4, np.random.default_rng(0))
    blob = st_save({k: np.ascontiguousarray(v) for k, v in a.state_dict().items()})
    b = build_memory(name, env, 64, base="pprop", seed=5)
    b.load_state_dict(st_load(blob))
    a.rng, b.rng = np.random.default_rng(7), np.random.default_rng(7)
    ba, bb = a.sample(16), b.sample(16)
    np.testing.assert_array_equal(ba.obs, bb.obs)
    np.testing.assert_array_equal(ba.reward, bb.reward)
    np.testing.assert_array_equal(ba.weights, bb.weights)


# -- HERGD -------------------------------------------------------------------------------------------
def _transition(memory, state, next_state, reward, action=0):
    memory.add(np.array(state, np.int8), action, reward, np.array(next_state, np.int8), False, {})


def test_hergd_gives_no_goal_before_discovery_and_the_discovered_one_after():
    env = BitFlipEnv(3, target="table", max_steps=50)  # plain observation: the env never shows the goal
    memory = build_memory("hergd", env, 100, base="expr", seed=0)
    assert isinstance(memory, GoalDiscoveryMemory)
    assert memory.input_dim == 3 + 3 + 1
    _transition(memory, [0, 0, 0], [1, 0, 0], -1.0)
    _transition(memory, [1, 0, 0], [1, 1, 0], -1.0)
    x = memory.policy_input(np.array([1, 0, 0], np.int8))
    np.testing.assert_array_equal(x, [1, 0, 0, 0, 0, 0, 0])  # goal "unknown": zeros, flag 0
    batch = memory.sample(256)
    keep = ~batch.relabelled
    assert keep.any() and batch.relabelled.any()
    np.testing.assert_array_equal(batch.obs[keep, 3:], 0.0)  # no goal and flag 0 before discovery
    np.testing.assert_array_equal(batch.obs[batch.relabelled, 6], 1.0)  # virtual goals are given
    # virtual goals are rewarded with zero where reached, the env's -1 elsewhere
    reached = np.all(batch.next_obs[:, :3] == batch.goal, axis=1)
    np.testing.assert_array_equal(batch.reward[batch.relabelled & reached], 0.0)
    np.testing.assert_array_equal(batch.reward[batch.relabelled & ~reached], -1.0)
    np.testing.assert_array_equal(batch.reward[keep], -1.0)
    memory.end_episode()

    _transition(memory, [0, 0, 0], [0, 1, 0], -1.0)
    _transition(memory, [0, 1, 0], [0, 1, 1], +1.0)  # the first rewarding state: discovery
    _transition(memory, [0, 1, 1], [0, 1, 0], -1.0)
    assert memory.known and memory.discovered_at == 3
    np.testing.assert_array_equal(memory.goal, [0, 1, 1])
    x = memory.policy_input(np.array([1, 0, 0], np.int8))
    np.testing.assert_array_equal(x, [1, 0, 0, 0, 1, 1, 1])
    _transition(memory, [0, 1, 0], [1, 1, 0], +1.0)  # a later rewarding state does not move the goal
    np.testing.assert_array_equal(memory.goal, [0, 1, 1])
    batch = memory.sample(512)
    keep = ~batch.relabelled
    np.testing.assert_array_equal(batch.goal[keep], np.tile([0, 1, 1], (int(keep.sum()), 1)))  # old ones too
    np.testing.assert_array_equal(batch.obs[:, 6], 1.0)
    np.testing.assert_array_equal(batch.reward[keep], memory.storage.data["reward"][batch.indices[keep]])
    # a virtual goal that is the real target keeps the env's +1
    target_hits = batch.relabelled & np.all(batch.next_obs[:, :3] == [0, 1, 1], axis=1) & np.all(batch.goal == [0, 1, 1], axis=1)
    assert target_hits.any()
    np.testing.assert_array_equal(batch.reward[target_hits], 1.0)


@settings(max_examples=20, deadline=None)
@given(n_bits=st.integers(1, 8), base=st.sampled_from(BASE_MEMORIES), seed=st.integers(0, 2**31 - 1))
def test_hergd_property_discovery_on_bitflip(n_bits, base, seed):
    env = BitFlipEnv(n_bits, target="table", max_steps=3 * n_bits)
    memory = build_memory("hergd", env, 400, base=base, seed=seed)
    rng = np.random.default_rng(seed)
    first_reward_step = None
    for _ in range(8):
        obs, _ = env.reset()
        for _t in range(env.max_steps):
            a = int(rng.integers(n_bits))
            nxt, r, term, trunc, _ = env.step(a)
            if r > 0 and first_reward_step is None:
                first_reward_step = memory.storage.total_added
                target = nxt.astype(np.float32)
            memory.add(obs, a, r, nxt, term, {})
            obs = nxt
        memory.end_episode()
    batch = memory.sample(128)
    keep = ~batch.relabelled
    if first_reward_step is None:
        assert not memory.known
        np.testing.assert_array_equal(batch.obs[keep, n_bits:], 0.0)
    else:
        assert memory.known and memory.discovered_at == first_reward_step
        np.testing.assert_array_equal(memory.goal, target)
        np.testing.assert_array_equal(target, env.goal)  # non-shaped: the rewarding state is the target
        np.testing.assert_array_equal(batch.obs[keep, n_bits:2 * n_bits], np.tile(target, (int(keep.sum()), 1)))
        np.testing.assert_array_equal(batch.obs[:, -1], 1.0)
    reached = np.all(batch.next_obs[:, :n_bits] == batch.goal, axis=1)
    expected = np.where(batch.relabelled & reached, np.maximum(memory.storage.data["reward"][batch.indices], 0),
                        memory.storage.data["reward"][batch.indices])
    np.testing.assert_array_equal(batch.reward, expected)


# -- build_memory: names and refusals ----------------------------------------------------------------
def test_names_are_accurate():
    assert BASE_MEMORIES == ("expr", "prank", "pprop") and tuple(transform_names()) == ("her", "hergd")
    assert MEMORIES.names() == list(BASE_MEMORIES) + transform_names()
    plain = BitFlipEnv(4)
    goal = BitFlipEnv(4, goal_conditioned=True)
    for name in MEMORIES:
        for env in (plain, goal):
            if memory_fits(name, env):
                m = build_memory(name, env, 16, base="prank")
                assert isinstance(m, HindsightMemory) == (name == "her")
            else:
                with pytest.raises(UserError):
                    build_memory(name, env, 16)
    assert [n for n in MEMORIES if memory_fits(n, plain)] == ["expr", "prank", "pprop", "hergd"]
    assert [n for n in MEMORIES if memory_fits(n, goal)] == ["her"]
    assert isinstance(build_memory("pprop", plain, 8), ReplayMemory)


@pytest.mark.parametrize("call, words", [
    (lambda: build_memory("perx", BitFlipEnv(3), 8), ["unknown memory 'perx'", "expr", "hergd"]),
    (lambda: build_memory("her", BitFlipEnv(3), 8, base="pper"), ["unknown base memory 'pper'", "pprop"]),
    (lambda: build_memory("her", BitFlipEnv(3), 8), ["goal-conditioned", "hergd"]),
    (lambda: build_memory("her", gym.make("CartPole-v1"), 8), ["goal-conditioned"]),
    (lambda: build_memory("hergd", BitFlipEnv(3, goal_conditioned=True), 8), ["use memory 'her'"]),
    (lambda: build_memory("expr", BitFlipEnv(3, goal_conditioned=True), 8), ["--memory her"]),
    (lambda: build_memory("her", BitFlipEnv(3, goal_conditioned=True), 8, her_strategy="past"), ["future"]),
])
def test_bad_combinations_are_refused_with_one_line(call, words):
    with pytest.raises(UserError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    for w in words:
        assert w in message


def test_her_works_on_any_goal_env_through_the_registry():
    env = gym.make("selflearn/BitFlip-v0", n_bits=4, target="random", goal_conditioned=True, max_steps=6)
    memory = build_memory("her", env, 100, base="pprop", seed=0, total_steps=100)
    run_episodes(env, memory, 5, np.random.default_rng(0))
    b = memory.sample(32)
    np.testing.assert_allclose(b.reward, env.unwrapped.compute_reward(b.next_obs[:, :4], b.goal))
    # priorities reach the base memory's sum tree: p_i = |delta_i| + eps, leaves p_i^alpha, max p raised
    td = 2.0 + (b.indices % 3)          # > 1 (the initial max) and a function of the slot, so repeats agree
    memory.update_priorities(b.indices, td)
    sampler = memory.sampler
    assert sampler.max_priority == pytest.approx(td.max() + sampler.eps)
    np.testing.assert_allclose(sampler.sum_tree.tree[sampler.sum_tree.offset + b.indices],
                               (td + sampler.eps) ** sampler.alpha)


# -- the command line ----------------------------------------------------------------------------------
def _cli(argv, capsys):
    from selflearn.cli import main

    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_list_shows_memories_and_where_they_are_valid(capsys):
    code, out, _ = _cli(["list"], capsys)
    assert code == 0
    for name in MEMORIES:
        assert f" {name} " in out
    assert "goal-conditioned" in out and "do not give the goal" in out and "sum-tree" in out


@pytest.mark.parametrize("argv, words", [
    (["train", "--memory", "her", "--env", "CartPole-v1", "--episodes", "1"], ["goal-conditioned"]),
    (["train", "--memory", "her", "--memory-base", "pper", "--episodes", "1"], ["pper", "pprop"]),
])
def test_cli_refuses_impossible_memories_with_one_line(capsys, argv, words):
    code, _, err = _cli(argv, capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err


# -- through the trainer: priorities from every update, exact resume ------------------------------------
@pytest.mark.parametrize("memory, base", [("pprop", "expr"), ("hergd", "pprop"), ("her", "prank")])
def test_trainer_resumes_prioritized_and_hindsight_memories_exactly(memory, base, tmp_path):
    import torch

    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train

    torch.set_num_threads(1)
    rc = RunConfig(env="bitflip", memory=memory, memory_base=base, episodes=4, max_episode_steps=40, learning_starts=20,
                   batch_size=16, hidden=(16,), n_bits=4, reward="non-shaped", target="random" if memory == "her" else "table")
    full = train(rc)
    train(rc, save_dir=tmp_path, callback=lambda event: event["episode"] == 1)  # interrupted after 2 episodes
    resumed = train(rc, resume_dir=tmp_path)
    assert [m["td_abs_mean"] for m in full["metrics"]] == [m["td_abs_mean"] for m in resumed["metrics"]]
    assert full["updates"] > 0


@pytest.mark.parametrize("kwargs, words", [
    (dict(capacity=10, nope=1), "memory pprop takes no nope; its keys: alpha, beta0"),
    (dict(capacity=10, alpah=0.6), "takes no alpah"),
    (dict(capacity="10"), "capacity must be a whole number >= 1, got '10'"),
    (dict(capacity=2.5), "capacity must be a whole number"),
    (dict(capacity=10, seed=-1), "seed must be in 0.."),
    (dict(capacity=10, total_steps="x"), "total_steps must be a whole number"),
    (dict(capacity=10**15), "does not fit in this machine's memory"),
])
def test_build_memory_refuses_what_it_would_ignore_or_fail_on(kwargs, words):
    """A keyword no component of the memory takes, and a capacity, seed or step count that is not a whole
    number in range, are one UserError; so is a memory too large for the machine."""
    capacity = kwargs.pop("capacity")
    with pytest.raises(UserError) as info:
        build_memory("pprop", BitFlipEnv(3), capacity, **kwargs)
    assert words in str(info.value)


def test_build_memory_needs_an_env():
    with pytest.raises(UserError, match="needs the env"):
        build_memory("expr", None, 10)
