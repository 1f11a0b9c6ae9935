"""The PGP report (PGP slides 17-22): tables and PNG figures computed from the results store, never typed in.

``write_report`` writes ``report.md`` with: the command and machine, the dataset, the training runs
(time, held-out preference accuracy, curves), the sweep (success rate and mean steps of successful
episodes with standard errors, planning time per step, simulations per second, for every planner and
budget), the cost of a guided simulation against an unguided one, the data-size study (preference
against regression), trajectory plots per planner, and a check of the targets and the slides' three
claims (:func:`claims`): comparisons between planners from paired episodes with the interval printed
beside each verdict (``selflearn.partB.verdicts``), the cost and time targets from the summaries (the
time target is the one the domain declares, ``pipeline_minutes`` in its registration). The trajectory
plots are drawn from the stored episodes (``evaluator.trajectory_episode``); an episode whose row lacks
what its picture needs (a row without the ``beliefs`` field, or a fetching episode, whose camera images
are not stored) is planned again with the same seed.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from selflearn.core.figures import new_figure, save_figure
from selflearn.core.fileio import atomic_write_text
from selflearn.partB import evaluator as planning
from selflearn.partB import verdicts as paired
from selflearn.partB.verdicts import MIN_COMPARED_SIMS
from selflearn.plan import DOMAINS

#: the learned guides the PGP experiment trains and compares (the methods of ``selflearn.pgp.train``)
LEARNED = ("pgp", "sf-pgp", "igp")
#: a guided simulation may cost at most this many unguided ones (the target of the PGP experiment)
MAX_GUIDED_COST = 4.0

Rows = list[dict]
Claim = dict[str, str]


def _row(rows: Rows, planner: str, sims: int) -> dict | None:
    return next((r for r in rows if r["planner"] == planner and r["sims"] == sims), None)


# ---- the checks, one function each --------------------------------------------------------------------
def guided_simulation_cost(rows: Rows, budgets: list[int], cost: dict | None = None) -> list[Claim]:
    """Target: a guided simulation costs at most MAX_GUIDED_COST unguided ones. The verdict reads the
    like-for-like measurement (``pipeline.measure_guided_cost``: CPU time, planners interleaved on
    the same seeds in one process) when there is one; the sweep's wall-time ratio is printed beside it."""
    ratios = []
    for s in budgets:
        u = _row(rows, "pomcpow", s)
        for g in LEARNED:
            r = _row(rows, g, s)
            if u and r and r["sims_per_second"] > 0:
                ratios.append((u["sims_per_second"] / r["sims_per_second"], g, s))
    measured = [(r["ratio"], r["planner"], r["sims"]) for r in (cost or {}).get("rows", []) if r["planner"] in LEARNED]
    if not ratios and not measured:
        return []
    top = max(budgets) if budgets else max(s for _, _, s in measured)
    claim = f"target: a guided simulation costs at most {MAX_GUIDED_COST:g}x an unguided one"

    def describe(rs: list) -> str:
        worst = max(rs)
        at_top = ", ".join(f"{g} {x:.2f}x" for x, g, s in sorted(rs, key=lambda r: r[1]) if s == top)
        return f"worst {worst[0]:.2f}x ({worst[1]} at {worst[2]} simulations); at {top}: {at_top}"

    sweep = f"sweep (wall time per simulation, parallel workers, machine under load): {describe(ratios)}" if ratios else ""
    if not measured:
        return [dict(claim=claim, measured=sweep, verdict="met" if max(ratios)[0] <= MAX_GUIDED_COST else "not met")]
    text = (f"CPU time per simulation, planners interleaved on {cost['episodes']} seeds per budget in one process: "
            f"{describe(measured)}" + (f"; {sweep}" if sweep else ""))
    return [dict(claim=claim, measured=text, verdict="met" if max(measured)[0] <= MAX_GUIDED_COST else "not met")]


def pipeline_time(timings: dict, minutes: float | None) -> list[Claim]:
    """Target: collect, train and evaluate within ``minutes`` (the domain's) on two cores; no claim
    without a target (a domain that declares none)."""
    if "pipeline" not in timings or minutes is None:
        return []
    mins = timings["pipeline"] / 60
    return [dict(claim=f"target: the pipeline (collect, train, evaluate) finishes within {minutes:g} minutes "
                       "on 2 cores",
                 measured=f"{mins:.1f} min (collect {timings.get('collect', 0) / 60:.1f}, train "
                          f"{timings.get('train', 0) / 60:.1f}, evaluate {timings.get('evaluate', 0) / 60:.1f})",
                 verdict="met" if mins <= minutes else "not met")]


