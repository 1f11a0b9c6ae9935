"""Histories as padded numpy arrays: the one form from the planner's recording to the learning data.

A :class:`HistoryBatch` holds M action-observation histories h = (o_0, a_1, o_1, ..., a_L, o_L) from the
*episode start*, padded with zeros to a common length L_max:

=================  ======================  ===============================================================
``actions``        (M, L_max, adim) f32    a_1 .. a_L (row j is a_{j+1}); zero padding after ``lengths``
``observations``   (M, L_max+1, odim) f32  o_0 .. o_L: a view built on demand from the two below
``obs_pool``       (U, odim) f32           the distinct observations, in the order they first appear in
                                           ``obs_ids`` read row by row (decoded from :attr:`pool`, their
                                           stored form: :class:`ObsPool`)
``obs_ids``        (M, L_max+1) i32        o_j of history i is ``obs_pool[obs_ids[i, j]]``; the padding
                                           is the id of the all-zero observation
``rewards``        (M, L_max) f32          r_1 .. r_L (the reward of each action)
``lengths``        (M,) i32                L, the number of actions
``prefix``         (M,) i32                executed steps before the tree root (the planning step t)
``tree_steps``     (M,) i32                steps inside the search tree; the rest (L - prefix -
                                           tree_steps) is the rollout
``success``        (M,) bool               the history reached the goal (at its last step L)
``executed``       (M,) bool               an executed episode (prefix = L, tree_steps = 0), not a
                                           simulated history of a search tree
``goal``           (M, gdim) f32           what the agent knew of its task
``episode``        (M,) i64                episode id (its seed)
=================  ======================  ===============================================================

plus ``meta``, a JSON-able dict (the domain, the planner settings, the action box, ...).

Observations are kept compact: histories of one search tree share their executed prefix and many nodes,
so an (M, L_max+1, odim) array repeats most of its rows (image observations of the fetching domains are
2049 floats each). The batch stores each distinct observation once (``obs_pool``) and an int32 id per
position (``obs_ids``); the pool is canonical (distinct rows, numbered by first appearance), so the ids
are exactly :meth:`observation_ids` of the padded array and every array training reads is the same, bit
for bit, as from the padded form. The constructor takes either the padded ``observations`` or
``obs_pool`` + ``obs_ids`` (ids -1 are zero padding).

Image observations are kept smaller still (issue 28 item 4). When ``meta["obs_image"]`` declares
(2, H, W) (the collection records the model's ``observation_image``: the fetching domains' [depth H*W,
segmentation H*W, grasp flag]), the pool is stored as :class:`ObsPool` encodes it: depth as uint16 in
units of 0.1 mm (:data:`DEPTH_UNIT`, the depth noise's standard deviation, so the rounding error of at
most 0.05 mm is below the noise; 3.0 m is 30000), labels and the flag as uint8 (a wider exact kind where
values do not fit), each image zlib-compressed (level 1, :data:`COMPRESS_IMAGES`; ``compact(compress=
False)`` keeps the plain planes). Readers get float32 arrays of the same layout: labels and flags
exactly, depth within 0.05 mm; rows are distinct in the stored form, so the ids are those of the decoded
observations. Other observations (light-dark) are the exact float32 rows. The file format is
``selflearn.histories/3`` (the pool's arrays and ``obs_codec``); files of /1 (padded) and /2 (a float32
pool) still load, images then compacted.

The same type is what POMCPOW records (one row per simulation, ``PlanResult.simulations``), what an
episode returns (``EpisodeResult.simulated`` and ``executed_batch()``), what a collection job hands
back, what ``selflearn pgp collect`` saves as one ``.npz`` file and what training samples from.
Every check of the arrays is in the constructor (shapes, dtypes, lengths), and every check of a file
in :meth:`HistoryBatch.load` (it never unpickles).

Learning reads *nodes*: node (i, t) is the prefix h_t of history i. When history i reached the goal
its node t is ``lengths[i] - t`` steps from it (:meth:`remaining_steps`), which the preference rules
need. The nodes a search tree can value are those below the root: depths ``prefix + 1 .. L`` of a
simulated history, ``1 .. L`` of an executed episode (:attr:`first_node`, :meth:`nodes`).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from selflearn.core.errors import UserError
from selflearn.core.fileio import write_npz

FORMAT = "selflearn.histories/3"  # observations as a pool (exact float32, or compact images: obs_codec) + obs_ids
FORMAT_POOL = "selflearn.histories/2"  # obs_pool (float32) + obs_ids: loaded as is (images then compacted)
OLD_FORMATS = ("selflearn.histories/1", FORMAT_POOL)  # /1: padded observations, loaded and converted
_DTYPES = {"actions": np.float32, "observations": np.float32, "rewards": np.float32, "lengths": np.int32,
           "prefix": np.int32, "tree_steps": np.int32, "success": bool, "executed": bool, "goal": np.float32,
           "episode": np.int64}
ARRAYS = tuple(_DTYPES)  # the logical arrays (``observations`` is the padded view)
_STORED_DTYPES = {**{k: v for k, v in _DTYPES.items() if k != "observations"},
                  "obs_pool": np.float32, "obs_ids": np.int32}
STORED = tuple(_STORED_DTYPES)  # what the batch holds and a file of FORMAT stores
_REQUIRED = ("actions", "rewards", "lengths", "prefix", "tree_steps", "success", "executed", "goal", "episode")


# ---- the stored form of the observation pool ---------------------------------------------------------
#: depth unit of image observations: 0.1 mm, the fetch depth noise's standard deviation (N(0, 0.1 mm),
#: ``envs.fetch.camera.DEPTH_NOISE``), so the rounding error (at most 0.05 mm, half a unit) stays below the
#: noise; uint16 then holds depths up to 6.5535 m (the camera's 3.0 m "nothing hit" is 30000)
DEPTH_UNIT = 1e-4
_PER_METRE = 10000.0  # 1 / DEPTH_UNIT, exact
_DEPTH_TABLE: list[np.ndarray] = []  # float32(q / 10000) for every uint16 q: the decoding, made once
#: compress each encoded image with zlib (level 1) by default. Measured on 10 fetch-known episodes
#: (docs/benchmarks.md, "Compact histories (issue 28 item 4)"): uint16 depth + uint8 labels + flag alone
#: take 3073 bytes per image, about 3.3 GB per 1000 episodes (above issue 28's 1.5 GB); zlib after a 2-D
#: difference of the depth plane about 0.9 KiB, about 1 GB per 1000, for 40-80 us of decoding per
#: distinct image a batch reads (against about 10 us plain). ``HistoryBatch.compact(compress=False)``
#: keeps the plain planes.
COMPRESS_IMAGES = True
_ZLIB_LEVEL = 1
_FIELD_KINDS = {"q16": np.dtype("<u2"), "u8": np.dtype("u1"), "u16": np.dtype("<u2"), "f32": np.dtype("<f4")}
_POOL_KEYS = {None: ("obs_pool",), "raw": ("obs_bytes",), "zlib": ("obs_blob", "obs_offsets")}
_POOL_DTYPES = {"obs_pool": np.float32, "obs_bytes": np.uint8, "obs_blob": np.uint8, "obs_offsets": np.int64}
_WIDTH = {"q16": 0, "u8": 0, "u16": 1, "f32": 2}  # the wider kind of two fits wins
_CHUNK = 4096  # rows encoded at a time


def _fit_int(v: np.ndarray) -> str:
    """The narrowest exact stored kind of integer-valued planes (labels, flags): u8, u16, else f32."""
    if v.size == 0:
        return "u8"
    lo, hi = float(v.min()), float(v.max())
    if not (np.isfinite(lo) and np.isfinite(hi) and lo >= 0 and np.array_equal(v, np.rint(v))):
        return "f32"
    return "u8" if hi <= 255 else "u16" if hi <= 65535 else "f32"


def _fit_depth(v: np.ndarray) -> str:
    """q16 (uint16 in DEPTH_UNIT) when every depth is finite in 0 .. 6.5535 m, else f32 (exact)."""
    if v.size == 0:
        return "q16"
    lo, hi = float(v.min()), float(v.max())
    ok = np.isfinite(lo) and np.isfinite(hi) and lo >= 0 and np.rint(hi * _PER_METRE) <= 65535
    return "q16" if ok else "f32"


def _zigzag_delta(q: np.ndarray, h: int, w: int) -> np.ndarray:
    """(k, h*w) uint16 -> (k, 2*h*w) uint8: the 2-D difference x[i,j] - x[i-1,j] - x[i,j-1] + x[i-1,j-1]
    (mod 2^16, zigzagged), low bytes then high bytes: the form zlib compresses (smooth surfaces plus the
    noise leave small residuals)."""
    x = q.reshape(-1, h, w).astype(np.int32)
    d = np.diff(np.diff(x, axis=1, prepend=0), axis=2, prepend=0)
    s = ((d + 32768) & 0xFFFF) - 32768                     # the int16 residual, wrapped
    z = ((s << 1) ^ (s >> 31)) & 0xFFFF
    out = np.empty((len(x), 2, h * w), np.uint8)
    out[:, 0], out[:, 1] = (z & 0xFF).reshape(len(x), -1), (z >> 8).reshape(len(x), -1)
    return out.reshape(len(x), -1)


def _undo_zigzag_delta(b: np.ndarray, h: int, w: int) -> np.ndarray:
    """The inverse of :func:`_zigzag_delta`: (k, 2*h*w) uint8 -> (k, h*w) uint16 depths in DEPTH_UNIT
    (uint16 arithmetic wraps mod 2^16, so the sums give the depths back exactly)."""
    n = h * w
    z = b[:, :n].astype(np.uint16)
    z |= b[:, n : 2 * n].astype(np.uint16) << np.uint16(8)
    s = (z >> np.uint16(1)) ^ np.negative(z & np.uint16(1))
    s = s.reshape(-1, h, w)
    for r in range(1, h):  # the sums down, then across (one slice at a time: 2x numpy's cumsum here)
        s[:, r] += s[:, r - 1]
    for c in range(1, w):
        s[:, :, c] += s[:, :, c - 1]
    return s.reshape(len(b), n)


def _depth_metres(q: np.ndarray) -> np.ndarray:
    """float32 metres of uint16 depths in DEPTH_UNIT: the nearest float32 to q / 10000 (a table look-up)."""
    if not _DEPTH_TABLE:
        _DEPTH_TABLE.append((np.arange(65536) / _PER_METRE).astype(np.float32))
    return _DEPTH_TABLE[0][q]


class ObsPool:
    """The distinct observations of a :class:`HistoryBatch` in their stored form, and their decoding.

    * exact (``codec`` None): float32 rows ``(U, odim)``, as given (light-dark and every vector observation);
    * image (``codec["image"] = (2, H, W)``, the fetch layout [depth H*W, segmentation H*W, the rest]): the
      depth plane as uint16 in :data:`DEPTH_UNIT` (``q16``), labels and flags as uint8 (``u8``); a plane
      whose values do not fit keeps a wider exact kind (u16, f32). Each row's bytes are one ``(U, nbytes)``
      uint8 matrix (``raw``) or, compressed, one zlib stream per image in ``blob`` with ``offsets``
      (``zlib``, the depth plane 2-D differenced first).

    Decoding gives float32 rows of the same layout: exact for everything but a q16 depth plane, which is
    within DEPTH_UNIT / 2 (plus float32's rounding). Encoding decoded rows again gives the same bytes."""

    def __init__(self, dim: int, codec: dict[str, Any] | None, arrays: dict[str, np.ndarray]):
        self.dim, self.codec, self.arrays = int(dim), codec, arrays

    # ---- building ----
    @classmethod
    def exact(cls, rows: np.ndarray) -> "ObsPool":
        rows = np.asarray(rows, np.float32)
        return cls(rows.shape[1], None, {"obs_pool": rows})

    @classmethod
    def encode(cls, rows: "np.ndarray | ObsPool", image: tuple | list, compress: bool | None = None,
               fields: list[str] | None = None) -> "ObsPool":
        """Rows (U, odim) of image observations (floats, or a pool to decode) in the compact form: the
        kinds fitted to every row (exact ones where values do not fit) unless ``fields`` names them.
        Works through the rows in chunks, so no float64 or decoded copy of a large pool is made."""
        _, h, w = (int(x) for x in image)
        n = h * w
        src = rows if isinstance(rows, ObsPool) else np.asarray(rows, np.float32)
        U, dim = (len(src), src.dim) if isinstance(src, ObsPool) else src.shape

        def chunks() -> Iterable[np.ndarray]:
            for a in range(0, U, _CHUNK):
                stop = min(a + _CHUNK, U)
                yield src.decode(np.arange(a, stop)) if isinstance(src, ObsPool) else src[a:stop]

        if fields is None:
            fields = ["q16", "u8", "u8"]
            for c in chunks():
                got = (_fit_depth(c[:, :n]), _fit_int(c[:, n : 2 * n]), _fit_int(c[:, 2 * n :]))
                fields = [max(f, g, key=_WIDTH.__getitem__) for f, g in zip(fields, got)]
        compress = COMPRESS_IMAGES if compress is None else bool(compress)
        codec = dict(image=[2, h, w], fields=list(fields), store="zlib" if compress else "raw", depth_unit=DEPTH_UNIT)
        raws, blobs = [], []
        for c in chunks():
            parts = []
            for kind, v in zip(fields, (c[:, :n], c[:, n : 2 * n], c[:, 2 * n :])):
                if kind == "q16":
                    q = np.rint(v.astype(np.float64) * _PER_METRE).astype("<u2")
                    parts.append(_zigzag_delta(q, h, w) if compress else q.view(np.uint8).reshape(len(c), -1))
                else:
                    parts.append(np.ascontiguousarray(v.astype(_FIELD_KINDS[kind])).view(np.uint8).reshape(len(c), -1))
            raw = np.ascontiguousarray(np.concatenate(parts, axis=1))
            if compress:
                blobs.extend(zlib.compress(r.tobytes(), _ZLIB_LEVEL) for r in raw)
            else:
                raws.append(raw)
        if not compress:
            width = sum(c * _FIELD_KINDS[f].itemsize for c, f in zip((n, n, dim - 2 * n), fields))
            return cls(dim, codec, {"obs_bytes": np.concatenate(raws) if raws else np.zeros((0, width), np.uint8)})
        offsets = np.zeros(len(blobs) + 1, np.int64)
        np.cumsum([len(b) for b in blobs], out=offsets[1:])
        blob = np.frombuffer(b"".join(blobs), np.uint8).copy()
        return cls(dim, codec, {"obs_blob": blob, "obs_offsets": offsets})

    @classmethod
    def from_stored(cls, dim: int, codec: dict[str, Any] | None, arrays: dict[str, np.ndarray]) -> "ObsPool":
        """A pool from a file's arrays, its structure checked (one UserError naming what is wrong)."""
        if codec is None:
            return cls.exact(arrays["obs_pool"])
        pool = cls(dim, codec, {k: np.asarray(arrays[k], _POOL_DTYPES[k]) for k in _POOL_KEYS[codec["store"]]})
        width = pool._row_bytes()
        if codec["store"] == "raw":
            b = pool.arrays["obs_bytes"]
            if b.ndim != 2 or b.shape[1] != width:
                raise UserError(f"history obs_bytes must be (rows, {width}) for the codec {codec}, got {b.shape}")
        else:
            blob, off = pool.arrays["obs_blob"], pool.arrays["obs_offsets"]
            if (blob.ndim != 1 or off.ndim != 1 or len(off) < 1 or off[0] != 0 or off[-1] != len(blob)
                    or np.any(np.diff(off) < 0)):
                raise UserError("history obs_offsets must rise from 0 to the length of obs_blob")
        return pool

    @staticmethod
    def codec_from_json(text: str, dim: int) -> dict[str, Any]:
        """A file's ``obs_codec``, checked against the observation width ``dim``."""
        try:
            codec = json.loads(text)
            image = [int(x) for x in codec["image"]]
            fields, store = list(codec["fields"]), codec["store"]
            ok = (len(image) == 3 and image[0] == 2 and min(image) > 0 and len(fields) == 3
                  and all(f in _FIELD_KINDS for f in fields) and fields[1] != "q16" and fields[2] != "q16"
                  and store in ("raw", "zlib") and float(codec["depth_unit"]) == DEPTH_UNIT
                  and 2 * image[1] * image[2] <= dim)
        except (ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            raise UserError(f"history obs_codec {text[:200]!r} is not a known observation codec")
        return dict(image=image, fields=fields, store=store, depth_unit=DEPTH_UNIT)

    # ---- sizes ----
    def __len__(self) -> int:
        a = self.arrays
        return len(a["obs_offsets"]) - 1 if "obs_offsets" in a else len(next(iter(a.values())))

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self.arrays.values()))

    def describe(self) -> str:
        """The stored form in words, for a summary line ('' for exact float32)."""
        if self.codec is None:
            return ""
        words = {"q16": "uint16 in 0.1 mm", "u8": "uint8", "u16": "uint16", "f32": "float32"}
        d, s, r = (words[f] for f in self.codec["fields"])
        return (f"images: depth {d}, labels {s}, flag {r}"
                + (f", zlib level {_ZLIB_LEVEL}" if self.codec["store"] == "zlib" else ""))

    def _row_bytes(self) -> int:
        _, h, w = self.codec["image"]
        n = h * w
        counts = (n, n, self.dim - 2 * n)
        return sum(c * _FIELD_KINDS[f].itemsize for c, f in zip(counts, self.codec["fields"]))

    # ---- rows ----
    def take(self, idx: np.ndarray) -> "ObsPool":
        """The pool of rows ``idx`` (in that order), in the same stored form."""
        idx = np.asarray(idx, np.int64).reshape(-1)
        if self.codec is None or self.codec["store"] == "raw":
            (key, a), = self.arrays.items()
            return ObsPool(self.dim, self.codec, {key: a[idx]})
        blob, off = self.arrays["obs_blob"], self.arrays["obs_offsets"]
        start, length = off[idx], off[idx + 1] - off[idx]
        new_off = np.zeros(len(idx) + 1, np.int64)
        np.cumsum(length, out=new_off[1:])
        src = np.repeat(start - new_off[:-1], length) + np.arange(new_off[-1])
        return ObsPool(self.dim, self.codec, {"obs_blob": blob[src], "obs_offsets": new_off})

    def keys(self) -> Iterable[bytes]:
        """Each row's stored bytes: equal for equal (decoded) observations, distinct otherwise."""
        if self.codec is None or self.codec["store"] == "raw":
            a = np.ascontiguousarray(next(iter(self.arrays.values())))
            return (row.tobytes() for row in a)
        blob, off = self.arrays["obs_blob"], self.arrays["obs_offsets"].tolist()
        mv = memoryview(blob)
        return (bytes(mv[off[i] : off[i + 1]]) for i in range(len(off) - 1))

    def decode(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Float32 observations of rows ``idx`` (any shape; default all rows): ``idx.shape + (odim,)``."""
        if self.codec is None:
            rows = self.arrays["obs_pool"]
            return rows if idx is None else rows[idx]
        idx = np.arange(len(self)) if idx is None else np.asarray(idx, np.int64)
        flat = idx.reshape(-1)
        if self.codec["store"] == "raw":
            return self._from_bytes(self.arrays["obs_bytes"][flat], False).reshape(idx.shape + (self.dim,))
        distinct, inverse = np.unique(flat, return_inverse=True)   # each image decompressed once
        blob, off, width = self.arrays["obs_blob"], self.arrays["obs_offsets"], self._row_bytes()
        mv = memoryview(blob)
        try:
            data = b"".join(zlib.decompress(mv[off[i] : off[i + 1]]) for i in distinct.tolist())
        except zlib.error as exc:
            raise UserError(f"corrupt compressed observation in a history pool ({exc})") from None
        if len(data) != width * len(distinct):
            raise UserError("corrupt compressed observation in a history pool (wrong length)")
        rows = self._from_bytes(np.frombuffer(data, np.uint8).reshape(len(distinct), width), True)
        if len(distinct) == len(flat) and np.array_equal(distinct, flat):  # already distinct, in order
            return rows.reshape(idx.shape + (self.dim,))
        return rows[inverse.reshape(-1)].reshape(idx.shape + (self.dim,))

    def _from_bytes(self, b: np.ndarray, delta: bool) -> np.ndarray:
        _, h, w = self.codec["image"]
        n = h * w
        out = np.empty((len(b), self.dim), np.float32)
        at = col = 0
        for kind, count in zip(self.codec["fields"], (n, n, self.dim - 2 * n)):
            dt = _FIELD_KINDS[kind]
            part = b[:, at : at + count * dt.itemsize]
            at += count * dt.itemsize
            if kind == "q16":
                q = _undo_zigzag_delta(part, h, w) if delta else np.ascontiguousarray(part).view(dt)
                out[:, col : col + count] = _depth_metres(q)
            else:
                out[:, col : col + count] = np.ascontiguousarray(part).view(dt)
            col += count
        return out

    # ---- joining ----
    def zeros(self, n: int) -> "ObsPool":
        """n all-zero observations in this stored form (the padding)."""
        rows = np.zeros((n, self.dim), np.float32)
        if self.codec is None:
            return ObsPool.exact(rows)
        return ObsPool.encode(rows, self.codec["image"], self.codec["store"] == "zlib", self.codec["fields"])

    @staticmethod
    def concat(pools: list["ObsPool"]) -> "ObsPool":
        """One pool of all rows, in order. Pools of one stored form are joined as stored; otherwise the
        first image form's settings encode every row (the kinds refitted to all of them)."""
        codecs = [p.codec for p in pools]
        if all(c is None for c in codecs):
            return ObsPool.exact(np.concatenate([p.arrays["obs_pool"] for p in pools]))
        if all(c == codecs[0] for c in codecs):
            if codecs[0]["store"] == "raw":
                joined = np.concatenate([p.arrays["obs_bytes"] for p in pools])
                return ObsPool(pools[0].dim, codecs[0], {"obs_bytes": joined})
            sizes = np.cumsum([0] + [len(p.arrays["obs_blob"]) for p in pools[:-1]])
            off = np.concatenate([pools[0].arrays["obs_offsets"][:1]]
                                 + [p.arrays["obs_offsets"][1:] + s for p, s in zip(pools, sizes)])
            return ObsPool(pools[0].dim, codecs[0], {"obs_blob": np.concatenate([p.arrays["obs_blob"] for p in pools]),
                                                     "obs_offsets": off})
        first = next(c for c in codecs if c is not None)
        return ObsPool.encode(np.concatenate([p.decode() for p in pools]), first["image"], first["store"] == "zlib")

    def stored(self) -> dict[str, np.ndarray]:
        """What a file stores of the pool: its arrays, and the codec as JSON (none for exact float32)."""
        if self.codec is None:
            return dict(self.arrays)
        return {**self.arrays, "obs_codec": np.asarray(json.dumps(dict(self.codec, dim=self.dim), sort_keys=True))}


def _image_of(meta: dict[str, Any], dim: int) -> tuple | None:
    """The (2, H, W) image that ``meta["obs_image"]`` declares, when the observations hold it; else None."""
    image = meta.get("obs_image") if isinstance(meta, dict) else None
    try:
        image = tuple(int(x) for x in image) if image else ()
    except (TypeError, ValueError):
        return None
    return image if len(image) == 3 and image[0] == 2 and min(image) > 0 and 2 * image[1] * image[2] <= dim else None


def _canonical(pool: ObsPool, ids: np.ndarray, dedupe: bool = True) -> tuple[ObsPool, np.ndarray]:
    """(pool, ids) with the pool's rows distinct (in their stored bytes, when ``dedupe``; else the caller
    knows they are), only those used, numbered in the order they first appear in ``ids`` read row by row:
    the ids :meth:`HistoryBatch.observation_ids` gave on the padded array. Ids -1 are the all-zero
    observation."""
    shape = ids.shape
    flat = ids.reshape(-1).astype(np.int64)
    if flat.size and flat.min() < 0:
        pool = ObsPool.concat([pool, pool.zeros(1)])
        flat = np.where(flat < 0, len(pool) - 1, flat)
        dedupe = True
    if flat.size == 0:
        return pool.take(np.zeros(0, np.int64)), np.zeros(shape, np.int32)
    if not dedupe:  # already numbered by first appearance, every row used (a saved or re-labelled batch)?
        seen_max = np.maximum.accumulate(flat)
        if flat[0] == 0 and seen_max[-1] == len(pool) - 1 and np.all(flat[1:] <= seen_max[:-1] + 1):
            return pool, flat.astype(np.int32).reshape(shape)
    used, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(used), np.int64)
    rank[order] = np.arange(len(used))
    cand = pool.take(used[order])  # used rows in order of first appearance
    label = rank[inverse.reshape(-1)]
    if dedupe:
        seen: dict[bytes, int] = {}
        merged = np.fromiter((seen.setdefault(key, len(seen)) for key in cand.keys()), np.int64, len(cand))
        if len(seen) < len(cand):
            keep = np.unique(merged, return_index=True)[1]
            cand, label = cand.take(keep), merged[label]
    return cand, label.astype(np.int32).reshape(shape)


