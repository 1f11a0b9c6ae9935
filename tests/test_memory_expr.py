"""EXPR: the uniform ring-buffer replay memory (storage + uniform sampler)."""

import gymnasium as gym
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from selflearn.rl.memory import build_memory
from selflearn.rl.memory.base import ReplayMemory, Storage

OBS = gym.spaces.Box(-10, 10, (2,), np.float32)


def _fill(memory, n, start=0):
    for i in range(start, start + n):
        memory.add(np.array([i, -i], np.float32), i % 3, float(i), np.array([i + 1, -i - 1], np.float32), i % 7 == 0)


def test_ring_buffer_overwrites_oldest():
    m = ReplayMemory(OBS, gym.spaces.Discrete(3), capacity=5, seed=0)
    _fill(m, 7)
    assert len(m) == 5
    assert sorted(m.storage.data["reward"].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    assert m.storage.data["reward"].tolist() == [5.0, 6.0, 2.0, 3.0, 4.0]   # slots 0, 1 overwritten
    assert m.storage.data["obs"][0].tolist() == [5.0, -5.0]
    assert m.storage.data["next_obs"][0].tolist() == [6.0, -6.0]
    assert m.storage.data["done"].tolist() == [0.0, 0.0, 0.0, 0.0, 0.0]


def test_samples_only_stored_slots_uniformly_with_unit_weights():
    m = ReplayMemory(OBS, gym.spaces.Discrete(3), capacity=100, seed=0)
    _fill(m, 10)
    counts = np.zeros(100)
    for _ in range(400):
        b = m.sample(64)
        assert b.indices.max() < 10 and b.weights.tolist() == [1.0] * 64
        np.add.at(counts, b.indices, 1)
        assert np.array_equal(b.reward, b.indices.astype(np.float32))     # fields stay aligned
        assert np.array_equal(b.obs[:, 0], b.indices.astype(np.float32))
    freq = counts[:10] / counts.sum()
    assert np.all(np.abs(freq - 0.1) < 0.01) and counts[10:].sum() == 0
    assert b.obs.dtype == np.float32 and b.action.dtype == np.int64


def test_same_seed_same_batches():
    a, b = (ReplayMemory(OBS, gym.spaces.Discrete(3), 50, seed=3) for _ in range(2))
    _fill(a, 20)
    _fill(b, 20)
    assert np.array_equal(a.sample(8).indices, b.sample(8).indices)


def test_episode_bookkeeping():
    s = Storage(4, {"x": ((), np.float32)})
    for i in range(3):
        s.add(x=i)
    s.end_episode()
    assert s.episode_start[:3].tolist() == [0, 0, 0] and s.episode_end[:3].tolist() == [3, 3, 3]
    s.add(x=3)
    s.add(x=4)                                  # wraps into slot 0
    assert s.episode_end[0] == -1 and s.episode_start[0] == 3 and s.absolute[0] == 4


def test_state_dict_round_trip():
    m = build_memory("expr", gym.make("CartPole-v1"), 16, seed=1)
    for i in range(20):
        m.add(np.full(4, i, np.float32), i % 2, 1.0, np.full(4, i + 1, np.float32), False)
    m2 = build_memory("expr", gym.make("CartPole-v1"), 16, seed=1)
    m2.load_state_dict(m.state_dict())
    assert len(m2) == 16
    for k in m.storage.data:
        assert np.array_equal(m.storage.data[k], m2.storage.data[k])
    assert m2.storage.total_added == 20


def test_continuous_actions_are_stored_as_vectors():
    m = ReplayMemory(OBS, gym.spaces.Box(-1, 1, (2,), np.float32), capacity=4, seed=0)
    m.add(np.zeros(2, np.float32), np.array([0.5, -0.5], np.float32), 0.0, np.zeros(2, np.float32), False)
    assert m.sample(3).action.shape == (3, 2)


@settings(max_examples=40, deadline=None)
@given(capacity=st.integers(1, 20), n=st.integers(0, 60))
def test_keeps_exactly_the_last_capacity_transitions(capacity, n):
    m = ReplayMemory(OBS, gym.spaces.Discrete(3), capacity=capacity, seed=0)
    _fill(m, n)
    assert len(m) == min(n, capacity)
    stored = sorted(m.storage.data["reward"][:len(m)].tolist())
    assert stored == [float(i) for i in range(max(0, n - capacity), n)]
