"""The learning data of PGP (SPEC B.3): every simulated history of unguided POMCPOW search trees, with
its outcome, plus the executed episodes, in a compact numpy form saved as one ``.npz`` file.

A history is ``h = (goal; o_0, a_1, o_1, ..., a_T, o_T)``; its *position* p = 0 is ``(a = 0, o_0)`` and
position p >= 1 is ``(a_p, o_p)``. Simulated histories start with the executed prefix
of their episode (the steps before the tree's root), which is stored once, in the executed episode, and
referenced; only each simulated history's own suffix (tree path + rollout) is stored. Arrays:

    rows:       act (R, act_dim), obs (R, obs_dim)          float32, one row per stored step
    episodes:   ep_start (E,), ep_len (E,), ep_goal (E, goal_dim), ep_success (E,), ep_seed (E,)
                (executed episode e is rows ep_start[e] : ep_start[e] + ep_len[e] + 1; its first row is
                (0, o_0), so ep_len counts actions)
    simulated:  sim_episode (H,), sim_prefix (H,), sim_start (H,), sim_len (H,), sim_success (H,)
                (history h = positions 0..sim_prefix[h] of its episode + rows sim_start[h] : +sim_len[h])

Histories are indexed in one range: ids 0..E-1 are the executed episodes, E..E+H-1 the simulated ones.
A *node* ``(history i, depth t)`` is the prefix h_t of history i; its steps to the goal are ``len_i - t``
when history i reached the goal (the goal is entered at its last step), undefined otherwise. The nodes a
search tree can value are those below the root: depths ``prefix+1 .. len`` (depth 1 .. len for executed
episodes). ``meta`` holds the domain, planner settings, seeds and counts (JSON in the file).

Loading never unpickles (``allow_pickle=False``); a file that is not such a dataset is one ``UserError``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.errors import UserError

FORMAT = "selflearn.pgp.dataset/1"
_ARRAYS = ("act", "obs", "ep_start", "ep_len", "ep_goal", "ep_success", "ep_seed",
           "sim_episode", "sim_prefix", "sim_start", "sim_len", "sim_success")


@dataclass
class HistoryDataset:
    act: np.ndarray
    obs: np.ndarray
    ep_start: np.ndarray
    ep_len: np.ndarray
    ep_goal: np.ndarray
    ep_success: np.ndarray
    ep_seed: np.ndarray
    sim_episode: np.ndarray
    sim_prefix: np.ndarray
    sim_start: np.ndarray
    sim_len: np.ndarray
    sim_success: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        E = len(self.ep_len)
        # unified history table: executed episodes first, then simulated histories
        self.h_episode = np.concatenate([np.arange(E), self.sim_episode]).astype(np.int64)
        self.h_prefix = np.concatenate([self.ep_len, self.sim_prefix]).astype(np.int64)  # steps taken from the episode
        self.h_suffix_start = np.concatenate([np.zeros(E, np.int64), self.sim_start]).astype(np.int64)
        self.h_len = np.concatenate([self.ep_len, self.sim_prefix + self.sim_len]).astype(np.int64)
        self.h_success = np.concatenate([self.ep_success, self.sim_success]).astype(bool)
        self.h_executed = np.concatenate([np.ones(E, bool), np.zeros(len(self.sim_len), bool)])
        # the first node a tree can value: executed episodes from depth 1, simulated ones below their root
        self.h_first_node = np.concatenate([np.ones(E, np.int64), self.sim_prefix + 1]).astype(np.int64)

    # ---- sizes -----------------------------------------------------------------------------------
    @property
    def n_episodes(self) -> int:
        return len(self.ep_len)

    @property
    def n_histories(self) -> int:
        return len(self.h_len)

    @property
    def obs_dim(self) -> int:
        return self.obs.shape[1]

    @property
    def act_dim(self) -> int:
        return self.act.shape[1]

    @property
    def goal_dim(self) -> int:
        return self.ep_goal.shape[1]

    @property
    def max_steps(self) -> int:
        return int(self.h_len.max()) if len(self.h_len) else 0

    def summary(self) -> dict[str, Any]:
        return dict(episodes=self.n_episodes, executed_successes=int(self.ep_success.sum()),
                    simulated_histories=int(len(self.sim_len)), simulated_successes=int(self.sim_success.sum()),
                    stored_steps=int(len(self.act)), max_steps=self.max_steps)

    # ---- access ----------------------------------------------------------------------------------
    def goal(self, hist: np.ndarray) -> np.ndarray:
        return self.ep_goal[self.h_episode[hist]]

    def gather(self, hist: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Goals (B, g) and positions 0..steps of actions and observations (B, steps + 1, .) of ``hist``.

        Position 0 is (0, o_0). Positions past a history's length are zero (they never influence a causal encoding read at or
        before the history's length).
        """
        hist = np.asarray(hist, dtype=np.int64)
        p = np.arange(steps + 1, dtype=np.int64)[None, :]
        prefix = self.h_prefix[hist][:, None]
        rows = np.where(p <= prefix, self.ep_start[self.h_episode[hist]][:, None] + p,
                        self.h_suffix_start[hist][:, None] + p - prefix - 1)
        valid = p <= self.h_len[hist][:, None]
        rows = np.where(valid, rows, 0)
        act = np.where(valid[..., None], self.act[rows], 0.0).astype(np.float32)
        obs = np.where(valid[..., None], self.obs[rows], 0.0).astype(np.float32)
        return self.goal(hist).astype(np.float32), act, obs

    def history(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(goal, actions (T+1, a), observations (T+1, o)) of one history, position 0 = (0, o_0)."""
        g, a, o = self.gather(np.array([i]), int(self.h_len[i]))
        return g[0], a[0], o[0]

    def nodes(self, hist_ids: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Every node a tree can value, as (history id, depth) arrays, over ``hist_ids`` (default all)."""
        ids = np.arange(self.n_histories) if hist_ids is None else np.asarray(hist_ids, dtype=np.int64)
        first, last = self.h_first_node[ids], self.h_len[ids]
        count = np.maximum(last - first + 1, 0)
        node_hist = np.repeat(ids, count)
        starts = np.repeat(np.cumsum(count) - count, count)
        node_t = np.repeat(first, count) + (np.arange(count.sum()) - starts)
        return node_hist.astype(np.int64), node_t.astype(np.int64)

    def episode_split(self, heldout_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """History ids of (train, held-out) by whole planning episodes (no leak between a tree and its episode)."""
        E = self.n_episodes
        rng = np.random.default_rng(seed)
        n_held = int(round(heldout_fraction * E)) if E > 1 else 0
        n_held = min(max(n_held, 1 if (E > 1 and heldout_fraction > 0) else 0), E - 1)
        held_eps = rng.permutation(E)[:n_held]
        held = np.isin(self.h_episode, held_eps)
        return np.flatnonzero(~held), np.flatnonzero(held)

    def subset_episodes(self, n: int) -> "HistoryDataset":
        """The dataset of the first ``n`` planning episodes (the data-size study)."""
        if n > self.n_episodes:
            raise UserError(f"dataset has {self.n_episodes} episodes, cannot take {n}; collect more or ask for fewer")
        keep = self.sim_episode < n
        parts_a, parts_o, ep_start, sim_start = [], [], [], []
        pos = 0
        for e in range(n):
            s, L = int(self.ep_start[e]), int(self.ep_len[e]) + 1
            parts_a.append(self.act[s:s + L]); parts_o.append(self.obs[s:s + L]); ep_start.append(pos); pos += L
        for h in np.flatnonzero(keep):
            s, L = int(self.sim_start[h]), int(self.sim_len[h])
            parts_a.append(self.act[s:s + L]); parts_o.append(self.obs[s:s + L]); sim_start.append(pos); pos += L
        meta = dict(self.meta, episodes=n, subset_of=self.meta.get("episodes", self.n_episodes))
        return HistoryDataset(
            act=_cat(parts_a, self.act_dim), obs=_cat(parts_o, self.obs_dim),
            ep_start=np.array(ep_start, np.int64), ep_len=self.ep_len[:n].copy(), ep_goal=self.ep_goal[:n].copy(),
            ep_success=self.ep_success[:n].copy(), ep_seed=self.ep_seed[:n].copy(),
            sim_episode=self.sim_episode[keep].copy(), sim_prefix=self.sim_prefix[keep].copy(),
            sim_start=np.array(sim_start, np.int64), sim_len=self.sim_len[keep].copy(),
            sim_success=self.sim_success[keep].copy(), meta=meta)

    # ---- files -----------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: getattr(self, k) for k in _ARRAYS}
        meta = dict(self.meta, format=FORMAT, summary=self.summary())
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, meta=np.array(json.dumps(meta, default=str)), **arrays)
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "HistoryDataset":
        path = Path(path)
        if not path.exists():
            raise UserError(f"dataset file {str(path)!r} does not exist; make one with 'selflearn pgp collect'")
        try:
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["meta"]))
                arrays = {k: f[k] for k in _ARRAYS}
        except (OSError, ValueError, KeyError, EOFError, json.JSONDecodeError) as exc:
            raise UserError(f"{str(path)!r} is not a readable selflearn PGP dataset ({type(exc).__name__}); "
                            "recollect it with 'selflearn pgp collect'") from exc
        if meta.get("format") != FORMAT:
            raise UserError(f"{str(path)!r} has format {meta.get('format')!r}, expected {FORMAT!r}")
        meta.pop("summary", None)
        return cls(**arrays, meta=meta)