def domain_targets(domain: str) -> dict[str, Any]:
    """What the domain's registration declares about the experiment: its pipeline minutes (None where it
    declares none) and whether its targets compare the planners at the top budget (the fetching domains)."""
    info = DOMAINS.get(domain).info if domain in DOMAINS.names() else {}
    minutes = info.get("pipeline_minutes")
    return dict(minutes=None if minutes is None else float(minutes), at_top=bool(info.get("compare_at_top")))


def claims(rows: Rows, timings: dict[str, float], sweep_episodes: paired.Table,
           study_episodes: dict[int, paired.Table] | None = None, cost: dict | None = None,
           domain: str = "lightdark", minutes: float | None = None) -> list[Claim]:
    """The targets and the slides' claims. Comparisons between planners come from the paired episodes
    (:func:`selflearn.partB.verdicts.paired_claims`: paired bootstrap over seeds, McNemar, steps on
    the seeds where both succeeded, "within noise" whenever the interval contains 0); the cost and time
    targets from the summary rows and the timings (``minutes``: the run's own time target, as ``--quick``
    sets it; None: the domain's)."""
    budgets = [s for s in sorted({r["sims"] for r in rows}) if s >= MIN_COMPARED_SIMS]
    target = domain_targets(domain)
    out = paired.top_budget_claims(sweep_episodes) if target["at_top"] else []
    out += paired.paired_claims(sweep_episodes, study_episodes)
    return (out + guided_simulation_cost(rows, budgets, cost)
            + pipeline_time(timings, target["minutes"] if minutes is None else minutes))


# ---- figures ----------------------------------------------------------------------------------------
def _plot_study(study_rows: dict[int, Rows], train_info: dict[str, Any], path: Path) -> Path:
    sizes = sorted(study_rows)
    methods = sorted({r["planner"] for rs in study_rows.values() for r in rs})
    fig, (ax1, ax2) = new_figure(1, 2, size=(10, 4))
    for m in methods:
        for s in sorted({r["sims"] for rs in study_rows.values() for r in rs}):
            pts = [(n, r) for n in sizes if (r := _row(study_rows[n], m, s))]
            ax1.errorbar([n for n, _ in pts], [100 * r["success_rate"] for _, r in pts],
                         yerr=[100 * r["success_se"] for _, r in pts], marker="o", capsize=3, label=f"{m} ({s} sims)")
        accs = [(n, a) for n in sizes if (a := train_info.get(f"{m}@{n}", {}).get("heldout", {}).get("acc")) is not None]
        ax2.plot([n for n, _ in accs], [a for _, a in accs], marker="o", label=m)
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.set_xlabel("planning episodes of data")
        ax.legend()
        ax.grid(alpha=0.3)
    ax1.set_ylabel("success rate (%)")
    ax1.set_ylim(0, 100)
    ax2.set_ylabel("held-out preference accuracy of V")
    ax2.axhline(0.5, color="grey", ls=":", lw=0.8)
    ax2.set_ylim(0.3, 1.0)
    fig.suptitle("data-size study: preference (PGP) against regression (IGP)")
    return save_figure(fig, path)


def _trajectory_figures(out: Path, cfg: Any, store: Any, sweep: list[dict]) -> list[str]:
    """One trajectory PNG per planner and trajectory seed, drawn from the stored episode
    (``evaluator.trajectory_episode``: planned again only where the row lacks the picture's data)."""
    picks = [c for c in sweep if c["params"]["sims"] == cfg.trajectory_sims and c["seed"] in cfg.trajectory_seeds]
    stored = planning.stored_results(store, picks)
    names = []
    for planner in cfg.planners:
        for seed in cfg.trajectory_seeds:
            c = next((c for c in picks if c["planner"] == planner and c["seed"] == seed), None)
            if c is None:
                continue
            ep = planning.trajectory_episode(c, stored)
            name = f"trajectory_{planner}_seed{seed}.png"
            outcome = f"success in {ep.steps} steps" if ep.success else f"failure after {ep.steps} steps"
            planning.plot_trajectory(ep, out / name, title=f"{planner}, {cfg.trajectory_sims} sims, seed {seed}: {outcome}",
                                     domain=cfg.domain)
            names.append(name)
    return names


