"""Part A report: the lookup table (paper Table 1) computed from the results store, every setting, CSVs and PNG figures.

Everything here is computed from the rows of the store (kind ``partA``; ``partA.presets`` makes the cell
configs, ``partA.cells`` their results); the only typed-in numbers are the paper's own Table 1, shown
beside ours.

The lookup table follows Part A's one rule (``partA.lookup``, stated in the report itself): per (action
space, state space, reward) cell the candidates are the (method, memory) combinations, each at the setting
(exploration, batch size) with its best mean score on the selection seeds 0-2, scored per seed and compared
in order (bit-flip: largest n, success rate, fewer episodes to solve; pendulum: final greedy return, mean
over all tests), the winner the best mean score on those seeds; its lead over the runner-up, and over the
paper's pick, is measured on the other seeds (the confirmation seeds) with an expanded BCa interval, the
exact sign-flip p with Holm's correction and Hedges' g_z. This report shows the same table as
``lookup.lookup_table``, laid out beside the paper's, with the winning setting's figures; every setting is
listed with its own figures.

Every setting is (env, reward, method, memory, exploration, batch size, protocol budget), its figures the
means over its seeds (``settings``); the listings show them by largest n (bit-flip) or final return
(pendulum), then success rate or the mean over all tests, then shorter training time.
"""

from __future__ import annotations

import csv
import json
import datetime as _dt
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.partA import lookup
from selflearn.partA.lookup import (CELLS, FINAL_TESTS, PAPER_TABLE, action_space, final_return, memory_label,
                                    state_space)
from selflearn.partA.presets import KIND, REWARDS
from selflearn.runs import stats
from selflearn.runs.store import ResultsStore
from selflearn.core.fileio import atomic_path, atomic_write_text
from selflearn.core.figures import new_figure, save_figure

#: the rule's criteria (``lookup.CRITERIA``) as the report names them
CRITERION_NAMES = {"largest_n": "largest n", "success_rate": "success rate", "episodes_to_solve": "episodes to solve",
                   "final_return": "final return", "curve_mean": "curve mean"}


# ----------------------------------------------------------------------------------------------------------
# names
def combination_label(method: str, memory: str, base: str | None = None) -> str:
    return f"{method.upper()}, {memory_label(memory, base)}"


# ----------------------------------------------------------------------------------------------------------
# aggregation
def budget(c: dict[str, Any]) -> str:
    """A protocol's budget as a short label: cells with different budgets are never averaged together.
    Bit-flip: attempts x episodes x flips (max n); pendulum: episodes x steps, tests every k x episodes."""
    if c.get("protocol") == "bitflip":
        return f"{c.get('attempts')}x{c.get('episodes')}x{c.get('flips')} (n<={c.get('max_n')})"
    if c.get("protocol") == "pendulum":
        return f"{c.get('episodes')}x{c.get('steps')}, test {c.get('test_episodes')} every {c.get('test_every')}"
    return ""


#: what a finished cell of each protocol must hold for the report (a row without them is a damaged store)
REQUIRED = {"bitflip": (("config", ("reward", "method", "memory", "exploration", "batch_size")),
                        ("result", ("train_seconds", "largest_n", "success_rate"))),
            "pendulum": (("config", ("reward", "method", "memory", "exploration", "batch_size")),
                         ("result", ("train_seconds", "eval_episodes", "eval_mean", "eval_std")))}


def check_rows(rows: Iterable[dict[str, Any]], store_path: str | Path) -> None:
    """Refuse (UserError) a finished training cell that lacks a field the report reads."""
    for row in rows:
        fields = REQUIRED.get((row.get("config") or {}).get("protocol"), ())
        for part, keys in fields:
            values = row.get(part)
            missing = [k for k in keys if not isinstance(values, dict) or k not in values]
            if missing:
                raise UserError(f"results store {str(store_path)!r} is damaged: cell {row.get('key')} has no {part} "
                                f"{', '.join(missing)}; restore the store from a copy, or delete the cell and rerun "
                                f"the grid to compute it again")


