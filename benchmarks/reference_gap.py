"""Unguided POMCPOW against the PGP reference code: one ablation per difference found in its planner.

    python benchmarks/reference_gap.py --variant base --sims 1000 [--episodes 100] [--out results/reference_gap]
    python benchmarks/reference_gap.py --report [--out results/reference_gap]

Reading the reference's light-dark POMCPOW (iMSquared/PGP, the planner that collected its data) beside
ours, these are the differences in the planner and the filter; each ``--variant`` switches on one of
them (all with the first-step hint on, the setting of the reference's figures), on the same paired
seeds (0..episodes-1, ``selflearn.plan.episode.episode_rngs``):

* ``base``: ours as it is (k_a = 0.5, UCB with log N(h), our particle filter).
* ``ka2``: action widening with k_a = 2 (alpha_a = 1/2), the default of the reference's
  ``_ActionProgWiden`` (the reference's light-dark settings give k_a = 0.5): about 4x more actions per node.
* ``ucb1``: UCB with log(N(h) + 1) instead of log N(h), as the reference's ``_ucb``.
* ``reffilter``: the reference's bootstrap filter (the true state's noise for every particle,
  multinomial resampling at every step, weights not in log space, no recovery, b0 not conditioned on
  o_0; an episode whose weights all underflow counts as a failure, where the reference crashes).
* ``hintall``: a hypothesis, NOT something we found in the code we could read: the hinted sampler
  (length U[1, 2], angle within +-60 degrees of +x) used for every action of the first executed
  step's search, tree nodes below the root and rollouts included, not only at the root.
* ``reference``: ka2 + ucb1 + reffilter together (what the reference does, as far as we read it).

Differences checked and found equivalent (no ablation): the existing observation child is picked
uniformly in the reference (its "M(hao)" is a FIXME) and in proportion to generation counts in ours,
which is the same for continuous observations (every child was generated once); the tree depth counts
from the episode start in both; in-tree beliefs weight s' by Z(o | s') of the particle's own state in
both; a simulation that enters the goal stops with the goal reward in both.

``--report`` prints, per budget, each variant's success and steps with a paired interval against
``base`` (``selflearn.runs.stats``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

VARIANTS = ("base", "ka2", "ucb1", "reffilter", "hintall", "reference")


def _ucb_log_n_plus_1(h, c, rng):
    """The reference's UCB1: Q + c sqrt(log(N(h) + 1) / N(ha)), unvisited first, first of equals."""
    ltn = math.log(h.total_n + 1)
    best_val, best = -math.inf, None
    for ha in h.children:
        val = math.inf if ha.n == 0 else ha.q + c * math.sqrt(ltn / ha.n)
        if val > best_val:
            best_val, best = val, ha
    return best


class HintEverywhereGuide:
    """Unguided POMCPOW whose every sample during the first executed step's search uses the hint."""

    def begin_step(self, tree) -> None:
        pass

    def propose_action(self, node, rng):
        return node.tree.model.sample_action(rng, hint=node.tree.executed.step == 0)

    def value(self, node, state, rng):
        from selflearn.plan.guide import random_rollout
        from selflearn.plan.model import Rollout

        model = node.tree.model
        if node.tree.executed.step != 0:
            return random_rollout(model, state, node.steps_left, rng, False)
        value, s = 0.0, state
        for k in range(node.steps_left):
            s, _o, r, done = model.step(s, model.sample_action(rng, hint=True), rng)
            value += r
            if done:
                return Rollout(value, k + 1, bool(model.is_success(s)))
        return Rollout(value, node.steps_left, False)


def _reference_filter(model, particles, s_true, a, o, rng):
    """The reference's update: particles move, weights from the TRUE state's noise, resample every step."""
    from selflearn.envs.lightdark import noise_var

    particles = particles + model.clip_action(a)
    var = noise_var(float(s_true[0]))
    w = np.exp(-0.5 * np.sum((particles - o) ** 2, axis=1) / var)
    if not w.sum() > 0:
        return None
    return particles[rng.choice(len(particles), len(particles), p=w / w.sum())]


