"""Part A's evaluation grid (paper section 5.3): run a preset into the results store, and the one-call main job.

``evaluate(grid, ...)`` runs a preset's cells (``selflearn.partA.presets``) through
``selflearn.runs.grid.run_grid``, the loop every grid uses (skip what is stored, leases shared with other
drivers on the same store, progress): the cells one job each (``cells.cell``), or, for a lockstep preset,
one job per lockstep group (``cells.group_job``) whose cells are stored one row each. Rerun the same
command after a crash or Ctrl-C to finish the rest; a lockstep group that was cut off runs again whole.

``run_quick_grid_and_report(out_dir, workers)`` is the README's main job: the quick grid and its report.

**Select, then confirm** (a preset with ``confirm``, ``paper-power``): ``evaluate`` runs the grid's cells on
the selection seeds (0-2: the ``paper-faithful`` cells, the same rows, plus pendulum HER), then reads the
store and runs ``confirmation_configs``: every lookup candidate at the setting (exploration, batch size)
chosen on the selection seeds by the lookup rule (``partA.lookup.candidates``), on seeds 3 .. --seeds - 1,
with the bit-flip curriculum going up to ``confirm_max_n`` (the compute bound, 60, instead of 30); plus
the pendulum DDPG cells of every exploration on those seeds (for the claims EGC vs OU and OUA vs OU).
The choice reads only rows of the selection seeds, which never change, so a rerun resumes the same cells.
``estimate`` prints the runs left and their hours from the wall times recorded in the store.
"""

from __future__ import annotations

import shlex

import numpy as np
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from selflearn.core.errors import UserError
from selflearn.partA.cells import cell, group_job, group_members
from selflearn.partA.presets import (KIND, LOCKSTEP, MAX_GROUP, SELECTION_SEEDS, Preset, grid_configs, grid_keys,
                                     groups, is_selection_seed, preset)

DEFAULT_STORE = Path("results") / "partA.sqlite"



def check_limit(p: Preset, limit: int | None) -> None:
    """Refuse a ``--limit`` the preset cannot take: a lockstep preset runs whole groups; else it must be >= 1."""
    if limit is None:
        return
    if p.engine == LOCKSTEP:
        raise UserError(f"--limit is for the quick and paper grids; {p.name} runs whole lockstep groups "
                        f"(stop it any time and rerun the same command to continue)")
    if limit < 1:
        raise UserError(f"--limit must be >= 1, got {limit}")


def check_max_group(max_group: int) -> None:
    """Refuse a confirmation group size below one cell."""
    if max_group < 1:
        raise UserError(f"--max-group must be >= 1 (default {MAX_GROUP}), got {max_group}")


def evaluate(grid: str | Preset = "quick", seeds: int = 1, workers: int = 1, ray_address: str | None = None,
             store_path: str | Path = DEFAULT_STORE, show_progress: bool | None = None, limit: int | None = None,
             deadline: float | None = None, max_group: int = MAX_GROUP):
    """Run a preset's grid into the store (skipping finished cells); returns the ``GridSummary`` (counts
    of cells). ``limit`` runs only the first cells of a grid whose cells run one by one. A ``confirm``
    preset runs its selection cells, then its confirmation cells (module docstring). ``deadline`` (a
    ``time.time()`` instant): start no cell or lockstep group that, by the wall times the store records,
    would end after it (``run_grid``); the running ones finish. The same estimates give the progress
    line's ETA. ``max_group``: a confirmation lockstep group's most cells (``confirmation_groups``)."""
    from selflearn.runs.executor import make_executor
    from selflearn.runs.grid import run_grid
    from selflearn.runs.store import ResultsStore

    p = preset(grid)
    check_limit(p, limit)
    check_max_group(max_group)
    configs = grid_configs(p, seeds)
    if p.engine == LOCKSTEP:
        jobs, fn, members = [{"cells": g} for g in groups(configs)], group_job, group_members
    else:
        jobs, fn, members = configs[:limit], cell, None
    executor = make_executor(workers, ray_address)
    try:
        with ResultsStore(store_path) as store:
            expected = group_seconds_estimate(p, store.rows(KIND))   # the deadline's and the progress line's ETA
            summary = run_grid(store, KIND, jobs, fn, executor, description=f"part A {p.name} grid",
                               show_progress=show_progress, members=members, deadline=deadline,
                               expected_seconds=expected)
            if not p.confirm:
                return summary
            rows = store.rows(KIND)
            more, _ = confirmation_configs(p, seeds, rows)
            second = run_grid(store, KIND, [{"cells": g} for g in confirmation_groups(more, max_group)],
                              group_job, executor,
                              description=f"part A {p.name} grid, confirmation seeds", show_progress=show_progress,
                              members=group_members, deadline=deadline,
                              expected_seconds=group_seconds_estimate(p, rows))
            return summary + second
    finally:
        close = getattr(executor, "close", None)
        if close:
            close()


