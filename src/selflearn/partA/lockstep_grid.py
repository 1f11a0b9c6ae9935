"""The paper's Part A grid, faithful to what the paper ran, trained in lockstep groups (paper section 5.3).

Presets (``PRESETS``; each cell is one (protocol, method, memory, exploration, reward, batch size, seed)):

* ``paper-faithful``: exactly the combinations the ICAART paper reports, nothing else:
  - bit-flip (section 5.3.1): DQN and DDQN with EG, DDPG with EGC only (the paper's bit-flip DDPG used
    EGC, 5.1.1), each x EXPR, PPROP, HER(EXPR), HERGD(PPROP) x non-shaped and shaped rewards, at batch
    sizes 16, 32, 64 and 128 (every combination gets the same four sizes);
  - pendulum (section 5.3.3): DQN and DDQN with EG, DDPG with EGC, OU and OUA, x EXPR, PPROP (both
    rewards) and HERGD(PPROP) (non-shaped only: the paper discarded HER/HERGD with shaped rewards; HER
    itself needs a goal-conditioned observation, which the paper pendulum does not have), batch 64;
  - the four OU / OUA noise traces (section 5.3.2);
  - the training-time study (``timing_configs``): the paper's time claims (PPROP costs more than EXPR,
    DDPG more than DDQN) cannot be judged on lockstep cells, whose wall time is shared by a group, so
    every method x {EXPR, PPROP} on both envs trains *alone* with the single-agent trainer for a fixed
    budget (bit-flip n = 8 shaped and the paper pendulum shaped, ``TIMING_STEPS`` env steps, batch 64,
    the paper's exploration), one seed's cells one after another in one job, and stores its ms per
    env step; ``TIMING_SEEDS`` = 8 seeds whatever ``--seeds`` is, so that a paired verdict is possible.
  The curriculum (5 attempts x 50 episodes x 200 flips, n up to 30) and the pendulum protocol (250 x 300
  steps, 20 test episodes after every 10th) are the paper's.
* ``paper-extra``: what the paper introduces but does not report (PRANK; HER/HERGD over every base;
  DDPG with OU/OUA on bit-flip), in its own preset, never in the paper table.

Which cells decide the lookup table (``lookup_selection``): batch 64 and the paper's exploration per
method (EG for DQN/DDQN, EGC for DDPG), one setting per (method, memory), so no combination wins by
taking the best of more noisy draws. The batch-size study (16, 32, 128) and the exploration study (OU,
OUA on the pendulum) are reported apart, with their own paired verdicts (``lookup_stats``).

Lockstep groups (``selflearn.rl.lockstep.group``): the cells that share method, memory, batch size and
protocol train together: on bit-flip every curriculum round n trains the 5 attempts of every
(reward, seed) cell still going as one group (agents that solve their attempt leave it), on the pendulum
the (reward, exploration, seed) cells train as one group (bit-flip groups are split by reward). A group's cells are stored one row each, keyed
by the cell's own config (which says ``engine = "lockstep"``), so the store resumes group by group:
``run_grid`` below skips a group whose cells are all stored and reruns a group that was cut off.

Commands (resumable; the same command continues an interrupted store; ``--ray-address`` runs the groups as
Ray tasks)::

    selflearn evaluate --grid paper-faithful --seeds 3 --workers 2 --store docs/results/partA-paper/partA-paper.sqlite
    selflearn report --grid paper-faithful --seeds 3 --store docs/results/partA-paper/partA-paper.sqlite \\
        --out docs/results/partA-paper --package-data

(``python -m selflearn.partA.lockstep_grid`` takes the same options, ``--report DIR`` for the second.)
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from selflearn.core.errors import UserError, unknown

KIND = "partA"
ENGINE = "lockstep"
BATCH_SIZES = (16, 32, 64, 128)
LOOKUP_BATCH = 64
PAPER_EXPLORE = {"dqn": "eg", "ddqn": "eg", "ddpg": "egc"}
DEFAULT_STORE = Path("docs") / "results" / "partA-paper" / "partA-paper.sqlite"


@dataclass(frozen=True)
class Combo:
    protocol: str
    method: str
    memory: str
    base: str | None
    exploration: str
    rewards: tuple[str, ...]
    batch_sizes: tuple[int, ...]


def _paper_combos() -> list[Combo]:
    out = []
    bit_memories = (("expr", None), ("pprop", None), ("her", "expr"), ("hergd", "pprop"))
    for method in ("dqn", "ddqn", "ddpg"):
        for memory, base in bit_memories:
            out.append(Combo("bitflip", method, memory, base, PAPER_EXPLORE[method], ("non-shaped", "shaped"), BATCH_SIZES))
    for method, explorations in (("dqn", ("eg",)), ("ddqn", ("eg",)), ("ddpg", ("egc", "ou", "oua"))):
        for exploration in explorations:
            for memory, base, rewards in (("expr", None, ("non-shaped", "shaped")), ("pprop", None, ("non-shaped", "shaped")),
                                          ("hergd", "pprop", ("non-shaped",))):
                out.append(Combo("pendulum", method, memory, base, exploration, rewards, (LOOKUP_BATCH,)))
    return out


def _extra_combos() -> list[Combo]:
    out = []
    both = ("non-shaped", "shaped")
    for method in ("dqn", "ddqn", "ddpg"):
        e = PAPER_EXPLORE[method]
        out.append(Combo("bitflip", method, "prank", None, e, both, (LOOKUP_BATCH,)))
        for memory, base in (("her", "pprop"), ("her", "prank"), ("hergd", "expr"), ("hergd", "prank")):
            out.append(Combo("bitflip", method, memory, base, e, both, (LOOKUP_BATCH,)))
        out.append(Combo("pendulum", method, "prank", None, e, both, (LOOKUP_BATCH,)))
    for exploration in ("ou", "oua"):
        for memory, base in (("expr", None), ("pprop", None), ("her", "expr"), ("hergd", "pprop")):
            out.append(Combo("bitflip", "ddpg", memory, base, exploration, both, (LOOKUP_BATCH,)))
    return out


# The protocol budgets below repeat those of partA.GridPreset on purpose: a lockstep preset is an explicit
# list of the paper's combinations rather than a cross product of name lists, so it is its own type.
@dataclass(frozen=True)
class Preset:
    name: str
    combos: tuple[Combo, ...]
    ou_study: bool = True
    attempts: int = 5
    episodes: int = 50
    flips: int = 200
    max_n: int = 30
    pendulum_episodes: int = 250
    pendulum_steps: int = 300
    test_every: int = 10
    test_episodes: int = 20
    ou_steps: int = 3000
    timing: bool = False


PRESETS = {
    "paper-faithful": Preset("paper-faithful", tuple(_paper_combos()), timing=True),
    "paper-extra": Preset("paper-extra", tuple(_extra_combos()), ou_study=False),
}

TIMING_STEPS = 4000
TIMING_BITS = 8
TIMING_SEEDS = 8  # whatever --seeds says: with 3 seeds no paired verdict is possible (sign-flip p >= 0.25)


def timing_configs(seeds: int = TIMING_SEEDS) -> list[dict[str, Any]]:
    """The training-time study (module docstring): per seed, method x memory x env, single agents."""
    return [dict(protocol="timing", env=env, method=method, memory=memory, base=None,
                 exploration=PAPER_EXPLORE[method], reward="shaped", batch_size=LOOKUP_BATCH, seed=seed,
                 steps=TIMING_STEPS, n_bits=TIMING_BITS if env == "bitflip" else None, engine="single")
            for seed in range(seeds) for env in ("bitflip", "pendulum")
            for method in ("dqn", "ddqn", "ddpg") for memory in ("expr", "pprop")]


def timing_cell(c: dict[str, Any]) -> dict[str, Any]:
    """Train one agent alone for ``steps`` env steps (the single-agent trainer, no greedy tests until the
    end); its wall time per env step is the cell's cost (``train_seconds`` covers the training loop only)."""
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train

    fields = dict(env=c["env"], method=c["method"], memory=c["memory"], explore=c["exploration"],
                  reward=c["reward"], batch_size=c["batch_size"], seed=c["seed"], steps=c["steps"],
                  epsilon_decay_steps=c["steps"], eval_episodes=1)
    if c["env"] == "bitflip":
        fields["n_bits"] = c["n_bits"]
    r = train(RunConfig(**fields))
    return dict(train_seconds=float(r["seconds"]), env_steps=int(r["env_steps"]),
                ms_per_step=1000.0 * float(r["seconds"]) / max(1, int(r["env_steps"])))


