"""Preference labels between history nodes (PGP slide 11), sampled on the fly from a dataset.

A node is a history prefix h_t on a history that either reached the goal (success, with ``remaining``
= steps left to the goal) or did not (failure). The label y = P(node i preferred to node j):

1. i on a success history, j not            -> y = 1   (and j success, i not -> y = 0)
2. both success, equal remaining steps       -> y = 0.5 (equally preferred)
3. both success, i closer to the goal        -> y = 1   (fewer remaining steps preferred)
Two failure nodes are never compared (no label). SF-PGP uses rule 1 alone: it compares only a success
node with a failure node.

``PairSampler`` draws pairs over a set of histories: node i uniformly from the success nodes, node j
from the failure nodes (rule 1) or, for PGP with probability ``success_pair_prob`` (default 0.5), from
the success nodes (rules 2 and 3), then the pair's order is shuffled. Success nodes are rare in search
trees (a few success histories among many failures), so drawing j uniformly from all nodes would make
rules 2-3 almost never fire; the mixing probability is the documented choice here (the slides leave the
pair distribution open). Pairs never mix two failure nodes by construction, and every label is
computed by ``preference_labels``, which refuses such pairs.

Terminal nodes (issue 28): the last node of a history (t = its length) is where it entered the goal, failed,
or met the depth limit; the search never asks V to value such a node (POMCPOW values a new node only when
it is neither terminal nor at the depth limit). ``nonterminal=True`` (``NodePool``, ``PairSampler``) draws
only nodes t < length, and ``nonterminal_mask`` tells which pairs of a batch have no terminal node: the
pairs the learned V is trained and selected on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selflearn.core.errors import UserError
from selflearn.plan.history import HistoryBatch

RULES = ("pgp", "sf-pgp")


def preference_label(success_i: bool, remaining_i: int, success_j: bool, remaining_j: int, rule: str = "pgp") -> float | None:
    """y = P(i preferred to j) by the rules above; None when the pair is never compared."""
    y = preference_labels(np.array([success_i]), np.array([remaining_i]), np.array([success_j]), np.array([remaining_j]),
                          rule)[0]
    return None if np.isnan(y) else float(y)


def preference_labels(success_i: np.ndarray, remaining_i: np.ndarray, success_j: np.ndarray, remaining_j: np.ndarray,
                      rule: str = "pgp") -> np.ndarray:
    """Vectorised labels: 1, 0, 0.5, or NaN where the pair is not compared (both failures; under SF-PGP
    also both successes)."""
    if rule not in RULES:
        raise UserError(f"unknown preference rule {rule!r}; choose one of: {', '.join(RULES)}")
    si, sj = np.asarray(success_i, bool), np.asarray(success_j, bool)
    ri, rj = np.asarray(remaining_i), np.asarray(remaining_j)
    y = np.full(si.shape, np.nan)
    y[si & ~sj] = 1.0  # rule 1: success preferred to failure
    y[~si & sj] = 0.0
    if rule == "pgp":
        both = si & sj
        y[both & (ri == rj)] = 0.5  # rule 2: same remaining steps, equally preferred
        y[both & (ri < rj)] = 1.0  # rule 3: closer to the goal preferred
        y[both & (ri > rj)] = 0.0
    return y  # both failures stay NaN: never compared


class NodePool:
    """Uniform sampling over every node (history, depth) of a set of histories without listing them:
    a node index u ~ U[0, total) is mapped to its history by a search in the cumulative node counts, so
    memory is O(histories), not O(nodes)."""

    def __init__(self, ds: HistoryBatch, hist_ids: np.ndarray, action_filter=None, nonterminal: bool = False):
        """``action_filter(actions) -> bool mask``: keep only the nodes whose action into them passes it
        (listed then, O(nodes) memory). ``nonterminal``: leave out each history's last node (module
        docstring)."""
        ids = np.asarray(hist_ids, dtype=np.int64)
        count = np.maximum(ds.lengths[ids] - ds.first_node[ids] + (0 if nonterminal else 1), 0)
        keep = count > 0
        self.ids, self.count = ids[keep], count[keep]
        self.first = ds.first_node[self.ids]
        self.cum = np.cumsum(self.count)
        self.total = int(self.cum[-1]) if len(self.cum) else 0
        self.listed = None
        if action_filter is not None:
            rows, t = ds.nodes(self.ids)
            m = np.asarray(action_filter(ds.actions[rows, t - 1]), dtype=bool)
            if nonterminal:
                m &= t < ds.lengths[rows]
            self.listed = (rows[m], t[m])
            self.total = int(m.sum())

    def __len__(self) -> int:
        return self.total

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        if self.listed is not None:
            k = rng.integers(self.total, size=n)
            return self.listed[0][k], self.listed[1][k]
        u = rng.integers(self.total, size=n)
        k = np.searchsorted(self.cum, u, side="right")
        return self.ids[k], self.first[k] + (u - (self.cum[k] - self.count[k]))


@dataclass
class Pairs:
    hist_i: np.ndarray
    t_i: np.ndarray
    hist_j: np.ndarray
    t_j: np.ndarray
    y: np.ndarray  # float32 P(i preferred to j)

    def __len__(self) -> int:
        return len(self.y)

    def take(self, idx: np.ndarray) -> "Pairs":
        return Pairs(self.hist_i[idx], self.t_i[idx], self.hist_j[idx], self.t_j[idx], self.y[idx])

    @staticmethod
    def concat(parts: list["Pairs"]) -> "Pairs":
        return Pairs(*(np.concatenate([getattr(p, k) for p in parts]) for k in ("hist_i", "t_i", "hist_j", "t_j", "y")))


def nonterminal_mask(ds: HistoryBatch, pairs: Pairs) -> np.ndarray:
    """Which pairs have no terminal node (neither node is the last of its history: module docstring)."""
    return (pairs.t_i < ds.lengths[pairs.hist_i]) & (pairs.t_j < ds.lengths[pairs.hist_j])


class PairSampler:
    """Draws labelled node pairs from the histories ``hist_ids`` of a dataset with a numpy Generator."""

    def __init__(self, ds: HistoryBatch, hist_ids: np.ndarray, rule: str = "pgp", success_pair_prob: float = 0.5,
                 rng: np.random.Generator | None = None, nonterminal: bool = False):
        """``nonterminal``: draw only nodes that are not the last of their history (module docstring)."""
        if rule not in RULES:
            raise UserError(f"unknown preference rule {rule!r}; choose one of: {', '.join(RULES)}")
        self.ds, self.rule = ds, rule
        self.success_pair_prob = success_pair_prob if rule == "pgp" else 0.0
        self.rng = rng if rng is not None else np.random.default_rng(0)
        ids = np.asarray(hist_ids, dtype=np.int64)
        ok = ds.success[ids]
        self.succ = NodePool(ds, ids[ok], nonterminal=nonterminal)
        self.fail = NodePool(ds, ids[~ok], nonterminal=nonterminal)
        if len(self.succ) == 0:
            what = "non-terminal node on a success history" if nonterminal else "success history"
            raise UserError(f"the dataset has no {what} to learn preferences from; "
                            "collect more planning episodes (or more simulations per step)")
        if len(self.fail) == 0:
            if rule == "sf-pgp":
                raise UserError("the dataset has no failure history, so SF-PGP has no success-vs-failure pair")
            self.success_pair_prob = 1.0

    @property
    def n_nodes(self) -> int:
        return len(self.succ) + len(self.fail)

    def remaining(self, hist: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self.ds.remaining_steps(t, hist)

    def sample(self, n: int) -> Pairs:
        rng = self.rng
        hi, ti = self.succ.sample(n, rng)  # node i: a success node
        from_success = rng.random(n) < self.success_pair_prob
        hs, ts = self.succ.sample(n, rng)
        if len(self.fail):
            hf, tf = self.fail.sample(n, rng)
            hj, tj = np.where(from_success, hs, hf), np.where(from_success, ts, tf)
        else:
            hj, tj = hs, ts
        swap = rng.random(n) < 0.5  # a fair coin: node i is the success node in half of the pairs
        hi, hj = np.where(swap, hj, hi), np.where(swap, hi, hj)
        ti, tj = np.where(swap, tj, ti), np.where(swap, ti, tj)
        y = preference_labels(self.ds.success[hi], self.remaining(hi, ti), self.ds.success[hj],
                              self.remaining(hj, tj), self.rule)
        assert not np.isnan(y).any(), "a pair of two failure nodes was drawn"
        return Pairs(hi, ti, hj, tj, y.astype(np.float32))
