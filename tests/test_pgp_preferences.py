"""PGP preference rules (PGP slide 11) on hand-built histories, the on-the-fly pair sampler, and the dataset."""

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.plan.history import ARRAYS, HistoryBatch, executed_episode, pack
from selflearn.pgp.preferences import NodePool, PairSampler, preference_label, preference_labels


def test_rule_1_success_preferred_to_failure_either_order():
    assert preference_label(True, 3, False, -1) == 1.0
    assert preference_label(False, -1, True, 7) == 0.0
    # rule 1 holds whatever the remaining steps of the success node
    assert preference_label(True, 25, False, -1) == 1.0
    assert preference_label(True, 3, False, -1, rule="sf-pgp") == 1.0


def test_rule_2_tie_when_equal_remaining_steps():
    assert preference_label(True, 4, True, 4) == 0.5
    assert preference_label(True, 0, True, 0) == 0.5


def test_rule_3_closer_to_goal_preferred():
    assert preference_label(True, 2, True, 5) == 1.0
    assert preference_label(True, 5, True, 2) == 0.0


def test_two_failures_are_never_compared_and_sf_pgp_uses_rule_1_alone():
    assert preference_label(False, -1, False, -1) is None
    assert preference_label(False, -1, False, -1, rule="sf-pgp") is None
    assert preference_label(True, 2, True, 5, rule="sf-pgp") is None  # rule 3 is PGP's only
    assert preference_label(True, 4, True, 4, rule="sf-pgp") is None  # so is rule 2


def test_vectorised_labels_match_scalar_rule():
    rng = np.random.default_rng(0)
    si, sj = rng.random(200) < 0.5, rng.random(200) < 0.5
    ri, rj = rng.integers(0, 5, 200), rng.integers(0, 5, 200)
    for rule in ("pgp", "sf-pgp"):
        y = preference_labels(si, ri, sj, rj, rule)
        for k in range(200):
            expect = preference_label(bool(si[k]), int(ri[k]), bool(sj[k]), int(rj[k]), rule)
            assert (np.isnan(y[k]) and expect is None) or y[k] == expect


def test_unknown_rule_is_a_user_error():
    with pytest.raises(UserError, match="unknown preference rule"):
        preference_labels(np.array([True]), np.array([1]), np.array([False]), np.array([1]), "pairwise")


def _episode(acts, obs, goal, success, seed, sims):
    """An executed episode and its simulated histories: each (prefix, actions, observations, success)."""
    rows = [executed_episode(acts, obs, -np.ones(len(acts)), success, goal, seed)]
    for prefix, a, o, ok in sims:
        rows.append(pack(acts[:prefix], obs[: prefix + 1], -np.ones(prefix), [(a, o, -np.ones(len(a)), len(a), ok)],
                         goal, seed))
    return rows


def hand_built_dataset() -> HistoryBatch:
    """Two episodes; episode 0: 3 executed steps (success); its trees hold one success and one failure history.
    Rows 0, 1 are the executed episodes, rows 2..5 the simulated histories."""
    acts = np.arange(6, dtype=float).reshape(3, 2)
    obs = 10 + np.arange(8, dtype=float).reshape(4, 2)
    sims = [(0, np.full((2, 2), 0.5), np.full((2, 2), 1.5), True),   # root at t=0, reaches goal at step 2
            (1, np.full((4, 2), -0.5), np.full((4, 2), -1.5), False),  # root at t=1, fails after 4 more steps
            (2, np.full((1, 2), 0.25), np.full((1, 2), 0.75), True)]   # root at t=2, goal in one step
    ep0 = _episode(acts, obs, [1.0, -1.0], True, 7, sims)
    ep1 = _episode(np.ones((2, 2)), np.zeros((3, 2)), [0.0, 0.0], False, 8, [(1, np.ones((3, 2)), np.ones((3, 2)), False)])
    return HistoryBatch.concat([ep0[0], ep1[0], *ep0[1:], *ep1[1:]], meta={"domain": "toy", "horizon": 10})