def cell_config(p: Preset, combo: Combo, reward: str, batch: int, seed: int) -> dict[str, Any]:
    """One cell's JSON config: the keys of ``partA``'s cells (so ``report`` reads them) plus the engine."""
    c: dict[str, Any] = dict(protocol=combo.protocol, method=combo.method, memory=combo.memory, base=combo.base,
                             exploration=combo.exploration, reward=reward, batch_size=batch, seed=seed, run={},
                             engine=ENGINE)
    if combo.protocol == "bitflip":
        c.update(attempts=p.attempts, episodes=p.episodes, flips=p.flips, max_n=p.max_n)
    else:
        c.update(episodes=p.pendulum_episodes, steps=p.pendulum_steps, test_every=p.test_every,
                 test_episodes=p.test_episodes)
    return c


def lookup_selection(c: dict[str, Any]) -> bool:
    """Whether a cell decides the lookup table: batch 64 and the paper's exploration for its method."""
    return int(c["batch_size"]) == LOOKUP_BATCH and c["exploration"] == PAPER_EXPLORE[c["method"]]


def grid_configs(preset: str | Preset, seeds: int = 1) -> list[dict[str, Any]]:
    """Every cell of a preset (training cells, then the OU traces)."""
    p = PRESETS[preset] if isinstance(preset, str) else preset
    if seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {seeds}")
    cells = [cell_config(p, combo, reward, batch, seed)
             for combo in p.combos for batch in combo.batch_sizes for reward in combo.rewards for seed in range(seeds)]
    if p.ou_study:
        from selflearn.partA.ou_study import ou_configs

        cells.extend(ou_configs(steps=p.ou_steps))
    if p.timing:
        cells.extend(timing_configs())
    return cells


