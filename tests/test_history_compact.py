"""Compact histories (issue 28, item 4): a HistoryBatch keeps each distinct observation once (``obs_pool``)
plus an int32 id per position (``obs_ids``). What training reads must be the padded form's, bit for bit;
files of the new format round-trip, files of the padded format still load, and repeated observations cost
memory once."""

from __future__ import annotations

import json

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.core.fileio import write_npz
from selflearn.pgp.preferences import PairSampler
from selflearn.plan.history import ARRAYS, FORMAT, OLD_FORMATS, STORED, HistoryBatch, executed_episode, pack


# ---- the padded form's arrays, computed as before the pool (the reference) ---------------------------
def _ref_ids(obs: np.ndarray) -> np.ndarray:
    flat = np.ascontiguousarray(obs).reshape(-1, obs.shape[2])
    seen: dict[bytes, int] = {}
    ids = np.fromiter((seen.setdefault(row.tobytes(), len(seen)) for row in flat), np.int64, len(flat))
    return ids.reshape(obs.shape[:2])


def _ref_gather_distinct(obs: np.ndarray, ids: np.ndarray, rows: np.ndarray, steps: int):
    sub = ids[rows, : steps + 1]
    _, first, index = np.unique(sub, return_index=True, return_inverse=True)
    flat = obs.reshape(-1, obs.shape[2])
    origin = (rows[:, None] * obs.shape[1] + np.arange(steps + 1)).ravel()[first]
    return flat[origin], index.reshape(len(rows), steps + 1)


def _padded(b: HistoryBatch) -> HistoryBatch:
    """The same batch built from its padded observations."""
    return HistoryBatch(**{k: getattr(b, k) for k in ARRAYS}, meta=dict(b.meta))


def _same(x: np.ndarray, y: np.ndarray) -> None:
    assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def _check_training_inputs(b: HistoryBatch, n_pairs: int = 64) -> None:
    obs = b.observations
    assert obs.dtype == np.float32 and obs.shape == (len(b), b.actions.shape[1] + 1, b.obs_dim)
    ref_ids = _ref_ids(obs)
    _same(b.observation_ids(), ref_ids)
    again = _padded(b)
    _same(again.obs_pool, b.obs_pool), _same(again.obs_ids, b.obs_ids)
    ids = np.arange(len(b))
    pairs = PairSampler(b, ids, rng=np.random.default_rng(0)).sample(n_pairs)
    hist = np.concatenate([pairs.hist_i, pairs.hist_j])
    t = np.concatenate([pairs.t_i, pairs.t_j])
    T = int(t.max())
    g, a, o, index = b.gather_distinct(hist, T)
    ro, rindex = _ref_gather_distinct(obs, ref_ids, hist, T)
    _same(o, ro), _same(index.astype(np.int64), rindex.astype(np.int64))
    _same(g, b.goal[hist])
    g2, a2, o2 = b.gather(hist, T)
    _same(o2, obs[hist, : T + 1]), _same(a2, a), _same(o[index], o2)
    for i in (0, len(b) - 1):
        n = int(b.lengths[i])
        _same(b.history(i)[1], obs[i, : n + 1])


@pytest.fixture(scope="module")
def lightdark():
    from selflearn.partB.evaluator import collect_job

    parts = [collect_job({"domain": "lightdark", "seed": s, "params": {"sims": 10}})["histories"].with_episode(s)
             for s in (1, 2)]
    return HistoryBatch.concat(parts)


@pytest.fixture(scope="module")
def fetch(tmp_path_factory):
    from selflearn.partB.pipeline import collect

    return collect(tmp_path_factory.mktemp("fetch") / "h.npz", 2, 5, 0, 1, "fetch-known", progress=False)


def test_training_inputs_equal_the_padded_form_lightdark(lightdark):
    _check_training_inputs(lightdark)
    _check_training_inputs(lightdark.select(np.arange(0, len(lightdark), 3)))
    _check_training_inputs(lightdark.subset_episodes(1))


def test_training_inputs_equal_the_padded_form_fetch(fetch):
    assert fetch.obs_dim == 2049
    _check_training_inputs(fetch)
    assert fetch.nbytes < fetch.padded_nbytes