# ------------------------------------------------------------------------------------------------------
# select, then confirm
def _candidate(c: dict[str, Any]) -> tuple:
    from selflearn.partA.lookup import action_space, state_space

    return (action_space(c["method"]), state_space(c["protocol"]), c["reward"], c["method"], c["memory"], c.get("base"))


def confirmation_configs(p: str | Preset, seeds: int, rows: Sequence[dict[str, Any]]
                         ) -> tuple[list[dict[str, Any]], list[tuple]]:
    """The confirmation cells of a ``confirm`` preset (module docstring) from the store's ``rows``, and the
    candidates still pending (a selection cell of theirs is not finished, so their setting is not chosen
    yet). A candidate's cell on seed s is its selection config at the chosen setting with ``seed`` s (and
    bit-flip ``max_n`` = ``confirm_max_n``)."""
    from selflearn.partA.lookup import candidates
    from selflearn.runs.store import config_key

    p = preset(p)
    selection = [c for c in grid_configs(p, seeds) if c["protocol"] in ("bitflip", "pendulum")]
    keys = {config_key(c) for c in selection}
    done = {r["key"] for r in rows if r["key"] in keys}
    by_candidate: dict[tuple, list[dict[str, Any]]] = {}
    for c in selection:
        by_candidate.setdefault(_candidate(c), []).append(c)
    chosen = {}
    for cell, cands in candidates([r for r in rows if r["key"] in keys]).items():
        for cand in cands:
            chosen[(*cell, *cand["candidate"])] = cand["setting"]
    out, pending = [], []
    for cand, configs in by_candidate.items():
        if not all(config_key(c) in done for c in configs) or cand not in chosen:
            pending.append(cand)
            continue
        exploration, batch = chosen[cand]
        template = next(c for c in configs if (c["exploration"], int(c["batch_size"])) == (exploration, batch))
        templates = [template]
        if template["protocol"] == "pendulum" and template["method"] == "ddpg":  # the exploration claims
            templates = sorted({(c["exploration"], int(c["batch_size"])): c for c in configs
                                if int(c["batch_size"]) == batch and c["seed"] == template["seed"]}.values(),
                               key=lambda c: c["exploration"] != exploration)
        for t in templates:
            for seed in range(SELECTION_SEEDS, seeds):
                c = dict(t, seed=seed)
                if c["protocol"] == "bitflip" and p.confirm_max_n is not None:
                    c["max_n"] = p.confirm_max_n
                out.append(c)
    unique = {config_key(c): c for c in out}
    return list(unique.values()), pending


def confirmation_groups(configs: Sequence[dict[str, Any]], max_group: int = MAX_GROUP
                        ) -> list[list[dict[str, Any]]]:
    """The confirmation cells' lockstep groups (``presets.groups``), each cut into groups of at most
    ``max_group`` cells (by default ``MAX_GROUP``: a DDPG pendulum group holds 2 rewards x 3 explorations x
    10 seeds). A lockstep group runs until its slowest member ends, so a smaller ``max_group`` makes jobs
    short enough for a sitting under a deadline, at some aggregate throughput; what each cell draws does
    not depend on its group (``tests/test_lockstep.py``)."""
    check_max_group(max_group)
    out = []
    for g in groups(configs):
        out += [g[i:i + max_group] for i in range(0, len(g), max_group)]
    return out


def grid_rows_keys(p: str | Preset, seeds: int, rows: Sequence[dict[str, Any]]) -> set[str]:
    """Every store key of a preset's grid: its cells and, for a ``confirm`` preset, the confirmation cells
    that ``rows`` choose."""
    from selflearn.runs.store import config_key

    p = preset(p)
    keys = grid_keys(p, seeds)
    if p.confirm:
        keys |= {config_key(c) for c in confirmation_configs(p, seeds, rows)[0]}
    return keys


