"""``selflearn fetch ...``: the object-fetching domains' own tools (PGP slides 2, 17, 20-22; docs/fetching.md).

    selflearn fetch check --domain fetch-known --pairs 1000 [--seed 0] [--json]

``check`` samples (state, action) pairs (states reached by the domain's random policy from sampled
problems, actions from that policy), steps each with the analytic model and with MuJoCo, and reports how
often the two agree on the outcome (feasible, fell, success), each kind of disagreement counted.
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
    """Agreement of the analytic fetch model with MuJoCo on (feasible, fell, success)."""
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
    print(f"{domain}: {res['pairs']} pairs (seed {seed}), MuJoCo {res['mujoco']}: "
          f"agreement {100 * res['agreement']:.1f} % on (feasible, fell, success)")
    for name, share in res["per_field"].items():
        print(f"  {name:9s} {100 * share:5.1f} %")
    for kind, n in res["disagreements"].items() or [("none", 0)]:
        print(f"  disagreement {kind}: {n}")
    print(f"  MuJoCo seconds per pair (scene build + execution): {res['mujoco_seconds_per_pair']:.4f}")
    if as_json:
        print(json.dumps(res))
