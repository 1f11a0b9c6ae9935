"""Fetch action samplers (docs/fetching.md, issue 27): how many root children are infeasible in every particle.

    python benchmarks/fetch_samplers.py [--problems 20] [--steps 4] [--sims 100] [--domains fetch-known fetch-unknown]

For each domain and each problem seed (the episode seeds of ``plan.episode``: the same start state and
noise for any code version), the episode runs in the analytic world with unguided POMCPOW at the
domain's settings (the reference's: c = 100, k_a = k_o = 2.5, alpha_a = alpha_o = 0.15) for at most
``--steps`` executed steps. At every step's root the script counts the PICK and PLACE children and
those infeasible in every particle of the root belief b_t (the analytic transition on each particle:
failure kind "infeasible" everywhere); step 0 (the start state) and the later steps are reported
apart. It also counts the executed actions infeasible in every particle of b_t while a root child
was not, and the episode endings.

The script uses only interfaces that the code before issue 27's samplers also has, so the same file
measures both (run it once with the older package first on the import path).
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np


def everywhere_infeasible(b, a) -> bool:
    from selflearn.envs.fetch.scene import FAIL_INFEASIBLE, global_fields
    from selflearn.envs.fetch.transition import transition

    P = np.asarray(b.particles, dtype=float)
    SP, _ = transition(P, np.broadcast_to(np.asarray(a, dtype=float), (len(P), 4)))
    return bool((global_fields(SP)[:, 2] == FAIL_INFEASIBLE).all())


def run(domain_name: str, problems: int, steps: int, sims: int) -> dict:
    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    from selflearn.envs.fetch.known import FetchKnownDomain
    from selflearn.envs.fetch.unknown import FetchUnknownDomain
    from selflearn.envs.fetch.scene import FAILURE_NAMES, PICK, PLACE, global_fields
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.episode import episode_rngs
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

    domain = {"fetch-known": FetchKnownDomain, "fetch-unknown": FetchUnknownDomain}[domain_name]()
    params = POMCPOWParams.from_dict({**POMCPOW_DEFAULTS, "sims": sims})
    # (phase, kind) -> [children, infeasible in every particle]
    count: dict[tuple[str, int], list[int]] = {(ph, k): [0, 0] for ph in ("root", "later") for k in (PICK, PLACE)}
    executed_bad, executed_n, endings = 0, 0, Counter()
    for seed in range(problems):
        rng_problem, rng_env, rng_plan = episode_rngs(seed)
        model, s = domain.sample_problem(rng_problem, world="analytic")
        pf = BootstrapFilter(model, 100)
        o = model.initial_observation(s, rng_env)
        b = pf.initial(o, rng_plan)
        ex = ExecutedHistory(goal=np.asarray(model.goal, dtype=float), action_dim=model.action_dim,
                             obs_dim=model.obs_dim, observations=[o])
        ending = "running"
        for t in range(steps):
            res = POMCPOW(params, domain.random_guide()).plan(model, b, ex, rng_plan, keep_tree=True)
            phase = "root" if t == 0 else "later"
            bad_children = []
            for ha in res.tree.root.children:
                kind = PLACE if ha.a[0] >= 0.5 else PICK
                bad = everywhere_infeasible(b, ha.a)
                bad_children.append(bad)
                count[(phase, kind)][0] += 1
                count[(phase, kind)][1] += bad
            executed_n += 1
            if not all(bad_children) and everywhere_infeasible(b, res.action):
                executed_bad += 1
            a = res.action
            s, o, r, done = model.step(s, a, rng_env)
            ex.actions.append(a), ex.observations.append(o), ex.rewards.append(r)
            if done:
                g = global_fields(s)
                ending = "success" if model.is_success(s) else FAILURE_NAMES[int(g[2])]
                break
            b = pf.update(b, a, o, rng_plan)
        endings[ending] += 1
    return {"count": count, "executed_bad": executed_bad, "executed_n": executed_n, "endings": endings}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=20)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--sims", type=int, default=100)
    ap.add_argument("--domains", nargs="+", default=["fetch-known", "fetch-unknown"])
    args = ap.parse_args()
    from selflearn.envs.fetch.scene import PICK, PLACE

    import selflearn.envs.fetch.guide as guide
    new = hasattr(guide, "PLACE_TRIES")
    print(f"# sampler code: {'issue 27 (belief particle, feasible PLACE)' if new else 'before issue 27'}")
    for name in args.domains:
        t0 = time.perf_counter()
        out = run(name, args.problems, args.steps, args.sims)
        print(f"{name}: {args.problems} problems, at most {args.steps} steps, {args.sims} simulations "
              f"({time.perf_counter() - t0:.0f} s)")
        for phase, label in (("root", "start state (step 0)"), ("later", "steps 1..")):
            for kind, kname in ((PICK, "PICK"), (PLACE, "PLACE")):
                n, bad = out["count"][(phase, kind)]
                share = f"{100 * bad / n:5.1f} %" if n else "   - "
                print(f"  {label:22s} {kname:5s} children {n:4d}, infeasible in every particle {bad:4d} = {share}")
        print(f"  executed actions infeasible in every particle while a child was not: {out['executed_bad']} "
              f"of {out['executed_n']}")
        print("  endings: " + ", ".join(f"{k} {v}" for k, v in sorted(out["endings"].items())))


if __name__ == "__main__":
    main()