def run_quick_grid_and_report(out_dir: str | Path, workers: int = 2, store_path: str | Path | None = None,
                              show_progress: bool | None = None) -> Path:
    """The README's main job: run the quick grid (resumable) and write the report; returns report.md."""
    from selflearn.partA.report import write_report

    out = Path(out_dir)
    store_path = Path(store_path) if store_path is not None else out / "partA.sqlite"
    evaluate("quick", seeds=1, workers=workers, store_path=store_path, show_progress=show_progress)
    command = (f"selflearn evaluate --grid quick --workers {workers} --store {shlex.quote(str(store_path))} "
               f"--report {shlex.quote(str(out))}")
    return write_report(store_path, out, command=command, keys=grid_keys("quick"), title="Part A, quick grid")


# ------------------------------------------------------------------------------------------------------
# the compute estimate of what a grid still has to run
def _setting(c: dict[str, Any]) -> tuple:
    if c.get("protocol") == "timing":
        return ("timing", c["env"], c["method"], c["memory"])
    if c.get("protocol") == "ou-study":
        return ("ou-study",)
    return (c["protocol"], c["method"], c["memory"], c.get("base"), c["exploration"], int(c["batch_size"]), c["reward"])


def _cell_seconds(rows: Sequence[dict[str, Any]]) -> dict[tuple, list[float]]:
    """Recorded wall seconds per cell, by setting: a lockstep cell's group wall time over its group's size
    (what the group cost per cell), a single agent's stored seconds."""
    out: dict[tuple, list[float]] = {}
    for r in rows:
        res, c = r.get("result") or {}, r["config"]
        wall, k = res.get("group_wall_seconds"), res.get("lockstep_cells")
        sec = float(wall) / int(k) if wall is not None and k else float(r.get("seconds") or 0.0)
        out.setdefault(_setting(c), []).append(sec)
    return out


def extension_factor(result: dict[str, Any], max_n: int, attempts: int, episodes: int, flips: int) -> float:
    """A bit-flip run that reached its curriculum's end: the env steps it would take with the curriculum
    going on to ``max_n``, over its recorded steps. The mean episodes to solve of the last 8 lengths, fitted
    by a line in n, extrapolated; a length whose fitted episodes reach ``episodes`` fails (every attempt runs
    them all) and ends the run. 1 for a run that ended by a failure."""
    if not result.get("capped") or not result.get("env_steps"):
        return 1.0
    pts = [(p["n"], float(np.mean([e for e in p["episodes_to_solve"] if e is not None])))
           for p in result["per_n"][-8:] if any(e is not None for e in p["episodes_to_solve"])]
    n0 = int(result["largest_n"])
    if len(pts) >= 2:
        slope, intercept = np.polyfit([x for x, _ in pts], [y for _, y in pts], 1)
    else:
        slope, intercept = 0.0, pts[-1][1] if pts else float(episodes)
    extra = 0.0
    for n in range(n0 + 1, max_n + 1):
        e = max(1.0, intercept + slope * n)
        if e >= episodes:
            extra += attempts * episodes * flips
            break
        extra += attempts * e * flips
    return 1.0 + extra / float(result["env_steps"])


def _analogue(setting: tuple, known: dict[tuple, list[float]]) -> tuple[float, str]:
    """Seconds per cell of a setting that has none recorded: pendulum HER(EXPR) as HERGD(PPROP) of the same
    method, exploration and batch (the same network, one more relabelling pass); else the mean of the
    protocol's recorded cells."""
    if setting in known:
        return float(np.mean(known[setting])), ""
    if setting[0] == "pendulum" and setting[2] == "her":
        twin = ("pendulum", setting[1], "hergd", "pprop", setting[4], setting[5], setting[6])
        if twin in known:
            return float(np.mean(known[twin])), "as HERGD(PPROP)"
    same = [v for k, vs in known.items() if k[0] == setting[0] for v in vs]
    return (float(np.mean(same)) if same else 60.0), "protocol mean"


