"""``selflearn fetch ...``: the object-fetching domains' own tools (PGP slides 2, 17, 20-22; docs/fetching.md).

    selflearn fetch check --domain fetch-known --pairs 1000 [--seed 0] [--json]

``check`` samples (state, action) pairs (states reached by 0-3 random policy steps from sampled
problems; actions: 40 % the random policy's, 20 % PICKs on the target's top face, 20 % PICKs near a top
face's edge, 20 % PLACEs next to another object), steps each with the analytic model and with MuJoCo,
and prints, per outcome class (feasible, fell, rash fetch, success, non-target in goal, bystander moved
> 1 cm, and the same on PICK pairs only), the model's precision and recall against MuJoCo, the agreement on all classes (and on the
earlier triple feasible, fell, success), and the share of MuJoCo images whose likelihood under the
model's predicted state is below 1e-5.
"""

from __future__ import annotations

import json

import typer

from selflearn.cli.app import app
from selflearn.core.errors import UserError

fetch_app = typer.Typer(help="Object fetching: check the analytic model against MuJoCo.", no_args_is_help=True)
app.add_typer(fetch_app, name="fetch")

FETCH_DOMAINS = ("fetch-known", "fetch-unknown")


@fetch_app.command("check")
def check(
    domain: str = typer.Option("fetch-known", "--domain", help="fetch-known or fetch-unknown"),
    pairs: int = typer.Option(1000, "--pairs", help="(state, action) pairs to compare"),
    seed: int = typer.Option(0, "--seed", help="seed of the sampled pairs"),
    as_json: bool = typer.Option(False, "--json", help="last stdout line: one JSON object"),
) -> None:
    """Agreement of the analytic fetch model with MuJoCo, per outcome class (precision, recall)."""
    from selflearn.envs.fetch.mujoco_world import check_agreement, mujoco_version
    from selflearn.plan import get_domain
    from selflearn.plan.registry import DOMAINS
    from selflearn.core.progress import progress

    if domain not in FETCH_DOMAINS:
        raise UserError(f"unknown fetch domain {domain!r}; choose one of: {', '.join(FETCH_DOMAINS)}")
    if pairs < 1:
        raise UserError(f"--pairs must be >= 1, got {pairs}")
    from selflearn.core.limits import check_seed

    check_seed(seed)
    DOMAINS.discover("selflearn.envs")
    dom = get_domain(domain)
    with progress(f"{domain}: analytic vs MuJoCo", pairs) as bar:
        res = check_agreement(dom, pairs, seed, progress=lambda i: bar.update(i))
    res["mujoco"] = mujoco_version()
    print(f"{domain}: {res['pairs']} pairs (seed {seed}), MuJoCo {res['mujoco']}: agreement "
          f"{100 * res['agreement']:.1f} % on all classes, {100 * res['agreement_feasible_fell_success']:.1f} % "
          f"on (feasible, fell, success)")
    kinds = ", ".join(f"{k} {v['pairs']}" for k, v in res["by_kind"].items())
    print(f"  pairs: {kinds}")
    print(f"  {'class (model vs MuJoCo)':26s} {'MuJoCo yes':>10s} {'model yes':>9s} {'precision':>9s} {'recall':>7s} {'false pos.':>10s}")
    pct = lambda v: "-" if v is None else f"{100 * v:.1f} %"  # noqa: E731
    for name, c in res["classes"].items():
        print(f"  {name:26s} {c['tp'] + c['fn']:10d} {c['tp'] + c['fp']:9d} {pct(c['precision']):>9s} "
              f"{pct(c['recall']):>7s} {pct(c['false_positive_rate']):>10s}")
    print(f"  MuJoCo images with likelihood < 1e-5 under the model's prediction: {100 * res['unexplained_images']:.1f} %")
    for kind, n in res["disagreements"].items() or [("none", 0)]:
        print(f"  disagreement {kind}: {n}")
    print(f"  MuJoCo seconds per pair (scene build + execution): {res['mujoco_seconds_per_pair']:.4f}")
    if as_json:
        print(json.dumps(res))
