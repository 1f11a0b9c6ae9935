"""PPROP and PRANK (Schaul et al. 2016): sum-tree exactness, sampling law, IS weights, rank heap, schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from selflearn.core.errors import NonFiniteError
from selflearn.rl.memory.base import ReplayMemory
from selflearn.rl.memory.prioritized import MinTree, ProportionalSampler, RankSampler, SumTree

updates = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 1000)), min_size=1, max_size=200)


# -- sum-tree ----------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 300), ops=updates)
def test_sum_tree_total_and_prefix_sums_exact_under_random_updates(capacity, ops):
    tree, reference = SumTree(capacity), np.zeros(capacity)
    for raw_index, value in ops:  # one by one and, below, as a batch with repeated indices
        tree.update([raw_index % capacity], [float(value)])
        reference[raw_index % capacity] = value
    # integer-valued leaves: float64 sums are exact, so equality must be exact
    assert tree.total == reference.sum()
    np.testing.assert_array_equal(tree.leaves, reference)
    for i in range(capacity + 1):
        assert tree.prefix_sum(i) == reference[:i].sum()
    internal = np.arange(1, tree.offset)
    np.testing.assert_array_equal(tree.tree[internal], tree.tree[2 * internal] + tree.tree[2 * internal + 1])
    batch_idx = np.array([i % capacity for i, _ in ops])
    batch_val = np.array([float(v) + 0.5 for _, v in ops])
    tree.update(batch_idx, batch_val)  # duplicates: the last write wins, as sequentially
    for i, v in zip(batch_idx, batch_val):
        reference[i] = v
    assert tree.total == reference.sum()


@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 200), values=st.lists(st.floats(0, 1e3, allow_nan=False), min_size=1, max_size=200),
       seed=st.integers(0, 2**32 - 1))
def test_sum_tree_find_inverts_prefix_sums(capacity, values, seed):
    tree = SumTree(capacity)
    leaves = np.zeros(capacity)
    for k, v in enumerate(values):
        tree.update([k % capacity], [v])
        leaves[k % capacity] = v
    assert math.isclose(tree.total, math.fsum(leaves), rel_tol=1e-12, abs_tol=1e-300)
    if tree.total <= 0:
        return
    u = np.random.default_rng(seed).random(256) * tree.total
    found = tree.find(u)
    assert np.all(leaves[found] > 0), "a leaf without mass must never be found"
    for v, i in zip(u, found):
        lo, hi = tree.prefix_sum(i), tree.prefix_sum(i + 1)
        assert lo - 1e-9 * tree.total <= v <= hi + 1e-9 * tree.total


def test_min_tree_tracks_minimum():
    tree = MinTree(10)
    assert tree.min == np.inf
    tree.update([3, 7], [2.0, 5.0])
    assert tree.min == 2.0
    tree.update([3], [9.0])
    assert tree.min == 5.0


def test_tree_rejects_bad_input():
    tree = SumTree(4)
    with pytest.raises(IndexError):
        tree.update([4], [1.0])
    with pytest.raises(ValueError):
        tree.update([0], [-1.0])
    with pytest.raises(ValueError):
        tree.update([0], [np.nan])


# -- sampling law ------------------------------------------------------------------------------------
def _filled(sampler, n, rng):
    for i in range(n):
        sampler.on_add(i)
    td = rng.exponential(1.0, size=n)
    sampler.update_priorities(np.arange(n), td)
    return td


def _counts(sampler, n, rng, batches=1500, batch=64):
    counts = np.zeros(n)
    for _ in range(batches):
        idx, _w = sampler.sample(n, batch, rng)
        counts += np.bincount(idx, minlength=n)
    return counts


@pytest.mark.parametrize("seed", [0, 1])
def test_proportional_sampling_follows_p_alpha(seed):
    rng = np.random.default_rng(seed)
    n, alpha = 40, 0.6
    sampler = ProportionalSampler(100, alpha=alpha)
    td = _filled(sampler, n, rng)
    expected = (np.abs(td) + sampler.eps) ** alpha
    expected /= expected.sum()
    np.testing.assert_allclose(sampler.probabilities(np.arange(n)), expected, rtol=1e-12)
    counts = _counts(sampler, n, rng)
    assert stats.chisquare(counts, counts.sum() * expected).pvalue > 1e-3
    # a clearly wrong law (uniform) must be rejected by the same test
    assert stats.chisquare(counts, np.full(n, counts.sum() / n)).pvalue < 1e-6


@pytest.mark.parametrize("seed", [0, 1])
def test_rank_sampling_follows_inverse_rank_alpha(seed):
    rng = np.random.default_rng(seed)
    n, alpha = 40, 0.6
    sampler = RankSampler(100, alpha=alpha)
    td = _filled(sampler, n, rng)
    sampler.sort()
    true_rank = np.empty(n, dtype=np.int64)
    true_rank[np.argsort(-td, kind="stable")] = np.arange(1, n + 1)
    np.testing.assert_array_equal(sampler.ranks(np.arange(n)), true_rank)
    expected = (1.0 / true_rank) ** alpha
    expected /= expected.sum()
    np.testing.assert_allclose(sampler.probabilities(np.arange(n)), expected, rtol=1e-12)
    counts = _counts(sampler, n, rng)
    assert stats.chisquare(counts, counts.sum() * expected).pvalue > 1e-3
    assert stats.chisquare(counts, np.full(n, counts.sum() / n)).pvalue < 1e-6


# -- importance-sampling weights ---------------------------------------------------------------------
@pytest.mark.parametrize("kind", [ProportionalSampler, RankSampler])
@settings(max_examples=20, deadline=None)
@given(n=st.integers(2, 60), beta0=st.floats(0.0, 1.0), seed=st.integers(0, 2**32 - 1))
def test_importance_weights_are_correct_and_max_normalised(kind, n, beta0, seed):
    rng = np.random.default_rng(seed)
    sampler = kind(64, beta0=beta0)
    _filled(sampler, n, rng)
    if kind is RankSampler:
        sampler.sort()
    all_p = sampler.probabilities(np.arange(n))
    idx, w = sampler.sample(n, 32, rng)
    # w_i = (N P(i))^-beta / max_j (N P(j))^-beta, the max over every stored transition
    expected = (n * all_p[idx]) ** (-beta0) / np.max((n * all_p) ** (-beta0))
    np.testing.assert_allclose(w, expected, rtol=1e-5)
    assert w.dtype == np.float32 and np.all(w <= 1.0 + 1e-6) and np.all(w > 0)


def test_beta_anneals_linearly_to_one_over_env_steps():
    sampler = ProportionalSampler(1000, beta0=0.4, total_steps=100)
    assert sampler.beta == pytest.approx(0.4)
    for i in range(50):
        sampler.on_add(i)
    assert sampler.beta == pytest.approx(0.7)
    for i in range(50, 300):
        sampler.on_add(i)
    assert sampler.beta == 1.0
    assert ProportionalSampler(10, beta0=0.5).beta == 0.5  # no horizon: stays at beta0


@pytest.mark.parametrize("kind", [ProportionalSampler, RankSampler])
def test_new_transitions_enter_at_max_priority(kind):
    sampler = kind(16)
    for i in range(4):
        sampler.on_add(i)
    sampler.update_priorities(np.array([0, 1, 2, 3]), np.array([0.1, 7.0, 0.2, 0.3]))
    sampler.on_add(4)
    p = sampler.probabilities(np.arange(5))
    if kind is ProportionalSampler:
        assert p[4] == pytest.approx(p.max()) and p[4] == pytest.approx(p[1])
    else:  # tied with the largest: ranks 1 and 2 in either order
        assert sorted(sampler.ranks([1, 4]).tolist()) == [1, 2]
    assert sampler.max_priority == pytest.approx(7.0 + sampler.eps)


@pytest.mark.parametrize("kind", [ProportionalSampler, RankSampler])
def test_non_finite_td_errors_stop_the_run(kind):
    sampler = kind(8)
    sampler.on_add(0)
    with pytest.raises(NonFiniteError):
        sampler.update_priorities(np.array([0]), np.array([np.nan]))
    with pytest.raises(IndexError):
        sampler.update_priorities(np.array([9]), np.array([1.0]))


# -- rank heap ---------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 80), ops=st.lists(st.tuples(st.integers(0, 10**6), st.floats(0, 100)), max_size=300))
def test_rank_heap_invariant_and_bookkeeping(capacity, ops):
    sampler = RankSampler(capacity, sort_every=7)
    added = set()
    rng = np.random.default_rng(0)
    for raw, td in ops:
        i = raw % capacity
        if i not in added:
            sampler.on_add(i)
            added.add(i)
        else:
            sampler.update_priorities(np.array([i]), np.array([td]))
        if raw % 5 == 0:
            sampler.sample(len(added), 4, rng)  # triggers the periodic sort now and then
    n = sampler.size
    assert n == len(added)
    key, item, pos = sampler.key[:n], sampler.item[:n], sampler.pos
    assert all(key[(p - 1) // 2] >= key[p] for p in range(1, n))  # max-heap
    assert sorted(item.tolist()) == sorted(added)
    np.testing.assert_array_equal(pos[item], np.arange(n))


# -- checkpoints and the memory around them ----------------------------------------------------------
@pytest.mark.parametrize("kind", [ProportionalSampler, RankSampler])
def test_state_dict_round_trip_reproduces_samples(kind):
    a = kind(32, total_steps=50)
    rng = np.random.default_rng(3)
    _filled(a, 20, rng)
    b = kind(32, total_steps=50)
    b.load_state_dict({k: np.array(v) for k, v in a.state_dict().items()})
    ia, wa = a.sample(20, 16, np.random.default_rng(9))
    ib, wb = b.sample(20, 16, np.random.default_rng(9))
    np.testing.assert_array_equal(ia, ib)
    np.testing.assert_array_equal(wa, wb)


@pytest.mark.parametrize("kind", [ProportionalSampler, RankSampler])
def test_prioritized_replay_memory_ring_buffer(kind):
    space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    memory = ReplayMemory(space, spaces.Discrete(2), 8, sampler=kind(8), seed=0)
    for t in range(20):  # wraps around: oldest overwritten, still 8 transitions
        obs = np.array([t, -t], np.float32) / 20
        memory.add(obs, t % 2, float(t), obs, False)
    assert len(memory) == 8
    batch = memory.sample(16)
    assert set(batch.reward.tolist()) <= set(range(12, 20))
    memory.update_priorities(batch.indices, np.where(batch.reward == 19, 100.0, 0.0))
    counts = np.zeros(8)
    for _ in range(50):
        counts += np.bincount(memory.sample(16).indices, minlength=8)
    slot_19 = int(np.flatnonzero(memory.storage.data["reward"] == 19)[0])
    assert int(np.argmax(counts)) == slot_19  # the surprising transition is replayed most
