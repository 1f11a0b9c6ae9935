"""Part A commands: ``selflearn list``, ``selflearn train`` and ``selflearn demo`` (the main job for now).

Bad input raises ``UserError``; ``selflearn.cli.main`` prints its one line and exits with status 2.
"""

from __future__ import annotations

import inspect
import json
import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from selflearn.cli.app import app
from selflearn.core.errors import UserError

def _defaults(entry) -> str:
    """A component's parameters as ``flat_key=default`` (what TOML, keywords and --set take)."""
    fields = entry.params.model_fields
    return " ".join(f"{entry.params.flat_names.get(f, f)}={info.default!r}" for f, info in fields.items())


@app.command("list")
def list_command() -> None:
    """Every method, memory, exploration and environment (read from their registries), and which
    combinations are valid."""
    from selflearn.envs.registry import ENVS
    from selflearn.rl.explore import EXPLORATIONS, valid_for
    from selflearn.rl.memory import MEMORIES
    from selflearn.rl.methods import METHODS

    out = Console(width=None if sys.stdout.isatty() else 200)  # a log or a pipe gets whole rows
    t = _table("methods (--method NAME or module:Name)", "name", "actions", "valid --explore", "what", "parameters")
    for e in METHODS.entries():
        t.add_row(e.name, str(e.info.get("actions", "")), ", ".join(valid_for(e.info.get("actions", ""))),
                  e.description, _defaults(e))
    out.print(t)
    t = _table("explorations (--explore NAME or module:Name)", "name", "what", "valid with", "parameters")
    for e in EXPLORATIONS.entries():
        users = [m.name for m in METHODS.entries() if m.info.get("actions") in e.info.get("actions", ())]
        t.add_row(e.name, e.description, ", ".join(users), _defaults(e))
    out.print(t)
    t = _table("memories (--memory NAME or module:Name; a transform goes over --memory-base, a base memory)",
               "name", "role", "where valid", "parameters")
    for e in MEMORIES.entries():
        t.add_row(e.name, str(e.info.get("role", "")), e.description, _defaults(e))
    out.print(t)
    t = _table("environments (--env)", "name", "what", "options")
    flags = set(inspect.signature(train).parameters)  # the options with a flag of their own
    for e in ENVS.entries():
        t.add_row(e.name, e.description, " ".join(f"--{k.replace('_', '-')}" if k in flags else f"--set {k}=..."
                                                  for k in e.params.flat_keys()))
    t.add_row("any Gymnasium id", "e.g. CartPole-v1, Pendulum-v1, MountainCarContinuous-v0; module:Id-v0 imports "
              "module first; Box or Discrete spaces", "")
    out.print(t)
    goal_envs = ", ".join(e.name for e in ENVS.entries() if e.info.get("goal_option")) or "none"
    out.print("Valid combinations: every method with the explorations of its action kind ("
              + "; ".join(f"{m.name}: {' '.join(valid_for(m.info.get('actions', '')))}" for m in METHODS.entries())
              + "); memories by observation: "
              + ", ".join(e.name for e in MEMORIES.entries() if e.info.get("needs") == "goal")
              + f" need a goal-conditioned env ({goal_envs} or a goal-conditioned Gymnasium env), the others a flat "
                "observation; dqn/ddqn need a Discrete or 1-D Box action space. Parameters go in a TOML file, as "
                "keywords or with --set key=value.")


def _table(title: str, *columns: str) -> Table:
    t = Table(title=title)
    for c in columns:
        t.add_column(c)
    return t


def _count(text: Optional[str], flag: str, unit: str = "env steps") -> Optional[int]:
    """A count flag (``--steps 2e4``) as a whole number from 1 to ``core.limits.MAX_ENV_STEPS``: a fraction,
    NaN or a budget beyond any machine (``1e20``) is one line naming the flag and the limit."""
    from selflearn.core.limits import parse_budget

    return None if text is None else parse_budget(text, flag, unit=unit)


def _split_budget(episodes: Optional[int], steps: Optional[int]) -> dict[str, Any]:
    if episodes is not None and steps is not None:
        raise UserError("give either --episodes or --steps, not both")
    if episodes is not None:
        return {"episodes": episodes, "steps": None}
    if steps is not None:
        return {"episodes": None, "steps": steps}
    return {}


