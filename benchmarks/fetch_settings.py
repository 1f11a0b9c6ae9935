"""The fetch settings beyond the reference, measured on validation seeds (docs/fetching.md, deviations).

    python benchmarks/fetch_settings.py [--domain fetch-known] [--episodes 50] [--first-seed 10000] [--sims 100]

Unguided POMCPOW with the domain's settings, executed in MuJoCo, on validation seeds (10000 onward: the
committed sweep evaluates on 0-99, which nothing here touches), in variants on the same paired seeds. Prints
success, the infeasible endings and every ending per variant, and the paired differences of success and of
the infeasible endings of each variant against the first variant (McNemar). Each comparison is the one the
settings were chosen on, in the order they were made (docs/benchmarks.md), so ``PICK_BELIEF_SHARE`` is off
unless a variant sets it:

* no flag (round one): the reference's rules, the PICK margin alone (``guide.PICK_MARGIN`` = 1.5 cm against
  0), ``terminal_outcomes`` alone, and both;
* ``--pick-support N[,N...]`` (round two): margin and ``terminal_outcomes`` with and without
  ``guide.PICK_SUPPORT = N`` (PICK points that lie on the object in N further particles too);
  ``--belief-check``: with POMCPOW's ``belief_check`` off and on (the root children's failure share taken
  over the whole belief at execution); both flags together: the four combinations;
* round three, against the rules with ``PICK_SUPPORT`` as shipped: ``--pick-front D[,D...]``
  (``guide.PICK_FRONT = D``: PICK points at most D metres behind the object's front as the camera sees it),
  ``--pick-family-share S[,S...]`` (``guide.PICK_FAMILY_SHARE = S``: PICK points on the object in a particle
  of every shape family with at least that share of the belief too), ``--pick-belief-share S[,S...]``
  (``guide.PICK_BELIEF_SHARE = S``: PICK points on the object in particles holding at least that share of
  the node's whole belief, else the best of the tries; 1 is the shipped default since round three);
* ``--place-belief-share S[,S...]`` (round four), against the shipped defaults:
  ``guide.PLACE_BELIEF_SHARE = S`` (of the 10 PLACE candidates, the first feasible in that share of the
  node's whole belief, else the one feasible in the largest share).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

VARIANTS = {"reference rules": (0.0, False), "PICK margin only": (None, False),
            "terminal_outcomes only": (0.0, True), "both (the defaults)": (None, True)}


def run_variant(domain_name: str, seeds: range, sims: int, margin: float | None, terminal: bool,
                support: int = 0, check: bool | None = None, guide_settings: dict | None = None) -> list[str]:
    """The endings of unguided POMCPOW's episodes on ``seeds``; ``margin`` None keeps ``PICK_MARGIN``,
    ``guide_settings`` sets further constants of ``envs.fetch.guide`` (by name) for the run;
    ``PICK_BELIEF_SHARE`` is off unless it sets it (every comparison here was first made without it)."""
    from selflearn.envs.fetch import guide
    from selflearn.partB.evaluator import domain_params
    from selflearn.partB.fetch_report import ending
    from selflearn.plan import get_domain
    from selflearn.plan.episode import run_episode

    settings = {"PICK_MARGIN": guide.PICK_MARGIN if margin is None else margin, "PICK_SUPPORT": support,
                "PICK_BELIEF_SHARE": None, **(guide_settings or {})}
    shipped = {name: getattr(guide, name) for name in settings}
    for name, value in settings.items():
        setattr(guide, name, value)
    try:
        domain = get_domain(domain_name)
        over = {"terminal_outcomes": terminal} | ({} if check is None else {"belief_check": check})
        params = domain_params(domain_name, over, sims)
        return [ending({"path": run_episode(domain, s, params, domain.random_guide(params)).states.tolist()})
                for s in seeds]
    finally:
        for name, value in shipped.items():
            setattr(guide, name, value)


def _floats(text: str) -> list[float]:
    """A comma-separated list of numbers."""
    return [float(x) for x in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="fetch-known", choices=["fetch-known", "fetch-unknown"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=10000)
    ap.add_argument("--sims", type=int, default=100)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--pick-support", type=lambda v: [int(x) for x in v.split(",")], default=[],
                    help="compare the defaults against the defaults with guide.PICK_SUPPORT = N, for each N of a "
                         "comma-separated list (instead of the four variants above)")
    ap.add_argument("--belief-check", action="store_true",
                    help="compare the defaults with belief_check off and on (with --pick-support: all four)")
    for flag, constant, against in (("--pick-front", "PICK_FRONT", "the round-two rules"),
                                    ("--pick-family-share", "PICK_FAMILY_SHARE", "the round-two rules"),
                                    ("--pick-belief-share", "PICK_BELIEF_SHARE", "the round-two rules"),
                                    ("--place-belief-share", "PLACE_BELIEF_SHARE", "the shipped defaults")):
        ap.add_argument(flag, type=_floats, default=[],
                        help=f"compare {against} against them with guide.{constant} = V, for each V of a "
                             "comma-separated list")
    args = ap.parse_args()
    from selflearn.runs.stats import mcnemar_exact

    seeds = range(args.first_seed, args.first_seed + args.episodes)
    if args.place_belief_share:
        from selflearn.envs.fetch import guide
        reference = "the defaults"
        shipped = {"PICK_BELIEF_SHARE": guide.PICK_BELIEF_SHARE}
        variants = {reference: (None, True, guide.PICK_SUPPORT, None, shipped)}
        for share in args.place_belief_share:
            variants[f"PLACE_BELIEF_SHARE = {share:g}"] = (None, True, guide.PICK_SUPPORT, None,
                                                          {**shipped, "PLACE_BELIEF_SHARE": share})
    elif args.pick_front or args.pick_family_share or args.pick_belief_share:
        from selflearn.envs.fetch.guide import PICK_SUPPORT
        reference = f"PICK_SUPPORT = {PICK_SUPPORT}"
        variants = {reference: (None, True, PICK_SUPPORT, None, {"PICK_FRONT": 0.0, "PICK_FAMILY_SHARE": None,
                                                                       "PICK_BELIEF_SHARE": None})}
        for d in args.pick_front:
            variants[f"PICK_FRONT = {d:g}"] = (None, True, PICK_SUPPORT, None, {"PICK_FRONT": d})
        for share in args.pick_family_share:
            variants[f"PICK_FAMILY_SHARE = {share:g}"] = (None, True, PICK_SUPPORT, None, {"PICK_FAMILY_SHARE": share})
        for share in args.pick_belief_share:
            variants[f"PICK_BELIEF_SHARE = {share:g}"] = (None, True, PICK_SUPPORT, None, {"PICK_BELIEF_SHARE": share})
    elif args.pick_support or args.belief_check:
        reference = "the defaults, belief_check off" if args.belief_check else "the defaults"
        variants = {reference: (None, True, 0, False if args.belief_check else None)}
        for n in args.pick_support:
            variants[f"PICK_SUPPORT = {n}"] = (None, True, n, False if args.belief_check else None)
        if args.belief_check:
            variants["belief_check on"] = (None, True, 0, True)
            for n in args.pick_support:
                variants[f"belief_check on, PICK_SUPPORT = {n}"] = (None, True, n, True)
    else:
        variants = {name: (m, t, 0, None) for name, (m, t) in VARIANTS.items()}
        reference = "reference rules"
    ends = {name: run_variant(args.domain, seeds, args.sims, *v) for name, v in variants.items()}
    base = [e == "success" for e in ends[reference]]
    base_infeasible = [e == "infeasible" for e in ends[reference]]
    print(f"{args.domain}: unguided POMCPOW at {args.sims} simulations, seeds {seeds.start}-{seeds.stop - 1}, MuJoCo")
    print(f"| variant | success | infeasible endings | endings | success vs {reference} (paired) "
          f"| infeasible endings vs {reference} (paired) |")
    print("|---|---|---|---|---|---|")
    out = {}
    for name, e in ends.items():
        won, infeasible = [x == "success" for x in e], [x == "infeasible" for x in e]
        n = len(e)
        print(f"| {name} | {100 * sum(won) / n:.0f} % | {100 * sum(infeasible) / n:.0f} % | {dict(Counter(e))} "
              f"| {100 * (sum(won) - sum(base)) / n:+.0f} points, {mcnemar_exact(won, base).text()} "
              f"| {100 * (sum(infeasible) - sum(base_infeasible)) / n:+.0f} points, "
              f"{mcnemar_exact(infeasible, base_infeasible).text()} |")
        out[name] = dict(Counter(e))
    if args.json:
        print(json.dumps({"domain": args.domain, "seeds": [seeds.start, seeds.stop - 1], "sims": args.sims,
                          "endings": out, "per_seed": ends}))


if __name__ == "__main__":
    main()
