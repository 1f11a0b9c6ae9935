"""Histories as padded numpy arrays: the one form from the planner's recording to the learning data.

A :class:`HistoryBatch` holds M action-observation histories h = (o_0, a_1, o_1, ..., a_L, o_L) from the
*episode start*, padded with zeros to a common length L_max:

=================  ======================  ===============================================================
``actions``        (M, L_max, adim) f32    a_1 .. a_L (row j is a_{j+1}); zero padding after ``lengths``
``observations``   (M, L_max+1, odim) f32  o_0 .. o_L: a view built on demand from the two below
``obs_pool``       (U, odim) f32           the distinct observations (byte for byte), in the order they
                                           first appear in ``obs_ids`` read row by row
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
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.core.fileio import write_npz

FORMAT = "selflearn.histories/2"  # observations as obs_pool + obs_ids
OLD_FORMATS = ("selflearn.histories/1",)  # padded observations: loaded and converted
_DTYPES = {"actions": np.float32, "observations": np.float32, "rewards": np.float32, "lengths": np.int32,
           "prefix": np.int32, "tree_steps": np.int32, "success": bool, "executed": bool, "goal": np.float32,
           "episode": np.int64}
ARRAYS = tuple(_DTYPES)  # the logical arrays (``observations`` is the padded view)
_STORED_DTYPES = {**{k: v for k, v in _DTYPES.items() if k != "observations"},
                  "obs_pool": np.float32, "obs_ids": np.int32}
STORED = tuple(_STORED_DTYPES)  # what the batch holds and a file of FORMAT stores
_REQUIRED = ("actions", "rewards", "lengths", "prefix", "tree_steps", "success", "executed", "goal", "episode")


def _canonical(pool: np.ndarray, ids: np.ndarray, dedupe: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(pool, ids) with the pool's rows distinct (byte for byte, when ``dedupe``; else the caller knows they
    are), only those used, numbered in the order they first appear in ``ids`` read row by row: the ids
    :meth:`HistoryBatch.observation_ids` gave on the padded array. Ids -1 are the all-zero observation."""
    shape = ids.shape
    flat = ids.reshape(-1).astype(np.int64)
    if flat.size and flat.min() < 0:
        pool = np.concatenate([pool, np.zeros((1, pool.shape[1]), np.float32)])
        flat = np.where(flat < 0, len(pool) - 1, flat)
        dedupe = True
    if flat.size == 0:
        return np.zeros((0, pool.shape[1]), np.float32), np.zeros(shape, np.int32)
    if not dedupe:  # already numbered by first appearance, every row used (a saved or re-labelled batch)?
        seen_max = np.maximum.accumulate(flat)
        if flat[0] == 0 and seen_max[-1] == len(pool) - 1 and np.all(flat[1:] <= seen_max[:-1] + 1):
            return pool, flat.astype(np.int32).reshape(shape)
    used, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(used), np.int64)
    rank[order] = np.arange(len(used))
    cand = np.ascontiguousarray(pool[used[order]])  # used rows in order of first appearance
    label = rank[inverse.reshape(-1)]
    if dedupe:
        seen: dict[bytes, int] = {}
        merged = np.fromiter((seen.setdefault(row.tobytes(), len(seen)) for row in cand), np.int64, len(cand))
        if len(seen) < len(cand):
            keep = np.unique(merged, return_index=True)[1]
            cand, label = cand[keep], merged[label]
    return cand, label.astype(np.int32).reshape(shape)