def _parse_sets(pairs: list[str]) -> dict[str, Any]:
    """``--set ou_sigma=0.2 --set her_strategy=final``: values read as TOML literals, else as strings."""
    import tomllib

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--set takes key=value (a run key such as ou_sigma=0.2), got {pair!r}")
        try:
            out[key.strip().replace("-", "_")] = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip().replace("-", "_")] = text
    return out


def _top_level_keys(path: Path) -> list[str]:
    """The flat keys a TOML run config writes at its top (or in its one ``[run]`` table); read after
    ``RunConfig.from_toml`` has accepted the file."""
    import tomllib

    data = tomllib.loads(Path(path).read_text())
    if set(data) == {"run"} and isinstance(data["run"], dict):
        data = data["run"]
    return list(data)


def _check_env_options(given: dict[str, Any], env_name: str) -> None:
    """A flag of one env alias (``--n-bits``) given for another env is refused, naming the envs it fits."""
    from selflearn.envs.registry import ENVS
    from selflearn.rl.config import is_alias

    own = set(ENVS.get(env_name).params.flat_keys()) if is_alias(env_name) else set()
    for key in given:
        envs = [e.name for e in ENVS.entries() if key in e.params.flat_keys()]
        if envs and key not in own:
            raise UserError(f"--{key.replace('_', '-')} applies to {' and '.join(envs)} only, not to env {env_name!r}")


def _check_base_option(given: dict[str, Any], memory: str) -> None:
    """``--base`` names the base of a relabelling transform (her, hergd); with a base memory it would do nothing."""
    from selflearn.rl.memory.registry import MEMORIES, transform_names

    if given.get("memory_base") is not None and memory in MEMORIES and MEMORIES.get(memory).info.get("role") != "transform":
        raise UserError(f"--base applies only to a memory that relabels over a base ({', '.join(transform_names())}), "
                        f"not to --memory {memory}; drop --base, or use e.g. --memory her --base {given['memory_base']}")


