"""Bad input to HistoryBatch.load (corrupt .npz contents) and to the ONNX export helpers is one UserError
that names what is wrong and what would be right; valid files and calls keep working."""

from __future__ import annotations

import time

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.plan.history import HistoryBatch, executed_episode, pack


# ---- HistoryBatch.load -------------------------------------------------------------------------------
def _batch() -> HistoryBatch:
    rng = np.random.default_rng(0)
    sim = pack(rng.normal(size=(2, 2)), rng.normal(size=(3, 3)), rng.normal(size=2),
               [(rng.normal(size=(k, 2)), rng.normal(size=(k, 3)), rng.normal(size=k), min(k, 1), bool(k % 2))
                for k in (0, 1, 3)], goal=np.ones(4), episode=7)
    ep = executed_episode(rng.normal(size=(4, 2)), rng.normal(size=(5, 3)), rng.normal(size=4), True, np.ones(4), 7)
    return HistoryBatch.concat([sim, ep])


def _rewrite(src, dst, **changes):
    """``src`` with some arrays replaced, written as a plain .npz (as a corrupting tool would)."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(dst, **arrays)
    return dst


@pytest.fixture
def saved(tmp_path):
    b = _batch()
    return b, b.save(tmp_path / "h.npz")


def test_round_trip_still_loads(saved):
    b, path = saved
    got = HistoryBatch.load(path)
    for k in ("actions", "observations", "rewards", "lengths", "prefix", "tree_steps", "success", "executed",
              "goal", "episode"):
        assert np.array_equal(getattr(got, k), getattr(b, k)) and getattr(got, k).dtype == getattr(b, k).dtype
    assert got.success.tolist() == b.success.tolist() and not got.success.all()


def test_empty_batch_round_trip(tmp_path):
    empty = HistoryBatch.empty(2, 3, 4, meta={"x": 1})
    got = HistoryBatch.load(empty.save(tmp_path / "e.npz"))
    assert len(got) == 0 and got.meta["x"] == 1


@pytest.mark.parametrize("name", ["success", "executed"])
def test_booleans_saved_as_strings_are_refused(saved, tmp_path, name):
    b, path = saved
    bad = _rewrite(path, tmp_path / "bad.npz", **{name: np.array(["False"] * len(b))})
    with pytest.raises(UserError, match=rf"corrupt history file .*bad\.npz.*{name} must hold booleans, got strings"):
        HistoryBatch.load(bad)


def test_booleans_saved_as_integers_are_refused(saved, tmp_path):
    b, path = saved
    bad = _rewrite(path, tmp_path / "bad.npz", success=np.zeros(len(b), np.int64))
    with pytest.raises(UserError, match="success must hold booleans, got integers"):
        HistoryBatch.load(bad)


@pytest.mark.parametrize("name", ["lengths", "prefix", "tree_steps", "episode"])
def test_counts_saved_as_floats_or_strings_are_refused(saved, tmp_path, name):
    b, path = saved
    for value, kind in ((getattr(b, name) + 0.5, "floats"), (getattr(b, name).astype(str), "strings")):
        bad = _rewrite(path, tmp_path / "bad.npz", **{name: value})
        with pytest.raises(UserError, match=f"{name} must hold integers, got {kind}"):
            HistoryBatch.load(bad)


def test_counts_outside_int32_are_refused(saved, tmp_path):
    b, path = saved
    lengths = b.lengths.astype(np.int64) + 2**32  # would wrap to the same int32 values
    with pytest.raises(UserError, match="lengths must hold int32 values"):
        HistoryBatch.load(_rewrite(path, tmp_path / "bad.npz", lengths=lengths))


@pytest.mark.parametrize("name", ["actions", "obs_pool", "rewards", "goal"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_floats_are_refused(saved, tmp_path, name, value):
    b, path = saved
    arr = getattr(b, name).copy()
    arr.reshape(-1)[1] = value
    with pytest.raises(UserError, match=rf"corrupt history file .*{name} must hold finite float32 values, got 1 NaN"):
        HistoryBatch.load(_rewrite(path, tmp_path / "bad.npz", **{name: arr}))


def test_floats_saved_as_strings_or_overflowing_float32_are_refused(saved, tmp_path):
    b, path = saved
    with pytest.raises(UserError, match="rewards must hold floats, got strings"):
        HistoryBatch.load(_rewrite(path, tmp_path / "bad.npz", rewards=b.rewards.astype(str)))
    big = b.goal.astype(np.float64)
    big[0, 0] = 1e300  # finite in float64, inf in float32
    with pytest.raises(UserError, match="goal must hold finite float32 values"):
        HistoryBatch.load(_rewrite(path, tmp_path / "bad.npz", goal=big))


def test_negative_episode_is_refused(saved, tmp_path):
    b, path = saved
    with pytest.raises(UserError, match=r"corrupt history file .*episode ids must be >= 0.*got -3"):
        HistoryBatch.load(_rewrite(path, tmp_path / "bad.npz", episode=np.full(len(b), -3, np.int64)))


def test_constructor_refuses_strings():
    b = _batch()
    arrays = {k: getattr(b, k) for k in ("actions", "observations", "rewards", "lengths", "prefix", "tree_steps",
                                          "success", "executed", "goal", "episode")}
    arrays["success"] = ["False"] * len(b)
    with pytest.raises(UserError, match="success must hold booleans, got strings"):
        HistoryBatch(**arrays)


def test_large_file_loads_fast(tmp_path):
    M, L = 200_000, 10
    rng = np.random.default_rng(0)
    lengths = rng.integers(0, L + 1, M).astype(np.int32)
    b = HistoryBatch(rng.normal(size=(M, L, 2)).astype(np.float32), rng.normal(size=(M, L + 1, 3)).astype(np.float32),
                     rng.normal(size=(M, L)).astype(np.float32), lengths, np.zeros(M, np.int32), np.zeros(M, np.int32),
                     rng.random(M) < 0.5, np.zeros(M, bool), np.ones((M, 4), np.float32), np.arange(M))
    path = b.save(tmp_path / "big.npz")
    t = time.perf_counter()
    HistoryBatch.load(path)
    total = time.perf_counter() - t
    with np.load(path) as z:  # the bare decompression, for scale
        t = time.perf_counter()
        _ = {k: z[k] for k in z.files}
        bare = time.perf_counter() - t
    assert total < 2 * bare + 0.5


# ---- ONNX export helpers -----------------------------------------------------------------------------
pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from selflearn.rl.export import (export_onnx, measure_latency, onnx_inputs,  # noqa: E402
                                 random_observations, session)


@pytest.fixture(scope="module")
def agent():
    from selflearn import Agent

    return Agent.train(env="CartPole-v1", method="dqn", steps=50, learning_starts=10, batch_size=8, eval_episodes=1)


@pytest.fixture(scope="module")
def model(agent, tmp_path_factory):
    return export_onnx(agent, tmp_path_factory.mktemp("onnx") / "p.onnx")


@pytest.mark.parametrize("bad", [None, object(), "runs/a"])
def test_export_needs_an_agent(tmp_path, bad):
    with pytest.raises(UserError, match=r"export_onnx needs a selflearn Agent .*Agent\.load"):
        export_onnx(bad, tmp_path / "p.onnx")
    assert not (tmp_path / "p.onnx").exists()


def test_session_refuses_missing_or_non_onnx_files(tmp_path):
    with pytest.raises(UserError, match=r"ONNX model file .*missing\.onnx' does not exist; write one with export_onnx"):
        session(tmp_path / "missing.onnx")
    with pytest.raises(UserError, match="is a folder"):
        session(tmp_path)
    (tmp_path / "some.py").write_text("print('hello')\n")
    (tmp_path / "empty.onnx").write_bytes(b"")
    for name in ("some.py", "empty.onnx"):
        with pytest.raises(UserError, match=rf"{name}' is not an ONNX model onnxruntime can load"):
            session(tmp_path / name)


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_session_threads_must_be_at_least_one(model, threads):
    with pytest.raises(UserError, match="threads must be a whole number >= 1"):
        session(model, threads=threads)


def test_session_still_runs(model, agent):
    obs = random_observations(agent, 5, seed=3)
    got = session(model, threads=2).run(None, onnx_inputs(agent, obs))[0]
    assert np.array_equal(got, np.stack([agent.predict(o) for o in obs]))


@pytest.mark.parametrize("repeats", [0, -5, 2.0])
def test_measure_latency_repeats_must_be_at_least_one(model, agent, repeats):
    with pytest.raises(UserError, match="repeats must be a whole number >= 1"):
        measure_latency(model, agent, random_observations(agent, 2), repeats=repeats)


def test_measure_latency_needs_observations(model, agent):
    with pytest.raises(UserError, match="at least one observation, got an empty list"):
        measure_latency(model, agent, [], repeats=10)
    out = measure_latency(model, agent, random_observations(agent, 2), repeats=3)
    assert out["calls"] == 3 and out["p99_s"] > 0


def test_onnx_inputs_needs_observations_of_the_right_shape(agent):
    with pytest.raises(UserError, match="at least one observation, got an empty list"):
        onnx_inputs(agent, [])
    with pytest.raises(UserError, match=r"observation 0 has shape \(3,\), the agent expects \(4,\)"):
        onnx_inputs(agent, [np.zeros(3)])
    with pytest.raises(UserError, match=r"observation 1 has shape \(2, 4\).*a batch of 2, not one observation"):
        onnx_inputs(agent, [np.zeros(4), np.zeros((2, 4))])
    with pytest.raises(UserError, match="observation 0 must be an array of numbers of shape .*got NoneType"):
        onnx_inputs(agent, [None])
    with pytest.raises(UserError, match="list of at least one observation, got ndarray"):
        onnx_inputs(agent, np.zeros(4))
    with pytest.raises(UserError, match="onnx_inputs needs a selflearn Agent"):
        onnx_inputs(None, [np.zeros(4)])
    assert onnx_inputs(agent, [np.zeros(4), [1, 2, 0.1, 4]])["observation"].shape == (2, 4)


@pytest.mark.parametrize("n", [0, -1, 2.5])
def test_random_observations_needs_n_at_least_one(agent, n):
    with pytest.raises(UserError, match="the number of observations n must be a whole number >= 1"):
        random_observations(agent, n)


def test_random_observations_seed_and_agent(agent):
    with pytest.raises(UserError, match="seed must be a whole number >= 0"):
        random_observations(agent, 3, seed=-1)
    with pytest.raises(UserError, match="random_observations needs a selflearn Agent"):
        random_observations(object(), 3)
    assert len(random_observations(agent, 3)) == 3


def test_onnx_inputs_refuses_values_outside_the_observation_space(agent):
    """Shapes alone are not enough: a NaN or a value beyond a bound gives the graph an input no env sends."""
    with pytest.raises(UserError, match=r"observation 1\[1\] is nan; the agent expects finite numbers"):
        onnx_inputs(agent, [np.zeros(4), np.array([0.0, np.nan, 0.0, 0.0])])
    high = agent.observation_space.high.astype(np.float64)
    beyond = np.where(np.isfinite(high), high * 2 + 1, 0.0)
    with pytest.raises(UserError, match=r"observation 0\[0\] = .* is outside the agent's observation space"):
        onnx_inputs(agent, [beyond])


def test_onnx_inputs_refuses_a_fraction_for_a_discrete_observation(tmp_path):
    """Discrete(16) (FrozenLake): 2.7 is not a state; it used to be cut to 2 silently."""
    from selflearn import Agent

    frozen = Agent.train(env="FrozenLake-v1", method="dqn", steps=30, learning_starts=10, batch_size=8,
                         eval_episodes=1)
    assert onnx_inputs(frozen, [2, np.int64(5)])["observation"].tolist() == [2, 5]
    for bad in (2.7, 16, -1):
        with pytest.raises(UserError, match="observation 0"):
            onnx_inputs(frozen, [bad])