def estimate(p: str | Preset, seeds: int, rows: Sequence[dict[str, Any]], workers: int = 2,
             max_group: int = MAX_GROUP) -> dict[str, Any]:
    """What ``evaluate`` still has to run for this grid and store, and its wall time estimated from the wall
    times recorded in the store (``_cell_seconds``): per lockstep group its cells' seconds added up, the
    bit-flip confirmation cells of settings whose selection runs reached max n 30 scaled by their
    ``extension_factor`` (mean over the setting's recorded runs), a pending candidate's confirmation cells
    at the costliest of its settings; once confirmation groups have finished, every confirmation group's
    figure times ``confirmation_scale`` (how far the finished ones ran past theirs). Hours: the groups
    packed on ``workers`` workers, longest first (a lockstep group runs on one worker). Recorded times are
    those of the loads the store ran under."""
    from selflearn.runs.store import config_key

    p = preset(p)
    done = {r["key"] for r in rows}
    known, factors = _cell_seconds(rows), _extension_factors(p, rows)
    scales = confirmation_scale(p, rows)
    first = grid_configs(p, seeds)
    jobs = [("selection", g) for g in groups(first)]
    pending: list[tuple] = []
    if p.confirm:
        more, pending = confirmation_configs(p, seeds, rows)
        # a pending candidate (its selection cells not all run): its confirmation cells at its costliest setting
        sel = [c for c in first if c["protocol"] in ("bitflip", "pendulum")]
        for cand in pending:
            configs = [c for c in sel if _candidate(c) == cand and c["seed"] == 0]
            worst = max(configs, key=lambda c: _analogue(_setting(c), known)[0])
            for seed in range(SELECTION_SEEDS, seeds):
                c = dict(worst, seed=seed)
                if c["protocol"] == "bitflip" and p.confirm_max_n is not None:
                    c["max_n"] = p.confirm_max_n
                more.append(c)
        jobs += [("confirmation", g) for g in confirmation_groups(more, max_group)]
    listed, notes = [], set()
    for phase, g in jobs:
        todo = [c for c in g if config_key(c) not in done]
        if not todo:
            continue
        seconds = _group_seconds(todo, phase == "confirmation", known, factors, notes)
        if phase == "confirmation":
            seconds *= scales[todo[0]["protocol"]][0]
        c = todo[0]
        label = f"timing, seed {c['seed']}" if c["protocol"] == "timing" else (
            f"{c['protocol']}, {c.get('method', c.get('name', ''))}, {c.get('memory', '')}"
            f"{'(' + c['base'] + ')' if c.get('base') else ''}, b{c.get('batch_size', '')}"
            + (f", {c['reward']}" if c["protocol"] == "bitflip" else ""))
        listed.append(dict(phase=phase, group=label, cells=len(todo), seconds=seconds))
    loads = [0.0] * max(1, workers)
    for j in sorted(listed, key=lambda j: -j["seconds"]):
        loads[loads.index(min(loads))] += j["seconds"]
    total = sum(j["seconds"] for j in listed)
    return dict(grid=p.name, seeds=seeds, workers=workers, groups=listed, cells=sum(j["cells"] for j in listed),
                confirmation_scale=scales,
                group_hours=total / 3600, hours=max(loads) / 3600, pending=pending, notes=sorted(notes))


def _extension_factors(p: Preset, rows: Sequence[dict[str, Any]]) -> dict[tuple, list[float]]:
    """Per bit-flip setting, its recorded runs' ``extension_factor`` to the preset's ``confirm_max_n``."""
    factors: dict[tuple, list[float]] = {}
    for r in rows:
        c = r["config"]
        if c.get("protocol") == "bitflip" and p.confirm_max_n:
            factors.setdefault(_setting(c), []).append(
                extension_factor(r["result"], p.confirm_max_n, int(c["attempts"]), int(c["episodes"]), int(c["flips"])))
    return factors


def _group_seconds(todo: Sequence[dict[str, Any]], confirmation: bool, known: dict[tuple, list[float]],
                   factors: dict[tuple, list[float]], notes: set[str] | None = None) -> float:
    """A lockstep group's estimated wall seconds: its cells' recorded seconds per cell (``_analogue``) added
    up, a bit-flip confirmation cell's scaled by its setting's mean extension factor."""
    seconds = 0.0
    for c in todo:
        sec, how = _analogue(_setting(c), known)
        if how and notes is not None:
            notes.add(f"{_setting(c)[:5]}: {how}")
        if confirmation and c["protocol"] == "bitflip":
            sec *= float(np.mean(factors.get(_setting(c), [1.0])))
        seconds += sec
    return seconds


def _is_confirmation(c: dict[str, Any]) -> bool:
    return not is_selection_seed(c.get("seed", 0)) and c.get("protocol") in ("bitflip", "pendulum")


