"""Object fetching speed (docs/fetching.md): analytic step, particle filter, MuJoCo execution, planning.

    python benchmarks/fetch_speed.py [--domain fetch-known] [--repeats 300] [--json]
    python benchmarks/fetch_speed.py --domain fetch-known --baseline CHECKOUT [--rounds 7]

Figures, each on one core (numpy single-threaded as it is; torch is not involved):

* analytic step: ``model.step(s, a)`` (transition + ray-cast observation with noise) for policy actions
  in states reached by the domain's random policy; median and 90th percentile. Target <= 1 ms median.
* step + likelihood: one step plus ``obs_lik`` of the node's observation (what POMCPOW pays per simulated
  step in the tree).
* filter update: ``BootstrapFilter.update`` with 100 particles (step_batch, likelihoods, the image-based
  ``observation_proposal`` and the recovery test). Target <= 50 ms.
* MuJoCo execution: one executed action in the MuJoCo world (kinematic drag or placement, then 0.6 s
  of physics settling, then the ray-cast observation), and building a scene from a state.
* planning: one executed step of unguided POMCPOW at 100 simulations (the fetch defaults) from a belief
  of 100 particles, and its simulations per second.

Side by side (``--baseline CHECKOUT``, a checkout of another commit, e.g. ``git worktree add ../base
e571f91``): the same measurement code runs in two one-thread worker processes, one importing this tree's
``src`` and one ``CHECKOUT/src`` (PYTHONPATH), on the same problems and seeds; each round asks both (in
alternating order) for one pass over every figure but MuJoCo's, and the ratio baseline / this tree (of
times; of simulations per second the other way round, so > 1 is faster here) is taken per round and its
median printed, with the median of each side. Paired interleaved rounds make the ratio robust to a
machine whose load changes during the run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench_args import positive_int

HERE_SRC = Path(__file__).resolve().parents[1] / "src"
#: the figures of a side-by-side round, and whether a larger value is better
ROUND_FIGURES = {"analytic_step_ms": False, "step_plus_likelihood_ms": False, "filter_update_100_ms": False,
                 "plan_step_100_sims_ms": False, "plan_sims_per_second": True}


def _stats(ts: list[float]) -> dict[str, float]:
    a = np.asarray(ts) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "n": len(a)}


def _domain(name: str):
    from selflearn.envs.fetch.known import FetchKnownDomain
    from selflearn.envs.fetch.unknown import FetchUnknownDomain

    return FetchKnownDomain() if name == "fetch-known" else FetchUnknownDomain()


def step_pairs(domain, n: int, rng: np.random.Generator) -> list:
    """n (model, state, action): states reached by 0 to 2 random policy steps, the policy's next action."""
    from selflearn.envs.fetch.guide import policy_action
    from selflearn.envs.fetch.scene import RUNNING, global_fields
    from selflearn.envs.fetch.transition import transition

    pairs = []
    while len(pairs) < n:
        model, s = domain.sample_problem(rng, world="analytic")
        for _ in range(int(rng.integers(0, 3))):
            sp, _ = transition(s[None], policy_action(s, rng)[None])
            if global_fields(sp[0])[1] != RUNNING:
                break
            s = sp[0]
        pairs.append((model, s, policy_action(s, rng)))
    return pairs


def filter_cases(domain, n: int, rng: np.random.Generator) -> list:
    """n (filter, belief, action, observation) of a first update with 100 particles (problems 100 + i, those
    whose first policy action does not end the episode)."""
    from selflearn.envs.fetch.guide import policy_action
    from selflearn.plan.belief import BootstrapFilter

    cases = []
    for i in range(20 * n):
        if len(cases) == n:
            break
        model, s = domain.sample_problem(np.random.default_rng(100 + i), world="analytic")
        pf = BootstrapFilter(model, 100)
        o = model.initial_observation(s, rng)
        b = pf.initial(o, rng)
        a = policy_action(s, rng)
        sp, o1, _, done = model.step(s, a, rng)
        if not done:
            cases.append((pf, b, a, o1))
    return cases


def plan_cases(domain, n: int, rng: np.random.Generator) -> list:
    """n (model, belief, executed history) of a first planning step from 100 particles (problems 200 + i)."""
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.model import ExecutedHistory

    cases = []
    for i in range(n):
        model, s = domain.sample_problem(np.random.default_rng(200 + i), world="analytic")
        o = model.initial_observation(s, rng)
        b = BootstrapFilter(model, 100).initial(o, rng)
        cases.append((model, b, ExecutedHistory(model.goal, model.action_dim, model.obs_dim, observations=[o])))
    return cases