def _cat(parts: list[np.ndarray], dim: int) -> np.ndarray:
    return np.concatenate(parts).astype(np.float32) if parts else np.zeros((0, dim), np.float32)


class DatasetBuilder:
    """Append executed episodes and their simulated histories, then ``build()`` a ``HistoryDataset``.

    ``add_episode(actions (T, a), observations (T+1, o), goal, success, seed, simulated)`` where
    ``observations[0]`` is o_0 and ``simulated`` is a list of ``(prefix, actions (k, a), observations
    (k, o), success)``: the number of executed steps before the tree's root and the history's own steps.
    """

    def __init__(self, act_dim: int, obs_dim: int, goal_dim: int, meta: dict[str, Any] | None = None):
        self.dims = (act_dim, obs_dim, goal_dim)
        self.meta = dict(meta or {})
        self.act: list[np.ndarray] = []
        self.obs: list[np.ndarray] = []
        self.pos = 0
        self.ep: dict[str, list] = dict(start=[], len=[], goal=[], success=[], seed=[])
        self.sim: dict[str, list] = dict(episode=[], prefix=[], start=[], len=[], success=[])

    def _rows(self, a: np.ndarray, o: np.ndarray) -> int:
        a = np.asarray(a, np.float32).reshape(-1, self.dims[0])
        o = np.asarray(o, np.float32).reshape(-1, self.dims[1])
        if len(a) != len(o):
            raise ValueError(f"{len(a)} actions but {len(o)} observations")
        start = self.pos
        self.act.append(a); self.obs.append(o); self.pos += len(a)
        return start

    def add_episode(self, actions, observations, goal, success: bool, seed: int, simulated=()) -> int:
        e = len(self.ep["len"])
        a = np.asarray(actions, np.float32).reshape(-1, self.dims[0])
        start = self._rows(np.concatenate([np.zeros((1, self.dims[0]), np.float32), a]), observations)
        self.ep["start"].append(start); self.ep["len"].append(self.pos - start - 1)
        self.ep["goal"].append(np.asarray(goal, np.float32).reshape(self.dims[2]))
        self.ep["success"].append(bool(success)); self.ep["seed"].append(int(seed))
        ep_len = self.pos - start - 1
        for prefix, a, o, ok in simulated:
            if not 0 <= prefix <= ep_len:
                raise ValueError(f"simulated history prefix {prefix} outside the episode's {ep_len} steps")
            s = self._rows(a, o)
            self.sim["episode"].append(e); self.sim["prefix"].append(int(prefix)); self.sim["start"].append(s)
            self.sim["len"].append(self.pos - s); self.sim["success"].append(bool(ok))
        return e

    def add_episode_block(self, actions, observations, goal, success: bool, seed: int, sim_prefix: np.ndarray,
                          sim_len: np.ndarray, sim_act: np.ndarray, sim_obs: np.ndarray, sim_success: np.ndarray) -> int:
        """``add_episode`` with the simulated suffixes already concatenated (rows in history order)."""
        e = self.add_episode(actions, observations, goal, success, seed)
        sim_len = np.asarray(sim_len, np.int64)
        if int(sim_len.sum()) != len(sim_act):
            raise ValueError(f"suffix lengths sum to {int(sim_len.sum())} but {len(sim_act)} rows were given")
        start = self._rows(sim_act, sim_obs)
        self.sim["episode"].extend([e] * len(sim_len)); self.sim["prefix"].extend(np.asarray(sim_prefix).tolist())
        self.sim["start"].extend((start + np.cumsum(sim_len) - sim_len).tolist()); self.sim["len"].extend(sim_len.tolist())
        self.sim["success"].extend(np.asarray(sim_success, bool).tolist())
        return e

    def build(self) -> HistoryDataset:
        a_dim, o_dim, g_dim = self.dims
        return HistoryDataset(
            act=_cat(self.act, a_dim), obs=_cat(self.obs, o_dim),
            ep_start=np.array(self.ep["start"], np.int64), ep_len=np.array(self.ep["len"], np.int64),
            ep_goal=np.array(self.ep["goal"], np.float32).reshape(-1, g_dim),
            ep_success=np.array(self.ep["success"], bool), ep_seed=np.array(self.ep["seed"], np.int64),
            sim_episode=np.array(self.sim["episode"], np.int64), sim_prefix=np.array(self.sim["prefix"], np.int64),
            sim_start=np.array(self.sim["start"], np.int64), sim_len=np.array(self.sim["len"], np.int64),
            sim_success=np.array(self.sim["success"], bool), meta=dict(self.meta, episodes=len(self.ep["len"])))