def episode(variant: str, seed: int, sims: int, n_particles: int = 100) -> dict:
    """One paired episode of ``variant`` (hint on) -> success, steps, return."""
    from selflearn.partB.evaluator import get_domain  # the layer that discovers the domains
    from selflearn.plan import pomcpow as pomcpow_module
    from selflearn.plan.belief import BootstrapFilter, ParticleBelief
    from selflearn.plan.episode import episode_rngs
    from selflearn.plan.model import ExecutedHistory

    if variant in ("ucb1", "reference"):
        pomcpow_module.select_ucb = _ucb_log_n_plus_1  # this process runs one variant only
    k_a = 2.0 if variant in ("ka2", "reference") else 0.5
    params = pomcpow_module.POMCPOWParams(sims=sims, first_step_hint=True, k_a=k_a)
    guide = HintEverywhereGuide() if variant == "hintall" else None
    ref_filter = variant in ("reffilter", "reference")
    rng_problem, rng_env, rng_plan = episode_rngs(seed)
    model, s = get_domain("lightdark").sample_problem(rng_problem)
    planner = pomcpow_module.POMCPOW(params, guide)
    o = model.initial_observation(s, rng_env)
    if ref_filter:
        particles, belief = model.initial_belief(n_particles, rng_plan), None
    else:
        pf = BootstrapFilter(model, n_particles)
        belief = pf.initial(o, rng_plan)
    executed = ExecutedHistory(goal=model.goal, action_dim=2, obs_dim=2, observations=[o])
    done, ret, underflow = False, 0.0, False
    for _ in range(model.horizon):
        b = ParticleBelief.uniform(particles) if ref_filter else belief
        a = planner.plan(model, b, executed, rng_plan).action
        s, o, r, done = model.step(s, a, rng_env)
        executed.actions.append(a), executed.observations.append(o), executed.rewards.append(float(r))
        ret += float(r)
        if done:
            break
        if ref_filter:
            particles = _reference_filter(model, particles, s, a, o, rng_plan)
            if particles is None:
                underflow = True
                break
        else:
            belief = pf.update(belief, a, o, rng_plan)
    return {"seed": seed, "success": bool(done and model.is_success(s)), "steps": len(executed.actions),
            "return": ret, "underflow": underflow}


def run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{args.variant}_{args.sims}.jsonl"
    done = {json.loads(line)["seed"] for line in path.read_text().splitlines()} if path.exists() else set()
    t0 = time.perf_counter()
    with path.open("a") as f:
        for seed in range(args.seed, args.seed + args.episodes):
            if seed in done:
                continue
            f.write(json.dumps(episode(args.variant, seed, args.sims)) + "\n")
            f.flush()
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    print(f"{args.variant} @ {args.sims} sims: {len(rows)} episodes, success {np.mean([r['success'] for r in rows]):.0%} "
          f"({time.perf_counter() - t0:.0f} s)")


def report(args) -> None:
    from selflearn.runs.stats import compare_success, steps_difference, verdict

    out = Path(args.out)
    runs: dict[tuple[str, int], dict[int, dict]] = {}
    for p in sorted(out.glob("*.jsonl")):
        variant, sims = p.stem.rsplit("_", 1)
        runs[(variant, int(sims))] = {r["seed"]: r for r in map(json.loads, p.read_text().splitlines())}
    for sims in sorted({s for _, s in runs}):
        base = runs.get(("base", sims))
        print(f"\n### {sims} simulations per step (hint on)\n")
        print("| variant | episodes | success % | steps of successes | success - base (paired) | steps - base, both succeeded |")
        print("|---|---|---|---|---|---|")
        for v in VARIANTS:
            r = runs.get((v, sims))
            if r is None:
                continue
            succ = np.array([x["success"] for x in r.values()], float)
            steps = [x["steps"] for x in r.values() if x["success"]]
            cmp_s = cmp_t = ""
            if base is not None and v != "base":
                seeds = sorted(set(r) & set(base))
                sa = np.array([r[i]["success"] for i in seeds]); sb = np.array([base[i]["success"] for i in seeds])
                ta = np.array([r[i]["steps"] for i in seeds], float); tb = np.array([base[i]["steps"] for i in seeds], float)
                cmp_s = str(compare_success(sa, sb)[2])
                cmp_t = str(verdict(steps_difference(ta, sa, tb, sb), higher_is_better=False, unit="steps"))
            print(f"| {v} | {len(r)} | {100 * succ.mean():.0f} | {np.mean(steps) if steps else float('nan'):.1f} | {cmp_s} | {cmp_t} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", choices=VARIANTS)
    ap.add_argument("--sims", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/reference_gap")
    ap.add_argument("--report", action="store_true")
    args = ap.parse_args()
    if args.report:
        report(args)
    elif args.variant:
        run(args)
    else:
        ap.error("give --variant or --report")


if __name__ == "__main__":
    main()