def settings(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Average training cells (bit-flip curriculum, pendulum protocol) over seeds, one dict per setting;
    ``key`` is the setting's score by the lookup rule (``lookup.combo_stats``)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        c = row["config"]
        if c.get("protocol") not in ("bitflip", "pendulum"):
            continue
        key = (c["protocol"], c["reward"], c["method"], memory_label(c["memory"], c.get("base")), c["exploration"],
               int(c["batch_size"]), budget(c))
        groups[key].append(row)
    out = []
    for (env, reward, method, memory, exploration, batch, bud), members in sorted(groups.items()):
        results = [m["result"] for m in members]
        s: dict[str, Any] = dict(env=env, reward=reward, method=method.upper(), memory=memory,
                                 exploration=exploration.upper(), batch_size=batch, seeds=len(members), budget=bud,
                                 action_space=action_space(method), state_space=state_space(env),
                                 train_seconds=float(np.mean([r["train_seconds"] for r in results])),
                                 key=lookup.combo_stats(members)["key"])
        if all(r.get("env_steps") for r in results):  # a row without a step count has no per-step cost
            s["ms_per_step"] = 1000.0 * float(np.mean([r["train_seconds"] / r["env_steps"] for r in results]))
        if env == "bitflip":
            s["largest_n"] = float(np.mean([r["largest_n"] for r in results]))
            s["largest_n_min"] = int(min(r["largest_n"] for r in results))
            s["largest_n_max"] = int(max(r["largest_n"] for r in results))
            s["success_rate"] = float(np.mean([r["success_rate"] for r in results]))
            s["capped"] = any(r.get("capped") for r in results)  # reached the curriculum's max_n: n is a lower bound
        else:
            finals = [final_return(r) for r in results]
            s["final_return"] = float(np.mean(finals))
            s["final_return_std"] = float(np.std(finals))
            episodes = results[0]["eval_episodes"]
            same = [r for r in results if r["eval_episodes"] == episodes]
            s["eval_episodes"] = list(episodes)
            s["curve_mean"] = np.mean([r["eval_mean"] for r in same], axis=0).tolist()
            # the shaded band: the mean over seeds of each test's standard deviation over its 20 episodes
            s["curve_std"] = np.mean([r["eval_std"] for r in same], axis=0).tolist()
            s["curve_area"] = float(np.mean(s["curve_mean"]))  # mean over every test: area under the curve
        out.append(s)
    return out


def _listing_order(s: dict[str, Any]) -> tuple:
    """The order the every-setting listings show (module docstring): best figures first, then faster."""
    if s["env"] == "bitflip":
        return (s["reward"], -s["largest_n"], -s["success_rate"], s["train_seconds"])
    return (s["reward"], -s["final_return"], -s["curve_area"], s["train_seconds"])


def decided_by(candidates: Sequence[dict[str, Any]]) -> str:
    """Which criterion of the rule put the winner ahead of the runner-up ("only one" / "tie" when none did);
    ``candidates``: one cell's ``lookup.ranked`` list."""
    if len(candidates) < 2:
        return "only one" if candidates else ""
    first, second = candidates[0], candidates[1]
    for name, a, b in zip(lookup.CRITERIA[first["env"]], first["key"], second["key"]):
        if a != b:
            return CRITERION_NAMES[name]
    return "tie"


def lookup_table(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, str], dict[str, Any]]:
    """The lookup table by the one rule (``lookup.lookup_table``), per (action, state, reward): our winner
    (``ours``) and its setting (``best``, a ``settings`` entry), the paper's pick, their agreement, the
    paper's combination's rank among ours (None if not measured), the number of candidates, the criterion
    that separated the winner from the runner-up (``decided_by``), the winner's lead over the runner-up
    (``lead``: criterion, interval, verdict; None with one candidate) and ``within_noise``."""
    rows = list(rows)
    by_cell = lookup.ranked(rows)
    by_setting: dict[tuple, dict[str, Any]] = {}
    for s in settings(rows):
        by_setting.setdefault((s["env"], s["reward"], s["method"], s["memory"], s["exploration"], s["batch_size"]), s)
    table = {}
    for entry in lookup.lookup_table(rows, by_cell):
        cell = (entry["action_space"], entry["state_space"], entry["reward"])
        candidates = by_cell.get(cell, [])
        win = candidates[0] if candidates else None
        d = entry["difference"]
        runner_up = None
        if d is not None:
            label = stats.WITHIN_NOISE if entry["within_noise"] else stats.SUPPORTED
            runner_up = (CRITERION_NAMES[d["criterion"]], d, label)
        best = None if win is None else by_setting.get((win["env"], entry["reward"], win["method"], win["memory"],
                                                        win["exploration"], win["batch_size"]))
        table[cell] = dict(ours=None if win is None else (win["method"], win["memory"]), best=best,
                           paper=PAPER_TABLE[cell], agreement=entry["agreement"], paper_rank=entry["paper_rank"],
                           candidates=entry["candidates"], decided_by=decided_by(candidates), lead=runner_up,
                           within_noise=entry["within_noise"])
    return table


