"""Histories as padded numpy arrays: the one form from the planner's recording to the learning data.

A :class:`HistoryBatch` holds M action-observation histories h = (o_0, a_1, o_1, ..., a_L, o_L) from the
*episode start*, padded with zeros to a common length L_max:

=================  ======================  ===============================================================
``actions``        (M, L_max, adim) f32    a_1 .. a_L (row j is a_{j+1}); zero padding after ``lengths``
``observations``   (M, L_max+1, odim) f32  o_0 .. o_L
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

The same type is what POMCPOW records (one row per simulation, ``PlanResult.simulations``), what an
episode returns (``EpisodeResult.simulated`` and ``executed_batch()``), what a collection job hands
back, what ``selflearn pgp collect`` saves as one ``.npz`` file and what training samples from.
Every check of the arrays is in ``__post_init__`` (shapes, dtypes, lengths), and every check of a file
in :meth:`HistoryBatch.load` (it never unpickles).

Learning reads *nodes*: node (i, t) is the prefix h_t of history i. When history i reached the goal
its node t is ``lengths[i] - t`` steps from it (:meth:`remaining_steps`), which the preference rules
need. The nodes a search tree can value are those below the root: depths ``prefix + 1 .. L`` of a
simulated history, ``1 .. L`` of an executed episode (:attr:`first_node`, :meth:`nodes`).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.core.fileio import write_npz

FORMAT = "selflearn.histories/1"
_DTYPES = {"actions": np.float32, "observations": np.float32, "rewards": np.float32, "lengths": np.int32,
           "prefix": np.int32, "tree_steps": np.int32, "success": bool, "executed": bool, "goal": np.float32,
           "episode": np.int64}
ARRAYS = tuple(_DTYPES)


@dataclass
class HistoryBatch:
    actions: np.ndarray
    observations: np.ndarray
    rewards: np.ndarray
    lengths: np.ndarray
    prefix: np.ndarray
    tree_steps: np.ndarray
    success: np.ndarray
    executed: np.ndarray
    goal: np.ndarray
    episode: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """The one validation of the arrays: dtypes, shapes that agree, lengths within the padding."""
        for name, dtype in _DTYPES.items():
            value = getattr(self, name)
            if not isinstance(value, np.ndarray):
                value = np.asarray(value)
            if value.dtype.kind in "USO":  # np.asarray(["False"], bool) is True: strings are never converted
                raise UserError(f"history array {name} must hold {_WANT[np.dtype(dtype).kind][1]}, got "
                                f"{_KIND_WORDS[value.dtype.kind]} ({value.dtype})")
            setattr(self, name, np.asarray(value, dtype=dtype))
        m = len(self.lengths)
        A, O = self.actions, self.observations
        shapes_ok = (A.ndim == 3 and O.ndim == 3 and self.rewards.ndim == 2 and self.goal.ndim == 2
                     and len(A) == len(O) == len(self.rewards) == len(self.goal) == m
                     and O.shape[1] == A.shape[1] + 1 and self.rewards.shape[1] == A.shape[1]
                     and all(getattr(self, k).shape == (m,) for k in
                             ("lengths", "prefix", "tree_steps", "success", "executed", "episode")))
        if not shapes_ok:
            raise UserError("history arrays disagree in shape: " + ", ".join(
                f"{k} {getattr(self, k).shape}" for k in ARRAYS))
        if m and not (np.all(self.lengths >= 0) and np.all(self.lengths <= A.shape[1])
                      and np.all(self.prefix >= 0) and np.all(self.tree_steps >= 0)
                      and np.all(self.prefix + self.tree_steps <= self.lengths)):
            raise UserError("history lengths must satisfy 0 <= prefix + tree_steps <= lengths <= padded length")

    def __len__(self) -> int:
        return len(self.lengths)

    # ---- sizes -----------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return self.actions.shape[2]

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[2]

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
        return self.actions[i, :n], self.observations[i, : n + 1], self.rewards[i, :n]

    def gather(self, rows: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Goals (B, g) and positions 0..steps of actions and observations (B, steps + 1, .) of ``rows``:
        position 0 is (0, o_0), position p is (a_p, o_p) (the network's tokens). Past a history's length
        the arrays hold the zero padding, which a causal encoding read at or before the length never sees.
        """
        rows = np.asarray(rows, dtype=np.int64)
        return self.goal[rows], self._action_tokens(rows, steps), self.observations[rows, : steps + 1]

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
        ids = self.observation_ids()[rows, : steps + 1]
        distinct, first, index = np.unique(ids, return_index=True, return_inverse=True)
        flat = self.observations.reshape(-1, self.obs_dim)
        origin = (rows[:, None] * self.observations.shape[1] + np.arange(steps + 1)).ravel()[first]
        return self.goal[rows], self._action_tokens(rows, steps), flat[origin], index.reshape(len(rows), steps + 1)

    def observation_ids(self) -> np.ndarray:
        """(m, L + 1) ids of the observations: equal ids for equal observations (byte for byte), computed
        once per batch and cached."""
        if getattr(self, "_obs_ids", None) is None:
            flat = np.ascontiguousarray(self.observations).reshape(-1, self.obs_dim)
            seen: dict[bytes, int] = {}
            ids = np.fromiter((seen.setdefault(row.tobytes(), len(seen)) for row in flat), np.int64, len(flat))
            self._obs_ids = ids.reshape(self.observations.shape[:2])
        return self._obs_ids

    # ---- subsets ---------------------------------------------------------------------------------
    def select(self, rows: np.ndarray) -> "HistoryBatch":
        """The histories ``rows`` (indices or a boolean mask), same meta, padding cut to the longest."""
        rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows, dtype=np.int64)
        L = int(self.lengths[rows].max()) if len(rows) else 0
        arrays = {k: getattr(self, k)[rows] for k in ARRAYS}
        arrays["actions"], arrays["rewards"] = arrays["actions"][:, :L], arrays["rewards"][:, :L]
        arrays["observations"] = arrays["observations"][:, : L + 1]
        return HistoryBatch(**arrays, meta=dict(self.meta))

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

        widths = {"actions": L, "observations": L + 1, "rewards": L}
        arrays = {k: np.concatenate([pad(getattr(b, k), widths[k]) if k in widths else getattr(b, k) for b in batches])
                  for k in ARRAYS}
        return cls(**arrays, meta=dict(batches[0].meta if meta is None else meta))

    def with_episode(self, episode: int) -> "HistoryBatch":
        """The same rows labelled with episode id ``episode``."""
        return replace(self, episode=np.full(len(self), episode, np.int64), meta=dict(self.meta))

    # ---- files -----------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write one compressed ``.npz`` (atomically); ``meta`` is stored as JSON with the format tag. The same
        histories give the same file byte for byte (``core.fileio.write_npz``: no timestamps in it)."""
        path = Path(path)
        meta = dict(self.meta, format=FORMAT, summary=self.summary())
        write_npz(path, {"meta": np.asarray(json.dumps(meta, default=str)), **{k: getattr(self, k) for k in ARRAYS}})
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
                if not isinstance(meta, dict) or meta.get("format") != FORMAT:  # before the arrays: an older
                    got = meta.get("format") if isinstance(meta, dict) else None  # format is named as such
                    raise UserError(f"{str(path)!r} has history format {got!r}, expected {FORMAT!r}; {fix}")
                arrays = {k: z[k] for k in ARRAYS}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, UserError):
                raise
            raise UserError(f"{str(path)!r} is not a selflearn history file ({type(exc).__name__}); {fix}") from None
        meta.pop("format"), meta.pop("summary", None)
        _check_stored_arrays(path, arrays, fix)
        try:
            return cls(**arrays, meta=meta)
        except UserError as exc:
            raise UserError(f"{str(path)!r} is not a consistent history file ({exc}); {fix}") from None


_KIND_WORDS = {"b": "booleans", "i": "integers", "u": "integers", "f": "floats", "c": "complex numbers",
               "U": "strings", "S": "strings", "O": "objects", "V": "records", "M": "dates", "m": "time spans"}
_WANT = {"b": ("b", "booleans"), "i": ("iu", "integers"), "f": ("f", "floats")}


def _check_stored_arrays(path: Path, arrays: dict[str, np.ndarray], fix: str) -> None:
    """Refuse what :meth:`HistoryBatch.__post_init__` would convert into a wrong batch: a stored array of
    another kind (booleans saved as strings turn into all True, floats into truncated counts), integers
    outside their type, non-finite floats (padding is zeros, so every entry must be finite) and negative
    episode ids. Only reductions over the arrays (no copies), so files of millions of rows load fast."""
    def bad(what: str) -> UserError:
        return UserError(f"corrupt history file {str(path)!r}: {what}; {fix}")

    for name, target in _DTYPES.items():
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
    O = np.zeros((M, L + 1, odim), np.float32)
    R = np.zeros((M, L), np.float32)
    A[:, :t], O[:, : t + 1], R[:, :t] = prefix_actions, prefix_obs, prefix_rewards
    for i, (a, o, r, _, _) in enumerate(continuations):
        k = len(a)
        A[i, t : t + k], O[i, t + 1 : t + 1 + k], R[i, t : t + k] = a, o, r
    return HistoryBatch(A, O, R, lens, np.full(M, t), np.array([c[3] for c in continuations], dtype=np.int32),
                        np.array([c[4] for c in continuations], dtype=bool), np.zeros(M, bool),
                        np.tile(np.asarray(goal, np.float32), (M, 1)), np.full(M, episode))


def executed_episode(actions: np.ndarray, observations: np.ndarray, rewards: np.ndarray, success: bool,
                     goal: np.ndarray, episode: int) -> HistoryBatch:
    """An executed episode as a one-row batch (``observations`` has one more row than ``actions``)."""
    T = len(actions)
    return HistoryBatch(np.asarray(actions)[None], np.asarray(observations)[None], np.asarray(rewards)[None], [T], [T],
                        [0], [bool(success)], [True], np.asarray(goal, np.float32)[None], [episode])


__all__ = ["ARRAYS", "FORMAT", "HistoryBatch", "executed_episode", "pack"]
