"""Part A commands: ``selflearn list``, ``selflearn train`` and ``selflearn demo`` (the main job for now).

Bad input raises ``UserError``; ``selflearn.cli.main`` prints its one line and exits with status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from selflearn.cli.app import app
from selflearn.errors import UserError

OUR_ENV_OPTIONS = {"reward": ("bitflip", "pendulum"), "n_bits": ("bitflip",), "target": ("bitflip",)}


@app.command("list")
def list_command() -> None:
    """Every method, memory, exploration and environment, and which combinations are valid."""
    from selflearn.rl import memory as mem
    from selflearn.rl.explore import DESCRIPTIONS, EXPLORATIONS, VALID_EXPLORATIONS
    from selflearn.rl.methods import METHODS

    out = Console()
    t = Table(title="methods (--method)")
    t.add_column("name"), t.add_column("actions"), t.add_column("valid --explore"), t.add_column("action conversion")
    conv = {"dqn": "1-D Box env -> 21 evenly spaced values (paper pendulum: -1.0..1.0 step 0.1)",
            "ddqn": "1-D Box env -> 21 evenly spaced values (paper pendulum: -1.0..1.0 step 0.1)",
            "ddpg": "Discrete(n) env -> [-1, 1] split into n equal sections"}
    kind = {"dqn": "discrete (no target network)", "ddqn": "discrete (soft target, tau)", "ddpg": "continuous (actor-critic)"}
    for m in METHODS:
        t.add_row(m, kind[m], ", ".join(VALID_EXPLORATIONS[m]), conv[m])
    out.print(t)
    t = Table(title="explorations (--explore)")
    t.add_column("name"), t.add_column("what"), t.add_column("valid with")
    for e in EXPLORATIONS:
        t.add_row(e, DESCRIPTIONS[e], ", ".join(m for m, ex in VALID_EXPLORATIONS.items() if e in ex))
    out.print(t)
    t = Table(title="memories (--memory; her/hergd over --base expr|prank|pprop)")
    t.add_column("name"), t.add_column("where valid")
    info = getattr(mem, "MEMORY_INFO", {})
    for m in ("expr", "prank", "pprop", "her", "hergd"):
        t.add_row(m, info.get(m, "not built yet" if m not in mem.MEMORIES else ""))
    out.print(t)
    t = Table(title="environments (--env)")
    t.add_column("name"), t.add_column("what"), t.add_column("options")
    t.add_row("bitflip", "n bits from zeros to a target; Discrete(n) actions; 200 flips per episode "
              "(goal-conditioned automatically for --memory her)", "--reward --n-bits --target")
    t.add_row("pendulum", "Gymnasium pendulum, torque in [-1, 1], 300 steps, random start", "--reward")
    t.add_row("any Gymnasium id", "e.g. CartPole-v1, Pendulum-v1, MountainCarContinuous-v0; module:Id-v0 imports "
              "module first; Box or Discrete spaces", "")
    out.print(t)
    out.print("Valid combinations: every method x memory pair, with --explore eg for dqn/ddqn and egc|ou|oua for ddpg; "
              "her needs a goal-conditioned env (bitflip), hergd an env that does not give the goal; "
              "dqn/ddqn need a Discrete or 1-D Box action space.")


def _split_budget(base: dict[str, Any], episodes: Optional[int], steps: Optional[int]) -> dict[str, Any]:
    if episodes is not None and steps is not None:
        raise UserError("give either --episodes or --steps, not both")
    if episodes is not None:
        return {"episodes": episodes, "steps": None}
    if steps is not None:
        return {"episodes": None, "steps": steps}
    return {}


@app.command()
def train(
    env: Optional[str] = typer.Option(None, help="bitflip, pendulum or a Gymnasium id (module:Id-v0 allowed)"),
    method: Optional[str] = typer.Option(None, help="dqn, ddqn or ddpg"),
    memory: Optional[str] = typer.Option(None, help="expr, prank, pprop, her or hergd"),
    memory_base: Optional[str] = typer.Option(None, "--base", "--memory-base", help="base memory of her/hergd: expr, prank or pprop"),
    explore: Optional[str] = typer.Option(None, help="eg (dqn, ddqn); egc, ou, oua (ddpg)"),
    reward: Optional[str] = typer.Option(None, help="shaped or non-shaped (bitflip, pendulum)"),
    n_bits: Optional[int] = typer.Option(None, help="bit-flip length n"),
    target: Optional[str] = typer.Option(None, help="bit-flip target: table (paper) or random (HER paper)"),
    episodes: Optional[int] = typer.Option(None, help="training episodes (default 50)"),
    steps: Optional[int] = typer.Option(None, help="training env steps (instead of --episodes)"),
    batch_size: Optional[int] = typer.Option(None, help="mini-batch size (64)"),
    hidden: Optional[str] = typer.Option(None, help="hidden layer widths, e.g. 64,64"),
    lr: Optional[float] = typer.Option(None, help="Adam learning rate (0.001)"),
    gamma: Optional[float] = typer.Option(None, help="discount (0.98)"),
    tau: Optional[float] = typer.Option(None, help="soft target update (0.001)"),
    capacity: Optional[int] = typer.Option(None, help="replay memory capacity (100000)"),
    learning_starts: Optional[int] = typer.Option(None, help="env steps before the first update (200)"),
    eval_every: Optional[int] = typer.Option(None, help="greedy evaluation every N episodes (0: at the end only)"),
    eval_episodes: Optional[int] = typer.Option(None, help="episodes per greedy evaluation (10)"),
    seed: Optional[int] = typer.Option(None, help="seed (0)"),
    save: Optional[Path] = typer.Option(None, help="write a checkpoint (safetensors + JSON) to this folder"),
    resume: Optional[Path] = typer.Option(None, help="continue the run saved in this folder"),
    config: Optional[Path] = typer.Option(None, help="TOML file of run keys; flags override it"),
    checkpoint_every: int = typer.Option(0, help="also checkpoint every N episodes (with --save)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as one JSON object on the last line"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Train one method x memory x exploration combination on one env."""
    import torch

    from selflearn.rl.checkpoint import read_config
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train as run_training

    torch.set_num_threads(1)
    if resume is not None:
        base = read_config(resume).to_dict()
    elif config is not None:
        base = RunConfig.from_toml(config).to_dict()
    else:
        base = {}
    flags = dict(env=env, method=method, memory=memory, memory_base=memory_base, explore=explore, reward=reward,
                 n_bits=n_bits, target=target, batch_size=batch_size, hidden=hidden, lr=lr, gamma=gamma, tau=tau,
                 capacity=capacity, learning_starts=learning_starts, eval_every=eval_every,
                 eval_episodes=eval_episodes, seed=seed)
    given = {k: v for k, v in flags.items() if v is not None}
    env_name = given.get("env", base.get("env", "bitflip"))
    for key, envs in OUR_ENV_OPTIONS.items():
        if key in given and env_name not in envs:
            raise UserError(f"--{key.replace('_', '-')} applies to {' and '.join(envs)} only, not to env {env_name!r}")
    if "method" in given and "explore" not in given and base.get("method") != given["method"]:
        base.pop("explore", None)  # let the new method get its default exploration
    data = {**base, **given, **_split_budget(base, episodes, steps)}
    run_config = RunConfig.from_dict(data)
    save_dir = save if save is not None else resume
    result = run_training(run_config, save_dir=save_dir, resume_dir=resume, checkpoint_every=checkpoint_every,
                          progress=not quiet)
    if json_out:
        sys.stdout.write(json.dumps(result, default=float) + "\n")
        return
    _print_summary(result)