def test_round_trip_and_format(lightdark, tmp_path):
    path = lightdark.save(tmp_path / "h.npz")
    back = HistoryBatch.load(path)
    for k in STORED + ARRAYS:
        _same(getattr(back, k), getattr(lightdark, k))
    with np.load(path, allow_pickle=False) as z:
        assert "observations" not in z.files and {"obs_pool", "obs_ids"} <= set(z.files)
        assert json.loads(str(z["meta"]))["format"] == FORMAT and z["obs_ids"].dtype == np.int32
    assert back.save(tmp_path / "again.npz").read_bytes() == path.read_bytes()  # byte-reproducible
    _check_training_inputs(back)


def test_old_format_file_loads_and_converts(lightdark, tmp_path):
    old = tmp_path / "old.npz"
    meta = dict(lightdark.meta, format=OLD_FORMATS[0], summary=lightdark.summary())
    write_npz(old, {"meta": np.asarray(json.dumps(meta)), **{k: getattr(lightdark, k) for k in ARRAYS}})
    back = HistoryBatch.load(old)
    for k in STORED:
        _same(getattr(back, k), getattr(lightdark, k))
    assert HistoryBatch.load(back.save(tmp_path / "new.npz")).obs_ids.dtype == np.int32
    bad = lightdark.observations
    bad[0, 0, 0] = np.nan
    write_npz(old, {"meta": np.asarray(json.dumps(meta)), **{k: getattr(lightdark, k) for k in ARRAYS},
                    "observations": bad})
    with pytest.raises(UserError, match="observations must hold finite float32 values"):
        HistoryBatch.load(old)


def test_memory_smaller_when_observations_repeat():
    rng = np.random.default_rng(0)
    t, odim, M = 20, 2049, 50
    sim = pack(rng.normal(size=(t, 2)), rng.normal(size=(t + 1, odim)), rng.normal(size=t),
               [(rng.normal(size=(3, 2)), rng.normal(size=(3, odim)), rng.normal(size=3), 1, True) for _ in range(M)],
               goal=np.ones(4), episode=0)
    assert len(sim.obs_pool) == t + 1 + 3 * M  # the shared prefix once (no padding: all of length t + 3)
    assert sim.nbytes * 4 < sim.padded_nbytes
    assert "in memory" in sim.memory() and f"{len(sim.obs_pool)} distinct" in sim.memory()
    _check_training_inputs(HistoryBatch.concat([sim, sim.with_episode(1)]))


def test_pool_and_ids_constructor():
    rng = np.random.default_rng(1)
    pool = rng.normal(size=(3, 2)).astype(np.float32)
    pool = np.concatenate([pool, pool[:1]])  # a duplicate row is merged
    ids = np.array([[3, 1, -1], [2, 0, 1]])
    arrays = dict(actions=np.zeros((2, 2, 1)), rewards=np.zeros((2, 2)), lengths=[1, 2], prefix=[0, 0],
                  tree_steps=[0, 0], success=[True, False], executed=[False, False], goal=np.zeros((2, 1)),
                  episode=[0, 0])
    b = HistoryBatch(**arrays, obs_pool=pool, obs_ids=ids)
    want = np.stack([pool[[3, 1]].tolist() + [[0, 0]], pool[[2, 0, 1]]]).astype(np.float32)
    _same(b.observations, want)
    _same(b.obs_ids, np.array([[0, 1, 2], [3, 0, 1]], np.int32))
    with pytest.raises(UserError, match="obs_ids must lie in 0 .. 3"):
        HistoryBatch(**arrays, obs_pool=pool, obs_ids=np.array([[4, 0, 0], [0, 0, 0]]))
    with pytest.raises(UserError, match="obs_ids must hold integers"):
        HistoryBatch(**arrays, obs_pool=pool, obs_ids=ids.astype(float))
    with pytest.raises(TypeError, match="either observations"):
        HistoryBatch(**arrays)
    ep = executed_episode(np.zeros((2, 1)), pool[:3], np.zeros(2), True, np.zeros(1), 0)
    _check_training_inputs(HistoryBatch.concat([b, ep]), n_pairs=8)
