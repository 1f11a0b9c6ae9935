"""The report of a lockstep paper preset (``paper-faithful``, ``paper-extra``): the lookup table with its
certainty, the paper's claims, the run's progress and its measured wall time per lockstep group.

``write_paper_report`` writes ``report.md``, ``lookup_table.json`` (``selflearn.partA.lookup``'s schema; with
``package_data`` also the package's ``selflearn/data/lookup_table.json``, which ``selflearn auto`` reads)
and every setting's figures and CSVs (``settings_report.md``, by ``selflearn.partA.report``), all from the
store. Commands (resumable; the same command continues an interrupted store; ``--ray-address`` runs the
groups as Ray tasks)::

    selflearn evaluate --grid paper-faithful --seeds 3 --workers 2 --store docs/results/partA-paper/partA-paper.sqlite
    selflearn report --grid paper-faithful --seeds 3 --store docs/results/partA-paper/partA-paper.sqlite \\
        --out docs/results/partA-paper --package-data
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from selflearn.partA.presets import KIND, grid_configs, group_of, groups

#: the issue's time target for the whole paper-faithful preset with 3 seeds, on two local workers
TARGET_HOURS = 4.0
LOCAL_WORKERS = 2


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
    """Write the preset's report from the store (module docstring); returns the path of ``report.md``."""
    from selflearn.partA import lookup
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
    doc = lookup.document(rows, Path(store_path).name, grid, seeds)
    lookup.write_lookup_json(doc, out / "lookup_table.json")
    if package_data:
        lookup.write_lookup_json(doc, lookup.PACKAGE_DATA)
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
    lines += ["## The lookup table (paper Table 1 layout), with its certainty", "", lookup.RULE, "",
              lookup.markdown(doc), "",
              "Every setting's figures, CSVs and plots: [settings_report.md](settings_report.md) (its lookup table "
              "follows the same rule as the one above).", ""]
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