def test_dataset_holds_prefix_plus_suffix_and_counts_remaining_steps(tmp_path):
    ds = hand_built_dataset()
    assert ds.n_episodes == 2 and len(ds) == 6
    g, a, o = ds.gather(np.array([3]), int(ds.lengths[3]))  # simulated history with prefix 1 of episode 0
    g, a, o = g[0], a[0], o[0]
    assert ds.lengths[3] == 5 and ds.prefix[3] == 1
    np.testing.assert_array_equal(g, [1.0, -1.0])
    np.testing.assert_array_equal(a[0], [0, 0])  # position 0 is (0, o_0)
    np.testing.assert_array_equal(o[:2], [[10, 11], [12, 13]])  # o_0, o_1 from the executed episode
    np.testing.assert_array_equal(a[1], [0, 1])  # a_1 executed
    np.testing.assert_array_equal(a[2:], np.full((4, 2), -0.5))  # its own suffix
    # nodes below the root only: depths prefix+1 .. len
    h, t = ds.nodes(np.array([3]))
    np.testing.assert_array_equal(t, [2, 3, 4, 5])
    # remaining steps on a success history: len - t
    sampler = PairSampler(ds, np.arange(len(ds)), rng=np.random.default_rng(0))
    assert list(sampler.remaining(np.array([2, 2, 4]), np.array([1, 2, 3]))) == [1, 0, 0]
    assert sampler.remaining(np.array([3]), np.array([2]))[0] == -1
    # round trip through the file
    ds2 = HistoryBatch.load(ds.save(tmp_path / "d.npz"))
    for k in ARRAYS:
        np.testing.assert_array_equal(getattr(ds, k), getattr(ds2, k))
    assert ds2.meta["domain"] == "toy"
    # the first n episodes keep their own simulated histories only
    one = ds.subset_episodes(1)
    assert one.n_episodes == 1 and len(one) == 4 and set(one.episode) == {7} and one.meta["episodes"] == 1
    with pytest.raises(UserError, match="cannot take 3"):
        ds.subset_episodes(3)


def test_episode_split_keeps_whole_episodes_apart():
    ds = HistoryBatch.concat([r for e in range(10) for r in _episode(np.ones((2, 2)), np.zeros((3, 2)), [0, 0], True, e,
                                                                      [(1, np.ones((1, 2)), np.ones((1, 2)), e % 2 == 0)])])
    train, held = ds.episode_split(0.3, seed=0)
    assert len(set(ds.episode[train]) & set(ds.episode[held])) == 0 and len(set(ds.episode[held])) == 3
    assert sorted(np.concatenate([train, held])) == list(range(len(ds)))


def test_corrupt_or_foreign_dataset_file_is_one_user_error(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(UserError, match="not a selflearn history file"):
        HistoryBatch.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.arange(3))
    with pytest.raises(UserError):
        HistoryBatch.load(other)
    with pytest.raises(UserError, match="does not exist"):
        HistoryBatch.load(tmp_path / "missing.npz")


def test_sampler_never_pairs_two_failures_and_labels_follow_the_rules():
    ds = hand_built_dataset()
    ids = np.arange(len(ds))
    for rule in ("pgp", "sf-pgp"):
        pairs = PairSampler(ds, ids, rule, rng=np.random.default_rng(1)).sample(4000)
        si, sj = ds.success[pairs.hist_i], ds.success[pairs.hist_j]
        assert (si | sj).all()  # never two failure nodes
        if rule == "sf-pgp":
            assert (si ^ sj).all()  # success vs failure only
            assert set(np.unique(pairs.y)) == {0.0, 1.0}
        else:
            assert (si & sj).any() and (si ^ sj).any()
            assert 0.5 in set(np.unique(pairs.y))  # ties happen (equal remaining steps)
        # every label agrees with the scalar rule
        rem = lambda h, t: int(ds.lengths[h] - t) if ds.success[h] else -1  # noqa: E731
        for k in range(0, 4000, 97):
            hi, ti, hj, tj = (int(x[k]) for x in (pairs.hist_i, pairs.t_i, pairs.hist_j, pairs.t_j))
            assert pairs.y[k] == preference_label(bool(si[k]), rem(hi, ti), bool(sj[k]), rem(hj, tj), rule)
            assert ds.first_node[hi] <= ti <= ds.lengths[hi] and ds.first_node[hj] <= tj <= ds.lengths[hj]


def test_node_pool_samples_nodes_uniformly():
    ds = hand_built_dataset()
    pool = NodePool(ds, np.arange(len(ds)))
    h_all, t_all = ds.nodes()
    assert len(pool) == len(h_all)
    h, t = pool.sample(60000, np.random.default_rng(0))
    counts = {}
    for a, b in zip(h, t):
        counts[(int(a), int(b))] = counts.get((int(a), int(b)), 0) + 1
    assert set(counts) == {(int(a), int(b)) for a, b in zip(h_all, t_all)}
    freq = np.array(list(counts.values())) / 60000
    assert np.allclose(freq, 1 / len(h_all), atol=0.01)


def test_no_success_history_is_a_clear_error():
    ds = HistoryBatch.concat(_episode(np.ones((2, 2)), np.zeros((3, 2)), [0, 0], False, 0,
                                      [(0, np.ones((2, 2)), np.ones((2, 2)), False)]))
    with pytest.raises(UserError, match="no success history"):
        PairSampler(ds, np.arange(len(ds)))