class HistoryBatch:
    """M histories, padded (module docstring); observations as a pool of distinct ones plus ids."""

    def __init__(self, actions: np.ndarray, observations: np.ndarray | None = None, rewards: np.ndarray | None = None,
                 lengths: np.ndarray | None = None, prefix: np.ndarray | None = None,
                 tree_steps: np.ndarray | None = None, success: np.ndarray | None = None,
                 executed: np.ndarray | None = None, goal: np.ndarray | None = None,
                 episode: np.ndarray | None = None, meta: dict[str, Any] | None = None, *,
                 obs_pool: np.ndarray | ObsPool | None = None, obs_ids: np.ndarray | None = None,
                 _canonical_pool: bool = False) -> None:
        given = dict(actions=actions, rewards=rewards, lengths=lengths, prefix=prefix, tree_steps=tree_steps,
                     success=success, executed=executed, goal=goal, episode=episode)
        missing = [k for k in _REQUIRED if given[k] is None]
        if missing:
            raise TypeError(f"HistoryBatch needs {', '.join(missing)}")
        if (observations is None) == (obs_pool is None or obs_ids is None) or (obs_pool is None) != (obs_ids is None):
            raise TypeError("HistoryBatch needs either observations (padded) or obs_pool and obs_ids")
        for k, v in given.items():
            setattr(self, k, v)
        self.meta = {} if meta is None else meta
        self._padded = observations
        self.pool, self.obs_ids = obs_pool, obs_ids
        self._post_init(_canonical_pool)

    def _post_init(self, canonical_pool: bool) -> None:
        """The one validation of the arrays: dtypes, shapes that agree, lengths within the padding."""
        padded = self._padded is not None
        checks = _DTYPES if padded else _STORED_DTYPES
        for name, dtype in checks.items():
            if name == "obs_pool" and isinstance(self.pool, ObsPool):
                continue  # a stored form (select, concat, a file): checked where it was made
            value = self._padded if name == "observations" else self.pool if name == "obs_pool" else getattr(self, name)
            if not isinstance(value, np.ndarray):
                value = np.asarray(value)
            if value.dtype.kind in "USO" or (name == "obs_ids" and value.dtype.kind not in "iu"):
                kind = np.dtype(dtype).kind  # np.asarray(["False"], bool) is True: strings are never converted
                raise UserError(f"history array {name} must hold {_WANT[kind][1]}, got "
                                f"{_KIND_WORDS.get(value.dtype.kind, str(value.dtype))} ({value.dtype})")
            value = np.asarray(value, dtype=np.int64 if name == "obs_ids" else dtype)
            if name == "observations":
                self._padded = value
            elif name == "obs_pool":
                self.pool = value
            else:
                setattr(self, name, value)
        if padded:
            O, self._padded = self._padded, None
            if O.ndim != 3:
                raise UserError("history arrays disagree in shape: " + ", ".join(
                    f"{k} {(O if k == 'observations' else getattr(self, k)).shape}" for k in ARRAYS))
            self.pool = O.reshape(-1, O.shape[2])
            self.obs_ids = np.arange(O.shape[0] * O.shape[1], dtype=np.int64).reshape(O.shape[:2])
            canonical_pool = False
        m = len(self.lengths)
        A, P, I = self.actions, self.pool, self.obs_ids
        pool_ok = isinstance(P, ObsPool) or P.ndim == 2
        shapes_ok = (A.ndim == 3 and pool_ok and I.ndim == 2 and self.rewards.ndim == 2 and self.goal.ndim == 2
                     and len(A) == len(I) == len(self.rewards) == len(self.goal) == m
                     and I.shape[1] == A.shape[1] + 1 and self.rewards.shape[1] == A.shape[1]
                     and all(getattr(self, k).shape == (m,) for k in
                             ("lengths", "prefix", "tree_steps", "success", "executed", "episode")))
        if not shapes_ok:
            def shape(k: str) -> tuple:
                if k != "obs_pool":
                    return getattr(self, k).shape
                return (len(P), P.dim) if isinstance(P, ObsPool) else P.shape

            raise UserError("history arrays disagree in shape: " + ", ".join(f"{k} {shape(k)}" for k in STORED))
        if I.size and (I.min() < -1 or I.max() >= len(P)):
            raise UserError(f"history obs_ids must lie in 0 .. {len(P) - 1} (the obs_pool's rows) or be -1 "
                            f"(padding), got values from {I.min()} to {I.max()}")
        P = P if isinstance(P, ObsPool) else ObsPool.exact(P)
        self.pool, self.obs_ids = _canonical(P, I, dedupe=not canonical_pool)
        image = _image_of(self.meta, self.pool.dim) if self.pool.codec is None else None
        if image is not None:  # image observations (the collection recorded obs_image): the compact form
            self._compact(image, None)
        if m and not (np.all(self.lengths >= 0) and np.all(self.lengths <= A.shape[1])
                      and np.all(self.prefix >= 0) and np.all(self.tree_steps >= 0)
                      and np.all(self.prefix + self.tree_steps <= self.lengths)):
            raise UserError("history lengths must satisfy 0 <= prefix + tree_steps <= lengths <= padded length")

    def __len__(self) -> int:
        return len(self.lengths)

    def __repr__(self) -> str:
        return (f"HistoryBatch({len(self)} histories, {len(self.pool)} distinct observations of "
                f"{self.obs_dim}, max length {self.actions.shape[1]}, meta={self.meta!r})")

    # ---- observations --------------------------------------------------------------------------
    @property
    def observations(self) -> np.ndarray:
        """The padded observations (M, L_max+1, odim) float32, built on demand (a new array each time: read
        what you need through :meth:`gather` / :meth:`history` / :meth:`gather_distinct` instead)."""
        return self.pool.decode(self.obs_ids)

    @property
    def obs_pool(self) -> np.ndarray:
        """The distinct observations (U, odim) float32, decoded (a new array each time for compact images:
        :attr:`pool` is the stored form)."""
        return self.pool.decode()

    def compact(self, image: tuple | list | None = None, compress: bool | None = None) -> "HistoryBatch":
        """The same histories with image observations in the compact form (:class:`ObsPool`): ``image``
        (default ``meta["obs_image"]``) = (2, H, W); ``compress`` zlib per image (default
        :data:`COMPRESS_IMAGES`). A batch without such images is returned as it is."""
        image = _image_of({"obs_image": image} if image is not None else self.meta, self.obs_dim)
        want = COMPRESS_IMAGES if compress is None else bool(compress)
        if image is None or (self.pool.codec is not None and self.pool.codec["image"] == list(image)
                             and (self.pool.codec["store"] == "zlib") == want):
            return self
        out = self.with_meta(dict(self.meta))
        out._compact(image, want)
        return out

    def _compact(self, image: tuple, compress: bool | None) -> None:
        same = self.pool.codec is not None and self.pool.codec["image"] == list(image)
        pool = ObsPool.encode(self.pool, image, compress, self.pool.codec["fields"] if same else None)
        # rows that differ only below the depth unit become one (ids stay those of the decoded observations)
        self.pool, self.obs_ids = _canonical(pool, self.obs_ids, dedupe=True)

    @property
    def nbytes(self) -> int:
        """Bytes the batch's arrays hold in memory (the compact form)."""
        return int(sum(getattr(self, k).nbytes for k in STORED if k != "obs_pool")) + self.pool.nbytes

    @property
    def float_pool_nbytes(self) -> int:
        """Bytes the same batch took with its pool as float32 rows (format /2, before the compact images)."""
        return self.nbytes - self.pool.nbytes + len(self.pool) * self.obs_dim * 4

    @property
    def padded_nbytes(self) -> int:
        """Bytes the same batch took with padded float32 observations (the format before the pool)."""
        return self.nbytes - self.pool.nbytes - self.obs_ids.nbytes + self.obs_ids.size * self.obs_dim * 4

    def memory(self) -> str:
        """The in-memory size for a summary line: compact (per executed episode and for 1000 of them at
        that rate), with a float32 pool, the padded form's, the distinct observations and their form."""
        from selflearn.core.limits import format_bytes

        def sizes(n: int) -> str:
            e = self.n_episodes
            return format_bytes(n) + (f" ({format_bytes(n / e)} per episode, {format_bytes(n / e * 1000)} per 1000)"
                                      if e else "")

        form = self.pool.describe()
        head = sizes(self.nbytes) + " in memory"
        if self.pool.codec is None:
            return (f"{head} (padded observations: {format_bytes(self.padded_nbytes)}; "
                    f"{len(self.pool)} distinct of {self.obs_ids.size} observation positions)")
        return (f"{head} ({form}; with float32 observations: {sizes(self.float_pool_nbytes)}; padded: "
                f"{format_bytes(self.padded_nbytes)}; {len(self.pool)} distinct of {self.obs_ids.size} "
                f"observation positions)")

    def _arrays(self) -> dict[str, Any]:
        """The stored arrays, the pool in its stored form (``obs_pool`` an :class:`ObsPool`)."""
        return {k: self.pool if k == "obs_pool" else getattr(self, k) for k in STORED}

    def with_meta(self, meta: dict[str, Any]) -> "HistoryBatch":
        """The same arrays (shared, not copied) with another ``meta``."""
        return HistoryBatch(**self._arrays(), meta=meta, _canonical_pool=True)

    # ---- sizes -----------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    @property
    def obs_dim(self) -> int:
        return self.pool.dim

    @property
    def goal_dim(self) -> int:
        return self.goal.shape[1]

    @property
    def max_length(self) -> int:
        """The longest history (number of actions)."""
        return int(self.lengths.max()) if len(self) else 0

    @property
    def n_episodes(self) -> int:
        """Executed episodes in the batch."""
        return int(self.executed.sum())

    def summary(self) -> dict[str, Any]:
        sim = ~self.executed
        return dict(episodes=self.n_episodes, executed_successes=int((self.success & self.executed).sum()),
                    simulated_histories=int(sim.sum()), simulated_successes=int((self.success & sim).sum()),
                    max_steps=self.max_length)

    # ---- nodes -----------------------------------------------------------------------------------
    @property
    def goal_step(self) -> np.ndarray:
        """Step at which each history entered the goal (= its length), -1 for failures."""
        return np.where(self.success, self.lengths, -1)

    def remaining_steps(self, j: np.ndarray | int, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Steps from the node after j actions to the goal, per history (-1 on failure histories)."""
        return np.where(self.success[rows], self.lengths[rows] - np.asarray(j), -1)

    @property
    def first_node(self) -> np.ndarray:
        """The first depth a search tree can value: 1 for executed episodes, prefix + 1 below a tree root."""
        return np.where(self.executed, 1, self.prefix.astype(np.int64) + 1)

    def nodes(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every node a tree can value, as (row, depth) arrays, over ``rows`` (default all)."""
        ids = np.arange(len(self)) if rows is None else np.asarray(rows, dtype=np.int64)
        first, last = self.first_node[ids], self.lengths[ids].astype(np.int64)
        count = np.maximum(last - first + 1, 0)
        node_row = np.repeat(ids, count)
        starts = np.repeat(np.cumsum(count) - count, count)
        node_t = np.repeat(first, count) + (np.arange(count.sum()) - starts)
        return node_row.astype(np.int64), node_t.astype(np.int64)

    def history(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions (L, adim), observations (L+1, odim), rewards (L,)) of history i, unpadded."""
        n = int(self.lengths[i])
        return self.actions[i, :n], self.pool.decode(self.obs_ids[i, : n + 1]), self.rewards[i, :n]

    def gather(self, rows: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Goals (B, g) and positions 0..steps of actions and observations (B, steps + 1, .) of ``rows``:
        position 0 is (0, o_0), position p is (a_p, o_p) (the network's tokens). Past a history's length
        the arrays hold the zero padding, which a causal encoding read at or before the length never sees.
        """
        rows = np.asarray(rows, dtype=np.int64)
        return self.goal[rows], self._action_tokens(rows, steps), self.pool.decode(self.obs_ids[rows, : steps + 1])

    def _action_tokens(self, rows: np.ndarray, steps: int) -> np.ndarray:
        """Actions at positions 0..steps (B, steps + 1, a): position 0 is the zero action of o_0's token."""
        act = np.zeros((len(rows), steps + 1, self.action_dim), np.float32)
        act[:, 1:] = self.actions[rows, :steps]
        return act

    def gather_distinct(self, rows: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`gather`, with each distinct observation once: goals (B, g), actions (B, steps + 1, a),
        the distinct observations (U, o) and their index per position (B, steps + 1), so that
        ``distinct[index]`` is ``gather``'s observations. Histories of one search tree share their
        executed prefix and many nodes, and the padding is one zero observation, so a batch of image
        histories holds about a third as many distinct images as positions (an image encoder then runs
        once per distinct image)."""
        rows = np.asarray(rows, dtype=np.int64)
        distinct, index = np.unique(self.obs_ids[rows, : steps + 1], return_inverse=True)
        return (self.goal[rows], self._action_tokens(rows, steps), self.pool.decode(distinct),
                index.reshape(len(rows), steps + 1))

    def observation_ids(self) -> np.ndarray:
        """(m, L + 1) int64 ids of the observations: equal ids for equal observations (byte for byte),
        numbered by first appearance (``obs_ids``, widened)."""
        return self.obs_ids.astype(np.int64)

    # ---- subsets ---------------------------------------------------------------------------------
    def select(self, rows: np.ndarray) -> "HistoryBatch":
        """The histories ``rows`` (indices or a boolean mask), same meta, padding cut to the longest."""
        rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, dtype=np.int64)
        L = int(self.lengths[rows].max()) if len(rows) else 0
        arrays = {k: getattr(self, k)[rows] for k in STORED if k != "obs_pool"}
        arrays["actions"], arrays["rewards"] = arrays["actions"][:, :L], arrays["rewards"][:, :L]
        arrays["obs_ids"] = arrays["obs_ids"][:, : L + 1]
        return HistoryBatch(**arrays, obs_pool=self.pool, meta=dict(self.meta), _canonical_pool=True)

    def episode_ids(self) -> np.ndarray:
        """Ids of the executed episodes, in the order they are stored."""
        return self.episode[self.executed]

    def episode_split(self, heldout_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows of (train, held-out) by whole planning episodes (no leak between a tree and its episode)."""
        eps = self.episode_ids()
        E = len(eps)
        n_held = int(round(heldout_fraction * E)) if E > 1 else 0
        n_held = min(max(n_held, 1 if (E > 1 and heldout_fraction > 0) else 0), max(E - 1, 0))
        held_eps = eps[np.random.default_rng(seed).permutation(E)[:n_held]]
        held = np.isin(self.episode, held_eps)
        return np.flatnonzero(~held), np.flatnonzero(held)

    def subset_episodes(self, n: int) -> "HistoryBatch":
        """The histories of the first ``n`` executed episodes (the data-size study)."""
        if not 1 <= n <= self.n_episodes:
            raise UserError(f"the histories hold {self.n_episodes} episodes, cannot take {n}; "
                            "collect more or ask for fewer")
        out = self.select(np.isin(self.episode, self.episode_ids()[:n]))
        out.meta.update(episodes=n, subset_of=self.meta.get("episodes", self.n_episodes))
        return out

    # ---- building --------------------------------------------------------------------------------
    @classmethod
    def empty(cls, action_dim: int, obs_dim: int, goal_dim: int, meta: dict[str, Any] | None = None) -> "HistoryBatch":
        z = np.zeros(0)
        return cls(np.zeros((0, 0, action_dim)), np.zeros((0, 1, obs_dim)), np.zeros((0, 0)), z, z, z, z, z,
                   np.zeros((0, goal_dim)), z, dict(meta or {}))

    @classmethod
    def concat(cls, batches: list["HistoryBatch"], meta: dict[str, Any] | None = None) -> "HistoryBatch":
        """One batch of all rows, padded to the longest; ``meta`` (default: the first batch's)."""
        if not batches:
            raise ValueError("concat needs at least one batch")
        meta = dict(batches[0].meta if meta is None else meta)
        image = _image_of(meta, batches[0].obs_dim)
        if image is not None:  # image observations: each part compact before the join (a smaller peak)
            batches = [b.compact(image) if b.pool.codec is None else b for b in batches]
        L = max(b.actions.shape[1] for b in batches)

        def pad(x: np.ndarray, width: int) -> np.ndarray:
            if x.shape[1] == width:
                return x
            out = np.zeros((x.shape[0], width) + x.shape[2:], x.dtype)
            out[:, : x.shape[1]] = x
            return out

        widths = {"actions": L, "rewards": L}
        arrays = {k: np.concatenate([pad(getattr(b, k), widths[k]) if k in widths else getattr(b, k) for b in batches])
                  for k in STORED if k not in ("obs_pool", "obs_ids")}
        offsets = np.cumsum([0] + [len(b.pool) for b in batches])
        ids = np.full((len(arrays["lengths"]), L + 1), -1, np.int64)  # -1: the zero padding
        row = 0
        for b, off in zip(batches, offsets):
            ids[row : row + len(b), : b.obs_ids.shape[1]] = b.obs_ids + off
            row += len(b)
        pool = ObsPool.concat([b.pool for b in batches])
        return cls(**arrays, obs_pool=pool, obs_ids=ids, meta=meta)

    def with_episode(self, episode: int) -> "HistoryBatch":
        """The same rows labelled with episode id ``episode``."""
        arrays = dict(self._arrays(), episode=np.full(len(self), episode, np.int64))
        return HistoryBatch(**arrays, meta=dict(self.meta), _canonical_pool=True)

    # ---- files -----------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write one compressed ``.npz`` (atomically); ``meta`` is stored as JSON with the format tag. The same
        histories give the same file byte for byte (``core.fileio.write_npz``: no timestamps in it)."""
        path = Path(path)
        meta = dict(self.meta, format=FORMAT, summary=self.summary())
        arrays = {k: v for k, v in self._arrays().items() if k != "obs_pool"}
        write_npz(path, {"meta": np.asarray(json.dumps(meta, default=str)), **arrays, **self.pool.stored()})
        return path

    @classmethod
    def load(cls, path: str | Path) -> "HistoryBatch":
        """Read a file written by :meth:`save`; anything else is one UserError (no unpickling)."""
        path = Path(path)
        fix = "collect one with 'selflearn pgp collect'"
        if not path.is_file():
            from selflearn.core.fileio import not_there

            raise UserError(f"history file {str(path)!r} {not_there(path)}; {fix}")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                got = meta.get("format") if isinstance(meta, dict) else None
                if got != FORMAT and got not in OLD_FORMATS:  # before the arrays: another format is named as such
                    raise UserError(f"{str(path)!r} has history format {got!r}, expected {FORMAT!r}; {fix}")
                codec = None
                if got == FORMAT and "obs_codec" in z.files:  # compact images: how they are stored
                    text = str(z["obs_codec"])
                    try:
                        dim = _codec_dim(text)
                        codec = ObsPool.codec_from_json(text, dim)
                    except UserError as exc:
                        raise UserError(f"{str(path)!r} is not a consistent history file ({exc}); {fix}") from None
                if got in (FORMAT, FORMAT_POOL):  # a pool (of a /3 file perhaps compact: obs_codec) + ids
                    keys = _POOL_KEYS[codec["store"] if codec else None]
                    dtypes = {**{k: v for k, v in _STORED_DTYPES.items() if k != "obs_pool"},
                              **{k: _POOL_DTYPES[k] for k in keys}}
                else:
                    dtypes = _DTYPES  # /1: padded observations, converted here
                arrays = {k: z[k] for k in dtypes}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, UserError):
                raise
            raise UserError(f"{str(path)!r} is not a selflearn history file ({type(exc).__name__}); {fix}") from None
        meta.pop("format"), meta.pop("summary", None)
        _check_stored_arrays(path, arrays, fix, dtypes)
        try:
            if codec is not None:
                stored = {k: arrays.pop(k) for k in _POOL_KEYS[codec["store"]]}
                arrays["obs_pool"] = ObsPool.from_stored(dim, codec, stored)
            # a file of /2 or /3 holds a canonical pool (its rows distinct, as saved): not hashed again
            return cls(**arrays, meta=meta, _canonical_pool=got in (FORMAT, FORMAT_POOL))
        except UserError as exc:
            raise UserError(f"{str(path)!r} is not a consistent history file ({exc}); {fix}") from None


_KIND_WORDS = {"b": "booleans", "i": "integers", "u": "integers", "f": "floats", "c": "complex numbers",
               "U": "strings", "S": "strings", "O": "objects", "V": "records", "M": "dates", "m": "time spans"}
_WANT = {"b": ("b", "booleans"), "i": ("iu", "integers"), "u": ("iu", "integers"), "f": ("f", "floats")}


def _codec_dim(text: str) -> int:
    """The observation width a file's ``obs_codec`` records (``dim``); a codec without one is refused."""
    try:
        dim = json.loads(text)["dim"]
        if isinstance(dim, int) and not isinstance(dim, bool) and dim > 0:
            return dim
    except (ValueError, KeyError, TypeError):
        pass
    raise UserError(f"history obs_codec {text[:200]!r} is not a known observation codec (no width)")


def _check_stored_arrays(path: Path, arrays: dict[str, np.ndarray], fix: str,
                         dtypes: dict[str, Any] = _STORED_DTYPES) -> None:
    """Refuse what :meth:`HistoryBatch.__init__` would convert into a wrong batch: a stored array of
    another kind (booleans saved as strings turn into all True, floats into truncated counts), integers
    outside their type, non-finite floats (padding is zeros, so every entry must be finite) and negative
    episode ids. Only reductions over the arrays (no copies), so files of millions of rows load fast."""
    def bad(what: str) -> UserError:
        return UserError(f"corrupt history file {str(path)!r}: {what}; {fix}")

    for name, target in dtypes.items():
        a = arrays[name]
        want_kinds, want_words = _WANT[np.dtype(target).kind]
        if a.dtype.kind not in want_kinds:
            raise bad(f"{name} must hold {want_words}, got {_KIND_WORDS.get(a.dtype.kind, str(a.dtype))}")
        if a.size == 0:
            continue
        if a.dtype.kind in "iu":
            lo, hi = a.min(), a.max()
            info = np.iinfo(target)
            if lo < info.min or hi > info.max:
                raise bad(f"{name} must hold {np.dtype(target).name} values ({info.min} .. {info.max}), "
                          f"got values from {lo} to {hi}")
            if name == "episode" and lo < 0:
                raise bad(f"episode ids must be >= 0 (the episode seeds), got {lo}")
        elif a.dtype.kind == "f":
            with np.errstate(over="ignore", invalid="ignore"):
                lo, hi = target(a.min()), target(a.max())   # NaN propagates; float32 overflow -> inf
                finite = bool(np.isfinite(lo) and np.isfinite(hi))
                n = 0 if finite else int(np.count_nonzero(~np.isfinite(a.astype(target))))
            if not finite:
                raise bad(f"{name} must hold finite {np.dtype(target).name} values, got {n} NaN or infinite "
                          f"value{'s' if n != 1 else ''}")


def pack(prefix_actions: np.ndarray, prefix_obs: np.ndarray, prefix_rewards: np.ndarray,
         continuations: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]],
         goal: np.ndarray, episode: int = 0) -> HistoryBatch:
    """Simulated histories that share one executed prefix: each continuation is (actions (k, adim),
    observations (k, odim), rewards (k,), tree_steps, success), appended after the prefix
    (``prefix_obs`` has one more row than ``prefix_actions``)."""
    t, adim = prefix_actions.shape
    odim = prefix_obs.shape[1]
    M = len(continuations)
    lens = np.array([t + len(c[0]) for c in continuations], dtype=np.int32)
    L = int(lens.max()) if M else t
    A = np.zeros((M, L, adim), np.float32)
    R = np.zeros((M, L), np.float32)
    A[:, :t], R[:, :t] = prefix_actions, prefix_rewards
    # observations straight into the compact form: the prefix once, each continuation's rows, -1 padding
    pool = np.zeros((t + 1 + int(lens.sum()) - M * t, odim), np.float32)
    pool[: t + 1] = prefix_obs
    ids = np.full((M, L + 1), -1, np.int64)
    ids[:, : t + 1] = np.arange(t + 1)
    at = t + 1
    for i, (a, o, r, _, _) in enumerate(continuations):
        k = len(a)
        A[i, t : t + k], R[i, t : t + k] = a, r
        pool[at : at + k] = o
        ids[i, t + 1 : t + 1 + k] = np.arange(at, at + k)
        at += k
    return HistoryBatch(A, None, R, lens, np.full(M, t), np.array([c[3] for c in continuations], dtype=np.int32),
                        np.array([c[4] for c in continuations], dtype=bool), np.zeros(M, bool),
                        np.tile(np.asarray(goal, np.float32), (M, 1)), np.full(M, episode), obs_pool=pool, obs_ids=ids)


def executed_episode(actions: np.ndarray, observations: np.ndarray, rewards: np.ndarray, success: bool,
                     goal: np.ndarray, episode: int) -> HistoryBatch:
    """An executed episode as a one-row batch (``observations`` has one more row than ``actions``)."""
    T = len(actions)
    return HistoryBatch(np.asarray(actions)[None], np.asarray(observations)[None], np.asarray(rewards)[None], [T], [T],
                        [0], [bool(success)], [True], np.asarray(goal, np.float32)[None], [episode])


__all__ = ["ARRAYS", "COMPRESS_IMAGES", "DEPTH_UNIT", "FORMAT", "FORMAT_POOL", "OLD_FORMATS", "STORED", "HistoryBatch",
           "ObsPool", "executed_episode", "pack"]
