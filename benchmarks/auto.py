"""Does ``selflearn auto`` pay for itself? The held-out suite (issue 30): on envs selflearn's defaults were
not tuned on, ``selflearn auto --race 3`` against the recommended combination with the paper's defaults and
against Stable-Baselines3 with the RL Zoo's published hyperparameters, all at the same budget, paired seeds.

Suite (env: budget in env steps): CartPole-v1 50k, Acrobot-v1 50k, MountainCar-v0 100k, Pendulum-v1 50k,
MountainCarContinuous-v0 100k, PointReach (``selflearn/PointReach-v0``, goal-conditioned, sparse) 50k.
Sides:

* ``auto``: ``run_auto(..., race=3, seeds=2)``: characterise, adapt, race, continue the winner (its
  total env steps are the budget, race included);
* ``paper``: the table's recommended combination with the paper's defaults (gamma 0.98, tau 0.001,
  lr 0.001, [64, 64], epsilon decay 5000 steps), one run of the whole budget;
* ``sb3-zoo``: SB3 with the Zoo's hyperparameters for the env (``benchmarks/peers/sb3_zoo.py``; the
  ``bench`` extra), the whole budget;
* ablations (``--sides``): ``adapted`` (the recommended combination with every adaptation, no race: what
  the race adds), ``auto-no-discount`` / ``auto-no-reward`` / ``auto-no-observation`` /
  ``auto-no-exploration`` (auto with one adaptation left at the paper's default: what each one adds),
  ``auto-order-ties`` (auto whose race breaks equal greedy scores by the table's order, ``CHOICE_RULES`` 1:
  what ranking them by training return adds), ``auto-wide`` (auto whose race also runs the top combination
  at a wide network, ``run_auto(wide=True)``: what that arm adds).

Every side ends with a greedy test of 20 episodes; the figure is the greedy success rate where the env
reports one (PointReach), else the mean return. Per env: the paired difference auto - paper and
auto - SB3 with a bootstrap interval and sign-flip p (``selflearn.runs.stats``), and each side's wall time
per seed. The issue's target: auto >= SB3 + Zoo on at least 4 of the 6 envs by its mean, none worse by a
paired interval, and auto > paper defaults on every env; the last lines say which hold.

Every finished run is a row of the results store ``OUT/bench.sqlite`` (kind ``bench-auto``, keyed by
env, side, seed, budget, race, and for auto's sides the race's ``CHOICE_RULES`` and, for ``auto-wide``,
``wide``); rerunning the same command
skips them, so an interrupted run loses only the runs in flight and ``--workers N`` runs N at once. The
table is printed from whatever is stored. When the rules by which the race chooses change, auto's rows
are made again: each one reruns ``run_auto`` in its folder ``OUT/runs/...``, which keeps every finished
rung, so only a final run whose winner changed trains anew, and the row's wall time still counts the
reused runs' stored seconds.

    python benchmarks/auto.py --quick                 # a few minutes: every env and side at 2000 steps, 2 seeds,
                                                      # race 1; checks the plumbing and prints the full run's hours
    python benchmarks/auto.py --seeds 6 --workers 4   # the full suite (the hours --quick printed)
    python benchmarks/auto.py --table-only            # the table from the store, nothing run
    python benchmarks/auto.py --seeds 6 --workers 2 --max-hours 2   # a sitting: no run starts that would end later
    python benchmarks/auto.py --sides auto --race-fraction 0.5 --seeds 6   # the race's share, measured against 0.3

``--quick`` writes to its own store (``results/bench-auto-quick``) and estimates the full run from the
seconds per env step it measured for every (env, side), times 1.3 for the race's greedy tests (rung
judgements and the winner's 20 kept-best tests, which the quick run's race 1 does not make).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))   # benchmarks/peers

REACH = "selflearn.envs.reach:selflearn/PointReach-v0"
SUITE: dict[str, tuple[str, int]] = {
    "cartpole": ("CartPole-v1", 50_000),
    "acrobot": ("Acrobot-v1", 50_000),
    "mountaincar": ("MountainCar-v0", 100_000),
    "pendulum": ("Pendulum-v1", 50_000),
    "mcc": ("MountainCarContinuous-v0", 100_000),
    "reach": (REACH, 50_000),
}
MAIN_SIDES = ("auto", "paper", "sb3-zoo")
ABLATIONS = ("adapted", "auto-no-discount", "auto-no-reward", "auto-no-observation", "auto-no-exploration",
             "auto-order-ties", "auto-wide")
QUICK_BUDGET = 2000
RACE_OVERHEAD = 1.3          # the full race's greedy tests, beyond the quick run's seconds per step
KIND = "bench-auto"
TEST_EPISODES = 20


def figure(result: dict[str, Any]) -> float:
    return float(result["success_rate"]) if result.get("success_rate") is not None else float(result["mean_return"])


def _single(env_id: str, budget: int, seed: int, adapted: bool) -> dict[str, Any]:
    """The recommended combination, one run of the whole budget: the paper's defaults, or (``adapted``)
    every adaptation of ``partA.auto.adapt`` (no race)."""
    from selflearn.partA.auto.adapt import adapt
    from selflearn.partA.auto.race import decide_env
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import Trainer

    decision = decide_env({"env": env_id}, seed=seed)
    rec = decision.recommended
    keys: dict[str, Any] = {"env": env_id}
    if adapted:
        a = adapt(decision.characterisation, {"env": env_id}, budget)
        keys = {**a.env_keys, "gamma": a.gamma, "tau": 0.005, **a.run_keys}
    trainer = Trainer(RunConfig(**keys, method=rec.method, memory=rec.memory, memory_base=rec.base, explore=rec.explore,
                                batch_size=rec.batch_size, steps=budget, seed=seed))
    trainer.run()
    test = trainer.evaluate(episodes=TEST_EPISODES, tag=-2)
    return {"combination": rec.label, "keys": keys, "env_steps": trainer.env_steps,
            **{k: test[k] for k in ("mean_return", "std_return", "success_rate")}}


def _finished_jobs(folder: Path) -> set[str]:
    """The keys of the runs an auto folder's store holds already (none for a new folder)."""
    from selflearn.runs.store import ResultsStore

    if not (folder / "auto.sqlite").is_file():
        return set()
    with ResultsStore(folder / "auto.sqlite") as store:
        return store.finished_keys()