def group_of(c: dict[str, Any]) -> tuple:
    """Cells with the same group train in one lockstep group (module docstring)."""
    if c.get("protocol") == "ou-study":
        return ("ou-study", c.get("name"))
    if c.get("protocol") == "timing":  # one seed's cells in one job: the methods compared see the same load
        return ("timing", c["seed"])
    budget = (c["attempts"], c["episodes"], c["flips"], c["max_n"]) if c["protocol"] == "bitflip" else \
        (c["episodes"], c["steps"], c["test_every"], c["test_episodes"])
    # bit-flip groups are split by reward (shaped curricula run much longer), so non-shaped cells store early
    reward = c["reward"] if c["protocol"] == "bitflip" else None
    return (c["protocol"], c["method"], c["memory"], c["base"], int(c["batch_size"]), budget, reward,
            tuple(sorted((str(k), str(v)) for k, v in (c.get("run") or {}).items())))


def groups(cells: Sequence[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """Cells grouped, the groups ordered so that a partly run grid fills the lookup table first: groups
    holding lookup cells first (bit-flip and pendulum alternating), then the rest; the OU traces last."""
    by: dict[tuple, list[dict[str, Any]]] = {}
    for c in cells:
        by.setdefault(group_of(c), []).append(c)
    def rank(members):
        c = members[0]
        if c.get("protocol") == "ou-study":
            return (3, 0)
        if c.get("protocol") == "timing":  # minutes in all: right after the lookup groups
            return (0.5, 0)
        lookup = any(lookup_selection(m) for m in members)
        return (0 if lookup else 1 + abs(math.log2(int(c["batch_size"]) / LOOKUP_BATCH)), 0)
    ordered = sorted(by.values(), key=rank)
    first = [g for g in ordered if rank(g)[0] == 0]
    bit = [g for g in first if g[0]["protocol"] == "bitflip"]
    pend = [g for g in first if g[0]["protocol"] == "pendulum"]
    mixed = [g for pair in itertools.zip_longest(pend, bit) for g in pair if g is not None]
    return mixed + [g for g in ordered if rank(g)[0] != 0]


def run_config(c: dict[str, Any], **extra: Any):
    """The ``RunConfig`` of a training cell (bit-flip: ``n_bits`` and ``seed`` in ``extra``). Exploration
    decays over the whole training budget of one run, as the paper recommends (section 5.2)."""
    from selflearn.rl.config import RunConfig

    length = c["flips"] if c["protocol"] == "bitflip" else c["steps"]
    budget = c["episodes"] * length
    fields = dict(env=c["protocol"], method=c["method"], memory=c["memory"], memory_base=c["base"] or "expr",
                  explore=c["exploration"], reward=c["reward"], batch_size=c["batch_size"], seed=c["seed"],
                  episodes=c["episodes"], max_episode_steps=length, epsilon_decay_steps=budget)
    if c["exploration"] == "oua":
        fields["oua_decay_steps"] = budget
    fields.update(c.get("run") or {})
    fields.update(extra)
    return RunConfig(**fields)


# ------------------------------------------------------------------------------------------------------
# lockstep protocols
def attempt_seed(seed: int, n: int, attempt: int) -> int:
    """The curriculum's per-attempt seed (as ``protocols.attempt_seed``): a fresh agent per attempt."""
    return (seed * 1_000_003 + n * 1_009 + attempt) % (2**31)


def curriculum_lockstep(cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's bit-flip curriculum (``protocols.bitflip_curriculum``) for several cells at once: at
    every n, the attempts of every cell still going train as one lockstep group; an attempt stops at its
    first passed greedy test (the table target within n flips after an episode), a cell goes on to n + 1
    when at least one of its attempts succeeded. Per cell the same result keys as the single-agent
    protocol, with ``train_seconds`` the cell's share of the group's wall time."""
    from selflearn.rl.lockstep.group import train_group

    state = [dict(largest=0, total=0, successes=0, seconds=0.0, steps=0, per_n=[], alive=True) for _ in cells]
    wall = time.perf_counter()
    max_n = max(int(c["max_n"]) for c in cells)
    for n in range(1, max_n + 1):
        members = [i for i, s in enumerate(state) if s["alive"] and n <= int(cells[i]["max_n"])]
        if not members:
            break
        configs, owner = [], []
        for i in members:
            c = cells[i]
            for attempt in range(int(c["attempts"])):
                configs.append(run_config(c, n_bits=n, seed=attempt_seed(c["seed"], n, attempt))
                               .replace(eval_every=1, eval_episodes=1, eval_max_steps=n))
                owner.append(i)
        hit: dict[int, int] = {}

        def stop_when_solved(event: dict[str, Any]) -> bool:
            if event["eval"] is not None and event["eval"]["success_rate"] == 1.0:
                hit[event["index"]] = event["episode"] + 1
                return True
            return False

        out = train_group(configs, callback=stop_when_solved)
        solved: dict[int, list[int | None]] = {i: [] for i in members}
        for j, (i, r) in enumerate(zip(owner, out)):
            s = state[i]
            s["seconds"] += float(r["seconds"])
            s["steps"] += int(r["env_steps"])
            solved[i].append(hit.get(j))
        for i in members:
            s = state[i]
            ok = sum(e is not None for e in solved[i])
            s["total"] += len(solved[i])
            s["successes"] += ok
            s["per_n"].append(dict(n=n, successes=ok, episodes_to_solve=solved[i]))
            if ok == 0:
                s["alive"] = False
            else:
                s["largest"] = n
    wall = time.perf_counter() - wall
    return [dict(largest_n=s["largest"], success_rate=s["successes"] / s["total"], attempts=s["total"],
                 successes=s["successes"], train_seconds=s["seconds"], wall_seconds=wall, group_wall_seconds=wall,
                 capped=s["largest"] == int(c["max_n"]), stopped_by_time=False, per_n=s["per_n"],
                 env_steps=s["steps"], lockstep_cells=len(cells)) for s, c in zip(state, cells)]


def pendulum_lockstep(cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's pendulum protocol (``protocols.pendulum_protocol``) for several cells as one lockstep group."""
    from selflearn.rl.lockstep.group import train_group

    start = time.perf_counter()
    configs = [run_config(c).replace(episodes=c["episodes"], steps=None, max_episode_steps=c["steps"],
                                     eval_every=c["test_every"], eval_episodes=c["test_episodes"],
                                     eval_max_steps=c["steps"]) for c in cells]
    out = train_group(configs)
    wall = time.perf_counter() - start
    results = []
    for r in out:
        curve = r["eval_curve"]
        results.append(dict(eval_episodes=[int(e["episode"]) for e in curve], eval_mean=[float(e["mean_return"]) for e in curve],
                            eval_std=[float(e["std_return"]) for e in curve], train_seconds=float(r["seconds"]),
                            env_steps=int(r["env_steps"]), steps_per_second=r["steps_per_second"],
                            episodes=int(r["episodes"]), group_wall_seconds=wall, lockstep_cells=len(cells)))
    return results


def group_job(job: dict[str, Any]) -> dict[str, Any]:
    """Executor job: ``{"cells": [...]}`` in, ``{"results": [...]}`` out (one result per cell, in order)."""
    cells = job["cells"]
    protocol = cells[0].get("protocol")
    if protocol == "ou-study":
        from selflearn.partA.ou_study import ou_cell

        return {"results": [ou_cell(c) for c in cells]}
    if protocol == "timing":
        return {"results": [timing_cell(c) for c in cells]}
    if protocol == "bitflip":
        return {"results": curriculum_lockstep(cells)}
    if protocol == "pendulum":
        return {"results": pendulum_lockstep(cells)}
    raise unknown("protocol", protocol, ("bitflip", "pendulum", "ou-study", "timing"))


#: the issue's time target for the whole paper-faithful preset with 3 seeds, on two local workers
TARGET_HOURS = 4.0
LOCAL_WORKERS = 2


@dataclass
class Summary:
    total: int
    skipped: int
    ran: int
    failed: int
    groups: int


def run_grid(grid: str = "paper-faithful", seeds: int = 3, workers: int = 2, ray_address: str | None = None,
             store_path: str | Path = DEFAULT_STORE, log=print) -> Summary:
    """Run a preset's cells into the store group by group (finished cells skipped; a group with any
    unfinished cell runs whole, its finished cells stored again with their new, identical numbers)."""
    from selflearn.runs.executor import make_executor
    from selflearn.runs.store import ResultsStore, config_key

    if grid not in PRESETS:
        raise unknown("grid", grid, PRESETS)
    cells = grid_configs(grid, seeds)
    with ResultsStore(store_path) as store:
        finished = store.finished_keys(KIND)
    todo = [g for g in groups(cells) if any(config_key(c) not in finished for c in g)]
    skipped = sum(len(g) for g in groups(cells)) - sum(len(g) for g in todo)
    log(f"{grid}: {len(cells)} cells in {len(groups(cells))} groups; {skipped} cells stored, {len(todo)} groups to run")
    executor = make_executor(workers, ray_address)
    ran = failed = 0
    try:
        with ResultsStore(store_path) as store:
            for outcome in executor.map_unordered(group_job, [{"cells": g} for g in todo]):
                members = outcome.config["cells"]
                if outcome.error is not None:
                    for c in members:
                        store.put(KIND, c, None, outcome.error, outcome.seconds)
                    failed += len(members)
                    log(f"failed group {group_of(members[0])}: {outcome.error.splitlines()[0]}")
                    continue
                for c, r in zip(members, outcome.result["results"]):
                    store.put(KIND, c, r, None, r.get("train_seconds", outcome.seconds))
                ran += len(members)
                log(f"{time.strftime('%H:%M:%S')} group {group_of(members[0])[:5]}: {len(members)} cells in "
                    f"{outcome.seconds:.0f} s ({outcome.seconds / len(members):.1f} s per cell)")
    finally:
        close = getattr(executor, "close", None)
        if close:
            close()
    return Summary(total=len(cells), skipped=skipped, ran=ran, failed=failed, groups=len(todo))


def group_seconds(members: Sequence[dict[str, Any]]) -> float:
    """Wall seconds of one group's job from its stored rows: the lockstep group's own clock
    (``group_wall_seconds``, the same in every member), else the members' stored seconds added up (the
    timing study's cells run one after another in one job; an OU-study group is one cell)."""
    walls = [r["result"].get("group_wall_seconds") for r in members]
    if walls and walls[0] is not None:
        return float(walls[0])
    return float(sum(r.get("seconds") or 0.0 for r in members))


def group_label(c: dict[str, Any]) -> str:
    """A group's name in the report: protocol, method, memory, base, batch (and the bit-flip reward)."""
    key = group_of(c)
    if c.get("protocol") in ("bitflip", "pendulum"):
        return ", ".join(str(x) for x in key[:5]) + ("" if key[6] is None else f", {key[6]}")
    return ", ".join(str(x) for x in key)


def time_target_line(total_seconds: float, seeds: int) -> str:
    """The time target's verdict for a finished grid whose groups' wall times add to ``total_seconds``:
    ``LOCAL_WORKERS`` workers cannot finish it in less than that sum over the workers."""
    least = total_seconds / LOCAL_WORKERS / 3600
    return (f"Time target (the whole preset with {seeds} seeds in at most {TARGET_HOURS:g} hours of wall time on "
            f"{LOCAL_WORKERS} cores): the groups' wall times add to {total_seconds / 3600:.2f} group-hours, so "
            f"{LOCAL_WORKERS} workers needed at least {least:.2f} hours at the loads they ran under: "
            f"{'met' if least <= TARGET_HOURS else 'not met'}.")


def write_paper_report(store_path: str | Path, out_dir: str | Path, grid: str = "paper-faithful", seeds: int = 3,
                       command: str | None = None, package_data: bool = False, figures: bool = True,
                       note: str | None = None) -> Path:
    """``report.md`` (the lookup table with its certainty, the claims, the run's progress and wall times),
    ``lookup_table.json`` (``lookup_stats`` schema), and every setting's figures and CSVs
    (``settings_report.md`` by ``partA.report``), all from the store; ``package_data`` also writes
    the package's ``selflearn/data/lookup_table.json``."""
    import numpy as np

    from selflearn.partA import lookup as lookup_stats
    from selflearn.partA.report import write_report
    from selflearn.runs.store import ResultsStore, config_key

    out = Path(out_dir)
    cells = grid_configs(grid, seeds)
    keys = {config_key(c) for c in cells}
    with ResultsStore(store_path) as store:
        rows = [r for r in store.rows(KIND) if r["key"] in keys]
        failed = [r for r in store.rows(KIND, status="failed") if r["key"] in keys]
    settings_md = write_report(store_path, out, command=command, figures=figures, keys=keys,
                               title=f"Part A, {grid} grid, every setting")
    settings_md.replace(out / "settings_report.md")
    doc = lookup_stats.document(rows, Path(store_path).name, grid, seeds)
    lookup_stats.write_lookup_json(doc, out / "lookup_table.json")
    if package_data:
        lookup_stats.write_lookup_json(doc, lookup_stats.PACKAGE_DATA)
    done = {r["key"] for r in rows}
    all_groups = groups(cells)
    finished_groups = [g for g in all_groups if all(config_key(c) in done for c in g)]
    by_key = {r["key"]: r for r in rows}
    walls = [(group_label(g[0]), len(g), group_seconds([by_key[config_key(c)] for c in g])) for g in finished_groups]
    lines = [f"# Part A, {grid} grid ({seeds} seeds): the lookup table and how sure it is", "",
             f"Generated from `{Path(store_path).name}`: {len(rows)} of {len(cells)} cells finished "
             f"({len(finished_groups)} of {len(all_groups)} lockstep groups), {len(failed)} failed.", ""]
    if command:
        lines += [f"Made by: `{command}`", ""]
    if note:
        lines += [note, ""]
    lines += ["## The lookup table (paper Table 1 layout), with its certainty", "", lookup_stats.RULE, "",
              lookup_stats.markdown(doc), "",
              "Every setting's figures, CSVs and plots: [settings_report.md](settings_report.md) (its own table there "
              "picks each combination's best setting over explorations and batch sizes; the table above is the one "
              "that counts: one setting per combination).", ""]
    if walls:
        lines += ["## Measured wall time per cell", "",
                  "| group (protocol, method, memory, base, batch) | cells | group wall s | wall s per cell |", "|---|---|---|---|"]
        for label, n, wall in walls:
            lines.append(f"| {label} | {n} | {wall:.0f} | {wall / n:.1f} |")
        total = sum(w for _, _, w in walls)
        ncells = sum(n for _, n, _ in walls)
        lines += ["", f"Finished groups: {ncells} cells in {total:.0f} s of group wall time "
                  f"({total / max(ncells, 1):.1f} s per cell; groups ran two at a time).", ""]
        if len(finished_groups) == len(all_groups):
            lines += [time_target_line(total, seeds), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m selflearn.partA.lockstep_grid", description=__doc__.splitlines()[0])
    ap.add_argument("--grid", default="paper-faithful", choices=sorted(PRESETS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--store", default=str(DEFAULT_STORE))
    ap.add_argument("--report", default=None, help="only write the report of the store to this folder (no training)")
    ap.add_argument("--package-data", action="store_true", help="with --report: also update the package's lookup table")
    ap.add_argument("--note", default=None, help="with --report: a paragraph under the title (how the store was made)")
    a = ap.parse_args(argv)
    if a.report:
        command = (f"python -m selflearn.partA.lockstep_grid --grid {a.grid} --seeds {a.seeds} --store {a.store} "
                   f"--report {a.report}")
        path = write_paper_report(a.store, a.report, a.grid, a.seeds, command, a.package_data, note=a.note)
        print(f"report written to {path}")
        return 0
    try:
        s = run_grid(a.grid, a.seeds, a.workers, a.ray_address, a.store, log=lambda m: print(m, flush=True))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{a.grid}: {s.total} cells, {s.skipped} already stored, {s.ran} run, {s.failed} failed; store {a.store}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def config_key_of(c: dict[str, Any]) -> str:
    """The store key of a cell config."""
    from selflearn.runs.store import config_key

    return config_key(c)
