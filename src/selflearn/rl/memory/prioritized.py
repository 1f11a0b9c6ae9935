"""Prioritized experience replay (Schaul, Quan, Antonoglou and Silver, ICLR 2016): PPROP and PRANK.

Both samplers draw transition i with probability

    P(i) = p_i^alpha / sum_k p_k^alpha                                   (Schaul et al., eq. 1)

and correct the bias with importance-sampling weights

    w_i = (N * P(i))^-beta / max_j w_j                                   (Schaul et al., section 3.4)

where N is the number of stored transitions and the maximum is over *all* stored transitions (the one of
smallest P), so weights only scale updates down and do not depend on what else is in the batch. beta
anneals linearly from ``beta0`` to 1 over ``total_steps`` *env steps* (calls of ``on_add``, one per stored
transition), and stays at 1 after; with ``total_steps=None`` it stays at ``beta0``. New transitions enter
with the largest priority seen so far (1 before any update), so each is replayed at least once soon.
After every learning step the trainer hands back |TD error| through ``update_priorities``.

* **PPROP** (proportional, ``ProportionalSampler``): p_i = |delta_i| + eps. The p_i^alpha live in the
  leaves of a binary ``SumTree`` (every internal node the sum of its two children), with a ``MinTree``
  beside it for the normalising maximum weight. An update rewrites one leaf and recomputes the
  O(log N) nodes above it *from their children* (never by adding deltas, so sums cannot drift). A batch
  of B is one stratified draw: the total mass is cut into B equal segments, one uniform value per
  segment, and all B values descend the tree in one compiled call.
* **PRANK** (rank-based, ``RankSampler``): p_i = 1 / rank(i), rank 1 the largest |delta|. Probabilities
  depend only on ranks, so the cumulative mass C(r) = sum_{j<=r} j^-alpha is computed once; a batch is
  B stratified draws of a rank from C (binary search), then "which transition has rank r". The order is
  kept as in the paper's own implementation (Schaul et al., appendix B.2.1): a binary max-heap over
  |delta| whose array is read as an approximately sorted array (position r-1 = rank r). Insert and
  priority update are O(log N) sift-up/sift-down; every ``sort_every`` sampling calls the heap array is
  sorted outright (a sorted array is a valid heap), which makes the ranks exact again. The paper sorts
  every 10^6 steps; our default is every 1000 sampling calls (cheap at our sizes).

Heavy loops are small numba kernels (``cache=True``); the classes around them are plain numpy.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from pydantic import Field

from selflearn.core.errors import NonFiniteError
from selflearn.core.registry import ComponentParams
from selflearn.rl.memory.registry import MEMORIES

DEFAULT_ALPHA = 0.6  # Schaul et al.; the ICAART paper uses 0.6 as well
DEFAULT_BETA0 = 0.4  # Schaul et al. (proportional variant)
DEFAULT_EPS = 1e-6


# -- compiled kernels --------------------------------------------------------------------------------
@njit(cache=True)
def _tree_set(tree, offset, indices, values, is_min):  # pragma: no cover  (compiled)
    """Write leaves, then recompute every node above them from its children: sum, or min if ``is_min``."""
    for j in range(indices.shape[0]):
        pos = indices[j] + offset
        tree[pos] = values[j]
        pos >>= 1
        while pos >= 1:
            left, right = tree[2 * pos], tree[2 * pos + 1]
            tree[pos] = min(left, right) if is_min else left + right
            pos >>= 1


@njit(cache=True)
def _sum_find(tree, offset, values, out):  # pragma: no cover  (compiled)
    """For each value v, the leaf i with prefix(i) <= v < prefix(i + 1); never a leaf of zero mass."""
    for j in range(values.shape[0]):
        v = values[j]
        pos = 1
        while pos < offset:
            left = 2 * pos
            mass = tree[left]
            if (v < mass and mass > 0.0) or tree[left + 1] <= 0.0:
                pos = left
            else:
                v -= mass
                pos = left + 1
        out[j] = pos - offset


@njit(cache=True)
def _sum_prefix(tree, offset, i):  # pragma: no cover  (compiled)
    """Sum of leaves [0, i) by walking up from leaf i, adding every left sibling on the way."""
    if i >= offset:
        return tree[1]
    pos = i + offset
    total = 0.0
    while pos > 1:
        if pos & 1:
            total += tree[pos - 1]
        pos >>= 1
    return total


@njit(cache=True)
def _pprop_set(sum_tree, min_tree, offset, indices, scaled):  # pragma: no cover  (compiled)
    """PPROP's two trees in one walk: leaves ``scaled`` (p_i^alpha), then every node above them recomputed."""
    for j in range(indices.shape[0]):
        pos = indices[j] + offset
        sum_tree[pos] = scaled[j]
        min_tree[pos] = scaled[j]
        pos >>= 1
        while pos >= 1:
            sum_tree[pos] = sum_tree[2 * pos] + sum_tree[2 * pos + 1]
            min_tree[pos] = min(min_tree[2 * pos], min_tree[2 * pos + 1])
            pos >>= 1