# ----------------------------------------------------------------------------------------------------------
# Markdown
def _score_text(s: dict[str, Any]) -> str:
    if s["env"] == "bitflip":
        cap = " (reached max n)" if s.get("capped") else ""
        return f"n={s['largest_n']:.1f}{cap}, success {100 * s['success_rate']:.0f}%, {s['train_seconds']:.1f}s"
    return f"return {s['final_return']:.1f}, {s['train_seconds']:.1f}s"


def _table(header: Sequence[str], body: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(x) for x in row) + " |" for row in body]
    return "\n".join(lines)


def lookup_markdown(table: dict[tuple[str, str, str], dict[str, Any]]) -> str:
    def ours(cell):
        e = table[cell]
        return "not measured" if e["ours"] is None else ", ".join(e["ours"])

    def side(cell):
        e = table[cell]
        rank = "" if e["paper_rank"] is None else f" (paper's pick ranks {e['paper_rank']}/{e['candidates']})"
        if e["ours"] is None:
            return f"not measured / {', '.join(e['paper'])}"
        return f"**{', '.join(e['ours'])}** / {', '.join(e['paper'])}: {e['agreement']}{rank}"

    names = {"continuous": "cont.", "discrete": "disc."}
    ours_table = _table(["", "non-shaped", "shaped"],
                        ([f"{names[a]} action space, {names[s]} state space"] + [ours((a, s, r)) for r in REWARDS]
                         for a, s in CELLS))
    paper_table = _table(["", "non-shaped", "shaped"],
                         ([f"{names[a]} action space, {names[s]} state space"] + [", ".join(PAPER_TABLE[(a, s, r)]) for r in REWARDS]
                          for a, s in CELLS))
    both = _table(["", "non-shaped: ours / paper", "shaped: ours / paper"],
                  ([f"{names[a]} A, {names[s]} S"] + [side((a, s, r)) for r in REWARDS] for a, s in CELLS))
    def certainty(cell):
        e = table[cell]
        if e["lead"] is None:
            return "only one candidate" if e["candidates"] == 1 else ""
        criterion, d, label = e["lead"]
        return f"{label}: {lookup._cmp_text(d)}"

    scores = _table(["action", "state", "reward", "ours", "its setting", "its score", "seeds", "decided by",
                     "lead over the runner-up (paired over seeds; confirmation seeds where the store has them)"],
                    ([a, s, r, ours((a, s, r)),
                      "" if table[(a, s, r)]["best"] is None else
                      f"{table[(a, s, r)]['best']['exploration']}, batch {table[(a, s, r)]['best']['batch_size']}",
                      "" if table[(a, s, r)]["best"] is None else _score_text(table[(a, s, r)]["best"]),
                      "" if table[(a, s, r)]["best"] is None else table[(a, s, r)]["best"]["seeds"],
                      table[(a, s, r)]["decided_by"], certainty((a, s, r))]
                     for a, s in CELLS for r in REWARDS))
    agree = sum(e["agreement"] == "agree" for e in table.values())
    noise = sum(e["agreement"] == "within noise" for e in table.values())
    disagree = sum(e["agreement"] == "disagree" for e in table.values())
    measured = sum(e["ours"] is not None for e in table.values())
    return (f"### Ours (measured)\n\n{ours_table}\n\n### The paper's Table 1\n\n{paper_table}\n\n"
            f"### Side by side\n\n{both}\n\n{agree} of {measured} measured cells agree with the paper "
            f"(method and memory both); {disagree} disagree (our winner's lead over the paper's pick measured on the "
            f"confirmation seeds); in {noise} the paper's pick is within noise of ours.\n\n### The winning settings\n\n{scores}\n")


