"""The PGP report (PGP slides 17-22): tables and PNG figures computed from the results store, never typed in.

``pipeline.regenerate(out)`` calls ``write_report`` with what a run left in its folder (``run.json``, the
results store, ``timings.json``, ``guided_cost.json``; ``selflearn pgp report --out RUN``), training and
evaluating nothing; ``selflearn pgp run`` writes its report through it, so the two pages are the same bytes. ``write_report``
writes ``report.md`` with: the command and machine, the dataset, how every setting was decided (nothing on
the evaluation seeds; what ``--choose`` chose on validation seeds, with each candidate's figures), the training runs
(time, held-out preference accuracy, curves), the sweep (success rate and mean steps of successful
episodes with standard errors, planning time per step, simulations per second, for every planner and
budget), the cost of a guided simulation against an unguided one, the data-size study (preference
against regression), trajectory plots per planner, and a check of the targets and the slides' three
claims (:func:`claims`): comparisons between planners from paired episodes with the interval printed
beside each verdict (``selflearn.partB.verdicts``), the cost and time targets from the summaries (the
time target is the one the domain declares, ``pipeline_minutes`` in its registration). With several
training seeds the comparisons read the pooled table (``verdicts.pool``: per evaluation seed, the success
averaged over the training seeds) and print each training seed's success rate beside the pooled one; a
table gives every learned planner's success per training seed and budget. The trajectory
plots are drawn from the stored episodes (``evaluator.trajectory_episode``); an episode whose row lacks
what its picture needs (a row without the ``beliefs`` field, or a fetching episode, whose camera images
are not stored) is planned again with the same seed.
"""

from __future__ import annotations

import json
import math
import shutil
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
                          f"{timings.get('train', 0) / 60:.1f}"
                          + (f", validate {timings['validate'] / 60:.1f}" if "validate" in timings else "")
                          + f", evaluate {timings.get('evaluate', 0) / 60:.1f})",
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


def _trajectory_figures(out: Path, cfg: Any, store: Any, sweep: list[dict], replan: bool = True,
                        log=print) -> list[str]:
    """One trajectory PNG per planner and trajectory seed, drawn from the stored episode
    (``evaluator.trajectory_episode``: planned again only where the row lacks the picture's data, and only
    with ``replan``; without it such a figure already on disk is kept as it is). ``sweep``: the configs of
    one model per planner (the pipeline passes the first training seed's). The names do not depend on what
    could be drawn, so the report's text does not either."""
    from selflearn.runs.store import config_key

    picks = [c for c in sweep if c["params"]["sims"] == cfg.trajectory_sims and c["seed"] in cfg.trajectory_seeds]
    stored = planning.stored_results(store, picks)
    names = []
    for planner in cfg.planners:
        for seed in cfg.trajectory_seeds:
            c = next((c for c in picks if c["planner"] == planner and c["seed"] == seed), None)
            if c is None:
                continue
            name = f"trajectory_{planner}_seed{seed}.png"
            names.append(name)
            if not replan and "beliefs" not in (stored.get(config_key(c)) or {}):
                if not (out / name).exists():
                    log(f"report: {name} not drawn (its episode would be planned again; `selflearn pgp run` draws it)")
                continue
            ep = planning.trajectory_episode(c, stored)
            outcome = f"success in {ep.steps} steps" if ep.success else f"failure after {ep.steps} steps"
            planning.plot_trajectory(ep, out / name, title=f"{planner}, {cfg.trajectory_sims} sims, seed {seed}: {outcome}",
                                     domain=cfg.domain)
    return names