@njit(cache=True)
def _pprop_update(sum_tree, min_tree, offset, capacity, indices, td_errors, eps, alpha):  # pragma: no cover
    """p_i = |delta_i| + eps; both trees get p_i^alpha. Returns max p_i, -1 on a bad index, -2 if not finite."""
    for j in range(indices.shape[0]):
        if indices[j] < 0 or indices[j] >= capacity:
            return -1.0
        if not np.isfinite(td_errors[j]):
            return -2.0
    priority = np.abs(td_errors) + eps
    _pprop_set(sum_tree, min_tree, offset, indices, priority ** alpha)
    return priority.max() if priority.shape[0] else 0.0


@njit(cache=True)
def _pprop_sample(sum_tree, min_tree, offset, uniforms, beta, out_indices, out_weights):  # pragma: no cover
    """Stratified draw: value j = (j + u_j) * total / B descends the tree; weight (p_i / p_min)^-beta."""
    batch = uniforms.shape[0]
    segment = sum_tree[1] / batch
    _sum_find(sum_tree, offset, (np.arange(batch) + uniforms) * segment, out_indices)
    p_min = min_tree[1]
    for j in range(batch):
        out_weights[j] = (sum_tree[offset + out_indices[j]] / p_min) ** (-beta)


@njit(cache=True)
def _heap_swap(key, item, pos, a, b):  # pragma: no cover  (compiled)
    key[a], key[b] = key[b], key[a]
    item[a], item[b] = item[b], item[a]
    pos[item[a]] = a
    pos[item[b]] = b


@njit(cache=True)
def _heap_fix(key, item, pos, p, n):  # pragma: no cover  (compiled)
    """Restore the max-heap property around heap position p (sift up, else sift down)."""
    while p > 0 and key[(p - 1) >> 1] < key[p]:
        _heap_swap(key, item, pos, p, (p - 1) >> 1)
        p = (p - 1) >> 1
    while True:
        left = 2 * p + 1
        if left >= n:
            break
        child = left
        if left + 1 < n and key[left + 1] > key[left]:
            child = left + 1
        if key[child] <= key[p]:
            break
        _heap_swap(key, item, pos, p, child)
        p = child


@njit(cache=True)
def _heap_set(key, item, pos, size, indices, values):  # pragma: no cover  (compiled)
    """Set the priority of transitions ``indices`` (inserting the absent ones); returns the heap size."""
    n = size
    for j in range(indices.shape[0]):
        i = indices[j]
        p = pos[i]
        if p < 0:
            p = n
            n += 1
            item[p] = i
            pos[i] = p
        key[p] = values[j]
        _heap_fix(key, item, pos, p, n)
    return n


# -- trees -------------------------------------------------------------------------------------------
def _as_indices(indices, capacity: int) -> np.ndarray:
    idx = np.ascontiguousarray(indices, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= capacity):
        raise IndexError(f"indices must lie in [0, {capacity}), got range [{idx.min()}, {idx.max()}]")
    return idx


