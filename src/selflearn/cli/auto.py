"""``selflearn auto``: characterise an env, look its cell up in the lookup table, adapt the paper's defaults to
it (``--no-adapt`` names the adaptations to leave out), and (with ``--budget``) race the cell's best
combinations with tuned hyperparameters, then continue and save the winner. The terminal shows the
evidence of every decision and adaptation, a line per rung, and at the end one table of what the race
tried and why the winner won; Ctrl-C keeps every finished run and the same command resumes.

See ``selflearn.partA.auto.race`` for the method. Bad input is one line and exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

import typer

from selflearn.cli.app import app
from selflearn.core.errors import UserError


def _print_decision(summary: dict[str, Any]) -> None:
    ch, d = summary["characterisation"], summary["decision"]
    print(f"environment {summary['env']['env']}:")
    for line in ch["evidence"]:
        print(f"  - {line}")
    print(f"cell: {' / '.join(ch['cell'])} (action space / state space / reward); "
          f"memories that run here: {', '.join(ch['memories_available'])}")
    rec, ru = d["recommended"], d["runner_up"]
    print(f"table: {d['table']} ({d['source']})")
    print(f"recommended: {rec['label']} (method {rec['method']}, memory {rec['memory']}"
          + (f" over {rec['base']}" if rec["memory"] in ("her", "hergd") else "")
          + f", exploration {rec['explore']}, batch size {rec['batch_size']}); evidence: {rec['score']}"
          + (f"; {rec['note']}" if rec["note"] else ""))
    if ru is not None:
        print(f"runner-up:   {ru['label']}; evidence: {ru['score']}")
    for s in d["skipped"]:
        print(f"  skipped {s}")
    if summary.get("adaptations"):
        print("adaptations (partA.auto.adapt):")
        for a in summary["adaptations"]["items"]:
            print(f"  - {a['name']}: {a['evidence']}")


@app.command()
def auto(
    env: str = typer.Option(..., help="bitflip, pendulum or any Gymnasium id (module:Id-v0 imports module first)"),
    reward: Optional[str] = typer.Option(None, help="shaped or non-shaped (bitflip, pendulum)"),
    n_bits: Optional[int] = typer.Option(None, help="bit-flip length n"),
    table: str = typer.Option("measured", help="lookup table: measured (from the grid's store) or paper (Table 1)"),
    race: Optional[int] = typer.Option(None, help="race the cell's top K combinations (with --budget; default 3)"),
    wide: bool = typer.Option(False, "--wide/--no-wide", help="with --race 2 or more, also race the top combination "
                              "at a wide network (256 units per layer): one more arm in rung 0; off by default, "
                              "since on Acrobot-v1 at 50000 steps it never won (docs/benchmarks.md)"),
    budget: Optional[str] = typer.Option(None, metavar="STEPS", help="total env steps for the race and the winner's "
                                         "training (5e4 is 50000; at most 10**12)"),
    seeds: Optional[int] = typer.Option(None, help="seeds per arm of the race (with --budget; >= 2, default 2)"),
    out: Optional[Path] = typer.Option(None, help="folder for the store, checkpoints and report (results/auto/ENV)"),
    save: Optional[Path] = typer.Option(None, help="copy the trained winner (an agent folder) here"),
    workers: Optional[int] = typer.Option(None, help="worker processes of the race (with --budget; default 1)"),
    ray_address: Optional[str] = typer.Option(None, help="run the race's jobs on this Ray cluster"),
    seed: int = typer.Option(0, help="seed of the probe, the Optuna sampler and the first run"),
    no_adapt: Optional[str] = typer.Option(None, metavar="NAMES", help="adaptations to leave at the paper's defaults, "
                                           "comma-separated: discount, reward, observation, exploration"),
    json_out: bool = typer.Option(False, "--json", help="print the decision and the final result as one JSON object"),
) -> None:
    """Pick (and with --budget race, tune and train) the right combination for an environment."""
    import torch

    from selflearn.partA.auto.race import base_config, run_auto

    torch.set_num_threads(1)
    if budget is not None:  # a whole number of env steps, none beyond any machine (core.limits), before any work
        from selflearn.core.limits import parse_budget

        budget = parse_budget(budget, "--budget")  # type: ignore[assignment]
    env_keys = base_config(env, reward, n_bits)
    from selflearn.partA.auto.adapt import ADAPTATIONS

    disabled = tuple(x.strip() for x in (no_adapt or "").split(",") if x.strip())
    if set(disabled) - set(ADAPTATIONS):
        raise UserError(f"--no-adapt: unknown adaptation {', '.join(sorted(set(disabled) - set(ADAPTATIONS)))}; choose "
                        f"from {', '.join(ADAPTATIONS)}")
    out_given = out
    if out is None:
        out = Path("results") / "auto" / env.replace("/", "_").replace(":", "_")
    log = (lambda msg: print(msg, file=sys.stderr)) if json_out else print
    if budget is None:
        race_flags = [flag for flag, value in (("--race", race), ("--seeds", seeds), ("--workers", workers),
                                               ("--out", out_given), ("--save", save), ("--ray-address", ray_address),
                                               ("--wide", True if wide else None))
                      if value is not None]
        if race_flags:
            one = len(race_flags) == 1
            raise UserError(f"{', '.join(race_flags)} {'applies' if one else 'apply'} only to a race: add --budget STEPS, "
                            f"or drop {'it' if one else 'them'}")
        summary = run_auto(env_keys, out, table=table, seed=seed, log=log, disabled=disabled)
    else:
        from selflearn.partA.auto.race import MIN_SEEDS, check_race_request, decide_env, plan_race

        race = 3 if race is None else race
        seeds = MIN_SEEDS if seeds is None else seeds
        workers = 1 if workers is None else workers
        check_race_request(budget, race, seeds, workers, out, seed, save)   # every setting, before the env is probed
        decision = decide_env(env_keys, table, seed=seed)
        plan_race(budget, min(race, len(decision.ranking)), seeds, decision.characterisation.episode_limit, wide=wide)
        if not json_out:
            _print_decision({"env": env_keys, **_decision_only(decision)})
        summary = run_auto(env_keys, out, budget=budget, race=race, seeds=seeds, table=table, workers=workers,
                           ray_address=ray_address, save=save, seed=seed, log=log, decision=decision, disabled=disabled,
                           wide=wide)
    if json_out:
        sys.stdout.write(json.dumps(summary, default=float) + "\n")
        return
    if budget is None:
        _print_decision(summary)
        print("give --budget STEPS to race the top combinations on this env and train the winner")
        return
    f, w = summary["final"], summary["winner"]
    print(f"winner: {w['combination']} (gamma {w['params']['gamma']:.4g}, tau {w['params']['tau']:.3g}, "
          f"lr {w['params']['lr']:.3g}, width {w['params']['width']}); trained {f['env_steps']} env steps; "
          f"greedy return {f['mean_return']:.3f} +- {f['std_return']:.3f}"
          + ("" if f.get("success_rate") is None else f", success rate {100 * f['success_rate']:.0f}%"))
    print(f"saved agent: {summary['saved']}; report: {summary['report']}")
    print(f"watch it: selflearn play --load {summary['saved']}; deploy it: selflearn export --load {summary['saved']} "
          f"--out policy.onnx")


def _decision_only(decision: Any) -> dict[str, Any]:
    return {"characterisation": decision.characterisation.to_dict(), "decision": decision.to_dict()}