# ---- the report -------------------------------------------------------------------------------------
def _setup_lines(cfg: Any, data: dict[str, Any], timings: dict[str, float], command: str,
                 host: dict[str, Any]) -> list[str]:
    params = data.get("params", {})
    own = planning.with_domain_defaults(cfg.domain, cfg.params)  # the domain's own settings under the user's
    pomcpow = json.dumps(own) if own else "default (c=10, k_a=alpha_a=0.5, k_o=2, alpha_o=0.5, hint off)"
    title = {"lightdark": "light-dark"}.get(cfg.domain, cfg.domain)
    executed_success = data.get("executed_success", float("nan"))
    seeds = list(cfg.train_seeds)
    validate = f", validate {timings['validate'] / 60:.1f} min" if "validate" in timings else ""
    return [
        f"# PGP on {title}: measured results", "",
        f"Generated by `{command}` on {host.get('generated')}; "
        f"machine: {host.get('machine')}, {host.get('cpus')} CPU cores, Python {host.get('python')}, no GPU used; "
        f"{cfg.workers} worker process(es). Every number below is read from `results.sqlite` and the run's record "
        "(`run.json`: the models' training summaries among it); `selflearn pgp report --out RUN` writes this page "
        "again from them.", "",
        "## Setup", "",
        f"- Data: {data.get('n_episodes')} unguided POMCPOW planning episodes ({params.get('sims')} simulations per "
        f"step, seeds from {data.get('first_seed')}, first-step hint {params.get('first_step_hint')}); "
        f"summary: {json.dumps(data.get('summary'))}; executed success rate {100 * executed_success:.0f} %"
        + (f"; the main models (the sweep) train on the first {cfg.episodes} episodes, the data-size study's on the "
           "first N." if (data.get("n_episodes") or 0) > cfg.episodes else "."),
        f"- Evaluation: {cfg.eval_episodes} paired-seed episodes per point (seeds {cfg.eval_seed}.."
        f"{cfg.eval_seed + cfg.eval_episodes - 1}), POMCPOW parameters {pomcpow}, 100 particles"
        + (f"; every learned planner once per training seed ({', '.join(map(str, seeds))}), each model on the same "
           "paired seeds." if len(seeds) > 1 else f"; one training seed ({seeds[0]})."),
        f"- Training: {'reference' if cfg.reference else 'CPU'} settings"
        + (f", overrides {json.dumps(cfg.train)}" if cfg.train else "")
        + " (see `selflearn.pgp.train` for each deviation from the reference's settings).",
        f"- Time: collect {timings.get('collect', 0) / 60:.1f} min, train {timings.get('train', 0) / 60:.1f} min"
        f"{validate}, evaluate {timings.get('evaluate', 0) / 60:.1f} min, total {timings.get('pipeline', 0) / 60:.1f} min.",
        ""]


