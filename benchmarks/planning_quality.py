"""Planning quality: unguided POMCPOW on light-dark over the simulation sweep (issue 5, PGP slides 17-22).

    python benchmarks/planning_quality.py [--episodes 100] [--sims 1,10,20,40,60,80,100,1000]
                                          [--hint both|on|off] [--workers 2] [--store results/partB.sqlite]

Prints, per first-step-hint setting, the sweep's table (success rate, steps of successful episodes,
return, planning time per step, simulations per second; standard errors) next to the reference code's
unguided figures measured with the hint on (2% at 10 sims, 41% +-5% at 100, about 82% at 1000), and the
ratio ours / reference. Episodes go through the results store, so a rerun only runs what is missing.

``--reference-filter SIMS`` is the ablation that explains the gap at large budgets: the same episodes
(paired seeds, hint on) with the reference code's particle filter instead of ours, i.e. the observation
noise of the *true* next state used for every particle, multinomial resampling at every step, weights
not in log space and no recovery (an episode whose weights all underflow counts as a failure, where the
reference crashes).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from selflearn.partB import evaluator as P
from selflearn.runs.executor import make_executor
from selflearn.runs.store import ResultsStore

REFERENCE = {10: 0.02, 100: 0.41, 1000: 0.82}  # the reference's unguided POMCPOW, hint on (issue 5)


def reference_filter_episode(seed: int, sims: int, n_particles: int = 100) -> dict:
    """One episode planned by our POMCPOW (hint on) but filtered the way the reference code filters."""
    from selflearn.envs.lightdark import noise_var
    from selflearn.partB.evaluator import get_domain  # the layer that discovers the domains
    from selflearn.plan.belief import ParticleBelief
    from selflearn.plan.episode import episode_rngs
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

    rng_problem, rng_env, rng_plan = episode_rngs(seed)
    model, s = get_domain("lightdark").sample_problem(rng_problem)
    planner = POMCPOW(POMCPOWParams(sims=sims, first_step_hint=True))
    o = model.initial_observation(s, rng_env)
    particles = model.initial_belief(n_particles, rng_plan)
    executed = ExecutedHistory(goal=model.goal, action_dim=2, obs_dim=2, observations=[o])
    underflow = False
    for _ in range(model.horizon):
        a = planner.plan(model, ParticleBelief.uniform(particles), executed, rng_plan).action
        s, o, r, done = model.step(s, a, rng_env)
        executed.actions.append(a), executed.observations.append(o), executed.rewards.append(r)
        if done:
            break
        particles = particles + model.clip_action(a)
        var = noise_var(float(s[0]))                                  # the TRUE state's noise (reference)
        w = np.exp(-0.5 * np.sum((particles - o) ** 2, axis=1) / var)  # no log space
        if not w.sum() > 0:                                           # the reference crashes here
            underflow = True
            break
        particles = particles[rng_plan.choice(n_particles, n_particles, p=w / w.sum())]  # resample every step
    return {"success": bool(done and model.is_success(s)), "steps": len(executed.actions), "underflow": underflow}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--sims", default=",".join(map(str, P.SWEEP_SIMS)))
    ap.add_argument("--hint", choices=("both", "on", "off"), default="both")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--store", default=str(P.DEFAULT_STORE))
    ap.add_argument("--reference-filter", type=int, default=None, metavar="SIMS",
                    help="only run the reference-filter ablation at this budget (hint on)")
    args = ap.parse_args()
    if args.reference_filter is not None:
        t0 = time.perf_counter()
        eps = [reference_filter_episode(args.seed + i, args.reference_filter) for i in range(args.episodes)]
        succ = np.array([e["success"] for e in eps], dtype=float)
        steps = [e["steps"] for e in eps if e["success"]]
        print(f"reference-style filter, {args.reference_filter} sims, hint on, {args.episodes} episodes "
              f"(seeds {args.seed}..{args.seed + args.episodes - 1}): success {100 * succ.mean():.0f} "
              f"± {100 * np.sqrt(succ.mean() * (1 - succ.mean()) / len(succ)):.0f} %, "
              f"steps of successes {np.mean(steps) if steps else float('nan'):.1f}, "
              f"weights underflowed in {sum(e['underflow'] for e in eps)} episodes "
              f"({time.perf_counter() - t0:.0f} s)")
        return
    sims = [int(s) for s in args.sims.split(",")]
    hints = {"both": (True, False), "on": (True,), "off": (False,)}[args.hint]
    executor = make_executor(args.workers)
    with ResultsStore(args.store) as store:
        for hint in hints:
            params = P.parse_params({"first_step_hint": hint})
            configs = P.plan_configs("lightdark", "pomcpow", sims, args.episodes, args.seed, params)
            t0 = time.perf_counter()
            P.evaluate(store, configs, executor)
            rows = P.summarise(store, configs)
            print(f"\n## unguided POMCPOW on light-dark, first-step hint {'on' if hint else 'off'} "
                  f"({args.episodes} paired episodes per point, seeds {args.seed}..{args.seed + args.episodes - 1}; "
                  f"{time.perf_counter() - t0:.0f} s wall for what was not stored yet)\n")
            print(P.format_table(rows))
            print("\n| sims | ours success % | reference % (hint on) | ours / reference |\n|---|---|---|---|")
            for r in rows:
                if r["sims"] in REFERENCE:
                    ref = REFERENCE[r["sims"]]
                    print(f"| {r['sims']} | {100 * r['success_rate']:.0f} ± {100 * r['success_se']:.0f} | {100 * ref:.0f} "
                          f"| {r['success_rate'] / ref:.2f} |")


if __name__ == "__main__":
    main()