# ---- the report -------------------------------------------------------------------------------------
def _setup_lines(cfg: Any, ds: Any, timings: dict[str, float], command: str) -> list[str]:
    params = ds.meta.get("params", {})
    own = planning.with_domain_defaults(cfg.domain, cfg.params)  # the domain's own settings under the user's
    pomcpow = json.dumps(own) if own else "default (c=10, k_a=alpha_a=0.5, k_o=2, alpha_o=0.5, hint off)"
    title = {"lightdark": "light-dark"}.get(cfg.domain, cfg.domain)
    executed_success = float(ds.success[ds.executed].mean()) if ds.n_episodes else float("nan")
    return [
        f"# PGP on {title}: measured results", "",
        f"Generated by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
        f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}, no GPU used; "
        f"{cfg.workers} worker process(es). Every number below is read from `results.sqlite` and the checkpoints.", "",
        "## Setup", "",
        f"- Data: {ds.n_episodes} unguided POMCPOW planning episodes ({params.get('sims')} simulations per "
        f"step, seeds from {ds.meta.get('first_seed')}, first-step hint {params.get('first_step_hint')}); "
        f"summary: {json.dumps(ds.summary())}; executed success rate {100 * executed_success:.0f} %"
        + (f"; the main models (the sweep) train on the first {cfg.episodes} episodes, the data-size study's on the "
           "first N." if ds.n_episodes > cfg.episodes else "."),
        f"- Evaluation: {cfg.eval_episodes} paired-seed episodes per point (seeds {cfg.eval_seed}.."
        f"{cfg.eval_seed + cfg.eval_episodes - 1}), POMCPOW parameters {pomcpow}, 100 particles.",
        f"- Training: {'reference' if cfg.reference else 'CPU'} settings"
        + (f", overrides {json.dumps(cfg.train)}" if cfg.train else "")
        + " (see `selflearn.pgp.train` for each deviation from the reference's settings).",
        f"- Time: collect {timings.get('collect', 0) / 60:.1f} min, train {timings.get('train', 0) / 60:.1f} min, "
        f"evaluate {timings.get('evaluate', 0) / 60:.1f} min, total {timings.get('pipeline', 0) / 60:.1f} min.", ""]


def _stopping(info: dict[str, Any]) -> tuple[str, str, str]:
    """(cap, steps run, whether early stopping fired) of one trained model, "n/a" where not recorded."""
    cap, run, fired = info.get("steps_cap"), info.get("steps_run"), info.get("stopped_early")
    return (str(cap) if cap is not None else "n/a", str(run) if run is not None else "n/a",
            "n/a" if fired is None else ("yes" if fired else "no (reached the cap)"))


def _selection_text(train_info: dict[str, Any]) -> str:
    """How PGP's and SF-PGP's weights were selected, as their training recorded (``value_pairs``; a model
    trained before issue 28 records none and was selected on all pairs)."""
    pairs = {info.get("value_pairs", "all") for info in train_info.values() if info.get("method") != "igp"}
    if pairs == {"nonterminal"}:
        return ("PGP: accuracy on the strict pairs in which neither node ends its history, the nodes the search "
                "asks V about (`acc_nt`; all strict pairs where the held-out episodes hold none); SF-PGP: on its "
                "success-vs-failure pairs, the non-terminal ones first likewise")
    if pairs <= {"all"}:
        return "PGP: accuracy on all strict pairs; SF-PGP: on its success-vs-failure pairs"
    return ("PGP and SF-PGP models selected on different pairs: " + ", ".join(
        f"{k} {info.get('value_pairs', 'all')}" for k, info in sorted(train_info.items()) if info.get("method") != "igp"))


