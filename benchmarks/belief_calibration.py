"""Belief calibration on object fetching (issue 27 item 1; docs/fetching.md, docs/benchmarks.md).

    python benchmarks/belief_calibration.py [--domain fetch-known|fetch-unknown|both] [--episodes 30]
                                            [--sims 10] [--particles 100] [--world mujoco] [--json FILE]

Episodes are executed in MuJoCo (the default world); the actions come from unguided POMCPOW (the domain's
random guide, the reference's c, k and alpha) at ``--sims`` simulations per step: the planner only has to
produce the actions of real episodes (picks of visible faces, placements) whose beliefs are measured, and
10 simulations keep 30 episodes per domain within minutes on 2 cores. The belief is the 100-particle
``BootstrapFilter`` the episode loop uses. At every executed step (b_0 after o_0, then each b_t after a
non-terminal step) the belief is compared with the world's true state (``world.state()``):

* visible objects (seen in the current image): x, y, yaw; hidden target (not seen): x, y;
* fetch-unknown, visible objects: the family (the true family's weight, and whether it lies in the belief's
  90 % credible set: the fewest families, by weight, that hold 90 %) and the sizes (p1..p4 that the family
  uses, among the particles of the true family).

Per quantity: **coverage** = the share of the measurements where the true value lies in the belief's
central 90 % interval (weighted 5 % and 95 % quantiles of the particles), the median error (|weighted
mean - truth|) and the median spread (weighted standard deviation). Yaw is compared modulo the shape's
symmetry period (box pi, or pi/2 when square; L-shape 2 pi; cylinders have no yaw and are left out):
angles are mapped to deviations from the belief's circular mean (computed on angle * 2 pi / period),
in (-period / 2, period / 2], and the interval is taken on those. Boxes are first brought to hx <= hy
(turning the yaw by pi/2 where swapped), particles and truth alike, so that a box and its quarter-turned
twin with swapped sides count as the same shape. The held object (its pose in ``state()`` is stale while
held) and fallen objects are left out. Also: distinct particles per step (median) and the filter-update
time (median, ms).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time

import numpy as np

from bench_args import positive_int

DOMAINS = ("fetch-known", "fetch-unknown")


def wquantiles(v: np.ndarray, w: np.ndarray, qs=(0.05, 0.95)) -> list[float]:
    """Weighted quantiles: the smallest value whose cumulative weight reaches q."""
    order = np.argsort(v, kind="stable")
    cum = np.cumsum(w[order])
    cum /= cum[-1]
    return [float(v[order][min(np.searchsorted(cum, q - 1e-12), len(v) - 1)]) for q in qs]


def measure(values: np.ndarray, w: np.ndarray, truth: float) -> dict[str, float]:
    lo, hi = wquantiles(values, w)
    mean = float(w @ values)
    return {"inside": float(lo - 1e-9 <= truth <= hi + 1e-9), "error": abs(mean - truth),
            "spread": float(math.sqrt(max(w @ (values - mean) ** 2, 0.0)))}


def yaw_period(fam: int, p1: float, p2: float) -> float | None:
    from selflearn.envs.fetch.scene import BOX, CYLINDER
    if fam == CYLINDER:
        return None
    if fam == BOX:
        return math.pi / 2 if abs(p1 - p2) < 1e-9 else math.pi
    return 2 * math.pi


def canonical(obj: np.ndarray) -> np.ndarray:
    """Objects (m, 9) with boxes brought to hx <= hy (yaw + pi/2 where the sides are swapped)."""
    from selflearn.envs.fetch.scene import BOX, FAM, P1, P2, YAW
    obj = np.array(obj, dtype=float, copy=True)
    swap = (np.round(obj[:, FAM]) == BOX) & (obj[:, P1] > obj[:, P2])
    obj[swap, P1], obj[swap, P2] = obj[swap, P2].copy(), obj[swap, P1].copy()
    obj[swap, YAW] += math.pi / 2
    return obj


def measure_yaw(yaw: np.ndarray, w: np.ndarray, truth: float, period: float) -> dict[str, float]:
    k = 2 * math.pi / period
    centre = math.atan2(float(w @ np.sin(k * yaw)), float(w @ np.cos(k * yaw))) / k    # circular mean
    dev = lambda a: (np.asarray(a) - centre + period / 2) % period - period / 2        # noqa: E731
    return measure(dev(yaw), w, float(dev(truth)))


def step_measurements(belief, s: np.ndarray, o: np.ndarray, image: int, unknown: bool) -> dict[str, list]:
    """The measurements of one executed step: {quantity: [dict(inside, error, spread), ...]}."""
    from selflearn.envs.fetch.scene import FALLEN, FAM, P1, P2, P3, P4, X, Y, YAW, distinct_rows, global_fields, objects
    out: dict[str, list] = {}
    add = lambda key, m: out.setdefault(key, []).append(m)  # noqa: E731
    P, w = belief.particles, belief.weights
    seg = o[image * image:2 * image * image]
    held = int(global_fields(s)[0])
    Ot = objects(s)
    rep = distinct_rows(P, 1)
    out["distinct"] = [len(P) if rep is None else len(rep[0])]
    for k in range(len(Ot)):
        if k == held or Ot[k, FALLEN] > 0.5:
            continue                                   # held: state() pose stale; fallen: off the shelf
        seen = bool((seg == k + 1).any())
        if not seen and k != 0:
            continue
        Ok = objects(P)[:, k]
        if seen:
            err = math.hypot(float(w @ Ok[:, X]) - Ot[k, X], float(w @ Ok[:, Y]) - Ot[k, Y])
            spr = math.sqrt(float(w @ (Ok[:, X] - w @ Ok[:, X]) ** 2 + w @ (Ok[:, Y] - w @ Ok[:, Y]) ** 2))
            add("visible centre (cm)", {"inside": float("nan"), "error": 100 * err, "spread": 100 * spr})
            add("visible x", measure(Ok[:, X], w, Ot[k, X]))
            add("visible y", measure(Ok[:, Y], w, Ot[k, Y]))
            tc = canonical(Ot[k][None])[0]
            fam = int(round(tc[FAM]))
            period = yaw_period(fam, tc[P1], tc[P2])
            if period is not None:
                same = np.round(Ok[:, FAM]) == fam
                if same.any():
                    Pc = canonical(Ok[same])
                    m = measure_yaw(Pc[:, YAW], w[same] / w[same].sum(), tc[YAW], period)
                    add("visible yaw", m)
                    if unknown:
                        add(f"  yaw of {('boxes', '', 'L-shapes')[fam]}", m)
                else:
                    add("visible yaw", {"inside": 0.0, "error": float("nan"), "spread": float("nan")})
            if unknown:
                fams = np.round(Ok[:, FAM]).astype(int)
                wf = np.array([w[fams == f].sum() for f in range(3)])
                order = np.argsort(-wf, kind="stable")
                n_set = int(np.searchsorted(np.cumsum(wf[order]), 0.9 - 1e-12) + 1)
                add("family", {"inside": float(fam in order[:n_set]), "error": 1.0 - wf[fam], "spread": float(n_set)})
                same = fams == fam
                if same.any():
                    Pc, ws = canonical(Ok[same]), w[same] / w[same].sum()
                    used = {0: (P1, P2, P3), 1: (P1, P3), 2: (P1, P2, P3, P4)}[fam]
                    for f in used:
                        add("sizes", measure(Pc[:, f], ws, tc[f]))
                else:
                    add("sizes", {"inside": 0.0, "error": float("nan"), "spread": float("nan")})
        else:
            err = math.hypot(float(w @ Ok[:, X]) - Ot[k, X], float(w @ Ok[:, Y]) - Ot[k, Y])
            spr = math.sqrt(float(w @ (Ok[:, X] - w @ Ok[:, X]) ** 2 + w @ (Ok[:, Y] - w @ Ok[:, Y]) ** 2))
            add("hidden centre (cm)", {"inside": float("nan"), "error": 100 * err, "spread": 100 * spr})
            add("hidden target x", measure(Ok[:, X], w, Ot[k, X]))
            add("hidden target y", measure(Ok[:, Y], w, Ot[k, Y]))
    return out


def run_domain(name: str, episodes: int, sims: int, particles: int, world: str, first_seed: int = 0) -> dict:
    import torch
    torch.set_num_threads(1)
    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    from selflearn.plan import get_domain
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.episode import episode_rngs
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

    domain = get_domain(name)
    params = POMCPOWParams(**{**POMCPOW_DEFAULTS, "sims": sims})
    planner = POMCPOW(params, domain.random_guide(params))
    rows: dict[str, list] = {}
    updates: list[float] = []
    steps = 0
    for ep in range(episodes):
        rng_problem, rng_env, rng_plan = episode_rngs(first_seed + ep)
        model, s = domain.sample_problem(rng_problem, world=world)
        w = model.world(s)
        pf = BootstrapFilter(model, particles)
        o = model.initial_observation(s, rng_env) if w is None else w.observe(rng_env)
        belief = pf.initial(o, rng_plan)
        executed = ExecutedHistory(model.goal, model.action_dim, model.obs_dim, observations=[o])
        for t in range(model.horizon + 1):
            for key, ms in step_measurements(belief, s, o, model.image, name == "fetch-unknown").items():
                rows.setdefault(key, []).extend(ms)
            steps += 1
            if t == model.horizon:
                break
            a = planner.plan(model, belief, executed, rng_plan).action
            s, o, r, done = model.step(s, a, rng_env) if w is None else w.execute(a, rng_env)
            executed.actions.append(a), executed.observations.append(o), executed.rewards.append(r)
            if done:
                break
            t0 = time.perf_counter()
            belief = pf.update(belief, a, o, rng_plan)
            updates.append(time.perf_counter() - t0)
    res: dict = {"domain": name, "episodes": episodes, "sims": sims, "particles": particles, "world": world,
                 "steps": steps, "update_ms_median": 1e3 * float(np.median(updates)) if updates else float("nan"),
                 "updates": len(updates), "distinct_median": float(np.median(rows.pop("distinct"))), "quantities": {}}
    for key, ms in rows.items():
        ins = np.array([m["inside"] for m in ms])
        res["quantities"][key] = {"n": len(ms), "coverage": float(np.nanmean(ins)) if np.isfinite(ins).any() else None,
                                  "median_error": float(np.nanmedian([m["error"] for m in ms])),
                                  "median_spread": float(np.nanmedian([m["spread"] for m in ms]))}
    return res


def show(res: dict) -> None:
    print(f"{res['domain']}: {res['episodes']} episodes in {res['world']}, unguided POMCPOW {res['sims']} sims, "
          f"{res['particles']} particles, {res['steps']} steps; "
          f"distinct particles median {res['distinct_median']:.0f}; "
          f"filter update median {res['update_ms_median']:.1f} ms ({res['updates']} updates)")
    print(f"  {'quantity':22s} {'n':>5s} {'coverage':>9s} {'med. error':>11s} {'med. spread':>12s}")
    for key, q in res["quantities"].items():
        cov = "" if q["coverage"] is None else f"{100 * q['coverage']:8.1f}%"
        if key == "family":
            print(f"  {key:22s} {q['n']:5d} {cov:>9s}   true family weight median {1 - q['median_error']:.2f}, "
                  f"credible set size median {q['median_spread']:.0f}")
            continue
        u = "" if "cm" in key else (" rad" if "yaw" in key else " cm")
        unit = 1.0 if ("cm" in key or "yaw" in key) else 100.0
        print(f"  {key:22s} {q['n']:5d} {cov:>9s} {unit * q['median_error']:10.3f}{u} "
              f"{unit * q['median_spread']:10.3f}{u}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="both", choices=DOMAINS + ("both",))
    ap.add_argument("--episodes", type=positive_int, default=30)
    ap.add_argument("--sims", type=positive_int, default=10)
    ap.add_argument("--particles", type=positive_int, default=100)
    ap.add_argument("--world", default="mujoco", choices=("mujoco", "analytic"))
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON to FILE")
    args = ap.parse_args()
    import selflearn
    out = {"machine": platform.machine(), "processor": platform.processor(), "selflearn": selflearn.__version__
           if hasattr(selflearn, "__version__") else "", "date": time.strftime("%Y-%m-%d"), "results": []}
    for name in (DOMAINS if args.domain == "both" else (args.domain,)):
        res = run_domain(name, args.episodes, args.sims, args.particles, args.world, args.first_seed)
        show(res)
        out["results"].append(res)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