@app.command()
def train(
    env: Optional[str] = typer.Option(None, help="an env alias (bitflip, pendulum; see selflearn list) or a Gymnasium id "
                                      "(module:Id-v0 allowed)"),
    method: Optional[str] = typer.Option(None, help="a method from selflearn list (dqn, ddqn, ddpg) or module:Name"),
    memory: Optional[str] = typer.Option(None, help="a memory from selflearn list (expr, prank, pprop, her, hergd) or "
                                         "module:Name"),
    memory_base: Optional[str] = typer.Option(None, "--base", "--memory-base", help="base memory of a transform such "
                                              "as her/hergd (expr, prank, pprop or module:Name)"),
    explore: Optional[str] = typer.Option(None, help="an exploration from selflearn list (eg for dqn/ddqn; egc, ou, oua "
                                          "for ddpg) or module:Name"),
    reward: Optional[str] = typer.Option(None, help="shaped or non-shaped (bitflip, pendulum)"),
    n_bits: Optional[int] = typer.Option(None, help="bit-flip length n"),
    target: Optional[str] = typer.Option(None, help="bit-flip target: table (paper) or random (HER paper)"),
    episodes: Optional[str] = typer.Option(None, metavar="N", help="training episodes (default 50; 2e3 is 2000; at "
                                           "most 10**12)"),
    steps: Optional[str] = typer.Option(None, metavar="N", help="training env steps (instead of --episodes; 2e4 is "
                                        "20000; at most 10**12)"),
    batch_size: Optional[int] = typer.Option(None, help="mini-batch size (64)"),
    hidden: Optional[str] = typer.Option(None, help="hidden layer widths, e.g. 64,64"),
    lr: Optional[float] = typer.Option(None, help="Adam learning rate (0.001)"),
    gamma: Optional[float] = typer.Option(None, help="discount (0.98)"),
    tau: Optional[float] = typer.Option(None, help="soft target update (0.001)"),
    backward: Optional[str] = typer.Option(None, help="manual (the written-out chain rule, fast; default) or autograd"),
    capacity: Optional[int] = typer.Option(None, help="replay memory capacity (100000)"),
    learning_starts: Optional[int] = typer.Option(None, help="env steps before the first update (200)"),
    eval_every: Optional[int] = typer.Option(None, help="greedy evaluation every N episodes (0: at the end only)"),
    eval_episodes: Optional[str] = typer.Option(None, metavar="N", help="episodes per greedy evaluation (10)"),
    eval_max_steps: Optional[str] = typer.Option(None, metavar="N", help="steps per greedy-evaluation episode at most "
                                                 "(default: the env's own limit, or 10000 for an env with none, so "
                                                 "that episodes that never end cannot hang the evaluation)"),
    max_episode_steps: Optional[str] = typer.Option(None, metavar="N", help="steps per training episode at most "
                                                    "(default: the env's own limit; an env with none runs each "
                                                    "episode until it ends it)"),
    seed: Optional[int] = typer.Option(None, help="seed (0)"),
    set_: list[str] = typer.Option([], "--set", help="any run key as key=value, e.g. --set ou_sigma=0.2 (repeatable; "
                                   "selflearn list shows every component's keys)"),
    save: Optional[Path] = typer.Option(None, help="write a checkpoint (safetensors + JSON) to this folder"),
    resume: Optional[Path] = typer.Option(None, help="continue the run saved in this folder"),
    config: Optional[Path] = typer.Option(None, help="TOML file of run keys; flags override it"),
    checkpoint_every: Optional[int] = typer.Option(None, help="with --save: checkpoint every N episodes (default: "
                                                   "every 10 episodes or 2 minutes, whichever comes first; 0: only at "
                                                   "the end); Ctrl-C or SIGTERM always saves the last finished episode"),
    json_out: bool = typer.Option(False, "--json", help="print the result as one JSON object on the last line"),
    quiet: bool = typer.Option(False, help="no progress bar"),
) -> None:
    """Train one method x memory x exploration combination on one env."""
    import torch

    from selflearn.rl.checkpoint import read_config
    from selflearn.rl.config import RunConfig, check_keys_in_use
    from selflearn.rl.trainer import train as run_training

    from selflearn.core.fileio import check_output_dir
    from selflearn.core.limits import check_seed

    torch.set_num_threads(1)
    if resume is not None and config is not None:
        raise UserError("--config does not apply with --resume: a resumed run keeps the config saved with it "
                        "(only --episodes or --steps may change); drop --config, or start a new run with --save")
    if checkpoint_every is not None and checkpoint_every < 0:
        raise UserError(f"--checkpoint-every must be >= 0 (0: only at the end), got {checkpoint_every}")
    if checkpoint_every is not None and save is None and resume is None:
        raise UserError("--checkpoint-every applies only with --save DIR (or --resume DIR): there is nowhere to save")
    if seed is not None:
        check_seed(seed)
    continues = save is None or (resume is not None and Path(resume).resolve() == Path(save).resolve())
    if save is not None:
        _refuse_to_overwrite_a_checkpoint(save, own=continues)
    elif resume is not None:
        check_output_dir(resume, "--resume folder")
    if resume is not None:
        base = read_config(resume).to_flat()
    elif config is not None:
        base = RunConfig.from_toml(config).to_flat()
    else:
        base = {}
    flags = dict(env=env, method=method, memory=memory, memory_base=memory_base, explore=explore, reward=reward,
                 n_bits=n_bits, target=target, batch_size=batch_size, hidden=hidden, lr=lr, gamma=gamma, tau=tau,
                 backward=backward, capacity=capacity, learning_starts=learning_starts, eval_every=eval_every,
                 eval_episodes=_count(eval_episodes, "--eval-episodes", "episodes"),
                 eval_max_steps=_count(eval_max_steps, "--eval-max-steps"),
                 max_episode_steps=_count(max_episode_steps, "--max-episode-steps"), seed=seed)
    given = {**_parse_sets(set_), **{k: v for k, v in flags.items() if v is not None}}
    _check_env_options(given, given.get("env", base.get("env", "bitflip")))
    _check_base_option(given, str(given.get("memory", base.get("memory", "expr"))))
    if "method" in given and "explore" not in given and base.get("method") != given["method"]:
        base.pop("explore", None)  # let the new method get its default exploration
    run_config = RunConfig.from_dict({**base, **given, **_split_budget(_count(episodes, "--episodes", "episodes"),
                                                                        _count(steps, "--steps"))})
    check_keys_in_use(run_config, _parse_sets(set_), "--set")
    if config is not None:
        check_keys_in_use(run_config, _top_level_keys(config), f"config file {str(config)!r}: key")
    save_dir = save if save is not None else resume
    with _claim_save_folder(save_dir, own=continues, what="--save folder" if save is not None else "--resume folder"):
        result = run_training(run_config, save_dir=save_dir, resume_dir=resume, checkpoint_every=checkpoint_every,
                              progress=not quiet, handle_signals=True, require_updates=True, log_metrics=True)
    if json_out:
        sys.stdout.write(json.dumps(result, default=float) + "\n")
        return
    _print_summary(result)