def _training_lines(out: Path, train_info: dict[str, Any]) -> list[str]:
    lines = ["## Training", "", "| model | data episodes | seconds | step cap | steps run | early stopping fired | best step "
             "| held-out acc (all) | success vs failure | fewer steps | policy phase: best step / run |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for _, info in sorted(train_info.items()):
        h = info.get("heldout", {}) or {}
        acc = [f"{h[k]:.3f}" if isinstance(h.get(k), (int, float)) and math.isfinite(h[k]) else "n/a"
               for k in ("acc", "acc_sf", "acc_steps")]
        secs = info.get("seconds")
        secs = f"{secs:.0f}" if isinstance(secs, (int, float)) else "n/a"
        lines.append(f"| {info['method']} | {info['episodes']} | {secs} | " + " | ".join(_stopping(info))
                     + f" | {info.get('best_step', 'n/a')} | " + " | ".join(acc)
                     + (f" | {info['policy_best_step']} / {info['policy_steps_run']} |" if "policy_best_step" in info
                        else " | off |"))
    lines += ["", "Held-out accuracy: share of held-out PGP preference pairs (whole planning episodes held out) that V "
              "orders correctly; IGP's regressed value is scored on the same pairs. Early stopping: every 100 steps "
              f"the selection score is measured on held-out episodes ({_selection_text(train_info)}; IGP: held-out "
              "value loss); training stops after 5 evaluations without "
              "improvement and keeps the best step's weights. Policy phase: then the VAE alone trains on the frozen "
              "selected backbone and heads, its held-out loss measured every 100 steps, until 5 evaluations "
              "without improvement; its best weights are kept (`selflearn.pgp.train.fit_policy`).", ""]
    notes = out / "NOTES.md"  # what changed since the previous run and why, written by whoever reran it
    if notes.exists():
        lines = ["## What changed since the previous run", "", notes.read_text().strip(), ""] + lines
    return lines + [f"![training {m}](training_{m}.png)" for m in LEARNED if (out / f"training_{m}.png").exists()]


def _cost_lines(cost: dict | None) -> list[str]:
    """The like-for-like guided-simulation cost table (``pipeline.measure_guided_cost``)."""
    if not cost or not cost.get("rows"):
        return []
    lines = ["## Cost of a guided simulation", "",
             f"Each planner on seeds {cost['seeds'][0]}..{cost['seeds'][1]} at every budget, taking turns episode by "
             f"episode in one process with one torch thread (measured in {cost['seconds']:.0f} s); CPU time of the "
             "whole episode (search, belief update, environment step) per simulation, and its ratio to unguided "
             "POMCPOW's at the same budget.", "", "| planner | sims | simulations | CPU us / simulation | ratio to pomcpow |",
             "|---|---|---|---|---|"]
    for r in sorted(cost["rows"], key=lambda r: (r["planner"], r["sims"])):
        lines.append(f"| {r['planner']} | {r['sims']} | {r['sims_total']} | {r['cpu_us_per_sim']:.0f} | {r['ratio']:.2f}x |")
    return lines + [""]


def _results_lines(rows: Rows, verdicts: list[Claim], study_rows: dict[int, Rows], traj: list[str],
                   cost: dict | None = None) -> list[str]:
    lines = ["", "## Success rate and steps against simulations per step", "", planning.format_table(rows), "",
             "![sweep](sweep.png)", ""] + _cost_lines(cost) + ["## Checks", "", "| claim | measured | verdict |",
                                                                "|---|---|---|"]
    lines += [f"| {v['claim']} | {v['measured']} | {v['verdict']} |" for v in verdicts]
    if study_rows:
        lines += ["", "## Data-size study (preference against regression)", ""]
        for n in sorted(study_rows):
            lines += [f"**{n} planning episodes of data**", "", planning.format_table(study_rows[n]), ""]
        lines += ["![data size](data_size.png)", ""]
    if traj:
        lines += ["## Trajectories", ""] + [f"![{t}]({t})" for t in traj]
    return lines


def write_report(out: Path, cfg: Any, store: Any, sweep: list[dict], study: dict[int, list[dict]],
                 train_info: dict[str, Any], ds: Any, timings: dict[str, float], log=print,
                 command: str | None = None, cost: dict | None = None) -> dict[str, Any]:
    """report.md, its figures and summary.json under ``out``, all read from the store and the checkpoints."""
    out = Path(out)
    rows = planning.summarise(store, sweep)
    planning.plot_sweep(rows, out / "sweep.png", title=f"{cfg.domain}: success and steps against simulations per step")
    study_rows = {n: planning.summarise(store, cs) for n, cs in study.items()} if study else {}
    figures = ["sweep.png"]
    if study_rows:
        _plot_study(study_rows, train_info, out / "data_size.png")
        figures.append("data_size.png")
    for m in LEARNED:
        src = out / "models" / m / "training_curve.png"
        if src.exists():
            shutil.copyfile(src, out / f"training_{m}.png")
    traj = _trajectory_figures(out, cfg, store, sweep)
    verdicts = claims(rows, timings, paired.outcomes(store, sweep),
                      {n: paired.outcomes(store, cs) for n, cs in study.items()} if study else None, cost,
                      cfg.domain, cfg.minutes_target)
    cmd = command or " ".join([Path(sys.argv[0]).name] + sys.argv[1:])
    lines = _setup_lines(cfg, ds, timings, cmd) + _training_lines(out, train_info)
    lines += _results_lines(rows, verdicts, study_rows, traj, cost)
    from selflearn.partB.fetch_report import outcomes_section  # fetching domains: endings, rash share

    lines += outcomes_section(store, sweep, cfg.domain)
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    result = dict(rows=rows, study={str(k): v for k, v in study_rows.items()}, claims=verdicts, timings=timings,
                  guided_cost=cost,
                  train={k: dict(v) for k, v in train_info.items()}, figures=figures + traj)
    atomic_write_text(out / "summary.json", json.dumps(result, indent=1, default=str))
    log(f"report: {out / 'report.md'}")
    return result