def add_collected_episode(builder: DatasetBuilder, executed: dict[str, np.ndarray], simulated: dict[str, np.ndarray],
                          keep_failures: float = 1.0, rng: np.random.Generator | None = None) -> int:
    """Append one collected episode given in the planner's ``HistoryBatch`` form (``selflearn.plan.history``:
    padded ``actions``, ``observations``, ``lengths``, ``prefix``, ``success``, ``goal``, ``episode``):
    the executed episode (one row) and its simulated histories, of which only the part after the
    executed prefix is stored. ``keep_failures`` < 1 keeps that share of the failure histories (seeded
    by ``rng``) to bound the file size of large collections; success histories are always kept.
    """
    L = int(executed["lengths"][0])
    acts, obs = executed["actions"][0, :L], executed["observations"][0, : L + 1]
    n = len(simulated["lengths"])
    if n:
        lengths, prefix, success = simulated["lengths"], simulated["prefix"], simulated["success"].astype(bool)
        keep = np.ones(n, bool)
        if keep_failures < 1.0:
            rng = rng if rng is not None else np.random.default_rng(int(executed["episode"][0]))
            keep = success | (rng.random(n) < keep_failures)
        keep &= prefix <= L  # every tree hangs below an executed prefix
        A, O = simulated["actions"][keep], simulated["observations"][keep, 1:]
        pos = np.arange(A.shape[1])[None, :]
        mask = (pos >= prefix[keep, None]) & (pos < lengths[keep, None])  # the steps after the executed prefix
        return builder.add_episode_block(acts, obs, executed["goal"][0], bool(executed["success"][0]),
                                         int(executed["episode"][0]), prefix[keep], (lengths - prefix)[keep],
                                         A[mask], O[mask], success[keep])
    return builder.add_episode(acts, obs, executed["goal"][0], bool(executed["success"][0]), int(executed["episode"][0]))


