"""Object fetching with unknown object classes (PGP slides 2, 17, 20-22; docs/fetching.md): domain ``fetch-unknown``.

Per problem, each object's family (box, vertical cylinder or L-shape) and its dimensions are drawn
from wide ranges; the agent knows only these ranges, so the shapes are part of the belief (visible
objects' shapes are sampled where the image allows it, hidden ones from the prior). The target is
smaller than the non-targets (so that it can be hidden at all). Scene, actions, rewards, observation
and likelihood: the modules of :mod:`selflearn.envs.fetch`.

Ranges (metres; hz = half height; L-shape: arm lengths Lx, Ly and thickness w)
    target:     box half x, y U[0.02, 0.04], hz U[0.04, 0.07]; cylinder r U[0.02, 0.035];
                L Lx, Ly U[0.05, 0.08], w U[0.02, 0.03]
    non-target: box half x U[0.03, 0.05], half y U[0.06, 0.10], hz U[0.08, 0.11]; cylinder
                r U[0.045, 0.07]; L Lx, Ly U[0.10, 0.16], w U[0.03, 0.05]
"""

from __future__ import annotations

import numpy as np

from selflearn.envs.fetch.domain import FetchDomain, fetch_domain
from selflearn.envs.fetch.scene import BOX, CYLINDER, LSHAPE

TARGET_RANGES = {"box": ((0.02, 0.04), (0.02, 0.04), (0.04, 0.07)), "cyl": (0.02, 0.035), "L": ((0.05, 0.08), (0.02, 0.03)),
                 "hz": (0.04, 0.07)}
OCCLUDER_RANGES = {"box": ((0.03, 0.05), (0.06, 0.10), (0.08, 0.11)), "cyl": (0.045, 0.07), "L": ((0.10, 0.16), (0.03, 0.05)),
                   "hz": (0.08, 0.11)}


def _draw(rng: np.random.Generator, m: int, ranges: dict) -> np.ndarray:
    out = np.zeros((m, 5))
    fam = rng.integers(3, size=m)
    out[:, 0] = fam
    u = lambda lo_hi: rng.uniform(lo_hi[0], lo_hi[1], m)  # noqa: E731
    (bx, by, bz) = ranges["box"]
    box = np.stack([u(bx), u(by), u(bz), np.zeros(m)], 1)
    r = u(ranges["cyl"])
    cyl = np.stack([r, r, u(ranges["hz"]), np.zeros(m)], 1)
    (ll, lw) = ranges["L"]
    lsh = np.stack([u(ll), u(ll), u(ranges["hz"]), u(lw)], 1)
    out[:, 1:] = np.where((fam == BOX)[:, None], box, np.where((fam == CYLINDER)[:, None], cyl, lsh))
    assert LSHAPE == 2
    return out


def unknown_shapes(n_objects: int):
    """``shapes_fn(rng, m, only=None) -> (m, n, 5)``: object 0 from the target ranges, the others from the
    non-target ones; (m, 5) of object ``only`` alone when it is given."""

    def shapes(rng: np.random.Generator, m: int, only: int | None = None) -> np.ndarray:
        if only is not None:
            return _draw(rng, m, TARGET_RANGES if only == 0 else OCCLUDER_RANGES)
        out = np.zeros((m, n_objects, 5))
        out[:, 0] = _draw(rng, m, TARGET_RANGES)
        for k in range(1, n_objects):
            out[:, k] = _draw(rng, m, OCCLUDER_RANGES)
        return out

    def ranges_of(k: int) -> dict:
        return TARGET_RANGES if k == 0 else OCCLUDER_RANGES

    def in_support(values: np.ndarray, k: int) -> np.ndarray:
        """(m,) whether shapes (m, 5) (family, p1..p4) of object k lie where the prior has density."""
        return _in_ranges(values, ranges_of(k))

    def size_steps(fam: np.ndarray, k: int) -> np.ndarray:
        """(m, 4) the prior range width of each size parameter p1..p4 of the family, 0 where the family
        does not use it (a cylinder's p2 follows p1: ``tie``)."""
        return _widths(ranges_of(k))[np.round(fam).astype(int)]

    shapes.in_support, shapes.size_steps, shapes.tie = in_support, size_steps, tie
    return shapes


def _spans(ranges: dict) -> np.ndarray:
    """(3 families, 4 parameters, lo/hi) of the prior's uniform ranges (NaN where a family has no parameter)."""
    nan = (np.nan, np.nan)
    (bx, by, bz), (ll, lw) = ranges["box"], ranges["L"]
    return np.array([[bx, by, bz, nan], [ranges["cyl"], nan, ranges["hz"], nan], [ll, ll, ranges["hz"], lw]])


def _widths(ranges: dict) -> np.ndarray:
    w = np.diff(_spans(ranges), axis=-1)[..., 0]
    return np.nan_to_num(w)


def tie(values: np.ndarray) -> None:
    """In place: a cylinder's p2 is its radius p1 and its p4 is 0 (as the prior draws them)."""
    cyl = np.round(values[:, 0]) == CYLINDER
    values[cyl, 2] = values[cyl, 1]
    values[cyl, 4] = 0.0
    box = np.round(values[:, 0]) == BOX
    values[box, 4] = 0.0


def _in_ranges(values: np.ndarray, ranges: dict) -> np.ndarray:
    fam = np.round(values[:, 0]).astype(int)
    ok = (fam >= 0) & (fam <= 2)
    span = _spans(ranges)[np.clip(fam, 0, 2)]                       # (m, 4, 2)
    p = values[:, 1:5]
    used = ~np.isnan(span[..., 0])
    inside = (p >= np.nan_to_num(span[..., 0])) & (p <= np.nan_to_num(span[..., 1]))
    return ok & (inside | ~used).all(1)


@fetch_domain("fetch-unknown", "fetch a hidden target; box, cylinder and L-shape objects of unknown size")
class FetchUnknownDomain(FetchDomain):
    """Samples fetch-unknown problems: per problem each object's family and size from the ranges above."""

    shapes = staticmethod(unknown_shapes)
