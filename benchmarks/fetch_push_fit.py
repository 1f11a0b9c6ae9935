"""Fit the analytic drag's push rule (``PUSH_*`` in envs/fetch/scene.py) on MuJoCo pairs and print its figures.

    python benchmarks/fetch_push_fit.py [--fit 1-8] [--check 9-12] [--pairs 1000] [--cache DIR]

For every seed of ``--fit`` and ``--check`` and both fetch domains, the referee's pairs
(``mujoco_world.sample_pairs``: its mix of random-policy actions, target picks, edge picks and placements
next to another object) are stepped in MuJoCo (``--cache DIR`` keeps the MuJoCo next states, one file per
domain and seed, so a rerun only fits). Every object that a drag's swept footprint meets (the hits of
``transition.transition``) gives one row: ``inside``, ``clear``, ``away`` (transition._push's
definitions), ``front`` (its centre's distance to the shelf front), whether it is a cylinder, and what
MuJoCo did to it (fell; else its move and turn). Then, on the ``--fit`` seeds of both domains together:

* the fall rule: a logistic regression of MuJoCo's falls on (inside, clear, away, front, cylinder), divided
  by minus the weight of ``front`` so that it reads "falls when PUSH_INSIDE inside + PUSH_CLEAR clear -
  PUSH_AWAY away + PUSH_REACH - PUSH_ROUND [cylinder] >= front"; PUSH_REACH is then moved by at most
  2 cm (2 mm steps) to the value that maximises the smaller of rash-fetch precision and recall over
  the two domains (the fit's pairs);
* the push of an object that stays: least absolute deviations of its move along -x on (clear, 1), of
  its move aside (towards its side of the corridor) on clear, and of its turn away from the corridor on
  clear (PUSH_X, PUSH_X0, PUSH_Y, PUSH_TURN).

It prints the fitted constants (to copy into scene.py) and, per domain, the per-class precision / recall
of the model against MuJoCo on the fit and the check seeds with the constants now in scene.py and with
the fitted ones. Seed 0, the agreement check's (``selflearn fetch check``), is for the final measurement
only: the script refuses it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from selflearn.envs.fetch import scene as sc
from selflearn.envs.fetch import transition as T
from selflearn.envs.fetch.geometry import half_width, objects_meet, point_on_top, world_parts
from selflearn.envs.fetch.mujoco_world import CLASSES, MujocoWorld, classes_of, confusion_scores, mujoco_version, sample_pairs
from selflearn.envs.fetch.scene import (CYLINDER, FALLEN, FAM, RUNNING, SHELF_X0, X, Y, YAW, global_fields, objects,
                                        support_of, wrap)

DOMAINS = ("fetch-known", "fetch-unknown")
NAMES = ("PUSH_INSIDE", "PUSH_CLEAR", "PUSH_AWAY", "PUSH_REACH", "PUSH_ROUND", "PUSH_X", "PUSH_X0", "PUSH_Y", "PUSH_TURN")
SHOWN = ("feasible", "fell", "rash fetch", "bystander moved")


def seeds_of(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def mujoco_pairs(domain, seed: int, pairs: int, cache: str | None) -> dict[str, np.ndarray]:
    """States, actions, pair kinds and MuJoCo's next states of the referee's pairs of one seed."""
    path = os.path.join(cache, f"{domain.name}_seed{seed}_{pairs}.npz") if cache else None
    if path and os.path.exists(path):
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    S, A, K, SM = [], [], [], []
    for model, s, a, kind in sample_pairs(domain, pairs, seed):
        S.append(s), A.append(a), K.append(kind), SM.append(MujocoWorld(model, s).execute(a)[0])
    out = {"S": np.array(S), "A": np.array(A), "K": np.array(K), "SM": np.array(SM)}
    if path:
        os.makedirs(cache, exist_ok=True)
        np.savez(path, **out)
    return out


def hits(S: np.ndarray, A: np.ndarray) -> dict[str, np.ndarray]:
    """The rows of the objects a drag's swept footprint meets (transition.transition's ``hits``) with
    transition._push's features."""
    O, G = objects(S), global_fields(S)
    B, n = O.shape[:2]
    rows, idx = np.arange(B), np.arange(n)[None]
    held = G[:, 0].astype(int)
    present = (O[..., FALLEN] < 0.5) & (idx != held[:, None])
    sup = support_of(O[..., X], O[..., Y])
    parts = world_parts(O)
    pick = (G[:, 1] == RUNNING) & (A[:, 0] < 0.5) & (held < 0)
    on_top = point_on_top(parts, A[:, 1:2], A[:, 2:3]) & present
    k = on_top.argmax(1)
    drag = pick & on_top.any(1) & (sup[rows, k] == 0)
    Pk = {key: v[rows, k][:, None, :] for key, v in parts.items()}
    hit = objects_meet(Pk, parts, sweep=2.0) & present & (idx != k[:, None]) & (sup == 0) & drag[:, None]
    r, j = np.nonzero(hit)
    Ad = {key: v[r, 0] for key, v in Pk.items()}
    Q = {key: v[r, j] for key, v in parts.items()}
    zero, one = np.zeros(1), np.ones(1)
    ha, hq = half_width(Ad, zero, one)[..., 0], half_width(Q, zero, one)[..., 0]
    ylo = np.where(Ad["valid"], Ad["cy"] - ha, np.inf).min(-1)
    yhi = np.where(Ad["valid"], Ad["cy"] + ha, -np.inf).max(-1)
    blo = np.where(Q["valid"], Q["cy"] - hq, np.inf).min(-1)
    bhi = np.where(Q["valid"], Q["cy"] + hq, -np.inf).max(-1)
    y = O[r, j, Y]
    side = np.where(y >= 0.5 * (ylo + yhi), 1.0, -1.0)
    return {"r": r, "j": j, "side": side, "inside": np.minimum(y - ylo, yhi - y),
            "clear": np.where(side > 0, yhi - blo, bhi - ylo), "away": np.arctan(-T._contact_normals(Ad, Q) * side),
            "front": O[r, j, X] - SHELF_X0, "cyl": (O[r, j, FAM] == CYLINDER).astype(float)}


def logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-4) -> np.ndarray:
    """Weights (then the intercept) of a logistic regression by Newton's method (a tiny ridge)."""
    Xb = np.c_[X, np.ones(len(X))]
    b = np.zeros(Xb.shape[1])
    for _ in range(60):
        p = 1 / (1 + np.exp(-np.clip(Xb @ b, -50, 50)))
        H = (Xb * (p * (1 - p))[:, None]).T @ Xb + l2 * np.eye(len(b))
        b -= np.linalg.solve(H, Xb.T @ (p - y) + l2 * np.r_[b[:-1], 0.0])
    return b


def lad(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least absolute deviations (iteratively reweighted least squares)."""
    w = np.ones(len(y))
    for _ in range(50):
        b = np.linalg.lstsq(X * w[:, None], y * w, rcond=None)[0]
        w = 1 / np.sqrt(np.maximum(np.abs(y - X @ b), 1e-4))
    return b


def scores(D: dict[str, np.ndarray], consts: dict[str, float], truth: list | None = None):
    """Per-class confusion scores of transition.transition with ``consts`` against MuJoCo on pairs D."""
    saved = {k: getattr(T, k) for k in NAMES}
    try:
        for k, v in consts.items():
            setattr(T, k, v)
        SP, _ = T.transition(D["S"], D["A"])
    finally:
        for k, v in saved.items():
            setattr(T, k, v)
    truth = truth or [classes_of(s, a, sm) for s, a, sm in zip(D["S"], D["A"], D["SM"])]
    pred = [classes_of(s, a, sp) for s, a, sp in zip(D["S"], D["A"], SP)]
    return {c: confusion_scores([p[c] for p in pred], [t[c] for t in truth]) for c in CLASSES}, truth


def stack(Ds: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([D[k] for D in Ds]) for k in ("S", "A", "SM")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--fit", default="1-8", help="seeds the constants are fitted on (never 0)")
    p.add_argument("--check", default="9-12", help="held-out seeds the fit is checked on (never 0)")
    p.add_argument("--pairs", type=int, default=1000, help="pairs per domain and seed")
    p.add_argument("--cache", default=None, help="folder for MuJoCo's next states (one file per domain and seed)")
    args = p.parse_args(argv)
    fit, check = seeds_of(args.fit), seeds_of(args.check)
    if 0 in fit + check:
        print("seed 0 is the agreement check's (selflearn fetch check); fit and check on other seeds", file=sys.stderr)
        return 2
    from selflearn.plan import get_domain
    from selflearn.plan.registry import DOMAINS as REGISTRY

    REGISTRY.discover("selflearn.envs")
    t0 = time.perf_counter()
    data = {(d, s): mujoco_pairs(get_domain(d), s, args.pairs, args.cache) for d in DOMAINS for s in fit + check}
    print(f"MuJoCo {mujoco_version()}: {len(data)} x {args.pairs} pairs ({time.perf_counter() - t0:.0f} s); "
          f"fit on seeds {args.fit}, checked on seeds {args.check}")
    # the rows of the hit objects of the fit seeds, with MuJoCo's outcome
    rows = []
    for d in DOMAINS:
        for s in fit:
            D = data[d, s]
            H = hits(D["S"], D["A"])
            O, OM = objects(D["S"]), objects(D["SM"])
            r, j = H["r"], H["j"]
            H["fell"] = OM[r, j, FALLEN] > 0.5
            H["dx"], H["dy"] = OM[r, j, X] - O[r, j, X], OM[r, j, Y] - O[r, j, Y]
            H["dyaw"] = wrap(OM[r, j, YAW] - O[r, j, YAW])
            rows.append(H)
    H = {k: np.concatenate([h[k] for h in rows]) for k in rows[0] if k not in ("r", "j")}
    feats = np.stack([H["inside"], H["clear"], H["away"], H["front"], H["cyl"]], 1)
    b = logistic(feats, H["fell"].astype(float))
    c = b / -b[3]
    new = {"PUSH_INSIDE": c[0], "PUSH_CLEAR": c[1], "PUSH_AWAY": -c[2], "PUSH_ROUND": -c[4], "PUSH_REACH": c[5]}
    stay = ~H["fell"]
    cl, side = H["clear"][stay], H["side"][stay]
    bx = lad(np.c_[cl, np.ones(stay.sum())], -H["dx"][stay])
    new.update(PUSH_X=bx[0], PUSH_X0=-bx[1], PUSH_Y=lad(cl[:, None], H["dy"][stay] * side)[0],
               PUSH_TURN=lad(cl[:, None], -H["dyaw"][stay] * side)[0])
    old = {k: float(getattr(sc, k)) for k in NAMES}
    fit_pairs = {d: stack([data[d, s] for s in fit]) for d in DOMAINS}
    check_pairs = {d: stack([data[d, s] for s in check]) for d in DOMAINS}
    truth = {d: [classes_of(s, a, sm) for s, a, sm in zip(D["S"], D["A"], D["SM"])] for d, D in fit_pairs.items()}
    # PUSH_REACH: the shift (at most 2 cm) that maximises the smaller rash-fetch precision / recall
    best, base = (-1.0, 0.0), new["PUSH_REACH"]
    for shift in np.arange(-0.02, 0.0201, 0.002):
        trial = dict(new, PUSH_REACH=base + shift)
        worst = min(min(v["precision"] or 0.0, v["recall"] or 0.0)
                    for d in DOMAINS for v in [scores(fit_pairs[d], trial, truth[d])[0]["rash fetch"]])
        if worst > best[0] + 1e-12:
            best = (worst, shift)
    new["PUSH_REACH"] = base + best[1]
    print(f"hit objects on the fit seeds: {len(H['fell'])} ({int(H['fell'].sum())} fell in MuJoCo), "
          f"{int(stay.sum())} stayed; logistic fall rule's per-hit accuracy "
          f"{np.mean((np.c_[feats, np.ones(len(feats))] @ b > 0) == H['fell']):.3f}; PUSH_REACH moved by "
          f"{100 * best[1]:+.1f} cm (rash fetch min(P, R) {100 * best[0]:.1f} %)")
    print("fitted constants (scene.py):")
    for k in NAMES:
        print(f"  {k} = {new[k]:.4g}   (now {old[k]:.4g})")
    pct = lambda v: "  -  " if v is None else f"{100 * v:5.1f}"  # noqa: E731
    print("precision / recall (%) of the model against MuJoCo:")
    print(f"  {'domain':14s} {'seeds':6s} {'constants':9s} " + " ".join(f"{c + ' (MuJoCo yes)':>24s}" for c in SHOWN))
    for d in DOMAINS:
        for tag, D in (("fit", fit_pairs[d]), ("check", check_pairs[d])):
            tr = truth[d] if tag == "fit" else None
            for name, consts in (("now", old), ("fitted", new)):
                res, tr = scores(D, consts, tr)
                print(f"  {d:14s} {tag:6s} {name:9s} " + " ".join(
                    f"{pct(res[c]['precision'])} / {pct(res[c]['recall'])} ({res[c]['tp'] + res[c]['fn']:4d})".rjust(24)
                    for c in SHOWN))
    return 0


if __name__ == "__main__":
    sys.exit(main())
