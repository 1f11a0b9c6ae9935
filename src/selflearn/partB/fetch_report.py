"""Object-fetching reports (PGP slides 2, 17, 20-22; docs/fetching.md): how the stored planning episodes ended, per planner and budget.

``python -m selflearn.partB.fetch_report STORE --domain fetch-known [--out docs/results/fetch-known]``

reads the ``plan_episode`` rows of a results store (written by ``selflearn plan --domain fetch-...``) and
prints (or writes as ``OUT/outcomes.md``) one row per (planner, simulations per step): episodes, success
rate and steps of successful episodes with standard errors, planning seconds per step, and how the
failures ended: infeasible action, a fall, a *rash fetch* (an object fell while the target was dragged
out: the failure the slides name as IGP's), a non-target in the goal, or the 8 actions used up. The end
of each episode is read from its last true state (the ``path`` of the stored metrics).

The *rash share* of a (planner, budget) row is the number of rash fetches over the number of failures,
every episode that did not end in success (the 8 actions used up included), printed with both counts
("2 / 4 = 50 %"; "-" when nothing failed). The four planners come first in the order
pomcpow, igp, sf-pgp, pgp; ``outcomes_section`` gives the same table for the episodes of a list of
configs (``selflearn pgp run`` puts it into its report on the fetching domains).

``--sweep`` writes ``OUT/unguided.md`` and ``OUT/unguided.png``: unguided POMCPOW against simulations per step
(success with its 95 % Wilson interval, steps, planning seconds per step, simulations per second), the
endings table, and the checks of the targets at 100 simulations (success, infeasible endings, rash
fetches), each computed from the stored episodes, so that the committed store regenerates the page.
``--causes`` adds why the infeasible endings at 100 simulations happened (``selflearn.partB.fetch_causes``:
the episodes replayed, each failed action classified against the true scene and the belief).
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.envs.fetch.scene import FAILURE_NAMES, RUNNING, SUCCESS

ENDINGS = ("success", "infeasible", "fell", "rash fetch", "non-target in goal", "out of actions")
PLANNER_ORDER = ("pomcpow", "igp", "sf-pgp", "pgp")
FETCH_DOMAINS = ("fetch-known", "fetch-unknown")
#: the budgets of the unguided sweep (simulations per step) and its targets at ``TARGET_SIMS``
SWEEP_BUDGETS = (1, 10, 20, 40, 60, 80, 100, 200, 400)
TARGET_SIMS = 100
SUCCESS_TARGET = {"fetch-known": 0.55, "fetch-unknown": 0.45}
INFEASIBLE_TARGET = 0.10


def ending(result: dict[str, Any]) -> str:
    """How one stored episode ended (from the global fields of its last true state)."""
    held, status, failure = result["path"][-1][-3:]
    if int(status) == SUCCESS:
        return "success"
    if int(status) == RUNNING:
        return "out of actions"
    return FAILURE_NAMES[int(failure)]


def _se(p: float, n: int) -> float:
    return math.sqrt(p * (1 - p) / n) if n else float("nan")


def _planner_rank(planner: str) -> tuple[int, str]:
    return (PLANNER_ORDER.index(planner) if planner in PLANNER_ORDER else len(PLANNER_ORDER), planner)


def outcome_rows(rows: list[dict[str, Any]], domain: str) -> list[dict[str, Any]]:
    """Stored episode rows ({"config", "result"}) of ``domain`` -> one row per (planner, budget): episodes,
    success and steps with standard errors, planning seconds, the count of each ending, ``failures``,
    ``rash`` and ``rash_share`` = rash / failures (NaN when nothing failed)."""
    groups: dict[tuple[str, int], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        c = r["config"]
        if c.get("domain") == domain:
            groups[(c["planner"], int(c["params"]["sims"]))].append(r["result"])
    out = []
    for (planner, sims), res in sorted(groups.items(), key=lambda g: (_planner_rank(g[0][0]), g[0][1])):
        n = len(res)
        ends = [ending(r) for r in res]
        succ = np.array([e == "success" for e in ends], dtype=float)
        steps = np.array([r["steps"] for r, e in zip(res, ends) if e == "success"], dtype=float)
        secs = np.array([r["plan_seconds_per_step"] for r in res], dtype=float)
        fails = n - int(succ.sum())
        counts = {e: ends.count(e) for e in ENDINGS}
        out.append({"planner": planner, "sims": sims, "episodes": n, "success": float(succ.mean()),
                    "success_se": _se(float(succ.mean()), n),
                    "steps": float(steps.mean()) if len(steps) else float("nan"),
                    "steps_se": float(steps.std(ddof=1) / math.sqrt(len(steps))) if len(steps) > 1 else float("nan"),
                    "plan_seconds": float(secs.mean()), "plan_seconds_se": float(secs.std(ddof=1) / math.sqrt(n)) if n > 1 else 0.0,
                    "endings": counts, "failures": fails, "rash": counts["rash fetch"],
                    "rash_share": counts["rash fetch"] / fails if fails else float("nan")})
    return out


def rash_text(row: dict[str, Any]) -> str:
    """The rash share of failures with its counts: "2 / 4 = 50 %", or "- (no failures)"."""
    if not row["failures"]:
        return "- (no failures)"
    return f"{row['rash']} / {row['failures']} = {100 * row['rash_share']:.0f} %"


def format_outcomes(rows: list[dict[str, Any]]) -> str:
    head = ("| planner | sims | episodes | success % (±se) | steps of successes (±se) | s / step (±se) | "
            + " | ".join(ENDINGS[1:]) + " | rash fetches / failures |")
    lines = [head, "|" + "---|" * (7 + len(ENDINGS) - 1)]
    for r in rows:
        e = r["endings"]
        lines.append(f"| {r['planner']} | {r['sims']} | {r['episodes']} | {100 * r['success']:.0f} ± {100 * r['success_se']:.0f} "
                     f"| {r['steps']:.2f} ± {r['steps_se']:.2f} | {r['plan_seconds']:.3f} ± {r['plan_seconds_se']:.3f} | "
                     + " | ".join(str(e[k]) for k in ENDINGS[1:])
                     + f" | {rash_text(r)} |")
    return "\n".join(lines)


def outcomes_section(store: Any, configs: list[dict[str, Any]], domain: str) -> list[str]:
    """Markdown lines: how the stored episodes of ``configs`` on a fetching ``domain`` ended, per planner
    and budget, with the rash share of failures (empty for other domains)."""
    from selflearn.partB.evaluator import KIND
    from selflearn.runs.store import config_key

    if domain not in FETCH_DOMAINS:
        return []
    keys = {config_key(c) for c in configs}
    rows = outcome_rows([r for r in store.rows(KIND) if r["key"] in keys], domain)
    if not rows:
        return []
    return ["## How the episodes ended", "",
            "Per planner and budget; *rash fetch*: an object fell while the target was pulled out. "
            "Failures are the episodes that did not succeed.", "", format_outcomes(rows), ""]


def sweep_table(rows: list[dict[str, Any]], domain: str) -> dict[tuple[str, int], dict[int, dict[str, Any]]]:
    """{(planner, sims): {seed: {"success", "steps"}}} of one domain's stored episodes: the table that
    :mod:`selflearn.partB.verdicts` judges (success read from each episode's last true state)."""
    table: dict[tuple[str, int], dict[int, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        c = r["config"]
        if c.get("domain") == domain:
            res = r["result"]
            table[(c["planner"], int(c["params"]["sims"]))][int(c["seed"])] = dict(
                success=float(ending(res) == "success"), steps=float(res["steps"]))
    return dict(table)


def paired_claims(rows: list[dict[str, Any]], domain: str, sims: int) -> list[str]:
    """The fetching targets at one budget (PGP's success >= IGP's and >= unguided POMCPOW's, PGP's steps
    <= IGP's), judged by the pipeline report's own function,
    :func:`selflearn.partB.verdicts.top_budget_claims`, on the seeds both planners ran."""
    from selflearn.partB.verdicts import top_budget_claims

    at = {k: v for k, v in sweep_table(rows, domain).items() if k[1] == sims}
    return [f"{c['claim']} ({c['measured']}): {c['verdict']}" for c in top_budget_claims(at)]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion k / n ((nan, nan) when n = 0)."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    mid = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, mid - half), min(1.0, mid + half)


def _sims_per_second(results: list[dict[str, Any]]) -> float:
    secs = sum(r["plan_seconds_per_step"] * r["steps"] for r in results)
    return sum(r["sims_total"] for r in results) / secs if secs > 0 else 0.0


def sweep_checks(stored: list[dict[str, Any]], domain: str, planner: str = "pomcpow") -> list[str]:
    """The sweep's targets, judged on the stored episodes of ``planner`` on ``domain``: success at
    ``TARGET_SIMS`` against the domain's target (point estimate and Wilson interval), the share of episodes
    ended by an infeasible action there against ``INFEASIBLE_TARGET``, whether rash fetches occur, and
    the paired effect of the largest budget over ``TARGET_SIMS`` (McNemar on the seeds both ran)."""
    from selflearn.runs.stats import mcnemar_exact

    rows = {r["sims"]: r for r in outcome_rows(stored, domain) if r["planner"] == planner}
    out = []
    at = rows.get(TARGET_SIMS)
    if at is None:
        return [f"no {planner} episodes at {TARGET_SIMS} simulations per step in the store yet"]
    n, k = at["episodes"], round(at["success"] * at["episodes"])
    lo, hi = wilson(k, n)
    goal = SUCCESS_TARGET.get(domain)
    if goal is not None:
        gap = 100 * (at["success"] - goal)
        word = "met" if at["success"] >= goal else f"missed by {-gap:.0f} points"
        sure = (" (the whole interval is above it)" if lo >= goal else " (the whole interval is below it)"
                if hi < goal else " (the interval contains it)")
        out.append(f"success at {TARGET_SIMS} simulations >= {100 * goal:.0f} %: **{word}**, {k} / {n} = "
                   f"{100 * at['success']:.0f} % [95 % Wilson {100 * lo:.0f}, {100 * hi:.0f}]{sure}")
    inf = at["endings"]["infeasible"]
    share = inf / n
    ilo, ihi = wilson(inf, n)
    word = "met" if share <= INFEASIBLE_TARGET else f"missed by {100 * (share - INFEASIBLE_TARGET):.0f} points"
    out.append(f"episodes ended by an infeasible action at {TARGET_SIMS} simulations <= "
               f"{100 * INFEASIBLE_TARGET:.0f} %: **{word}**, {inf} / {n} = {100 * share:.0f} % "
               f"[95 % Wilson {100 * ilo:.0f}, {100 * ihi:.0f}]")
    rash = {s: r["rash"] for s, r in sorted(rows.items()) if r["rash"]}
    out.append("rash fetches (an object fell while the target was dragged out): "
               + (f"**present**, {sum(rash.values())} in all ("
                  + ", ".join(f"{v} at {s}" for s, v in rash.items()) + " simulations per step)"
                  if rash else "**none** in any budget"))
    top = max(rows)
    if top > TARGET_SIMS:
        table = sweep_table(stored, domain)
        a, b = table.get((planner, top), {}), table.get((planner, TARGET_SIMS), {})
        seeds = sorted(set(a) & set(b))
        if seeds:
            m = mcnemar_exact([a[s]["success"] > 0.5 for s in seeds], [b[s]["success"] > 0.5 for s in seeds])
            diff = 100 * (np.mean([a[s]["success"] for s in seeds]) - np.mean([b[s]["success"] for s in seeds]))
            out.append(f"{top} against {TARGET_SIMS} simulations per step on {len(seeds)} paired seeds: "
                       f"{diff:+.0f} points, {m.text()}")
    return out


def sweep_markdown(stored: list[dict[str, Any]], domain: str, note: str = "", planner: str = "pomcpow",
                   causes: dict[str, Any] | None = None) -> str:
    """The page ``--sweep`` writes: the budget table, the endings table and the checks, from the store, and
    with ``causes`` (``fetch_causes.analyse`` of the same rows) why the infeasible endings happened."""
    rows = [r for r in outcome_rows(stored, domain) if r["planner"] == planner]
    by_budget: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for r in stored:
        c = r["config"]
        if c.get("domain") == domain and c["planner"] == planner:
            by_budget[int(c["params"]["sims"])].append(r["result"])
    lines = [f"# {domain}: unguided POMCPOW against simulations per step", ""]
    if note:
        lines += [note, ""]
    lines += ["| sims | episodes | success % [95 % Wilson] | steps of successes (±se) | s / step (±se) | sims / s |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        k = round(r["success"] * r["episodes"])
        lo, hi = wilson(k, r["episodes"])
        lines.append(f"| {r['sims']} | {r['episodes']} | {100 * r['success']:.0f} [{100 * lo:.0f}, {100 * hi:.0f}] "
                     f"| {r['steps']:.2f} ± {r['steps_se']:.2f} | {r['plan_seconds']:.3f} ± {r['plan_seconds_se']:.3f} "
                     f"| {_sims_per_second(by_budget[r['sims']]):.0f} |")
    lines += ["", "## How the episodes ended", "",
              "*rash fetch*: an object fell while the target was dragged out; *out of actions*: 8 actions "
              "without success or failure.", "", format_outcomes(rows), "", "## The targets", ""]
    lines += [f"- {c}" for c in sweep_checks(stored, domain, planner)]
    if causes is not None:
        from selflearn.partB.fetch_causes import markdown as causes_markdown

        lines += ["", f"## Why the infeasible endings, at {causes['sims']} simulations per step", "",
                  "Each episode that ended in an infeasible action, replayed with its stored settings (the same "
                  "episode), its failed action classified against the true scene and the belief the planner had "
                  "(`python -m selflearn.partB.fetch_causes`, whose docstring defines the classes):", ""]
        lines += causes_markdown(causes)
    lines += ["", "![sweep](unguided.png)", ""]
    return "\n".join(lines)


def plot_sweep_page(stored: list[dict[str, Any]], domain: str, path: str | Path, planner: str = "pomcpow") -> Path:
    """Success (with Wilson intervals) and planning seconds per step against simulations per step."""
    from selflearn.core.figures import new_figure, save_figure

    rows = [r for r in outcome_rows(stored, domain) if r["planner"] == planner]
    fig, (ax1, ax2) = new_figure(1, 2, size=(10, 4))
    x = [r["sims"] for r in rows]
    ci = [wilson(round(r["success"] * r["episodes"]), r["episodes"]) for r in rows]
    y = [100 * r["success"] for r in rows]
    ax1.errorbar(x, y, yerr=[[v - 100 * c[0] for v, c in zip(y, ci)], [100 * c[1] - v for v, c in zip(y, ci)]],
                 marker="o", capsize=3)
    if domain in SUCCESS_TARGET:
        ax1.axhline(100 * SUCCESS_TARGET[domain], ls="--", color="grey", label=f"target at {TARGET_SIMS} sims")
        ax1.legend()
    ax2.errorbar(x, [r["plan_seconds"] for r in rows], yerr=[r["plan_seconds_se"] for r in rows], marker="o", capsize=3)
    for ax, ylabel in ((ax1, "success rate (%), 95 % Wilson"), (ax2, "planning seconds per step")):
        ax.set_xscale("log")
        ax.set_xlabel("simulations per step")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    ax1.set_ylim(0, 100)
    fig.suptitle(f"{domain}: unguided POMCPOW, executed in MuJoCo")
    return save_figure(fig, path)


def main() -> None:
    from selflearn.runs.store import ResultsStore

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--domain", default="fetch-known")
    ap.add_argument("--out", default=None, help="folder to write outcomes.md into")
    ap.add_argument("--claims", default="", help="budgets (comma list) at which to print the paired claims")
    ap.add_argument("--sweep", action="store_true", help="write OUT/unguided.md and OUT/unguided.png (unguided POMCPOW)")
    ap.add_argument("--note", default="", help="a line under the sweep page's title (machine, date, command)")
    ap.add_argument("--causes", action="store_true", help="with --sweep: replay the episodes that ended in an "
                                                          "infeasible action at 100 simulations and classify why")
    args = ap.parse_args()
    with ResultsStore(args.store, readonly=True) as st:
        stored = st.rows("plan_episode")
    if args.sweep:
        from selflearn.core.fileio import atomic_write_text

        causes = None
        if args.causes:
            from selflearn.partB.fetch_causes import analyse

            causes = analyse(stored, args.domain, TARGET_SIMS)
        page = sweep_markdown(stored, args.domain, args.note, causes=causes)
        print(page)
        if args.out:
            atomic_write_text(Path(args.out) / "unguided.md", page)
            plot_sweep_page(stored, args.domain, Path(args.out) / "unguided.png")
        return
    rows = outcome_rows(stored, args.domain)
    text = format_outcomes(rows)
    for sims in [int(x) for x in args.claims.split(",") if x.strip()]:
        text += "\n\n" + "\n".join(f"* {c}" for c in paired_claims(stored, args.domain, sims))
    print(text)
    if args.out:
        from selflearn.core.fileio import atomic_write_text

        atomic_write_text(Path(args.out) / "outcomes.md", f"# {args.domain}: how the episodes ended\n\n{text}\n")


if __name__ == "__main__":
    from selflearn.core.errors import run_module

    run_module(main, "fetch_report")