def write_report(store_path: str | Path, out_dir: str | Path, command: str | None = None,
                 figures: bool = True, keys: set[str] | None = None, title: str | None = None,
                 note: str | None = None, generated: str | None = None) -> Path:
    """Write ``report.md``, ``results.csv`` (the cells reported), ``settings.csv``, ``lookup.csv`` and the PNG
    figures to ``out_dir``; return the path of ``report.md``. ``keys`` limits the report to those cells
    (e.g. one preset's grid); None reports every cell of the store."""
    with ResultsStore(store_path, readonly=True) as store:
        rows = [r for r in store.rows(KIND) if keys is None or r["key"] in keys]
        failed = [r for r in store.rows(KIND, status="failed") if keys is None or r["key"] in keys]
    check_rows(rows, store_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_results_csv(out / "results.csv", rows + failed)
    sets = settings(rows)
    table = lookup_table(rows)
    _write_settings_csv(out / "settings.csv", sets)
    _write_lookup_csv(out / "lookup.csv", table)
    figure_files = _figures(rows, sets, out) if figures else []

    parts = [f"# {title or 'Part A results'}: the lookup table of the best combinations", ""]
    when = generated or _dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    parts.append(f"Generated {when} from "
                 f"`{Path(store_path).name}`: {len(rows)} finished cells, {len(failed)} failed.")
    if command:
        parts += ["", f"Made by: `{command}`"]
    if note:
        parts += ["", note]
    budgets = sorted({budget(r["config"]) for r in rows} - {""})
    if budgets:
        parts += ["", f"Protocol budgets in these cells: {'; '.join(budgets)} (bit-flip: attempts x episodes x flips; "
                  "pendulum: episodes x steps, greedy tests)."]
    parts += ["", "## The lookup table (paper Table 1 layout)", "", "How the best combination is chosen (Part A's one "
              "rule, `partA.lookup`, that of the shipped table):", "", lookup.RULE, "", lookup.CELLS_AND_AGREEMENT, "",
              lookup_markdown(table)]
    parts += ["## Bit-flip (discrete states): every setting", "", _bitflip_table(sets), ""]
    parts += ["## Pendulum (continuous states): every setting", "", _pendulum_table(sets), ""]
    parts += ["## Training time per combination", "", _time_table(sets), ""]
    ou = _ou_summary(rows)
    if ou:
        parts += ["## OU / OUA noise study", "", ou, ""]
    if figure_files:
        parts += ["## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figure_files] + [""]
    if failed:
        parts += ["## Failed cells", "", _table(["cell", "error"], (
            (_describe(r["config"]), (r["error"] or "").splitlines()[0][:160].replace("|", "/")) for r in failed)), ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(parts))
    return path


def _describe(c: dict[str, Any]) -> str:
    if c.get("protocol") == "ou-study":
        return f"ou-study {c.get('name', '')}"
    return (f"{c.get('protocol')} {c.get('reward')} {combination_label(c['method'], c['memory'], c.get('base'))} "
            f"{c['exploration'].upper()} batch {c['batch_size']} seed {c['seed']}")


def _bitflip_table(sets: Sequence[dict[str, Any]]) -> str:
    body = [(s["reward"], s["method"], s["memory"], s["exploration"], s["batch_size"], s["budget"], s["seeds"],
             f"{s['largest_n']:.1f} [{s['largest_n_min']}, {s['largest_n_max']}]" + (" (max n)" if s["capped"] else ""),
             f"{100 * s['success_rate']:.0f}%",
             f"{s['train_seconds']:.1f}")
            for s in sorted((s for s in sets if s["env"] == "bitflip"), key=_listing_order)]
    if not body:
        return "No bit-flip cells in the store."
    return _table(["reward", "method", "memory", "exploration", "batch", "budget", "seeds", "largest n (mean [min, max])",
                   "success rate", "train s"], body)


def _pendulum_table(sets: Sequence[dict[str, Any]]) -> str:
    body = [(s["reward"], s["method"], s["memory"], s["exploration"], s["batch_size"], s["budget"], s["seeds"],
             f"{s['final_return']:.1f} ± {s['final_return_std']:.1f}", f"{max(s['curve_mean']):.1f}",
             f"{s['train_seconds']:.1f}")
            for s in sorted((s for s in sets if s["env"] == "pendulum"), key=_listing_order)]
    if not body:
        return "No pendulum cells in the store."
    return _table(["reward", "method", "memory", "exploration", "batch", "budget", "seeds",
                   f"final greedy return (last {FINAL_TESTS} tests; ± over seeds)", "best test mean", "train s"], body)


def _time_table(sets: Sequence[dict[str, Any]]) -> str:
    acc: dict[tuple, list[float]] = defaultdict(list)
    per_step: dict[tuple, list[float]] = defaultdict(list)
    for s in sets:
        acc[(s["env"], s["method"], s["memory"])].extend([s["train_seconds"]] * s["seeds"])
        if s.get("ms_per_step") is not None:
            per_step[(s["env"], s["method"], s["memory"])].append(s["ms_per_step"])
    if not acc:
        return "No training cells in the store."
    return _table(["env", "method", "memory", "mean train s per cell", "ms per env step (tests included)", "cells"],
                  ((e, m, mem, f"{np.mean(v):.1f}",
                    f"{np.mean(per_step[(e, m, mem)]):.2f}" if per_step.get((e, m, mem)) else "",
                    len(v)) for (e, m, mem), v in sorted(acc.items())))


def _ou_summary(rows: Sequence[dict[str, Any]]) -> str:
    ou = [r for r in rows if r["config"].get("protocol") == "ou-study"]
    if not ou:
        return ""
    body = []
    for r in sorted(ou, key=lambda r: r["config"]["name"]):
        res = r["result"]
        body.append((r["config"]["name"], res["theta"], res["sigma"], f"{res['frac_near_zero']:.2f}",
                     f"{res['frac_near_bounds']:.2f}", f"{res['mean_abs_first']:.2f}", f"{res['mean_abs_last']:.2f}"))
    return _table(["process", "theta", "sigma", "share |x|<0.2", "share |x|>0.8 (clipped to [-1, 1])",
                   "mean |x| first 10%", "mean |x| last 10%"], body)


def _write_results_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Every reported cell, config and scalar results flattened (lists stay JSON), like ``export_csv``."""
    flat = []
    for r in rows:
        d = {"key": r["key"], "status": r["status"], "seconds": r["seconds"],
             "error": (r["error"] or "").splitlines()[0] if r["error"] else ""}
        d.update({f"config.{k}": json.dumps(v) if isinstance(v, (list, dict)) else v for k, v in r["config"].items()})
        d.update({f"result.{k}": json.dumps(v) if isinstance(v, (list, dict)) else v for k, v in (r["result"] or {}).items()
                  if k != "trace"})
        flat.append(d)
    columns: list[str] = []
    for d in flat:
        columns.extend(c for c in d if c not in columns)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:  # renamed into place when complete
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(flat)


def _write_settings_csv(path: Path, sets: Sequence[dict[str, Any]]) -> None:
    columns = ["env", "reward", "action_space", "state_space", "method", "memory", "exploration", "batch_size",
               "budget", "seeds", "largest_n", "success_rate", "final_return", "final_return_std", "train_seconds"]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:  # renamed into place when complete
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(sets)


def _write_lookup_csv(path: Path, table: dict[tuple[str, str, str], dict[str, Any]]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:  # renamed into place when complete
        w = csv.writer(f)
        w.writerow(["action_space", "state_space", "reward", "ours_method", "ours_memory", "paper_method",
                    "paper_memory", "agreement", "paper_rank", "candidates", "decided_by", "lead_criterion",
                    "lead_estimate", "lead_low", "lead_high", "lead_p", "lead_seeds", "lead_verdict"])
        for (a, s, r), e in table.items():
            lead_cols = ["", "", "", "", "", "", ""]
            if e["lead"] is not None:
                criterion, d, label = e["lead"]
                lead_cols = [criterion, d["estimate"], d["low"], d["high"], d["holm_p"], d["seeds"], label]
            w.writerow([a, s, r, *(e["ours"] or ("", "")), *e["paper"], e["agreement"],
                        "" if e["paper_rank"] is None else e["paper_rank"], e["candidates"], e["decided_by"],
                        *lead_cols])


# ----------------------------------------------------------------------------------------------------------
# figures (in the spirit of the paper's Figures 3 to 9)
def _figures(rows: Sequence[dict[str, Any]], sets: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """Every figure of the report, in the spirit of the paper's Figures 3 to 9."""
    return _bitflip_figures(sets, out) + _time_figures(sets, out) + _ou_figure(rows, out) + _pendulum_figures(sets, out)


def _bitflip_figures(sets: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    files: list[Path] = []
    bit = [s for s in sets if s["env"] == "bitflip"]
    for reward in REWARDS:
        sub = [s for s in bit if s["reward"] == reward]
        if sub:
            files.append(_bar_by_batch(sub, "largest_n", "largest n solved (mean over seeds; bars: min-max)",
                                       f"Bit-flip, {reward} reward: largest n per combination and batch size",
                                       out / f"bitflip_{reward}_largest_n.png", errors=True))
            files.append(_bar_by_batch(sub, "success_rate", "success rate (successful / attempts)",
                                       f"Bit-flip, {reward} reward: success rate",
                                       out / f"bitflip_{reward}_success_rate.png"))
    return files


def _time_figures(sets: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    files: list[Path] = []
    for env, name in (("bitflip", "Bit-flip"), ("pendulum", "Pendulum")):
        sub = [s for s in sets if s["env"] == env]
        if sub:  # paper Figure 4: training time per combination (both rewards pooled per batch size)
            pooled: dict[tuple, dict[str, Any]] = {}
            for s in sub:
                k = (s["method"], s["memory"], s["exploration"], s["batch_size"])
                acc = pooled.setdefault(k, dict(method=k[0], memory=k[1], exploration=k[2], batch_size=k[3], t=[]))
                acc["t"].extend([s["train_seconds"]] * s["seeds"])
            rows_t = [dict(v, train_seconds=float(np.mean(v["t"]))) for v in pooled.values()]
            files.append(_bar_by_batch(rows_t, "train_seconds", "training time per cell (s, wall clock)",
                                       f"{name}: training time per combination and batch size",
                                       out / f"{env}_training_time.png"))
    return files


def _ou_figure(rows: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    ou = sorted((r for r in rows if r["config"].get("protocol") == "ou-study"), key=lambda r: r["config"]["name"])
    if not ou:
        return []
    fig, axes = new_figure(len(ou), 1, size=(8, 1.9 * len(ou)), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], ou):
        ax.plot(r["result"]["trace"], lw=0.6)
        ax.set_ylim(-1.1, 1.1)
        ax.set_title(f"{r['config']['name']}: theta={r['result']['theta']}, sigma={r['result']['sigma']}", fontsize=9)
    axes[-1, 0].set_xlabel("time step")
    return [save_figure(fig, out / "ou_oua_traces.png")]


def _pendulum_figures(sets: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    files: list[Path] = []
    pend = [s for s in sets if s["env"] == "pendulum"]
    for reward in REWARDS:
        sub = [s for s in pend if s["reward"] == reward]
        if not sub:
            continue
        best: dict[tuple[str, str, str], dict[str, Any]] = {}
        for s in sub:  # one curve per (method, memory, exploration): its best batch size by the lookup rule
            k = (s["method"], s["memory"], s["exploration"])
            if k not in best or s["key"] > best[k]["key"]:
                best[k] = s
        fig, ax = new_figure(size=(9, 5))
        for (method, memory, exploration), s in sorted(best.items()):
            x, m, sd = np.array(s["eval_episodes"]), np.array(s["curve_mean"]), np.array(s["curve_std"])
            line, = ax.plot(x, m, label=f"{method}, {memory}, {exploration} (b{s['batch_size']})", lw=1.2)
            ax.fill_between(x, m - sd, m + sd, color=line.get_color(), alpha=0.15)
        ax.set_xlabel("training episode")
        ax.set_ylabel("greedy test return (mean ± std over test episodes)")
        ax.set_title(f"Pendulum, {reward} reward: learning curves")
        ax.legend(fontsize=7, ncol=2)
        files.append(save_figure(fig, out / f"pendulum_{reward}_curves.png"))
    return files


def _bar_by_batch(sub, field, xlabel, title, path, errors=False):
    """Horizontal bars: one row per (method, memory, exploration), one bar per batch size."""
    combos = sorted({(s["method"], s["memory"], s["exploration"]) for s in sub}, reverse=True)
    batches = sorted({s["batch_size"] for s in sub})
    by = {(s["method"], s["memory"], s["exploration"], s["batch_size"]): s for s in sub}
    fig, ax = new_figure(size=(8, 1.2 + 0.28 * len(combos) * max(1.0, len(batches) / 2)))
    height = 0.8 / len(batches)
    for j, b in enumerate(batches):
        ys, xs, lo, hi = [], [], [], []
        for i, c in enumerate(combos):
            s = by.get((*c, b))
            if s is None:
                continue
            ys.append(i + (j - (len(batches) - 1) / 2) * height)
            xs.append(s[field])
            if errors:
                lo.append(s[field] - s["largest_n_min"])
                hi.append(s["largest_n_max"] - s[field])
        ax.barh(ys, xs, height=height, label=f"batch {b}", xerr=[lo, hi] if errors and any(lo + hi) else None, capsize=2)
    ax.set_yticks(range(len(combos)))
    ax.set_yticklabels([f"{m}, {mem}, {e}" for m, mem, e in combos], fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return save_figure(fig, path)


__all__ = ["combination_label", "lookup_table", "lookup_markdown", "settings", "write_report"]

