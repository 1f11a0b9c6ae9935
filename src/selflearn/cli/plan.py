"""``selflearn plan``: evaluate a planner on a POMDP domain (Part B, issue 5).

    selflearn plan --domain lightdark --planner pomcpow --sims 100 --episodes 100 [--seed S] [--workers W]
                   [--json] [--plot DIR] [--model DIR] [--param c=10 --param k_o=2] [--hint] [--store PATH]
                   [--world analytic|mujoco|module:Class]

``--domain`` and ``--planner`` take a registered name (``selflearn.plan.registry``) or a user's
``module:Class`` domain / ``module:factory`` planner (the module must be importable: installed, or on
``PYTHONPATH``). ``--sims`` takes one budget, a comma list (``1,10,100``) or ``sweep``
(1,10,20,40,60,80,100,1000).
``--world`` chooses where the executed actions run: on the fetching domains in the MuJoCo scene
(``mujoco``, the default), in the analytic model (``analytic``), or in a world of the user's named
``module:Class`` (a real robot's perception and controller, ``selflearn.plan.world``; docs/fetching.md,
'A world of your own (a real robot)'); light-dark has only ``analytic``. The store keys an episode by its
world's name (``mujoco``, the default, keeps the keys of runs without the flag).
Budgets beyond any machine are refused before any work, with the limit and why (docs/planning.md,
'Budgets'): at most 10^7 simulations per step, 10^6 episodes per budget, a search tree and a particle
filter that fit in memory; counts may be written ``1e6``. A domain that breaks the model protocol is one
line naming the member (exit 2) and leaves no row in the store.
Episodes are stored in the results store (one row per episode), so a rerun skips finished episodes.
With ``--json`` the last stdout line is one JSON object (success_rate, mean_steps, mean_return,
sims_per_second, episodes, ...; for several budgets those of the largest, and ``points`` for all).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer

from selflearn.cli.app import app, deadline_from_hours
from selflearn.core.errors import UserError


def whole_number(text: object) -> int | None:
    """A count written as ``100``, ``1_000`` or ``1e6`` as an int; None when it is no whole number."""
    if isinstance(text, int) and not isinstance(text, bool):
        return text
    s = str(text).strip().replace("_", "")
    try:
        return int(s)
    except ValueError:
        pass
    try:
        x = float(s)
    except ValueError:
        return None
    return int(x) if math.isfinite(x) and x.is_integer() else None


def count(text: object) -> int:
    """Typer parser of a count flag (``--episodes``, ``--particles``): a whole number, also written ``1e6``,
    so that an impossible budget such as ``1e20`` reaches its limit check (and its message) instead of a
    type error; the limits themselves are checked where the run is built (``selflearn.plan.budget``)."""
    n = whole_number(text)
    if n is None:
        raise typer.BadParameter(f"{text!r} is not a whole number (write e.g. 100 or 1e3)")
    return n


def parse_sims(text: str) -> list[int]:
    from selflearn.partB.evaluator import SWEEP_SIMS
    from selflearn.plan.budget import check_sims

    if text.strip().lower() == "sweep":
        return list(SWEEP_SIMS)
    out = []
    for part in text.split(","):
        n = whole_number(part)
        if n is None:
            raise UserError(f"--sims {text!r}: expected positive integers like 100 or 10,100, or 'sweep'")
        if n < 1:
            raise UserError(f"--sims must be positive, got {n}")
        out.append(check_sims(n))
    return sorted(set(out))


def _no_trajectory(world: str | None) -> str | None:
    """Why ``--plot`` draws no trajectory for ``world`` (the picture plans the episode again, with its
    beliefs): a world of the user's that is not set to the start state (a real robot: its episode cannot
    be repeated), else None."""
    if world is None or ":" not in world:
        return None
    from selflearn.plan.world import load_world_class, sets_state

    if not sets_state(load_world_class(world)):
        return (f"world {world} is not set to the start state (sets_state = False), so its episode cannot be "
                f"run again to be drawn")
    return None


def _file_part(name: str) -> str:
    """A registered name as it is, a ``module:Name`` reference as ``Name`` (file names stay plain)."""
    return name.rpartition(":")[2]


@app.command("plan")
def plan(
    domain: str = typer.Option("lightdark", "--domain", help="POMDP domain: a registered name or module:Class"),
    planner: str = typer.Option("pomcpow", "--planner",
                                help="pomcpow, a learned planner (igp, sf-pgp, pgp) with --model, or module:factory"),
    sims: str = typer.Option("100", "--sims",
                             help="simulations per step: N, a list N1,N2,... or 'sweep' (at most 10^7 each)"),
    episodes: int = typer.Option(100, "--episodes", parser=count, metavar="INTEGER",
                                 help="episodes per budget (paired seeds seed..seed+E-1; at most 10^6)"),
    seed: int = typer.Option(0, "--seed", help="first episode seed"),
    workers: int = typer.Option(1, "--workers", help="worker processes"),
    ray_address: str = typer.Option(None, "--ray-address", help="run the episodes on a Ray cluster"),
    as_json: bool = typer.Option(False, "--json", help="last stdout line: one JSON object"),
    plot: Path = typer.Option(None, "--plot", help="directory for the sweep and trajectory PNGs"),
    model: Path = typer.Option(None, "--model", help="model directory of a learned planner"),
    param: list[str] = typer.Option([], "--param", "-p", help="POMCPOW parameter NAME=VALUE (c, k_a, alpha_a, k_o, alpha_o, max_depth, time_budget, first_step_hint)"),
    hint: bool = typer.Option(False, "--hint", help="the reference's first-step action hint (towards the light)"),
    particles: int = typer.Option(100, "--particles", parser=count, metavar="INTEGER",
                                  help="particles of the belief (the filter must fit in memory)"),
    store: Path = typer.Option(None, "--store", help="SQLite results store (default results/partB.sqlite)"),
    world: str = typer.Option(None, "--world", help="where executed actions run: mujoco (fetch domains' default), "
                                                    "analytic (the model itself; light-dark's only world), or "
                                                    "module:Class, a world of your own (a real robot)"),
    max_hours: float = typer.Option(None, "--max-hours", help="finish within this many hours from now: start no "
                                    "episode that, by the stored times of the same planner and budget, would end "
                                    "later (running ones finish and are stored; rerun the same command to go on)"),
) -> None:
    """Evaluate a planner: success rate, steps, return, planning time (paired seeds, results stored)."""
    from rich.console import Console

    from selflearn.partB import evaluator as P
    from selflearn.runs.executor import make_executor
    from selflearn.partB.fetch_report import outcomes_section
    from selflearn.runs.store import ResultsStore

    from selflearn.core.fileio import check_output_dir

    budgets = parse_sims(sims)
    deadline = deadline_from_hours(max_hours)
    if plot is not None:
        check_output_dir(plot, "--plot")
    params = P.parse_params(P.domain_defaults(domain, planner) + list(param) + (["first_step_hint=1"] if hint else []))
    configs = P.plan_configs(domain, planner, budgets, episodes, seed, params,
                             None if model is None else str(model), particles, world)
    executor = make_executor(workers, ray_address)
    with ResultsStore(store or P.DEFAULT_STORE) as st:
        summary = P.evaluate(st, configs, executor, deadline=deadline)
        rows = P.summarise(st, configs)
        endings = outcomes_section(st, configs, domain)          # fetching domains: how episodes ended
        traj_config = next(c for c in configs if c["params"]["sims"] == budgets[-1])
        traj_stored = P.stored_results(st, [traj_config]) if plot is not None else {}
    failed = summary.failed
    console = Console(stderr=as_json, soft_wrap=True)
    console.print(f"results store {st.path}: {summary.skipped} of {summary.total} episode(s) reused from earlier runs, "
                  f"{summary.ran} run now" + (f", {summary.elsewhere} by another process" if summary.elsewhere else "")
                  + (f"; {summary.held_back} not started: they would have ended after --max-hours {max_hours:g} "
                     f"(rerun the same command to run them)" if summary.held_back else ""),
                  markup=False, highlight=False)
    console.print(P.format_table(rows))
    if endings:
        console.print("\n".join(endings), markup=False, highlight=False)
    if failed:
        console.print(f"[red]{failed} episode(s) failed; see the store's error column[/red]")
    if plot is not None:
        plot = Path(plot)
        tag = "_hint" if params.first_step_hint else ""
        name = f"{_file_part(domain)}_{_file_part(planner)}{tag}"
        P.plot_sweep(rows, plot / f"plan_{name}.png",
                     title=f"{domain}: {planner}, first-step hint {'on' if params.first_step_hint else 'off'}")
        import numpy as np

        skip = _no_trajectory(world)
        ep = None if skip else P.trajectory_episode(traj_config, traj_stored)   # from its stored row where it can
        if ep is not None and not np.isfinite(np.asarray(ep.states, dtype=float)).all():
            skip = f"world {world} did not report the whole state, which the picture draws"
        if skip:
            console.print(f"no trajectory picture: {skip}", markup=False, highlight=False)
        else:
            P.plot_trajectory(ep, plot / f"trajectory_{name}_{budgets[-1]}sims_seed{ep.seed}.png",
                              title=f"{planner}, {budgets[-1]} sims/step, seed {ep.seed}: "
                                    f"{'success' if ep.success else 'failure'} in {ep.steps} steps", domain=domain)
        console.print(f"plots written to {plot}")
    if as_json:
        clean = lambda v: None if isinstance(v, float) and not math.isfinite(v) else v  # noqa: E731
        points = [{k: clean(v) for k, v in r.items()} for r in rows]
        last = points[-1] if points else {}
        print(json.dumps({**last, "domain": domain, "params": params.to_dict() | {"sims": last.get("sims")},
                          "failed": failed, "points": points}))
    if failed:
        raise typer.Exit(1)