def _reused_seconds(folder: Path, before: set[str], summary: dict[str, Any]) -> float:
    """The stored wall seconds of the runs of this race that an earlier call made and this one reused (its
    rungs, and its winner's final run where the winner is the same): a race rerun under new choice rules
    (``CHOICE_RULES``) is charged its whole training time, not only what the rerun trained."""
    from selflearn.runs.store import ResultsStore

    race_id = summary["plan"]["race_id"]
    with ResultsStore(folder / "auto.sqlite") as store:
        return sum(float(r["seconds"] or 0.0) for r in store.rows() if r["key"] in before
                   and r["config"].get("race") == race_id and r["kind"] in ("auto-run", "auto-final")
                   and (r["kind"] == "auto-run" or r["config"]["run"] == summary["winner"]["run"]))


def bench_job(job: dict[str, Any]) -> dict[str, Any]:
    """One (env, side, seed) of the suite: trains, tests, returns the figure and the wall time."""
    import torch

    torch.set_num_threads(1)
    env_id, side, seed, budget = SUITE[job["env"]][0], job["side"], int(job["seed"]), int(job["budget"])
    t = time.perf_counter()
    if side.startswith("auto"):
        from selflearn.partA.auto.race import run_auto

        disabled = (side.removeprefix("auto-no-"),) if side.startswith("auto-no-") else ()
        from selflearn.partA.auto.race import CHOICE_RULES, RACE_FRACTION

        fraction = float(job.get("race_fraction", RACE_FRACTION))
        folder = Path(job["out"]) / "runs" / f"{job['env']}-{side}-s{seed}-b{budget}-r{job['race']}-f{fraction:g}"
        wide = bool(job.get("wide"))   # auto-wide's runs are stored as side auto with the key
        before = _finished_jobs(folder)
        s = run_auto({"env": env_id}, folder, budget=budget, race=int(job["race"]), seeds=2, seed=seed,
                     disabled=disabled, log=lambda m: None, race_fraction=fraction,
                     choice_rules=1 if side == "auto-order-ties" else CHOICE_RULES, wide=wide)
        t -= _reused_seconds(folder, before, s)   # runs of an earlier call (another CHOICE_RULES) count as spent
        final = s["final"]
        out = {"winner": s["winner"]["combination"], "params": s["winner"]["params"],
               "adaptations": [a["evidence"] for a in s["adaptations"]["items"] if a["applied"]],
               "plan": {k: s["plan"][k] for k in ("arms", "rungs", "rung0_steps", "race_steps", "winner_steps")},
               "env_steps": final["total_env_steps"],
               **{k: final[k] for k in ("mean_return", "std_return", "success_rate")}}
    elif side in ("paper", "adapted"):
        out = _single(env_id, budget, seed, adapted=side == "adapted")
    elif side == "sb3-zoo":
        from peers.sb3_zoo import train_and_test

        out = train_and_test(env_id, budget, seed, TEST_EPISODES)
    else:
        raise ValueError(f"unknown side {side!r}")
    return {**out, "figure": figure(out), "wall_s": time.perf_counter() - t}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", default=",".join(SUITE), help=f"comma-separated, of {', '.join(SUITE)}")
    p.add_argument("--sides", default=",".join(MAIN_SIDES), help=f"of {', '.join(MAIN_SIDES + ABLATIONS)}")
    p.add_argument("--seeds", type=int, default=6, help="paired seeds per env and side (6 at least: with 5 the "
                   "exact sign-flip p is never below 0.05, so no verdict but 'within noise' could be printed)")
    p.add_argument("--seed-start", type=int, default=0,
                   help="the first seed (seeds S, S + 100, ...): 0 for the report's seeds; validation runs, which "
                        "choose a setting, take others (10000 on) and their own --out")
    p.add_argument("--race", type=int, default=3)
    p.add_argument("--race-fraction", type=float, default=None,
                   help="the race's share of the budget (default: selflearn's, 0.3): to measure that choice")
    p.add_argument("--budget", type=int, default=None, help="one budget for every env (default: the suite's)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--quick", action="store_true", help=f"every env and side at {QUICK_BUDGET} steps, 2 seeds, race 1")
    p.add_argument("--table-only", action="store_true", help="print the table from the store, run nothing")
    p.add_argument("--max-hours", type=float, default=None,
                   help="start only the runs that, by the mean stored wall time of the same env and side on other "
                        "seeds, end within this many hours from now (a run with none stored yet starts); the "
                        "running ones finish and are stored, and the same command goes on with the rest")
    args = p.parse_args()
    if args.seed_start < 0:
        p.error(f"--seed-start must be >= 0, got {args.seed_start}")
    if args.quick:
        args.budget = args.budget or QUICK_BUDGET
        args.seeds = 2 if args.seeds == 6 else args.seeds
        args.race = 1 if args.race == 3 else args.race
    out = args.out or Path("results") / ("bench-auto-quick" if args.quick else "bench-auto")
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    sides = [s.strip() for s in args.sides.split(",") if s.strip()]
    bad = [e for e in envs if e not in SUITE] + [s for s in sides if s not in MAIN_SIDES + ABLATIONS]
    if bad:
        p.error(f"unknown env or side: {', '.join(bad)}")
    from peers.sb3_zoo import available

    if "sb3-zoo" in sides and not available():
        print("sb3-zoo: stable-baselines3 is not installed (pip install 'selflearn[bench]'); that side is skipped",
              flush=True)
        sides.remove("sb3-zoo")
    # the race uses seed and seed + 1 for its two seeds per arm
    seeds = [args.seed_start + 100 * i for i in range(args.seeds)]
    budget_of = {e: args.budget or SUITE[e][1] for e in envs}
    fraction = {} if args.race_fraction is None else {"race_fraction": args.race_fraction}   # in the key only if given
    from selflearn.partA.auto.race import CHOICE_RULES

    def rules(side: str) -> dict[str, Any]:
        """The stored keys of a side's runs: auto's are keyed by the rules its race chooses by; ``auto-wide``
        is auto's race with the wide-network arm, stored as side ``auto`` with ``wide`` 1."""
        if not side.startswith("auto"):
            return {"side": side}
        if side == "auto-wide":
            return {"side": "auto", "choice": CHOICE_RULES, "wide": 1}
        return {"side": side, "choice": 1 if side == "auto-order-ties" else CHOICE_RULES}

    def side_of(config: dict[str, Any]) -> str:
        return "auto-wide" if config["side"] == "auto" and config.get("wide") else config["side"]

    jobs = [{"env": e, "seed": seed, "budget": budget_of[e], "race": args.race, "out": str(out), **fraction,
             **rules(s)} for s in sides for seed in seeds for e in envs]
    out.mkdir(parents=True, exist_ok=True)
    import torch

    from selflearn.cli.app import deadline_from_hours
    from selflearn.core.errors import UserError
    from selflearn.runs.executor import make_executor
    from selflearn.runs.grid import run_grid, seconds_of_similar_jobs
    from selflearn.runs.store import ResultsStore

    try:
        deadline = deadline_from_hours(args.max_hours)
    except UserError as exc:
        p.error(str(exc))
    torch.set_num_threads(1)
    with ResultsStore(out / "bench.sqlite") as store:
        if not args.table_only:
            executor = make_executor(args.workers)
            try:
                summary = run_grid(store, KIND, jobs, bench_job, executor, description="auto suite", deadline=deadline,
                                   expected_seconds=seconds_of_similar_jobs(store, KIND, ignore=("seed",)))
            finally:
                executor.close()
            if summary.held_back:
                print(f"{summary.held_back} runs not started: they would have ended after --max-hours "
                      f"{args.max_hours:g}; the same command runs them", flush=True)
        rows = {(r["config"]["env"], side_of(r["config"]), r["config"]["seed"], r["config"]["budget"],
                 r["config"]["race"]): r["result"] for r in store.rows(KIND)
                if r["config"].get("race_fraction") == args.race_fraction
                and all(r["config"].get(k) == v for k, v in rules(side_of(r["config"])).items())
                and r["config"].get("wide") == rules(side_of(r["config"])).get("wide")}
    for line in summarise(rows, envs, sides, seeds, budget_of, args.race):
        print(line)
    if args.quick:
        for line in estimate(rows, envs, sides, seeds, budget_of, args.race):
            print(line)


