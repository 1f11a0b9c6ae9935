"""Compact numpy form of histories: every simulated history of a search, and the executed episodes.

A :class:`HistoryBatch` holds M action-observation histories h = (o_0, a_1, o_1, ..., a_L, o_L) from the
*episode start*, padded to a common length L_max:

=================  ======================  ===============================================================
``actions``        (M, L_max, adim) f32    a_1 .. a_L (row j is a_{j+1}); zero padding after ``lengths``
``observations``   (M, L_max+1, odim) f32  o_0 .. o_L
``rewards``        (M, L_max) f32          r_1 .. r_L (the reward of each action)
``lengths``        (M,) i32                L, the number of actions
``prefix``         (M,) i32                executed steps before the tree root (the planning step t)
``tree_steps``     (M,) i32                steps inside the search tree; the rest (L - prefix -
                                           tree_steps) is the rollout
``success``        (M,) bool               the history reached the goal (at its last step L)
``goal``           (M, gdim) f32           what the agent knew of its task
``episode``        (M,) i64                episode id (its seed)
=================  ======================  ===============================================================

The node after j actions of a success history is ``goal_step - j`` steps from the goal
(:meth:`HistoryBatch.remaining_steps`), which the preference rules of SPEC B.4 need. Executed episodes use
the same form with ``prefix = lengths`` and ``tree_steps = 0``. ``save``/``load`` use ``.npz`` (no pickle).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.errors import UserError


@dataclass
class HistoryBatch:
    actions: np.ndarray
    observations: np.ndarray
    rewards: np.ndarray
    lengths: np.ndarray
    prefix: np.ndarray
    tree_steps: np.ndarray
    success: np.ndarray
    goal: np.ndarray
    episode: np.ndarray

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def goal_step(self) -> np.ndarray:
        """Step at which each history entered the goal (= its length), -1 for failures."""
        return np.where(self.success, self.lengths, -1)

    def remaining_steps(self, j: np.ndarray | int) -> np.ndarray:
        """Steps from the node after j actions to the goal, per history (-1 on failure histories)."""
        return np.where(self.success, self.lengths - np.asarray(j), -1)

    def history(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions (L, adim), observations (L+1, odim), rewards (L,)) of history i, unpadded."""
        n = int(self.lengths[i])
        return self.actions[i, :n], self.observations[i, : n + 1], self.rewards[i, :n]

    def save(self, path: str | Path, **metadata: Any) -> Path:
        """Write an .npz; ``metadata`` (JSON-able values) is stored under ``meta_<key>`` as strings."""
        import json

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f.name: getattr(self, f.name) for f in fields(self)}
        arrays.update({f"meta_{k}": np.asarray(json.dumps(v)) for k, v in metadata.items()})
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> tuple["HistoryBatch", dict[str, Any]]:
        import json

        try:
            with np.load(path, allow_pickle=False) as z:
                batch = cls(**{f.name: z[f.name] for f in fields(cls)})
                meta = {k[5:]: json.loads(str(z[k])) for k in z.files if k.startswith("meta_")}
        except (OSError, KeyError, ValueError) as exc:
            raise UserError(f"{path} is not a selflearn history file ({exc}); collect one with 'selflearn pgp collect'") from None
        return batch, meta

    @classmethod
    def empty(cls, action_dim: int, obs_dim: int, goal_dim: int) -> "HistoryBatch":
        return cls(np.zeros((0, 0, action_dim), np.float32), np.zeros((0, 1, obs_dim), np.float32),
                   np.zeros((0, 0), np.float32), *(np.zeros(0, np.int32) for _ in range(3)),
                   np.zeros(0, bool), np.zeros((0, goal_dim), np.float32), np.zeros(0, np.int64))

    @classmethod
    def concat(cls, batches: list["HistoryBatch"]) -> "HistoryBatch":
        batches = [b for b in batches if len(b)]
        if not batches:
            raise ValueError("concat needs at least one non-empty batch")
        L = max(b.actions.shape[1] for b in batches)

        def pad(x: np.ndarray, width: int) -> np.ndarray:
            if x.shape[1] == width:
                return x
            out = np.zeros((x.shape[0], width) + x.shape[2:], x.dtype)
            out[:, : x.shape[1]] = x
            return out

        return cls(np.concatenate([pad(b.actions, L) for b in batches]),
                   np.concatenate([pad(b.observations, L + 1) for b in batches]),
                   np.concatenate([pad(b.rewards, L) for b in batches]),
                   *(np.concatenate([getattr(b, k) for b in batches])
                     for k in ("lengths", "prefix", "tree_steps", "success", "goal", "episode")))


def pack(prefix_actions: np.ndarray, prefix_obs: np.ndarray, prefix_rewards: np.ndarray,
         continuations: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, bool]],
         goal: np.ndarray, episode: int) -> HistoryBatch:
    """Histories that share one executed prefix: each continuation is (actions, obs, rewards, tree_steps,
    success), appended after the prefix (``prefix_obs`` has one more row than ``prefix_actions``)."""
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
    return HistoryBatch(A, O, R, lens, np.full(M, t, np.int32),
                        np.array([c[3] for c in continuations], dtype=np.int32),
                        np.array([c[4] for c in continuations], dtype=bool),
                        np.tile(np.asarray(goal, np.float32), (M, 1)), np.full(M, episode, np.int64))