def _leaf_values(indices, values, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """Checked int64 leaf indices and float64 values of the same shape (a scalar value is broadcast)."""
    idx = _as_indices(indices, capacity)
    vals = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    if vals.shape != idx.shape:
        vals = np.broadcast_to(vals, idx.shape).copy()
    return idx, vals


class SumTree:
    """Binary sum-tree over ``capacity`` non-negative leaves (float64).

    Leaves sit at ``tree[offset:offset + capacity]`` with ``offset`` the next power of two, node k's
    children at 2k and 2k+1, the root (the total) at ``tree[1]``. ``update`` is O(log N) per index.
    """

    neutral = 0.0

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.offset = 1 << (self.capacity - 1).bit_length()
        self.tree = np.full(2 * self.offset, self.neutral, dtype=np.float64)

    def update(self, indices, values) -> None:
        idx, vals = _leaf_values(indices, values, self.capacity)
        if not np.all(np.isfinite(vals)) or (vals.size and vals.min() < 0):
            raise ValueError("sum-tree values must be finite and >= 0")
        _tree_set(self.tree, self.offset, idx, vals, False)

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def __getitem__(self, indices) -> np.ndarray:
        return self.tree[self.offset + np.asarray(indices, dtype=np.int64)]

    @property
    def leaves(self) -> np.ndarray:
        return self.tree[self.offset:self.offset + self.capacity]

    def prefix_sum(self, i: int) -> float:
        """Sum of leaves 0 .. i-1."""
        return float(_sum_prefix(self.tree, self.offset, int(i)))

    def find(self, values) -> np.ndarray:
        """Leaf index i with prefix_sum(i) <= v < prefix_sum(i + 1) for each v in [0, total)."""
        vals = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
        out = np.empty(vals.shape[0], dtype=np.int64)
        _sum_find(self.tree, self.offset, vals, out)
        return out


class MinTree(SumTree):
    """Same layout, every internal node the minimum of its children (+inf where empty)."""

    neutral = np.inf

    def update(self, indices, values) -> None:
        idx, vals = _leaf_values(indices, values, self.capacity)
        _tree_set(self.tree, self.offset, idx, vals, True)

    @property
    def min(self) -> float:
        return float(self.tree[1])

    def prefix_sum(self, i: int) -> float:  # pragma: no cover
        raise TypeError("a MinTree has no prefix sums")

    def find(self, values) -> np.ndarray:  # pragma: no cover
        raise TypeError("a MinTree has no prefix search")


# -- samplers ----------------------------------------------------------------------------------------
def _check_td(td_errors) -> np.ndarray:
    td = np.abs(np.asarray(td_errors, dtype=np.float64).reshape(-1))
    if not np.all(np.isfinite(td)):
        raise NonFiniteError("TD errors handed to the prioritized replay are not finite; the run stops here")
    return td


class _PrioritizedBase:
    """What PPROP and PRANK share: alpha, the beta schedule, eps and the running maximum priority."""

    def __init__(self, capacity: int, alpha: float = DEFAULT_ALPHA, beta0: float = DEFAULT_BETA0,
                 total_steps: int | None = None, eps: float = DEFAULT_EPS):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        if not 0 <= beta0 <= 1:
            raise ValueError(f"beta0 must lie in [0, 1], got {beta0}")
        if total_steps is not None and total_steps < 1:
            raise ValueError(f"total_steps must be >= 1 or None, got {total_steps}")
        if eps <= 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.capacity = int(capacity)
        self.alpha = float(alpha)
        self.beta0 = float(beta0)
        self.total_steps = total_steps
        self.eps = float(eps)
        self.max_priority = 1.0  # raw |delta| + eps scale; the first transitions all enter at 1
        self.steps = 0  # env steps (on_add calls) so far: the clock of the beta schedule
        self._one_index = np.zeros(1, dtype=np.int64)
        self._one_value = np.zeros(1, dtype=np.float64)

    def _new_transition(self, index: int, priority: float) -> tuple[np.ndarray, np.ndarray]:
        """``on_add``'s slot and priority as the length-1 arrays the kernels take; one step on the beta clock."""
        if not 0 <= index < self.capacity:
            raise IndexError(f"index {index} outside [0, {self.capacity})")
        self._one_index[0] = index
        self._one_value[0] = priority
        self.steps += 1
        return self._one_index, self._one_value

    @property
    def beta(self) -> float:
        """beta_t = beta0 + (1 - beta0) * min(1, t / total_steps), t counted in env steps."""
        if self.total_steps is None:
            return self.beta0
        return self.beta0 + (1.0 - self.beta0) * min(1.0, self.steps / self.total_steps)

    def _common_state(self) -> dict[str, np.ndarray]:
        return {"scalars": np.array([self.max_priority, self.steps, self.alpha, self.beta0, self.eps], dtype=np.float64)}

    def _load_common(self, state: dict[str, np.ndarray]) -> None:
        max_priority, steps, alpha, beta0, eps = (float(x) for x in state["scalars"])
        if not np.isclose(alpha, self.alpha):
            raise ValueError(f"checkpoint was made with alpha={alpha}, this sampler has alpha={self.alpha}")
        self.max_priority, self.steps, self.beta0, self.eps = max_priority, int(steps), beta0, eps


class PrioritizedParams(ComponentParams):
    """Schaul et al. 2016 (and the ICAART paper): alpha = 0.6, beta annealed from beta0 = 0.4 to 1."""

    alpha: float = Field(DEFAULT_ALPHA, ge=0)
    beta0: float = Field(DEFAULT_BETA0, ge=0, le=1)


class ProportionalSampler(_PrioritizedBase):
    """PPROP: P(i) proportional to (|delta_i| + eps)^alpha, on a sum-tree (see the module docstring)."""

    def __init__(self, capacity: int, alpha: float = DEFAULT_ALPHA, beta0: float = DEFAULT_BETA0,
                 total_steps: int | None = None, eps: float = DEFAULT_EPS):
        super().__init__(capacity, alpha, beta0, total_steps, eps)
        self.sum_tree = SumTree(capacity)
        self.min_tree = MinTree(capacity)

    def on_add(self, index: int) -> None:
        # new transitions: the current maximum priority
        idx, value = self._new_transition(index, self.max_priority ** self.alpha)
        _pprop_set(self.sum_tree.tree, self.min_tree.tree, self.sum_tree.offset, idx, value)

    def probabilities(self, indices) -> np.ndarray:
        """P(i) = p_i^alpha / sum_k p_k^alpha for stored transitions ``indices``."""
        return self.sum_tree[indices] / self.sum_tree.total

    def sample(self, size: int, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        if size < 1:
            raise ValueError("cannot sample from an empty memory")
        # stratified: one uniform value in each of batch_size equal segments of the total mass;
        # w_i = (N P(i))^-beta / max_j (N P(j))^-beta = (p_i / p_min)^-beta   (one compiled call)
        indices = np.empty(batch_size, dtype=np.int64)
        weights = np.empty(batch_size, dtype=np.float32)
        _pprop_sample(self.sum_tree.tree, self.min_tree.tree, self.sum_tree.offset, rng.random(batch_size),
                      self.beta, indices, weights)
        return indices, weights

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        idx = np.ascontiguousarray(indices, dtype=np.int64).reshape(-1)
        td = np.ascontiguousarray(td_errors, dtype=np.float64).reshape(-1)
        if td.shape != idx.shape:
            raise ValueError(f"{idx.size} indices but {td.size} TD errors")
        # p_i = |delta_i| + eps; leaves p_i^alpha; new transitions later enter at max p
        largest = _pprop_update(self.sum_tree.tree, self.min_tree.tree, self.sum_tree.offset, self.capacity,
                                idx, td, self.eps, self.alpha)
        if largest == -1.0:
            raise IndexError(f"update_priorities: indices must lie in [0, {self.capacity})")
        if largest == -2.0:
            _check_td(td)  # raises NonFiniteError
        self.max_priority = max(self.max_priority, largest)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {**self._common_state(), "sum_tree": self.sum_tree.tree, "min_tree": self.min_tree.tree}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self._load_common(state)
        self.sum_tree.tree[...] = state["sum_tree"]
        self.min_tree.tree[...] = state["min_tree"]


class RankSampler(_PrioritizedBase):
    """PRANK: P(i) proportional to (1 / rank(i))^alpha, ranks by |delta| kept in a max-heap (module docstring)."""

    def __init__(self, capacity: int, alpha: float = DEFAULT_ALPHA, beta0: float = DEFAULT_BETA0,
                 total_steps: int | None = None, eps: float = DEFAULT_EPS, sort_every: int = 1000):
        super().__init__(capacity, alpha, beta0, total_steps, eps)
        if sort_every < 1:
            raise ValueError(f"sort_every must be >= 1, got {sort_every}")
        self.sort_every = int(sort_every)
        self.key = np.zeros(self.capacity, dtype=np.float64)  # heap of priorities |delta| + eps
        self.item = np.zeros(self.capacity, dtype=np.int64)  # transition at each heap position
        self.pos = np.full(self.capacity, -1, dtype=np.int64)  # heap position of each transition
        self.size = 0
        self.samples_since_sort = 0
        # C[r - 1] = sum_{j=1}^{r} j^-alpha: the unnormalised cumulative mass of ranks 1..r
        self.cumulative = np.cumsum(np.arange(1, self.capacity + 1, dtype=np.float64) ** (-self.alpha))

    def on_add(self, index: int) -> None:
        idx, value = self._new_transition(index, self.max_priority)  # the current maximum priority: rank 1
        self.size = _heap_set(self.key, self.item, self.pos, self.size, idx, value)

    def sort(self) -> None:
        """Sort the heap array by priority, descending: heap positions become exact ranks."""
        n = self.size
        order = np.argsort(-self.key[:n], kind="stable")
        self.key[:n] = self.key[:n][order]
        self.item[:n] = self.item[:n][order]
        self.pos[self.item[:n]] = np.arange(n)
        self.samples_since_sort = 0

    def ranks(self, indices) -> np.ndarray:
        """Current rank (1 = highest priority) of stored transitions ``indices``."""
        return self.pos[np.asarray(indices, dtype=np.int64)] + 1

    def probabilities(self, indices) -> np.ndarray:
        """P(i) = rank(i)^-alpha / sum_{r=1}^{N} r^-alpha."""
        return self.ranks(indices).astype(np.float64) ** (-self.alpha) / self.cumulative[self.size - 1]

    def sample(self, size: int, batch_size: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        if size < 1:
            raise ValueError("cannot sample from an empty memory")
        if size != self.size:
            raise ValueError(f"the rank heap holds {self.size} transitions but the storage {size}")
        if self.samples_since_sort >= self.sort_every:
            self.sort()
        self.samples_since_sort += 1
        cumulative = self.cumulative[:size]
        total = cumulative[-1]
        u = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)  # stratified
        rank0 = np.minimum(np.searchsorted(cumulative, u, side="right"), size - 1)  # rank - 1
        indices = self.item[rank0]
        # w_i = (N P(i))^-beta / max_j w_j with P(i) = rank^-alpha / C: the largest weight is at rank N
        weights = ((rank0 + 1.0) / size) ** (self.alpha * self.beta)
        return indices, weights.astype(np.float32)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        idx = _as_indices(indices, self.capacity)
        priority = _check_td(td_errors) + self.eps
        if priority.shape != idx.shape:
            raise ValueError(f"{idx.size} indices but {priority.size} TD errors")
        if priority.size:
            self.max_priority = max(self.max_priority, float(priority.max()))
            if np.any(self.pos[idx] < 0):
                raise IndexError("update_priorities for a transition that was never added")
        self.size = _heap_set(self.key, self.item, self.pos, self.size, idx, priority)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {**self._common_state(), "key": self.key, "item": self.item, "pos": self.pos,
                "counters": np.array([self.size, self.samples_since_sort, self.sort_every], dtype=np.int64)}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self._load_common(state)
        self.key[...] = state["key"]
        self.item[...] = state["item"]
        self.pos[...] = state["pos"]
        self.size, self.samples_since_sort, self.sort_every = (int(x) for x in state["counters"])


__all__ = ["SumTree", "MinTree", "ProportionalSampler", "RankSampler", "DEFAULT_ALPHA", "DEFAULT_BETA0", "DEFAULT_EPS"]


MEMORIES.add("prank", RankSampler, params=PrioritizedParams, role="base", needs="flat",
             description="prioritized replay, rank-based (1/rank of |TD error|); any env")
MEMORIES.add("pprop", ProportionalSampler, params=PrioritizedParams, role="base", needs="flat",
             description="prioritized replay, proportional (|TD error| + eps, sum-tree); any env")