def _refuse_to_overwrite_a_checkpoint(save: Path, own: bool = False) -> None:
    """A new run never writes over a saved one (``core.fileio.check_output``, the rule of every output):
    rerunning an interrupted ``train --save DIR`` would otherwise start again from episode 0 and replace the
    checkpoint it could have resumed. ``own``: the run continues the checkpoint there (``--resume DIR``)."""
    from selflearn.core.fileio import PART_A, check_output

    check_output(save, "--save folder", PART_A, own=own, fix=_continue_it(save))


def _continue_it(save: Path) -> str:
    return f"; continue it with --resume {save}, or give another --save folder (or delete this one to start again)"


def _claim_save_folder(save_dir: Optional[Path], own: bool, what: str):
    """The run's checkpoint folder, held alone while it trains (a second ``train`` on it is refused, naming
    this one's pid); a run that fails before its first checkpoint (a diverged one, exit 3) leaves no folder,
    or the folder as it was, rather than a metrics.csv without a checkpoint."""
    from contextlib import nullcontext

    from selflearn.core.fileio import PART_A, claim_output
    from selflearn.rl.checkpoint import is_checkpoint

    if save_dir is None:
        return nullcontext()
    return claim_output(save_dir, what, PART_A, own=own, fix=_continue_it(save_dir), keep_if=is_checkpoint)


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
    out: Path = typer.Option(Path("results/demo"), help="results folder: partA/, pgp/ and fetch/ reports, index README.md"),
    workers: int = typer.Option(2, help="worker processes"),
    part_a: bool = typer.Option(True, "--part-a/--no-part-a", help="run Part A's quick grid and its report"),
    part_b: bool = typer.Option(True, "--part-b/--no-part-b", help="run a small PGP pipeline and its report"),
    fetch: bool = typer.Option(True, "--fetch/--no-fetch", help="run a few POMCPOW episodes on fetch-known (MuJoCo)"),
) -> None:
    """The main job: Part A's quick grid with its lookup table, a small PGP run (collect, train, evaluate),
    then a short object-fetching run (a few POMCPOW episodes on fetch-known at a small budget).

    Both halves are resumable: rerunning the same command skips the finished grid cells and episodes."""
    from selflearn.partA.grid import run_quick_grid_and_report

    from selflearn.core.fileio import atomic_write_text, check_output_dir

    if not (part_a or part_b or fetch):
        raise UserError("nothing to run: drop --no-part-a, --no-part-b or --no-fetch")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    check_output_dir(out, "--out folder")
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    index = ["# selflearn demo", "", f"Made by `selflearn demo --out {out} --workers {workers}`.", ""]
    if part_a:
        console.print("[bold]Part A[/bold]: the quick grid (bit-flip curriculum, pendulum protocol, OU study)")
        report_a = run_quick_grid_and_report(out / "partA", workers=workers)
        index.append(f"- Part A, quick grid and lookup table: [{report_a.relative_to(out)}]({report_a.relative_to(out)})")
        console.print(f"Part A report: {report_a}")
    if part_b:
        from selflearn.partB.pipeline import PipelineConfig, run_pipeline

        console.print("[bold]Part B[/bold]: a small PGP run (10 episodes of data, short training, 3 budgets)")
        cfg = PipelineConfig.quick(out=str(out / "pgp"), workers=workers)
        run_pipeline(cfg, log=lambda *a: console.print(*a), command=f"selflearn demo --out {out} --workers {workers}")
        report_b = out / "pgp" / "report.md"
        index.append(f"- Part B, PGP on light-dark (small run): [{report_b.relative_to(out)}]({report_b.relative_to(out)})")
        console.print(f"Part B report: {report_b}")
    if fetch:
        from selflearn.partB.fetch_demo import EPISODES, SIMS, run_fetch_demo

        console.print(f"[bold]Fetching[/bold]: {EPISODES} POMCPOW episodes on fetch-known at {SIMS} simulations per step")
        report_f = run_fetch_demo(out / "fetch", workers=workers, command=f"selflearn demo --out {out} --workers {workers}")
        index.append(f"- Part B, object fetching (fetch-known, short POMCPOW run): "
                     f"[{report_f.relative_to(out)}]({report_f.relative_to(out)})")
        console.print(f"Fetching report: {report_f}")
    atomic_write_text(out / "README.md", "\n".join(index) + "\n")
    print((out / "README.md").read_text())