class HistoryBatch:
    """M histories, padded (module docstring); observations as a pool of distinct ones plus ids."""

    def __init__(self, actions: np.ndarray, observations: np.ndarray | None = None, rewards: np.ndarray | None = None,
                 lengths: np.ndarray | None = None, prefix: np.ndarray | None = None,
                 tree_steps: np.ndarray | None = None, success: np.ndarray | None = None,
                 executed: np.ndarray | None = None, goal: np.ndarray | None = None,
                 episode: np.ndarray | None = None, meta: dict[str, Any] | None = None, *,
                 obs_pool: np.ndarray | None = None, obs_ids: np.ndarray | None = None,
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
        self.obs_pool, self.obs_ids = obs_pool, obs_ids
        self._post_init(_canonical_pool)

    def _post_init(self, canonical_pool: bool) -> None:
        """The one validation of the arrays: dtypes, shapes that agree, lengths within the padding."""
        padded = self._padded is not None
        checks = _DTYPES if padded else _STORED_DTYPES
        for name, dtype in checks.items():
            value = self._padded if name == "observations" else getattr(self, name)
            if not isinstance(value, np.ndarray):
                value = np.asarray(value)
            if value.dtype.kind in "USO" or (name == "obs_ids" and value.dtype.kind not in "iu"):
                kind = np.dtype(dtype).kind  # np.asarray(["False"], bool) is True: strings are never converted
                raise UserError(f"history array {name} must hold {_WANT[kind][1]}, got "
                                f"{_KIND_WORDS.get(value.dtype.kind, str(value.dtype))} ({value.dtype})")
            value = np.asarray(value, dtype=np.int64 if name == "obs_ids" else dtype)
            if name == "observations":
                self._padded = value
            else:
                setattr(self, name, value)
        if padded:
            O, self._padded = self._padded, None
            if O.ndim != 3:
                raise UserError("history arrays disagree in shape: " + ", ".join(
                    f"{k} {(O if k == 'observations' else getattr(self, k)).shape}" for k in ARRAYS))
            self.obs_pool = O.reshape(-1, O.shape[2])
            self.obs_ids = np.arange(O.shape[0] * O.shape[1], dtype=np.int64).reshape(O.shape[:2])
            canonical_pool = False
        m = len(self.lengths)
        A, P, I = self.actions, self.obs_pool, self.obs_ids
        shapes_ok = (A.ndim == 3 and P.ndim == 2 and I.ndim == 2 and self.rewards.ndim == 2 and self.goal.ndim == 2
                     and len(A) == len(I) == len(self.rewards) == len(self.goal) == m
                     and I.shape[1] == A.shape[1] + 1 and self.rewards.shape[1] == A.shape[1]
                     and all(getattr(self, k).shape == (m,) for k in
                             ("lengths", "prefix", "tree_steps", "success", "executed", "episode")))
        if not shapes_ok:
            raise UserError("history arrays disagree in shape: " + ", ".join(
                f"{k} {getattr(self, k).shape}" for k in STORED))
        if I.size and (I.min() < -1 or I.max() >= len(P)):
            raise UserError(f"history obs_ids must lie in 0 .. {len(P) - 1} (the obs_pool's rows) or be -1 "
                            f"(padding), got values from {I.min()} to {I.max()}")
        self.obs_pool, self.obs_ids = _canonical(P, I, dedupe=not canonical_pool)
        if m and not (np.all(self.lengths >= 0) and np.all(self.lengths <= A.shape[1])
                      and np.all(self.prefix >= 0) and np.all(self.tree_steps >= 0)
                      and np.all(self.prefix + self.tree_steps <= self.lengths)):
            raise UserError("history lengths must satisfy 0 <= prefix + tree_steps <= lengths <= padded length")

    def __len__(self) -> int:
        return len(self.lengths)

    def __repr__(self) -> str:
        return (f"HistoryBatch({len(self)} histories, {len(self.obs_pool)} distinct observations of "
                f"{self.obs_dim}, max length {self.actions.shape[1]}, meta={self.meta!r})")

    # ---- observations --------------------------------------------------------------------------
    @property
    def observations(self) -> np.ndarray:
        """The padded observations (M, L_max+1, odim) float32, built on demand (a new array each time: read
        what you need through :meth:`gather` / :meth:`history` / :meth:`gather_distinct` instead)."""
        return self.obs_pool[self.obs_ids]

    @property
    def nbytes(self) -> int:
        """Bytes the batch's arrays hold in memory (the compact form)."""
        return int(sum(getattr(self, k).nbytes for k in STORED))

    @property
    def padded_nbytes(self) -> int:
        """Bytes the same batch took with padded float32 observations (the format before the pool)."""
        return self.nbytes - self.obs_pool.nbytes - self.obs_ids.nbytes + self.obs_ids.size * self.obs_dim * 4

    def memory(self) -> str:
        """The in-memory size for a summary line: compact, the padded form's, the distinct observations."""
        from selflearn.core.limits import format_bytes

        return (f"{format_bytes(self.nbytes)} in memory (padded observations: {format_bytes(self.padded_nbytes)}; "
                f"{len(self.obs_pool)} distinct of {self.obs_ids.size} observation positions)")

    def _arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in STORED}

    def with_meta(self, meta: dict[str, Any]) -> "HistoryBatch":
        """The same arrays (shared, not copied) with another ``meta``."""
        return HistoryBatch(**self._arrays(), meta=meta, _canonical_pool=True)

    # ---- sizes -----------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    @property
    def obs_dim(self) -> int:
        return self.obs_pool.shape[1]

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
        return self.actions[i, :n], self.obs_pool[self.obs_ids[i, : n + 1]], self.rewards[i, :n]

    def gather(self, rows: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Goals (B, g) and positions 0..steps of actions and observations (B, steps + 1, .) of ``rows``:
        position 0 is (0, o_0), position p is (a_p, o_p) (the network's tokens). Past a history's length
        the arrays hold the zero padding, which a causal encoding read at or before the length never sees.
        """
        rows = np.asarray(rows, dtype=np.int64)
        return self.goal[rows], self._action_tokens(rows, steps), self.obs_pool[self.obs_ids[rows, : steps + 1]]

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
        return self.goal[rows], self._action_tokens(rows, steps), self.obs_pool[distinct], index.reshape(len(rows), steps + 1)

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
        return HistoryBatch(**arrays, obs_pool=self.obs_pool, meta=dict(self.meta), _canonical_pool=True)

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
        offsets = np.cumsum([0] + [len(b.obs_pool) for b in batches])
        ids = np.full((len(arrays["lengths"]), L + 1), -1, np.int64)  # -1: the zero padding
        row = 0
        for b, off in zip(batches, offsets):
            ids[row : row + len(b), : b.obs_ids.shape[1]] = b.obs_ids + off
            row += len(b)
        pool = np.concatenate([b.obs_pool for b in batches])
        return cls(**arrays, obs_pool=pool, obs_ids=ids, meta=dict(batches[0].meta if meta is None else meta))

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
        write_npz(path, {"meta": np.asarray(json.dumps(meta, default=str)), **self._arrays()})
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
                dtypes = _STORED_DTYPES if got == FORMAT else _DTYPES  # an old file: padded, converted here
                arrays = {k: z[k] for k in dtypes}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, UserError):
                raise
            raise UserError(f"{str(path)!r} is not a selflearn history file ({type(exc).__name__}); {fix}") from None
        meta.pop("format"), meta.pop("summary", None)
        _check_stored_arrays(path, arrays, fix, dtypes)
        try:
            # a file of FORMAT holds a canonical pool (its rows distinct, as saved): not hashed again
            return cls(**arrays, meta=meta, _canonical_pool=got == FORMAT)
        except UserError as exc:
            raise UserError(f"{str(path)!r} is not a consistent history file ({exc}); {fix}") from None


_KIND_WORDS = {"b": "booleans", "i": "integers", "u": "integers", "f": "floats", "c": "complex numbers",
               "U": "strings", "S": "strings", "O": "objects", "V": "records", "M": "dates", "m": "time spans"}
_WANT = {"b": ("b", "booleans"), "i": ("iu", "integers"), "f": ("f", "floats")}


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


__all__ = ["ARRAYS", "FORMAT", "STORED", "HistoryBatch", "executed_episode", "pack"]
