"""Compact histories (issue 28, item 4): a HistoryBatch keeps each distinct observation once (``obs_pool``)
plus an int32 id per position (``obs_ids``). What training reads must be the padded form's, bit for bit;
files of the new format round-trip, files of the padded format still load, and repeated observations cost
memory once. Image observations (``obs_image = (2, H, W)``) are stored compact (uint16 depth in 0.1 mm,
uint8 labels and flag, zlib): readers get the same float32 arrays with depth within 0.05 mm, labels and
flags exact, the same ids; light-dark's stay exact; files of /1 and /2 still load."""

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

    # two episodes at 5 simulations from seed 2: small, and holding success histories (training needs them)
    return collect(tmp_path_factory.mktemp("fetch") / "h.npz", 2, 5, 2, 1, "fetch-known", progress=False)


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


# ---- compact image observations (issue 28 item 4, second half) --------------------------------------
from selflearn.plan.history import DEPTH_UNIT, FORMAT_POOL, ObsPool  # noqa: E402

#: quantisation bound of a depth: half the unit, plus float32's rounding of a value up to 6.5 m
DEPTH_BOUND = DEPTH_UNIT / 2 + 5e-7


def _fetch_like(rng: np.random.Generator, U: int, image: int = 8, labels: int = 3) -> np.ndarray:
    """U float32 observations of the fetch layout: depth (smooth + N(0, 0.1 mm) noise, at most 3.0 m),
    segmentation labels 0..labels, the grasp flag."""
    R = image * image
    yy, xx = np.mgrid[:image, :image] / image
    base = 1.0 + rng.random((U, 1, 1)) + 0.5 * xx + 0.3 * yy
    depth = np.minimum(base.reshape(U, R) + rng.normal(0, 1e-4, (U, R)), 3.0)
    depth[:, : image] = 3.0                              # a row where nothing is hit
    seg = rng.integers(0, labels + 1, (U, R))
    return np.concatenate([depth, seg, rng.integers(0, 2, (U, 1))], axis=1).astype(np.float32)


def _as_exact(b: HistoryBatch) -> HistoryBatch:
    """The same histories with the decoded observations as an exact float32 pool (no obs_image)."""
    meta = {k: v for k, v in b.meta.items() if k != "obs_image"}
    return HistoryBatch(**{k: getattr(b, k) for k in STORED}, meta=meta)


@pytest.mark.parametrize("compress", [True, False])
def test_image_pool_round_trip_and_quantisation_bound(compress):
    rng = np.random.default_rng(5)
    rows = _fetch_like(rng, 40)
    rows[0] = 0.0                                        # the zero padding observation
    pool = ObsPool.encode(rows, (2, 8, 8), compress)
    assert pool.codec["fields"] == ["q16", "u8", "u8"] and len(pool) == 40
    out = pool.decode()
    assert out.dtype == np.float32 and out.shape == rows.shape
    assert np.abs(out[:, :64] - rows[:, :64]).max() <= DEPTH_BOUND
    _same(out[:, 64:], rows[:, 64:])                     # labels and flag exactly
    assert np.all(out[1:, :8] == np.float32(3.0)) and np.all(out[0] == 0)   # 3.0 m and zero: exact
    again = ObsPool.encode(out, (2, 8, 8), compress)     # decoded rows encode to the same bytes
    assert list(again.keys()) == list(pool.keys())
    _same(pool.decode(np.array([[3, 1], [3, 0]])), out[[[3, 1], [3, 0]]])
    _same(pool.take(np.array([5, 2, 5])).decode(), out[[5, 2, 5]])
    _same(ObsPool.concat([pool.take(np.arange(10)), pool.take(np.arange(10, 40))]).decode(), out)
    assert pool.nbytes < rows.nbytes / 2.5


@pytest.mark.parametrize("chunk", [4096, 2])
def test_image_planes_that_do_not_fit_keep_an_exact_kind(monkeypatch, chunk):
    import selflearn.plan.history as history

    monkeypatch.setattr(history, "_CHUNK", chunk)       # 2: the kinds fitted over chunks, the widest wins
    rng = np.random.default_rng(6)
    rows = _fetch_like(rng, 6)
    wide = rows.copy()
    wide[5, 64] = 300.0                                  # a label above 255: uint16
    wide[3, 0] = 7.0                                     # a depth above 6.5535 m: float32
    wide[2, 128] = 0.5                                   # a flag that is no integer: float32
    pool = ObsPool.encode(wide, (2, 8, 8))
    assert pool.codec["fields"] == ["f32", "u16", "f32"]
    _same(pool.decode(), wide)                           # every plane exact
    _same(ObsPool.encode(pool, (2, 8, 8), False).decode(), wide)   # from a pool, chunk by chunk
    mixed = ObsPool.concat([ObsPool.encode(rows, (2, 8, 8)), pool])
    _same(mixed.decode()[6:], wide)