def _print_summary(result: dict[str, Any]) -> None:
    t = Table(title=f"{result['method']}+{result['memory']}+{result['explore']} on {result['env']}")
    t.add_column("measure"), t.add_column("value", justify="right")
    sr = result["success_rate"]
    t.add_row("greedy success rate", "-" if sr is None else f"{sr:.0%}")
    t.add_row("greedy mean return", f"{result['mean_return']:.3f} +- {result['std_return']:.3f}")
    t.add_row("episodes", str(result["episodes"]))
    t.add_row("env steps", str(result["env_steps"]))
    t.add_row("seconds", f"{result['seconds']:.1f}")
    if result.get("steps_per_second"):
        t.add_row("env steps / s", f"{result['steps_per_second']:.0f}")
    Console().print(t)


@app.command()
def demo(
    out: Path = typer.Option(Path("results/demo"), help="results folder: partA/ and pgp/ reports, index README.md"),
    workers: int = typer.Option(2, help="worker processes"),
    part_a: bool = typer.Option(True, "--part-a/--no-part-a", help="run Part A's quick grid and its report"),
    part_b: bool = typer.Option(True, "--part-b/--no-part-b", help="run a small PGP pipeline and its report"),
) -> None:
    """The main job: Part A's quick grid with its lookup table, then a small PGP run (collect, train, evaluate).

    Both halves are resumable: rerunning the same command skips the finished grid cells and episodes."""
    from selflearn.experiments.partA import run_quick_grid_and_report

    if not (part_a or part_b):
        raise UserError("nothing to run: drop --no-part-a or --no-part-b")
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    index = ["# selflearn demo", "", f"Made by `selflearn demo --out {out} --workers {workers}`.", ""]
    if part_a:
        console.print("[bold]Part A[/bold]: the quick grid (bit-flip curriculum, pendulum protocol, OU study)")
        report_a = run_quick_grid_and_report(out / "partA", workers=workers)
        index.append(f"- Part A, quick grid and lookup table: [{report_a.relative_to(out)}]({report_a.relative_to(out)})")
        console.print(f"Part A report: {report_a}")
    if part_b:
        from selflearn.pgp.pipeline import PipelineConfig, run_pipeline

        console.print("[bold]Part B[/bold]: a small PGP run (10 episodes of data, short training, 3 budgets)")
        cfg = PipelineConfig.quick(out=str(out / "pgp"), workers=workers)
        run_pipeline(cfg, log=lambda *a: console.print(*a), command=f"selflearn demo --out {out} --workers {workers}")
        report_b = out / "pgp" / "report.md"
        index.append(f"- Part B, PGP on light-dark (small run): [{report_b.relative_to(out)}]({report_b.relative_to(out)})")
        console.print(f"Part B report: {report_b}")
    (out / "README.md").write_text("\n".join(index) + "\n")
    print((out / "README.md").read_text())