def time_steps(pairs: list, rng: np.random.Generator) -> tuple[list[float], list[float]]:
    ts, tl = [], []
    for model, s, a in pairs:
        t0 = time.perf_counter()
        sp, o, r, done = model.step(s, a, rng)
        t1 = time.perf_counter()
        model.obs_lik(o, s, a, sp)
        t2 = time.perf_counter()
        ts.append(t1 - t0)
        tl.append(t2 - t0)
    return ts, tl


def time_filter(cases: list, rng: np.random.Generator) -> list[float]:
    tf = []
    for pf, b, a, o1 in cases:
        t0 = time.perf_counter()
        pf.update(b, a, o1, rng)
        tf.append(time.perf_counter() - t0)
    return tf


def time_plans(domain, cases: list, sims: int, seed: int = 0) -> tuple[list[float], int, float]:
    """Unguided POMCPOW (the domain's defaults, ``sims`` simulations) on each case, seeds seed + i:
    (wall seconds per plan, simulations done, seconds of search)."""
    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

    params = POMCPOWParams(**{**POMCPOW_DEFAULTS, "sims": sims})
    guide = domain.random_guide(params)
    tp, done, secs = [], 0, 0.0
    for i, (model, b, ex) in enumerate(cases):
        t0 = time.perf_counter()
        res = POMCPOW(params, guide).plan(model, b, ex, np.random.default_rng(seed + i))
        tp.append(time.perf_counter() - t0)
        done, secs = done + res.sims, secs + res.seconds
    return tp, done, secs


# ---- one tree, every figure ------------------------------------------------------------------------
def single(args) -> None:
    from selflearn.envs.fetch.mujoco_world import MujocoWorld, mujoco_version

    domain = _domain(args.domain)
    rng = np.random.default_rng(0)
    pairs = step_pairs(domain, args.repeats, rng)
    out: dict[str, object] = {"domain": args.domain, "machine": platform.machine(), "mujoco": mujoco_version()}
    time_steps(pairs[:2], np.random.default_rng(1))                 # warm-up: load the compiled kernels
    ts, tl = time_steps(pairs, rng)
    out["analytic_step"] = _stats(ts)
    out["step_plus_likelihood"] = _stats(tl)
    out["filter_update_100"] = _stats(time_filter(filter_cases(domain, min(20, args.repeats), rng), rng))
    tm, tb = [], []
    for model, s, a in pairs[: min(100, len(pairs))]:
        t0 = time.perf_counter()
        w = MujocoWorld(model, s)
        t1 = time.perf_counter()
        w.execute(a, rng)
        t2 = time.perf_counter()
        tb.append(t1 - t0)
        tm.append(t2 - t1)
    out["mujoco_execute"] = _stats(tm)
    out["mujoco_build_scene"] = _stats(tb)
    tp, done, secs = time_plans(domain, plan_cases(domain, args.plans, rng), args.sims)
    out["plan_step_100_sims"] = _stats(tp)
    out["plan_sims_per_second"] = done / secs if secs > 0 else float("inf")
    for key in ("analytic_step", "step_plus_likelihood", "filter_update_100", "mujoco_execute", "mujoco_build_scene",
                "plan_step_100_sims"):
        st = out[key]
        print(f"{args.domain:13s} {key:22s} median {st['median_ms']:9.3f} ms   p90 {st['p90_ms']:9.3f} ms"
              f"   (n={st['n']})")
    print(f"{args.domain:13s} {'plan_sims_per_second':22s} {out['plan_sims_per_second']:9.1f} simulations/s")
    if args.json:
        print(json.dumps(out))