def confirmation_scale(p: str | Preset, rows: Sequence[dict[str, Any]]) -> dict[str, tuple[float, int]]:
    """How far the finished confirmation groups ran past their prediction, per protocol (bit-flip,
    pendulum): the median over them of the group's measured wall time over what ``_group_seconds``
    predicts for it from the selection cells alone, and how many groups it is taken over; a protocol with
    none finished takes the median over all (``"all"``; (1, 0) before any group has finished). A
    confirmation group of 10 seeds runs until its slowest seed's curriculum ends, which the per-cell share
    of a 3-seed selection group does not see, so that prediction runs low (measured 1.2-3.5x for
    bit-flip on the paper-power grid)."""
    p = preset(p)
    selection = [r for r in rows if not _is_confirmation(r["config"])]
    known, factors = _cell_seconds(selection), _extension_factors(p, selection)
    groups: dict[tuple[float, int], list[dict[str, Any]]] = {}
    for r in rows:
        res = r.get("result") or {}
        if _is_confirmation(r["config"]) and res.get("group_wall_seconds") is not None and res.get("lockstep_cells"):
            # a lockstep group's clock is the same float in each of its members: it names the group
            groups.setdefault((float(res["group_wall_seconds"]), int(res["lockstep_cells"])), []).append(r["config"])
    ratios: dict[str, list[float]] = {}
    for (wall, size), cells in groups.items():
        if len(cells) != size or not all(_setting(c) in known for c in cells):
            continue
        predicted = _group_seconds(cells, True, known, factors)
        if predicted > 0:
            ratios.setdefault(cells[0]["protocol"], []).append(wall / predicted)
    every = [x for xs in ratios.values() for x in xs]
    out = {"all": (float(np.median(every)), len(every)) if every else (1.0, 0)}
    for protocol in ("bitflip", "pendulum"):
        xs = ratios.get(protocol)
        out[protocol] = (float(np.median(xs)), len(xs)) if xs else out["all"]
    return out


def group_seconds_estimate(p: str | Preset, rows: Sequence[dict[str, Any]]):
    """A function of a lockstep group job (``{"cells": [...]}``) or of one cell's config to its estimated wall
    seconds from the store's ``rows`` (as ``estimate``; None where the store records no cell of the group's protocols yet),
    for ``evaluate``'s deadline."""
    p = preset(p)
    known, factors = _cell_seconds(rows), _extension_factors(p, rows)
    scales = confirmation_scale(p, rows)
    recorded = {k[0] for k in known}

    def seconds(job: dict[str, Any]) -> float | None:
        cells = job["cells"] if "cells" in job else [job]
        if any(_setting(c)[0] not in recorded for c in cells):  # no cell of its protocol has run yet
            return None
        confirmation = any(_is_confirmation(c) for c in cells)
        scale = scales[cells[0]["protocol"]][0] if confirmation else 1.0
        return _group_seconds(cells, confirmation, known, factors) * scale

    return seconds


def estimate_text(e: dict[str, Any]) -> str:
    """``estimate`` as the lines ``selflearn evaluate --estimate`` prints."""
    lines = [f"{e['grid']} grid, --seeds {e['seeds']}: {e['cells']} cells to run in {len(e['groups'])} lockstep groups",
             "", "phase         cells  est. s  group"]
    for j in e["groups"]:
        lines.append(f"{j['phase']:<13} {j['cells']:>5} {j['seconds']:>7.0f}  {j['group']}")
    lines += ["", f"estimate: {e['group_hours']:.2f} group-hours; {e['hours']:.2f} h of wall time on {e['workers']} "
              f"workers (the groups packed longest first), at the per-cell wall times recorded in the store"]
    scales = e.get("confirmation_scale") or {}
    if scales.get("all", (1.0, 0))[1]:
        lines.append("confirmation groups scaled by how far the finished ones ran past their prediction from the "
                     "selection cells (the median of measured over predicted wall time): " + "; ".join(
                         f"{protocol} x{x:.2f} ({n} group{'' if n == 1 else 's'})" for protocol, (x, n) in scales.items()
                         if protocol != "all"))
    if e["pending"]:
        lines.append(f"{len(e['pending'])} candidates not chosen yet (selection cells to run first), estimated at "
                     f"their costliest setting: " + "; ".join("/".join(str(x) for x in c) for c in e["pending"]))
    if e["notes"]:
        lines.append("settings with no recorded time: " + "; ".join(e["notes"]))
    return "\n".join(lines)