def test_lightdark_stays_exact_and_bitwise(lightdark, tmp_path):
    assert lightdark.pool.codec is None and lightdark.obs_pool.dtype == np.float32
    assert "obs_image" not in lightdark.meta or not lightdark.meta["obs_image"]
    assert lightdark.compact() is lightdark              # no image declared: nothing to compact
    back = HistoryBatch.load(lightdark.save(tmp_path / "h.npz"))
    _same(back.obs_pool, lightdark.obs_pool), _same(back.observations, lightdark.observations)
    with np.load(tmp_path / "h.npz", allow_pickle=False) as z:
        assert "obs_codec" not in z.files and z["obs_pool"].dtype == np.float32


def test_fetch_collection_is_compact_and_training_batches_match_within_the_bound(fetch):
    assert fetch.meta["obs_image"] == [2, 32, 32] and fetch.pool.codec["fields"] == ["q16", "u8", "u8"]
    assert fetch.pool.codec["store"] == "zlib"
    exact = _as_exact(fetch)                             # today's form: float32 pool (of the decoded values)
    _same(exact.obs_ids, fetch.obs_ids)
    for b in (fetch, fetch.compact(compress=False)):
        for seed in (0, 1):
            pairs = PairSampler(b, np.arange(len(b)), rng=np.random.default_rng(seed)).sample(64)
            ref = PairSampler(exact, np.arange(len(b)), rng=np.random.default_rng(seed)).sample(64)
            _same(pairs.hist_i, ref.hist_i), _same(pairs.t_i, ref.t_i), _same(pairs.y, ref.y)
            hist = np.concatenate([pairs.hist_i, pairs.hist_j])
            T = int(np.concatenate([pairs.t_i, pairs.t_j]).max())
            got, want = b.gather_distinct(hist, T), exact.gather_distinct(hist, T)
            for x, y in zip(got, want):
                _same(x, y)
            _same(b.gather(hist, T)[2], exact.gather(hist, T)[2])


def test_compact_against_the_float_form_within_the_bound():
    """The same histories as the /2 form held them (float32 rows) and compact: ids, shapes, dtypes and
    every read agree, depth within the bound, labels and flags exactly."""
    rng = np.random.default_rng(7)
    t, M = 4, 30
    odim = 2 * 64 + 1
    obs = _fetch_like(rng, t + 1 + 3 * M)
    sim = pack(rng.normal(size=(t, 4)), obs[: t + 1], rng.normal(size=t),
               [(rng.normal(size=(3, 4)), obs[t + 1 + 3 * i : t + 4 + 3 * i], rng.normal(size=3), 1, bool(i % 2))
                for i in range(M)], goal=np.ones(4), episode=0)
    ep = executed_episode(rng.normal(size=(t, 4)), obs[: t + 1], rng.normal(size=t), True, np.ones(4), 0)
    plain = HistoryBatch.concat([ep, sim])
    compact = HistoryBatch.concat([ep, sim], meta={"obs_image": [2, 8, 8]})
    assert plain.pool.codec is None and compact.pool.codec is not None and compact.obs_dim == odim
    _same(compact.obs_ids, plain.obs_ids)
    rows = rng.integers(0, len(plain), 50)
    (g, a, o, i), (g2, a2, o2, i2) = compact.gather_distinct(rows, 6), plain.gather_distinct(rows, 6)
    _same(g, g2), _same(a, a2), _same(i, i2)
    assert o.dtype == o2.dtype == np.float32 and o.shape == o2.shape
    assert np.abs(o[:, :64] - o2[:, :64]).max() <= DEPTH_BOUND
    _same(o[:, 64:], o2[:, 64:])
    assert np.abs(compact.observations - plain.observations).max() <= DEPTH_BOUND
    assert compact.history(3)[1].shape == plain.history(3)[1].shape
    _check_training_inputs(compact)
    sel = compact.select(np.arange(0, len(compact), 2))
    assert sel.pool.codec == compact.pool.codec
    _check_training_inputs(sel)
    _check_training_inputs(HistoryBatch.concat([compact, plain.with_episode(1)], meta=compact.meta))


@pytest.mark.parametrize("compress", [True, False])
def test_compact_file_round_trip(fetch, tmp_path, compress):
    b = fetch.compact(compress=compress)
    path = b.save(tmp_path / "h.npz")
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(str(z["meta"]))["format"] == FORMAT == "selflearn.histories/3"
        assert "obs_pool" not in z.files and "obs_codec" in z.files
        assert ({"obs_blob", "obs_offsets"} if compress else {"obs_bytes"}) <= set(z.files)
    back = HistoryBatch.load(path)
    assert back.pool.codec == b.pool.codec
    for k in STORED:
        _same(getattr(back, k), getattr(b, k))
    assert back.save(tmp_path / "again.npz").read_bytes() == path.read_bytes()


