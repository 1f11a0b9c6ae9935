"""The PGP report (SPEC B.9): tables and PNG figures computed from the results store, never typed in.

``write_report`` writes ``report.md`` with: the command and machine, the dataset, the training runs
(time, held-out preference accuracy, curves), the sweep (success rate and mean steps of successful
episodes with standard errors, planning time per step, simulations per second, for every planner and
budget), the cost of a guided simulation against an unguided one, the data-size study (preference
against regression), trajectory plots per planner, and a check of the issue's targets and the slides'
three claims, each marked supported or not from the measured numbers.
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

import numpy as np


def _verdict(diff: float, se: float, higher_is_better: bool = True) -> str:
    """'supported' when the difference has the claimed sign and exceeds 2 standard errors."""
    if not (math.isfinite(diff) and math.isfinite(se)):
        return "not measurable"
    d = diff if higher_is_better else -diff
    if d > 2 * se:
        return "supported"
    if d >= 0:
        return "same direction, within noise (not significant)"
    if d > -2 * se:
        return "not supported (opposite direction, within noise)"
    return "not supported (significantly opposite)"


def _row(rows: list[dict], planner: str, sims: int) -> dict | None:
    for r in rows:
        if r["planner"] == planner and r["sims"] == sims:
            return r
    return None


def _pct(r: dict | None) -> str:
    return "n/a" if r is None else f"{100 * r['success_rate']:.0f} ± {100 * r['success_se']:.0f} %"


def _steps(r: dict | None) -> str:
    return "n/a" if r is None or not math.isfinite(r["mean_steps"]) else f"{r['mean_steps']:.1f} ± {r['steps_se']:.1f}"


def claims(rows: list[dict], study_rows: dict[int, list[dict]], timings: dict[str, float]) -> list[dict[str, str]]:
    """The issue's targets and the slides' claims, each with the measured numbers and a verdict."""
    out: list[dict[str, str]] = []
    sims_all = sorted({r["sims"] for r in rows})
    # target 1: PGP at 10 >= POMCPOW at 100
    a, b = _row(rows, "pgp", 10), _row(rows, "pomcpow", max(sims_all) if sims_all else 100)
    if a and b:
        d = a["success_rate"] - b["success_rate"]
        se = math.hypot(a["success_se"], b["success_se"])
        ok = "met" if d >= 0 else "not met"
        out.append(dict(claim=f"target: PGP with 10 simulations reaches at least the success of POMCPOW with {b['sims']}",
                        measured=f"PGP@10 {_pct(a)}, POMCPOW@{b['sims']} {_pct(b)}", verdict=f"{ok} ({_verdict(d, se)})"))
    # target 2: PGP >= IGP at every budget from 10 up, and fewer steps
    budgets = [s for s in sims_all if s >= 10]
    succ_ok, steps_ok, parts = True, True, []
    for s in budgets:
        p, i = _row(rows, "pgp", s), _row(rows, "igp", s)
        if not (p and i):
            continue
        succ_ok &= p["success_rate"] >= i["success_rate"]
        steps_ok &= bool(p["mean_steps"] < i["mean_steps"]) if math.isfinite(p["mean_steps"]) and math.isfinite(i["mean_steps"]) else False
        parts.append(f"{s}: {100 * p['success_rate']:.0f}/{100 * i['success_rate']:.0f} %, "
                     f"{p['mean_steps']:.1f}/{i['mean_steps']:.1f} steps")
    if parts:
        out.append(dict(claim="target: PGP's success rate >= IGP's at every budget from 10 up, and its mean steps lower",
                        measured="PGP/IGP per budget: " + "; ".join(parts),
                        verdict=("success: met" if succ_ok else "success: not met") + ", " +
                                ("steps: met" if steps_ok else "steps: not met")))
    # target 3: guided simulation cost <= 4x unguided
    ratios = []
    for s in budgets:
        u = _row(rows, "pomcpow", s)
        for g in ("pgp", "sf-pgp", "igp"):
            r = _row(rows, g, s)
            if u and r and r["sims_per_second"] > 0:
                ratios.append((u["sims_per_second"] / r["sims_per_second"], g, s))
    if ratios:
        worst = max(ratios)
        at100 = [x for x in ratios if x[2] == max(budgets)]
        out.append(dict(claim="target: a guided simulation costs at most 4x an unguided one",
                        measured=f"worst ratio {worst[0]:.2f}x ({worst[1]} at {worst[2]} simulations); at {max(budgets)}: "
                                 + ", ".join(f"{g} {x:.2f}x" for x, g, _ in at100),
                        verdict="met" if worst[0] <= 4.0 else "not met"))
    if "pipeline" in timings:
        mins = timings["pipeline"] / 60
        out.append(dict(claim="target: the pipeline (collect, train, evaluate) finishes within 60 minutes on 2 cores",
                        measured=f"{mins:.1f} min (collect {timings.get('collect', 0) / 60:.1f}, train "
                                 f"{timings.get('train', 0) / 60:.1f}, evaluate {timings.get('evaluate', 0) / 60:.1f})",
                        verdict="met" if mins <= 60 else "not met"))
    # slides' claim 1: PGP and SF-PGP fewer steps than IGP
    for g in ("pgp", "sf-pgp"):
        diffs = []
        for s in budgets:
            p, i = _row(rows, g, s), _row(rows, "igp", s)
            if p and i and math.isfinite(p["mean_steps"]) and math.isfinite(i["mean_steps"]):
                diffs.append((p["mean_steps"] - i["mean_steps"], math.hypot(p["steps_se"], i["steps_se"])))
        if diffs:
            d = float(np.mean([x for x, _ in diffs]))
            se = float(math.sqrt(sum(e * e for _, e in diffs)) / len(diffs))
            out.append(dict(claim=f"slides: {g.upper()} reaches the goal in fewer steps than IGP",
                            measured=f"mean difference over budgets >= 10: {d:+.2f} steps (se {se:.2f}); "
                                     f"fewer at {sum(x < 0 for x, _ in diffs)} of {len(diffs)} budgets",
                            verdict=_verdict(d, se, higher_is_better=False)))
    # slides' claim 2: PGP has the highest success rate
    wins, total, margins = 0, 0, []
    for s in budgets:
        p = _row(rows, "pgp", s)
        others = [r for r in (_row(rows, x, s) for x in ("pomcpow", "igp", "sf-pgp")) if r]
        if p and others:
            best = max(others, key=lambda r: r["success_rate"])
            total += 1
            wins += p["success_rate"] >= best["success_rate"]
            margins.append((p["success_rate"] - best["success_rate"], math.hypot(p["success_se"], best["success_se"])))
    if total:
        d = float(np.mean([m for m, _ in margins]))
        se = float(math.sqrt(sum(e * e for _, e in margins)) / len(margins))
        out.append(dict(claim="slides: PGP has the highest success rate",
                        measured=f"highest (or tied) at {wins} of {total} budgets >= 10; mean margin over the best other "
                                 f"{100 * d:+.1f} points (se {100 * se:.1f})",
                        verdict="supported" if wins == total and d > 2 * se else
                        ("partly supported" if wins > 0 else "not supported")))
    # slides' claim 3: preference more robust than regression with little data
    if len(study_rows) >= 1:
        small = min(study_rows)
        parts, diffs = [], []
        for s in sorted({r["sims"] for r in study_rows[small]}):
            p, i = _row(study_rows[small], "pgp", s), _row(study_rows[small], "igp", s)
            if p and i:
                diffs.append((p["success_rate"] - i["success_rate"], math.hypot(p["success_se"], i["success_se"])))
                parts.append(f"{small} episodes, {s} sims: PGP {_pct(p)}, IGP {_pct(i)}")
        if diffs:
            d, se = diffs[0]
            out.append(dict(claim="slides: preference learning is more robust than regression with little data",
                            measured="; ".join(parts), verdict=_verdict(d, se)))
    return out


def _plot_study(study_rows: dict[int, list[dict]], train_info: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted(study_rows)
    methods = sorted({r["planner"] for rs in study_rows.values() for r in rs})
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for m in methods:
        for s in sorted({r["sims"] for rs in study_rows.values() for r in rs}):
            pts = [(n, _row(study_rows[n], m, s)) for n in sizes]
            pts = [(n, r) for n, r in pts if r]
            ax1.errorbar([n for n, _ in pts], [100 * r["success_rate"] for _, r in pts],
                         yerr=[100 * r["success_se"] for _, r in pts], marker="o", capsize=3, label=f"{m} ({s} sims)")
        accs = [(n, train_info.get(f"{m}@{n}", {}).get("heldout", {}).get("acc")) for n in sizes]
        accs = [(n, a) for n, a in accs if a is not None]
        ax2.plot([n for n, _ in accs], [a for _, a in accs], marker="o", label=m)
    ax1.set_xscale("log"); ax1.set_xlabel("planning episodes of data"); ax1.set_ylabel("success rate (%)"); ax1.set_ylim(0, 100)
    ax1.legend(); ax1.grid(alpha=0.3)
    ax2.set_xscale("log"); ax2.set_xlabel("planning episodes of data"); ax2.set_ylabel("held-out preference accuracy of V")
    ax2.axhline(0.5, color="grey", ls=":", lw=0.8); ax2.set_ylim(0.3, 1.0); ax2.legend(); ax2.grid(alpha=0.3)
    fig.suptitle("data-size study: preference (PGP) against regression (IGP)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_report(out: Path, cfg: Any, store: Any, sweep: list[dict], study: dict[int, list[dict]],
                 train_info: dict[str, Any], ds: Any, timings: dict[str, float], log=print,
                 command: str | None = None) -> dict[str, Any]:
    from selflearn.experiments import planning
    from selflearn.pgp.registry import register

    register()
    out = Path(out)
    rows = planning.summarise(store, sweep)
    planning.plot_sweep(rows, out / "sweep.png", title="light-dark: success and steps against simulations per step")
    study_rows = {n: planning.summarise(store, cs) for n, cs in study.items()} if study else {}
    figures = ["sweep.png"]
    if study_rows:
        _plot_study(study_rows, train_info, out / "data_size.png")
        figures.append("data_size.png")
    for m in ("pgp", "sf-pgp", "igp"):
        src = out / "models" / m / "training_curve.png"
        if src.exists():
            shutil.copyfile(src, out / f"training_{m}.png")
    traj = []
    for planner in cfg.planners:
        for seed in cfg.trajectory_seeds:
            c = next((c for c in sweep if c["planner"] == planner and c["params"]["sims"] == cfg.trajectory_sims
                      and c["seed"] == seed), None)
            if c is None:
                continue
            ep = planning.trajectory_episode(c)
            name = f"trajectory_{planner}_seed{seed}.png"
            planning.plot_trajectory(ep, out / name, title=f"{planner}, {cfg.trajectory_sims} sims, seed {seed}: "
                                     + (f"success in {ep.steps} steps" if ep.success else f"failure after {ep.steps} steps"))
            traj.append(name)
    verdicts = claims(rows, study_rows, timings)
    cmd = command or " ".join([Path(sys.argv[0]).name] + sys.argv[1:])
    lines = ["# PGP on light-dark: measured results", "",
             f"Generated by `{cmd}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
             f"machine: {platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}, no GPU used; "
             f"{cfg.workers} worker process(es). Every number below is read from `results.sqlite` and the checkpoints.", "",
             "## Setup", "",
             f"- Data: {ds.n_episodes} unguided POMCPOW planning episodes ({ds.meta.get('params', {}).get('sims')} simulations per "
             f"step, seeds from {ds.meta.get('first_seed')}, first-step hint {ds.meta.get('params', {}).get('first_step_hint')}); "
             f"summary: {json.dumps(ds.summary())}; executed success rate {100 * ds.ep_success.mean():.0f} %.",
             f"- Evaluation: {cfg.eval_episodes} paired-seed episodes per point (seeds {cfg.eval_seed}..{cfg.eval_seed + cfg.eval_episodes - 1}), "
             f"POMCPOW parameters {json.dumps(cfg.params) if cfg.params else 'default (c=10, k_a=alpha_a=0.5, k_o=2, alpha_o=0.5, hint off)'}, "
             "100 particles.",
             f"- Training: {'reference' if cfg.reference else 'CPU'} settings" + (f", overrides {json.dumps(cfg.train)}" if cfg.train else "")
             + " (see `selflearn.pgp.train` for each deviation from SPEC B.5/B.6).",
             f"- Time: collect {timings.get('collect', 0) / 60:.1f} min, train {timings.get('train', 0) / 60:.1f} min, "
             f"evaluate {timings.get('evaluate', 0) / 60:.1f} min, total {timings.get('pipeline', 0) / 60:.1f} min.", "",
             "## Training", "", "| model | data episodes | seconds | best step | held-out acc (all) | success vs failure | fewer steps |",
             "|---|---|---|---|---|---|---|"]
    for key, info in sorted(train_info.items()):
        h = info.get("heldout", {}) or {}
        f = lambda k: f"{h[k]:.3f}" if isinstance(h.get(k), (int, float)) and math.isfinite(h[k]) else "n/a"  # noqa: E731
        secs = info.get("seconds")
        lines.append(f"| {info['method']} | {info['episodes']} | {secs:.0f} | {info.get('best_step', 'n/a')} | {f('acc')} | "
                     f"{f('acc_sf')} | {f('acc_steps')} |" if isinstance(secs, (int, float)) else
                     f"| {info['method']} | {info['episodes']} | n/a | {info.get('best_step', 'n/a')} | {f('acc')} | {f('acc_sf')} | {f('acc_steps')} |")
    lines += ["", "Held-out accuracy: share of held-out PGP preference pairs (whole planning episodes held out) that V "
              "orders correctly; IGP's regressed value is scored on the same pairs.", ""]
    lines += [f"![training {m}](training_{m}.png)" for m in ("pgp", "sf-pgp", "igp") if (out / f"training_{m}.png").exists()]
    lines += ["", "## Success rate and steps against simulations per step", "", planning.format_table(rows), "",
              "![sweep](sweep.png)", "", "## Checks", "", "| claim | measured | verdict |", "|---|---|---|"]
    lines += [f"| {v['claim']} | {v['measured']} | {v['verdict']} |" for v in verdicts]
    if study_rows:
        lines += ["", "## Data-size study (preference against regression)", ""]
        for n in sorted(study_rows):
            lines += [f"**{n} planning episodes of data**", "", planning.format_table(study_rows[n]), ""]
        lines += ["![data size](data_size.png)", ""]
    if traj:
        lines += ["## Trajectories", ""] + [f"![{t}]({t})" for t in traj]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    result = dict(rows=rows, study={str(k): v for k, v in study_rows.items()}, claims=verdicts, timings=timings,
                  train={k: {kk: vv for kk, vv in v.items()} for k, v in train_info.items()}, figures=figures + traj)
    (out / "summary.json").write_text(json.dumps(result, indent=1, default=str))
    log(f"report: {out / 'report.md'}")
    return result
