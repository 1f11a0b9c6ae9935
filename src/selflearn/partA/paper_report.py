"""The report of a lockstep paper preset (``paper-faithful``, ``paper-extra``): the lookup table with its
certainty, the paper's claims, the run's progress and its measured wall time per lockstep group.

``write_paper_report`` writes ``report.md``, ``lookup_table.json`` (``selflearn.partA.lookup``'s schema; with
``package_data`` also the package's ``selflearn/data/lookup_table.json``, which ``selflearn auto`` reads),
``headline.md`` (the one sentence on the table and the claims that the README and docs/benchmarks.md quote,
generated: ``lookup.headline``) and every setting's figures and CSVs (``settings_report.md``, by
``selflearn.partA.report``), all from the store, read-only. Nothing in them depends on the clock: the time
they give is the store's last finished cell, so the same store gives the same files byte for byte. Commands (resumable; the same command continues an interrupted store; ``--ray-address`` runs the
groups as Ray tasks)::

    selflearn evaluate --grid paper-faithful --seeds 3 --workers 2 --store docs/results/partA-paper/partA-paper.sqlite
    selflearn report --grid paper-faithful --seeds 3 --store docs/results/partA-paper/partA-paper.sqlite \\
        --out docs/results/partA-paper/faithful --package-data

    # select, then confirm: every lookup candidate at 13 seeds (0-2 select, 3-12 confirm), into the same store
    selflearn evaluate --grid paper-power --seeds 13 --store docs/results/partA-paper/partA-paper.sqlite --estimate
    selflearn evaluate --grid paper-power --seeds 13 --workers 2 --store docs/results/partA-paper/partA-paper.sqlite
    selflearn report --grid paper-power --seeds 13 --store docs/results/partA-paper/partA-paper.sqlite \\
        --out docs/results/partA-paper/power --package-data
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from selflearn.partA.presets import KIND, SELECTION_SEEDS, grid_configs, group_of, groups, is_selection_seed, preset

#: the issue's time target for the whole paper-faithful preset with 3 seeds, on two local workers
TARGET_HOURS = 4.0
#: issue 29's target for what a select-then-confirm preset (paper-power) adds to paper-faithful
CONFIRM_TARGET_HOURS = 6.0
LOCAL_WORKERS = 2


def group_seconds(members: Sequence[dict[str, Any]]) -> float:
    """Wall seconds of one group's jobs from its stored rows: the lockstep jobs' own clocks
    (``group_wall_seconds``, the same float in every member of a job, so it names the job) added up over
    the distinct jobs (a group run with a smaller ``--max-group`` is several jobs), else the members'
    stored seconds added up (the timing study's cells run one after another in one job; an OU-study group
    is one cell)."""
    walls = [r["result"].get("group_wall_seconds") for r in members]
    if walls and walls[0] is not None:
        jobs = {(float(r["result"]["group_wall_seconds"]), int(r["result"].get("lockstep_cells") or 0))
                for r in members}
        return float(sum(wall for wall, _ in jobs))
    return float(sum(r.get("seconds") or 0.0 for r in members))


def group_label(c: dict[str, Any]) -> str:
    """A group's name in the report: protocol, method, memory, base, batch (and the bit-flip reward)."""
    key = group_of(c)
    if c.get("protocol") in ("bitflip", "pendulum"):
        return ", ".join(str(x) for x in key[:5]) + ("" if key[6] is None else f", {key[6]}")
    return ", ".join(str(x) for x in key)


def time_target_line(total_seconds: float, seeds: int, target: float = TARGET_HOURS, what: str | None = None) -> str:
    """The time target's verdict for a finished grid whose groups' wall times add to ``total_seconds``:
    ``LOCAL_WORKERS`` workers cannot finish it in less than that sum over the workers."""
    least = total_seconds / LOCAL_WORKERS / 3600
    what = what or f"the whole preset with {seeds} seeds"
    return (f"Time target ({what} in at most {target:g} hours of wall time on "
            f"{LOCAL_WORKERS} cores): the groups' wall times add to {total_seconds / 3600:.2f} group-hours, so "
            f"{LOCAL_WORKERS} workers needed at least {least:.2f} hours at the loads they ran under: "
            f"{'met' if least <= target else 'not met'}.")


