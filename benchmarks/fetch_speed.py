"""Object fetching speed (docs/fetching.md): the analytic generative step, the particle filter, MuJoCo execution.

    python benchmarks/fetch_speed.py [--domain fetch-known] [--repeats 300] [--json]

Figures, each on one core (numpy single-threaded as it is; torch is not involved):

* analytic step: ``model.step(s, a)`` (transition + ray-cast observation with noise) for policy actions
  in states reached by the domain's random policy; median and 90th percentile. Target <= 1 ms median.
* step + likelihood: one step plus ``obs_lik`` of the node's observation (what POMCPOW pays per simulated
  step in the tree).
* filter update: ``BootstrapFilter.update`` with 100 particles (step_batch, likelihoods, the image-based
  ``observation_proposal`` and the recovery test). Target <= 50 ms.
* MuJoCo execution: one executed action in the MuJoCo world (kinematic drag or placement, then 0.6 s
  of physics settling, then the ray-cast observation), and building a scene from a state.
* planning: one executed step of unguided POMCPOW at 100 simulations (the fetch defaults).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def _stats(ts: list[float]) -> dict[str, float]:
    a = np.asarray(ts) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "n": len(a)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="fetch-known", choices=["fetch-known", "fetch-unknown"])
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    from selflearn.envs.fetch.guide import policy_action
    from selflearn.envs.fetch.known import FetchKnownDomain
    from selflearn.envs.fetch.mujoco_world import MujocoWorld, mujoco_version
    from selflearn.envs.fetch.scene import RUNNING, global_fields
    from selflearn.envs.fetch.transition import transition
    from selflearn.envs.fetch.unknown import FetchUnknownDomain
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

    domain = FetchKnownDomain() if args.domain == "fetch-known" else FetchUnknownDomain()
    rng = np.random.default_rng(0)
    pairs = []
    while len(pairs) < args.repeats:
        model, s = domain.sample_problem(rng, world="analytic")
        for _ in range(int(rng.integers(0, 3))):
            sp, _ = transition(s[None], policy_action(s, rng)[None])
            if global_fields(sp[0])[1] != RUNNING:
                break
            s = sp[0]
        pairs.append((model, s, policy_action(s, rng)))
    out: dict[str, object] = {"domain": args.domain, "machine": platform.machine(), "mujoco": mujoco_version()}

    ts, tl = [], []
    for model, s, a in pairs:
        t0 = time.perf_counter()
        sp, o, r, done = model.step(s, a, rng)
        t1 = time.perf_counter()
        model.obs_lik(o, s, a, sp)
        t2 = time.perf_counter()
        ts.append(t1 - t0)
        tl.append(t2 - t0)
    out["analytic_step"] = _stats(ts)
    out["step_plus_likelihood"] = _stats(tl)

    tf = []
    for i in range(min(20, args.repeats)):
        model, s = domain.sample_problem(np.random.default_rng(100 + i), world="analytic")
        pf = BootstrapFilter(model, 100)
        o = model.initial_observation(s, rng)
        b = pf.initial(o, rng)
        a = policy_action(s, rng)
        sp, o1, _, done = model.step(s, a, rng)
        if done:
            continue
        t0 = time.perf_counter()
        pf.update(b, a, o1, rng)
        tf.append(time.perf_counter() - t0)
    out["filter_update_100"] = _stats(tf)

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

    tp = []
    params = POMCPOWParams(**POMCPOW_DEFAULTS)
    guide = domain.random_guide(params)
    for i in range(5):
        model, s = domain.sample_problem(np.random.default_rng(200 + i), world="analytic")
        o = model.initial_observation(s, rng)
        b = BootstrapFilter(model, 100).initial(o, rng)
        ex = ExecutedHistory(model.goal, model.action_dim, model.obs_dim, observations=[o])
        t0 = time.perf_counter()
        POMCPOW(params, guide).plan(model, b, ex, rng)
        tp.append(time.perf_counter() - t0)
    out["plan_step_100_sims"] = _stats(tp)

    for key in ("analytic_step", "step_plus_likelihood", "filter_update_100", "mujoco_execute", "mujoco_build_scene",
                "plan_step_100_sims"):
        st = out[key]
        print(f"{args.domain:13s} {key:22s} median {st['median_ms']:9.3f} ms   p90 {st['p90_ms']:9.3f} ms   (n={st['n']})")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