def episode_block(executed: dict[str, np.ndarray], simulated: dict[str, np.ndarray], keep_failures: float = 1.0) -> dict:
    """One collected episode in compact form (the arguments of ``DatasetBuilder.add_episode_block``)."""
    b = DatasetBuilder(executed["actions"].shape[2], executed["observations"].shape[2], executed["goal"].shape[1])
    add_collected_episode(b, executed, simulated, keep_failures)
    ds = b.build()
    L = int(ds.ep_len[0])
    rows = slice(L + 1, None)
    return dict(actions=ds.act[1:L + 1], observations=ds.obs[:L + 1], goal=ds.ep_goal[0], success=bool(ds.ep_success[0]),
                seed=int(ds.ep_seed[0]), sim_prefix=ds.sim_prefix, sim_len=ds.sim_len, sim_act=ds.act[rows],
                sim_obs=ds.obs[rows], sim_success=ds.sim_success)


def collect_episode_job(config: dict) -> dict:
    """Executor job: one unguided POMCPOW episode with every simulated history recorded, returned compact.

    ``config``: what ``selflearn.experiments.planning.collect_job`` takes (domain, seed, params, ...) plus
    ``keep_failures``. Returns ``{"metrics": ..., "block": episode_block(...)}``.
    """
    from selflearn.pgp.registry import collect_job

    keep = float(config.get("keep_failures", 1.0))
    out = collect_job({k: v for k, v in config.items() if k != "keep_failures"})
    return {"metrics": {k: v for k, v in out["metrics"].items() if k != "path"},
            "block": episode_block(out["executed"], out["simulated"], keep)}