def _selection_lines(cfg: Any, choices: dict[str, Any]) -> list[str]:
    """How every setting was decided: nothing on the evaluation seeds; what ``--choose`` chose on the
    validation seeds, with each candidate's figures."""
    planner_params = planning.planner_params

    default = "on" if cfg.default_phase else "off"
    c_own = ", ".join(f"{p} c = {planner_params(cfg.domain, p, cfg.params).c:g}" for p in cfg.planners)
    lines = ["## Selection apart from evaluation", "",
             "Early stopping and the weights kept are decided on held-out training episodes (whole planning episodes "
             "of the collection held out, `selflearn.pgp.train`); the evaluation seeds "
             f"{cfg.eval_seed}..{cfg.eval_seed + cfg.eval_episodes - 1} are used for this report only."]
    if not choices:
        lines += ["No setting was chosen on episodes in this run (`selflearn pgp run --choose policy-phase,c` "
                  f"chooses them on validation seeds): policy phase {default} for every learned method "
                  f"({'the flag given' if 'policy_phase' in cfg.train else 'the domain' + chr(39) + 's choice'}); "
                  f"{c_own}.", ""]
        return lines
    first, last = choices["seeds"]
    lines += [f"Chosen on {choices['episodes']} validation episodes (seeds {first}..{last}) at "
              f"{', '.join(map(str, choices['sims']))} simulations per step, every training seed's model "
              f"({', '.join(map(str, choices['train_seeds']))}); the candidate with the highest mean success wins, "
              "a tie keeps the setting used without the choice. The policy phase is chosen first (at each planner's "
              "own c), then c with the chosen models.", "",
              "| setting | candidate | validation success % (mean) | per training seed % | chosen |", "|---|---|---|---|---|"]
    chosen = {**{f"{m} policy phase": ("on" if v else "off") for m, v in (choices.get("policy_phase") or {}).items()},
              **{f"{p} c": v for p, v in (choices.get("c") or {}).items()}}
    for name, cands in choices.get("candidates", {}).items():
        for cand in cands:
            value = cand["value"]
            per = ", ".join(f"{k}: {100 * v:.1f}" for k, v in cand["per_seed"].items())
            mark = "yes" if value == chosen.get(name) else ""
            shown = f"{value:g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)
            lines.append(f"| {name} | {shown} | {100 * cand['success']:.1f} | {per} | {mark} |")
    return lines + [""]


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
    seeds = len({info.get("seed", 0) for info in train_info.values()}) > 1
    lines = ["## Training", "", "| model | data episodes | " + ("training seed | " if seeds else "")
             + "seconds | step cap | steps run | early stopping fired | best step "
             "| held-out acc (all) | success vs failure | fewer steps | policy phase: best step / run |",
             "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if seeds else "")]
    order = sorted(train_info.items(), key=lambda kv: (kv[1]["method"], kv[1].get("episodes") or 0,
                                                       kv[1].get("seed", 0), kv[0]))
    for _, info in order:
        h = info.get("heldout", {}) or {}
        acc = [f"{h[k]:.3f}" if isinstance(h.get(k), (int, float)) and math.isfinite(h[k]) else "n/a"
               for k in ("acc", "acc_sf", "acc_steps")]
        secs = info.get("seconds")
        secs = f"{secs:.0f}" if isinstance(secs, (int, float)) else "n/a"
        lines.append(f"| {info['method']} | {info['episodes']} | " + (f"{info.get('seed', 0)} | " if seeds else "")
                     + f"{secs} | " + " | ".join(_stopping(info))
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


def _seed_lines(store: Any, sweep: list[tuple], seeds: list[int]) -> list[str]:
    """Each learned planner's success rate per training seed at every budget, beside their mean (what the
    pooled verdicts read: per evaluation seed, the mean over the training seeds)."""
    if len(seeds) < 2:
        return []
    per: dict[tuple[str, int], dict[int, float]] = {}
    for seed, _, configs in sweep:
        if seed is None:
            continue
        for r in planning.summarise(store, configs):
            per.setdefault((r["planner"], r["sims"]), {})[seed] = r["success_rate"]
    if not per:
        return []
    lines = ["## Success rate per training seed", "",
             "Each learned planner is trained once per training seed on the same data and every model is evaluated "
             "on the same paired seeds; the checks pool them (per evaluation seed, the success averaged over the "
             "training seeds, then the paired bootstrap over evaluation seeds, `selflearn.partB.verdicts.pool`).", "",
             "| planner | sims | " + " | ".join(f"seed {s} %" for s in seeds) + " | mean % |",
             "|---|---|" + "---|" * (len(seeds) + 1)]
    for (planner, sims), by in sorted(per.items()):
        vals = [by.get(s) for s in seeds]
        shown = [f"{100 * v:.0f}" if v is not None else "n/a" for v in vals]
        got = [v for v in vals if v is not None]
        lines.append(f"| {planner} | {sims} | " + " | ".join(shown) + f" | {100 * sum(got) / len(got):.1f} |")
    return lines + [""]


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
                   cost: dict | None = None, per_seed: list[str] | None = None) -> list[str]:
    lines = ["", "## Success rate and steps against simulations per step", "", planning.format_table(rows), "",
             "![sweep](sweep.png)", ""] + (per_seed or []) + _cost_lines(cost) + ["## Checks", "",
                                                                                 "| claim | measured | verdict |",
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


def _tables(store: Any, groups: list[tuple], seeds: list[int]) -> paired.Table:
    """The pooled paired table of ``groups`` (``verdicts.pool``): one ``outcomes`` table per training seed,
    each with the unlearned planners' episodes and that seed's models'."""
    tables = [paired.outcomes(store, [c for s, _, cs in groups if s is None or s == seed for c in cs])
              for seed in seeds]
    return paired.pool(tables, LEARNED)


def write_report(out: Path, cfg: Any, store: Any, sweep: list[tuple], study: dict[int, list[tuple]],
                 train_info: dict[str, Any], data: dict[str, Any], timings: dict[str, float], log=print,
                 command: str = "", cost: dict | None = None, host: dict[str, Any] | None = None,
                 choices: dict[str, Any] | None = None, replan: bool = True) -> dict[str, Any]:
    """report.md, its figures and summary.json under ``out``, all read from the store and the run's record
    (``regenerate`` gathers them). ``sweep`` and ``study`` hold groups ``(training seed or None, model
    folder or None, configs)`` (``pipeline.evaluation_groups``)."""
    out = Path(out)
    seeds = list(cfg.train_seeds)
    configs = [c for _, _, cs in sweep for c in cs]
    rows = planning.summarise(store, configs)
    planning.plot_sweep(rows, out / "sweep.png", title=f"{cfg.domain}: success and steps against simulations per step")
    study_rows = {n: planning.summarise(store, [c for _, _, cs in gs for c in cs]) for n, gs in study.items()}
    figures = ["sweep.png"]
    evaluated = {}  # "method@episodes" -> the mean held-out accuracy of the evaluated models (the study's figure)
    for n, gs in study.items():
        for _, mdir, _ in gs:
            info = next((i for d, i in train_info.items() if mdir is not None and out / d == mdir), None)
            if info is not None and isinstance((info.get("heldout") or {}).get("acc"), (int, float)):
                evaluated.setdefault(f"{info['method']}@{n}", []).append(info["heldout"]["acc"])
    if study_rows:
        _plot_study(study_rows, {k: {"heldout": {"acc": sum(v) / len(v)}} for k, v in evaluated.items()},
                    out / "data_size.png")
        figures.append("data_size.png")
    first = [c for s, _, cs in sweep if s is None or s == seeds[0] for c in cs]
    for m in LEARNED:  # the first training seed's evaluated model's curve, where the model folder is on disk
        mdir = next((d for s, d, _ in sweep if s == seeds[0] and d is not None and d.name == m), None)
        src = None if mdir is None else mdir / "training_curve.png"
        if src is not None and src.exists():
            shutil.copyfile(src, out / f"training_{m}.png")
    traj = _trajectory_figures(out, cfg, store, first, replan=replan, log=log)
    verdicts = claims(rows, timings, _tables(store, sweep, seeds),
                      {n: _tables(store, gs, seeds) for n, gs in study.items()} if study else None, cost,
                      cfg.domain, cfg.minutes_target)
    lines = _setup_lines(cfg, data, timings, command, host or {}) + _selection_lines(cfg, choices or {})
    lines += _training_lines(out, train_info)
    lines += _results_lines(rows, verdicts, study_rows, traj, cost, _seed_lines(store, sweep, seeds))
    from selflearn.partB.fetch_report import outcomes_section  # fetching domains: endings, rash share

    lines += outcomes_section(store, configs, cfg.domain)
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    result = dict(rows=rows, study={str(k): v for k, v in study_rows.items()}, claims=verdicts, timings=timings,
                  guided_cost=cost, choices=choices or {},
                  train={k: dict(v) for k, v in train_info.items()}, figures=figures + traj)
    atomic_write_text(out / "summary.json", json.dumps(result, indent=1, default=str))
    log(f"report: {out / 'report.md'}")
    return result