def last_finished(store: Any, keys: set[str]) -> str:
    """The UTC minute of the last finished cell among ``keys`` (the time a report stands for)."""
    import datetime as _dt

    stamps = [t for k, t in store.db.execute("SELECT key, finished_at FROM runs") if k in keys]
    if not stamps:
        return "no finished cells"
    return _dt.datetime.fromtimestamp(max(stamps), _dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def seeds_paragraph(doc: dict[str, Any]) -> str:
    """What the seeds in the store can show: the selection and confirmation seeds, and the smallest p."""
    from selflearn.runs.stats import min_attainable_p, seeds_needed

    conf = [e["confirmation_seeds"] for e in doc["table"] if e["winner"] is not None]
    sel = max((e["seeds"] for e in doc["table"]), default=0)
    need = seeds_needed(0.05)
    text = (f"Seeds: winners and settings are chosen on seeds 0-{SELECTION_SEEDS - 1} ({sel} in this store); "
            f"leads are measured on the other seeds. ")
    if not conf or max(conf) == 0:
        return text + (f"**This store has no confirmation seeds, so no verdict but \"agree\" (the winner is the "
                       f"paper's pick) or \"within noise\" is reachable**: the leads below are measured on the "
                       f"selection seeds themselves (in sample, biased upward by the choice), and the smallest exact "
                       f"sign-flip p with {sel} seeds is {min_attainable_p(sel):.2g} (2 / 2^{sel}), never below 0.05. "
                       f"A verdict needs at least {need} seeds ({min_attainable_p(need):.3g}), 7 with Holm over a "
                       f"cell's two comparisons ({min_attainable_p(7):.3g} x 2); `--grid paper-power --seeds 13` "
                       f"adds 10 confirmation seeds ({min_attainable_p(10):.2g}).")
    least, most = min(conf), max(conf)
    if least == most:
        return text + (f"{most} confirmation seeds per winner; the smallest exact sign-flip p with {most} seeds is "
                       f"{min_attainable_p(most):.2g}.")
    full = sum(n == most for n in conf)
    return text + (f"Confirmation seeds per winner: from {least} to {most} (the store is not finished: {full} of "
                   f"{len(conf)} winners have {most}); the smallest exact sign-flip p with {least} seeds is "
                   f"{min_attainable_p(least):.2g}.")


def paper_keys(p: Any) -> set[str]:
    """The store keys of the paper-faithful grid (3 seeds): what a select-then-confirm preset builds on."""
    from selflearn.runs.store import config_key

    return {config_key(c) for c in grid_configs("paper-faithful", SELECTION_SEEDS)}


def write_paper_report(store_path: str | Path, out_dir: str | Path, grid: str = "paper-faithful", seeds: int = 3,
                       command: str | None = None, package_data: bool = False, figures: bool = True,
                       note: str | None = None) -> Path:
    """Write the preset's report from the store (module docstring); returns the path of ``report.md``."""
    from selflearn.partA import lookup
    from selflearn.partA.report import write_report
    from selflearn.runs.store import ResultsStore, config_key

    out = Path(out_dir)
    p = preset(grid)
    cells = grid_configs(grid, seeds)
    with ResultsStore(store_path, readonly=True) as store:
        all_rows = store.rows(KIND)
        more = []
        if p.confirm:
            from selflearn.partA.grid import confirmation_configs, confirmation_groups

            more = confirmation_configs(p, seeds, all_rows)[0]
        keys = {config_key(c) for c in cells + more}
        rows = [r for r in all_rows if r["key"] in keys]
        failed = [r for r in store.rows(KIND, status="failed") if r["key"] in keys]
        generated = last_finished(store, {r["key"] for r in rows})
    settings_md = write_report(store_path, out, command=command, figures=figures, keys=keys,
                               title=f"Part A, {grid} grid, every setting", generated=generated)
    settings_md.replace(out / "settings_report.md")
    doc = lookup.document(rows, Path(store_path).name, grid, seeds, generated=generated)
    lookup.write_lookup_json(doc, out / "lookup_table.json")
    (out / "headline.md").write_text(doc["headline"] + "\n")
    if package_data:
        lookup.write_lookup_json(doc, lookup.PACKAGE_DATA)
    done = {r["key"] for r in rows}
    all_groups = groups(cells) + (confirmation_groups(more) if more else [])
    finished_groups = [g for g in all_groups if all(config_key(c) in done for c in g)]
    by_key = {r["key"]: r for r in rows}
    walls = [(group_label(g[0]), len(g), group_seconds([by_key[config_key(c)] for c in g])) for g in finished_groups]
    lines = [f"# Part A, {grid} grid ({seeds} seeds): the lookup table and how sure it is", "",
             f"Generated from `{Path(store_path).name}` (its last finished cell: {generated}): {len(rows)} of "
             f"{len(cells) + len(more)} cells finished ({len(finished_groups)} of {len(all_groups)} lockstep groups), "
             f"{len(failed)} failed.", ""]
    if command:
        lines += [f"Made by: `{command}`", ""]
    if note:
        lines += [note, ""]
    lines += ["## Headline", "", doc["headline"], "", "(`headline.md`; the README and docs/benchmarks.md quote it.)", "",
              "## The lookup table (paper Table 1 layout), with its certainty", "", lookup.RULE, "",
              seeds_paragraph(doc), "", lookup.markdown(doc), "",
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
            if p.confirm:
                added = sum(w for (label, n, w), g in zip(walls, finished_groups)
                            if any(not is_selection_seed(c.get("seed", 0)) or config_key(c) not in paper_keys(p)
                                   for c in g))
                lines += [time_target_line(added, seeds, CONFIRM_TARGET_HOURS, "what this preset adds to paper-faithful"),
                          ""]
            else:
                lines += [time_target_line(total, seeds), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