def test_corrupt_compact_files_are_refused(fetch, tmp_path):
    path = fetch.save(tmp_path / "h.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for change, match in (({"obs_codec": np.asarray('{"image": [3, 4]}')}, "not a known observation codec"),
                          ({"obs_offsets": arrays["obs_offsets"][::-1].copy()}, "obs_offsets must rise"),
                          ({"obs_blob": arrays["obs_blob"].astype(np.float32)}, "obs_blob must hold integers")):
        bad = tmp_path / "bad.npz"
        np.savez(bad, **{**arrays, **change})
        with pytest.raises(UserError, match=match):
            HistoryBatch.load(bad)
    blob = arrays["obs_blob"].copy()
    blob[arrays["obs_offsets"][1] + 2 : arrays["obs_offsets"][2]] ^= 0x55   # a damaged zlib stream
    np.savez(tmp_path / "bad.npz", **{**arrays, "obs_blob": blob})
    with pytest.raises(UserError, match="corrupt compressed observation"):
        HistoryBatch.load(tmp_path / "bad.npz").obs_pool


def test_old_files_of_image_histories_load_compact(fetch, tmp_path):
    """A /2 file (float32 obs_pool + ids) and a /1 file (padded observations), written as those versions
    wrote them, load into the compact form with the same ids, depth within the bound."""
    exact = _as_exact(fetch)
    meta = dict(fetch.meta, summary=fetch.summary())
    v2 = tmp_path / "v2.npz"
    write_npz(v2, {"meta": np.asarray(json.dumps(dict(meta, format=FORMAT_POOL))),
                   **{k: getattr(exact, k) for k in STORED}})
    v1 = tmp_path / "v1.npz"
    write_npz(v1, {"meta": np.asarray(json.dumps(dict(meta, format=OLD_FORMATS[0]))),
                   **{k: getattr(exact, k) for k in ARRAYS}})
    for path in (v2, v1):
        back = HistoryBatch.load(path)
        assert back.pool.codec == fetch.pool.codec
        _same(back.obs_ids, fetch.obs_ids), _same(back.obs_pool, fetch.obs_pool)
        _same(back.actions, fetch.actions)


def test_old_pool_file_of_lightdark_loads_bitwise(lightdark, tmp_path):
    v2 = tmp_path / "v2.npz"
    meta = dict(lightdark.meta, format=FORMAT_POOL, summary=lightdark.summary())
    write_npz(v2, {"meta": np.asarray(json.dumps(meta)), **{k: getattr(lightdark, k) for k in STORED}})
    back = HistoryBatch.load(v2)
    for k in STORED:
        _same(getattr(back, k), getattr(lightdark, k))


def test_memory_figure_of_compact_images():
    """Issue 28's target: the pool of fetch-sized images takes a small share of its float32 form, and the
    summary line shows the compact figure per episode and per 1000 episodes."""
    rng = np.random.default_rng(8)
    t, M, image = 6, 40, 32
    obs = _fetch_like(rng, t + 1 + 2 * M, image=image)
    sim = pack(rng.normal(size=(t, 4)), obs[: t + 1], rng.normal(size=t),
               [(rng.normal(size=(2, 4)), obs[t + 1 + 2 * i : t + 3 + 2 * i], rng.normal(size=2), 1, False)
                for i in range(M)], goal=np.ones(4), episode=0)
    ep = executed_episode(rng.normal(size=(t, 4)), obs[: t + 1], rng.normal(size=t), True, np.ones(4), 0)
    plain = HistoryBatch.concat([ep, sim])
    b = HistoryBatch.concat([ep, sim], meta={"obs_image": [2, image, image]})
    assert b.float_pool_nbytes == plain.nbytes and b.padded_nbytes == plain.padded_nbytes
    raw = b.compact(compress=False)
    assert raw.pool.nbytes == len(raw.pool) * (2 * 1024 + 1024 + 1)       # uint16 depth, uint8 labels, flag
    assert b.pool.nbytes < raw.pool.nbytes / 2                             # zlib: random labels here
    line = b.memory()
    from selflearn.core.limits import format_bytes
    assert line.startswith(f"{format_bytes(b.nbytes)} ({format_bytes(b.nbytes)} per episode, "
                           f"{format_bytes(b.nbytes * 1000)} per 1000) in memory")
    assert "zlib" in line and f"with float32 observations: {format_bytes(plain.nbytes)}" in line