# ---- side by side: a worker per tree, paired interleaved rounds -----------------------------------------
def serve(args) -> None:
    """Worker: build the cases once, warm up (compiled kernels), then one round per 'round' line on stdin,
    its figures as one JSON line on stdout."""
    domain = _domain(args.domain)
    rng = np.random.default_rng(0)
    pairs = step_pairs(domain, args.repeats, rng)
    fcases = filter_cases(domain, args.filters, rng)
    pcases = plan_cases(domain, args.plans, rng)
    time_steps(pairs[:2], np.random.default_rng(1))                 # warm-up: compile or load cached kernels
    time_plans(domain, pcases[:1], min(args.sims, 10), seed=99)
    print(json.dumps({"ready": True}), flush=True)
    r = 0
    while sys.stdin.readline().strip() == "round":
        r += 1
        ts, tl = time_steps(pairs, np.random.default_rng(10 + r))
        tf = time_filter(fcases, np.random.default_rng(20 + r)) if fcases else [float("nan")]
        tp, done, secs = time_plans(domain, pcases, args.sims, seed=1000)
        print(json.dumps({"analytic_step_ms": 1e3 * statistics.median(ts),
                          "step_plus_likelihood_ms": 1e3 * statistics.median(tl),
                          "filter_update_100_ms": 1e3 * statistics.median(tf),
                          "plan_step_100_sims_ms": 1e3 * statistics.median(tp),
                          "plan_sims_per_second": done / secs if secs > 0 else float("inf")}), flush=True)


def _src_of(checkout: Path) -> Path:
    for cand in (checkout / "src", checkout):
        if (cand / "selflearn").is_dir():
            return cand
    raise SystemExit(f"--baseline {checkout}: no selflearn package in it or in its src folder")


def _worker(src: Path, args) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--serve", "--domain", args.domain, "--repeats",
           str(args.repeats), "--filters", str(args.filters), "--plans", str(args.plans), "--sims", str(args.sims)]
    p = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    return p


def _ask(p: subprocess.Popen) -> dict:
    line = p.stdout.readline()
    if not line:
        raise SystemExit(f"a benchmark worker ended early (exit {p.wait()})")
    return json.loads(line)


def side_by_side(args) -> None:
    here, base = HERE_SRC, _src_of(args.baseline.resolve())
    workers = {"this": _worker(here, args), "baseline": _worker(base, args)}
    for p in workers.values():
        _ask(p)                                                      # ready
    rounds: dict[str, list[dict]] = {"this": [], "baseline": []}
    for r in range(args.rounds):
        order = ("this", "baseline") if r % 2 == 0 else ("baseline", "this")
        for side in order:                                           # one side at a time: no contention between them
            workers[side].stdin.write("round\n")
            workers[side].stdin.flush()
            rounds[side].append(_ask(workers[side]))
    for p in workers.values():
        p.stdin.close()
        p.wait()
    out = {"domain": args.domain, "baseline": str(base), "this": str(here), "rounds": args.rounds,
           "sizes": {"steps": args.repeats, "filter_updates": args.filters, "plans": args.plans, "sims": args.sims},
           "figures": {}}
    for key, larger_better in ROUND_FIGURES.items():
        a = [x[key] for x in rounds["this"]]
        b = [x[key] for x in rounds["baseline"]]
        ratio = [(x / y if larger_better else y / x) if x > 0 and y > 0 else float("nan") for x, y in zip(a, b)]
        out["figures"][key] = {"this": statistics.median(a), "baseline": statistics.median(b),
                               "ratio": statistics.median(ratio), "ratio_per_round": ratio}
    print(f"{args.domain}: this tree vs {base} ({args.rounds} paired rounds; ratio > 1: this tree faster)")
    for key, f in out["figures"].items():
        print(f"  {key:24s} this {f['this']:10.3f}   baseline {f['baseline']:10.3f}   ratio {f['ratio']:6.2f}x"
              f"   (rounds {min(f['ratio_per_round']):.2f}-{max(f['ratio_per_round']):.2f})")
    if args.json:
        print(json.dumps(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="fetch-known", choices=["fetch-known", "fetch-unknown"])
    ap.add_argument("--repeats", type=positive_int, default=None,
                    help="steps timed (default 300; 100 per round side by side)")
    ap.add_argument("--plans", type=positive_int, default=5, help="planning steps timed (per round side by side)")
    ap.add_argument("--sims", type=positive_int, default=100, help="simulations per planning step")
    ap.add_argument("--filters", type=positive_int, default=10, help="filter updates per round side by side")
    ap.add_argument("--baseline", type=Path, default=None, help="a checkout of another commit: side by side with it")
    ap.add_argument("--rounds", type=positive_int, default=7, help="paired rounds side by side")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.repeats is None:
        args.repeats = 300 if args.baseline is None and not args.serve else 100
    if args.serve:
        serve(args)
    elif args.baseline is not None:
        side_by_side(args)
    else:
        single(args)


if __name__ == "__main__":
    main()