def summarise(rows: dict, envs: list[str], sides: list[str], seeds: list[int], budget_of: dict[str, int],
              race: int) -> list[str]:
    """The suite's table (markdown) and the issue's target, from the stored rows."""
    from selflearn.runs.stats import paired_bootstrap, verdict

    def figures(env: str, side: str) -> dict[int, dict]:
        return {s: rows[(env, side, s, budget_of[env], race)] for s in seeds if (env, side, s, budget_of[env], race) in rows}

    others = [s for s in sides if s != "auto"]
    lines = ["", "| env (budget) | figure | " + " | ".join(f"{s} (seeds)" for s in sides) + " | "
             + " | ".join(f"auto - {o} [95% paired bootstrap CI, sign-flip p], verdict" for o in others)
             + " | wall s per seed ("
             + ", ".join(sides) + ") | auto's winners |",
             "|" + "---|" * (3 + len(sides) + len(others) + 1)]
    target = {"vs sb3": [], "worse than sb3": [], "vs paper": []}
    for env in envs:
        per = {side: figures(env, side) for side in sides}
        if not any(per.values()):
            continue
        first = next(r for d in per.values() for r in d.values())
        what = "greedy success rate" if first.get("success_rate") is not None else "greedy mean return"
        cells = []
        for side in sides:
            v = [r["figure"] for r in per[side].values()]
            cells.append(f"{np.mean(v):.2f} ({len(v)})" if v else "-")
        diffs = []
        for o in others:
            common = [s for s in seeds if s in per.get("auto", {}) and s in per[o]]
            if len(common) < 2:
                diffs.append("-")
                continue
            a = np.array([per["auto"][s]["figure"] for s in common])
            b = np.array([per[o][s]["figure"] for s in common])
            iv = paired_bootstrap(a, b)
            v = verdict(iv, digits=2)
            p = f", p {iv.p_value:.2g}" if np.isfinite(iv.p_value) else ""
            diffs.append(f"{iv.estimate:+.2f} [{iv.low:+.2f}, {iv.high:+.2f}{p}], {v.label}")
            if o == "sb3-zoo":
                target["vs sb3"].append((env, a.mean() >= b.mean()))
                target["worse than sb3"].append((env, v.label == "contradicted"))
            if o == "paper":
                target["vs paper"].append((env, a.mean() > b.mean(), v.label))
        walls = ", ".join(f"{np.mean([r['wall_s'] for r in per[s].values()]):.0f}" if per[s] else "-" for s in sides)
        winners = "; ".join(sorted({r.get("winner", "") for r in per.get("auto", {}).values()})) or "-"
        lines.append(f"| {env} ({budget_of[env]}) | {what} | " + " | ".join(cells) + " | " + " | ".join(diffs)
                     + f" | {walls} | {winners} |")
    from selflearn.runs.stats import min_attainable_p

    if len(seeds) and min_attainable_p(len(seeds)) >= 0.05:
        lines.append(f"\nwith {len(seeds)} seeds the exact sign-flip p is never below {min_attainable_p(len(seeds)):.3g}: "
                     f"no difference can be 'supported' or 'contradicted', so target 2 cannot fail; use --seeds 6 or more")
    if target["vs sb3"]:
        ahead = [e for e, ok in target["vs sb3"] if ok]
        worse = [e for e, bad in target["worse than sb3"] if bad]
        lines.append(f"\ntarget 1 (auto >= SB3 + Zoo by its mean on >= 4 of 6 envs): {len(ahead)} of "
                     f"{len(target['vs sb3'])} ({', '.join(ahead) or 'none'})")
        lines.append(f"target 2 (none worse than SB3 + Zoo by a paired interval): "
                     f"{'holds' if not worse else 'fails on ' + ', '.join(worse)}")
    if target["vs paper"]:
        behind = [e for e, ok, _ in target["vs paper"] if not ok]
        lines.append(f"target 3 (auto > paper defaults on every env, by its mean): "
                     f"{'holds' if not behind else 'fails on ' + ', '.join(behind)}; supported by a paired interval on "
                     f"{', '.join(e for e, _, v in target['vs paper'] if v == 'supported') or 'none'}")
    return lines


def estimate(rows: dict, envs: list[str], sides: list[str], seeds: list[int], budget_of: dict[str, int],
             race: int) -> list[str]:
    """The full run's hours from the quick run's seconds per env step of every (env, side)."""
    total, parts = 0.0, []
    for env in envs:
        for side in sides:
            done = [rows[(env, side, s, budget_of[env], race)] for s in seeds if (env, side, s, budget_of[env], race) in rows]
            if not done:
                continue
            per_step = float(np.mean([r["wall_s"] / max(1, r.get("env_steps") or budget_of[env]) for r in done]))
            factor = RACE_OVERHEAD if side.startswith("auto") else 1.0
            secs = per_step * SUITE[env][1] * 6 * factor
            total += secs
            parts.append(f"{env}/{side} {secs / 3600:.2f} h")
    return ["", f"estimated full run (--seeds 6 at the suite's budgets, race 3): {total / 3600:.1f} CPU-hours "
                f"(about {total / 3600 / 4:.1f} h with --workers 4 on 4 free cores); " + "; ".join(parts)]


if __name__ == "__main__":
    main()
