"""Part A report: the lookup table (paper Table 1) computed from the results store, CSVs and PNG figures.

Everything here is computed from the rows of the store (kind ``partA``, see ``partA.py`` for the cell
configs and results); the only typed-in numbers are the paper's own Table 1, shown beside ours.

The rule that picks the best combination (documented in the report itself, ``RULE``):

1. A *setting* is (env, reward, method, memory, exploration, batch size). Its figures are averaged over
   its seeds.
2. A *combination* is (method, memory), the paper's table entry (e.g. ``DDQN, HERGD(PPROP)``). Its score
   is the score of its best setting: the exploration function and the batch size are tuned per
   problem, as the paper recommends (section 5.3.4).
3. Scores, higher is better, compared in order:
   * bit-flip (discrete states): largest n solved, then success rate (successful attempts /
     attempts), then shorter training time;
   * pendulum (continuous states): final greedy return (the mean of the last ``FINAL_TESTS`` greedy
     test means), then the mean over all tests (area under the learning curve), then shorter training
     time.
4. Each lookup-table cell is (action space, state space, reward): DQN and DDQN act on discrete actions
   (21 torques on the pendulum), DDPG on continuous ones (n sections of [-1, 1] on bit-flip);
   bit-flip has a discrete state space, the pendulum a continuous one. The cell's best combination
   is the highest-scoring combination among the rows of that cell.
5. How sure (``runs.stats``, the function behind every verdict in every report): the winner's
   lead over the runner-up, and over the paper's pick, is a paired difference over the seeds both
   best settings share, on the criterion that separated them, with a bootstrap interval and the
   sign-flip p. It is "within noise" unless ``stats.verdict`` calls it supported (never with one
   seed: one seed has no spread); a cell whose winner differs from the paper's pick only within noise
   is marked "within noise", not "disagree".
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

from selflearn.envs.registry import ENVS
from selflearn.core.errors import UserError
from selflearn.runs import stats
from selflearn.runs.store import ResultsStore
from selflearn.core.fileio import atomic_path, atomic_write_text
from selflearn.core.figures import new_figure, save_figure
from selflearn.rl.memory import MEMORIES
from selflearn.rl.methods import method_actions

KIND = "partA"
FINAL_TESTS = 3
REWARDS = ("non-shaped", "shaped")
CELLS = [(a, s) for a in ("continuous", "discrete") for s in ("continuous", "discrete")]  # paper's row order

# Paper Table 1 (Evaluation of RL Methods for a Self-learning System, ICAART 2020): for comparison only.
PAPER_TABLE: dict[tuple[str, str, str], tuple[str, str]] = {
    ("continuous", "continuous", "non-shaped"): ("DDPG", "EXPR"),
    ("continuous", "continuous", "shaped"): ("DDPG", "EXPR"),
    ("discrete", "continuous", "non-shaped"): ("DDQN", "EXPR"),
    ("discrete", "continuous", "shaped"): ("DDQN", "EXPR"),
    ("continuous", "discrete", "non-shaped"): ("DDPG", "HERGD(PPROP)"),
    ("continuous", "discrete", "shaped"): ("DDPG", "EXPR"),
    ("discrete", "discrete", "non-shaped"): ("DDQN", "HERGD(PPROP)"),
    ("discrete", "discrete", "shaped"): ("DDQN", "PPROP"),
}

RULE = """\
1. A *setting* is (env, reward, method, memory, exploration, batch size); its figures are the means over its seeds.
2. A *combination* is (method, memory), the paper's table entry; its score is the score of its best setting
   (exploration function and batch size tuned per problem, as the paper recommends in section 5.3.4).
3. Scores, compared in order, higher is better:
   bit-flip (discrete states): largest n solved, then success rate (successful attempts / attempts), then
   shorter training time; pendulum (continuous states): final greedy return (mean of the last {k} greedy test
   means), then the mean over all tests (area under the learning curve), then shorter training time.
   The report says which criterion separated the winner from the runner-up ("decided by").
4. A table cell is (action space, state space, reward): DQN/DDQN = discrete actions (21 torques on the pendulum),
   DDPG = continuous actions (n sections of [-1, 1] on bit-flip); bit-flip = discrete states, pendulum =
   continuous states. The cell's entry is its highest-scoring combination.
5. Agreement with the paper: "agree" when method and memory match; "within noise" when they do not but the
   paper's pick is within noise of ours (the paired difference over shared seeds on the deciding criterion,
   runs.stats: its 95% bootstrap interval contains 0 or its sign-flip p is not below 0.05; always so with
   one seed); otherwise "method only" / "memory only" when one matches, "disagree" when neither does.
6. Certainty: the winner's lead over the runner-up is the same paired difference, printed with its interval.""".format(k=FINAL_TESTS)


# ----------------------------------------------------------------------------------------------------------
# names
def memory_label(memory: str, base: str | None = None) -> str:
    """``expr`` -> ``EXPR``; a relabelling transform shows its base as the paper does: ``HERGD(PPROP)``."""
    if base is None and memory in MEMORIES and MEMORIES.get(memory).info.get("role") == "transform":
        base = "expr"
    return f"{memory.upper()}({base.upper()})" if base else memory.upper()


def action_space(method: str) -> str:
    """A table cell's action space: the method's action kind (its registry entry)."""
    return method_actions(method)


def state_space(env: str) -> str:
    """A table cell's state space: the env alias's ``states`` info (bit-flip discrete, pendulum continuous)."""
    return str(ENVS.get(env).info.get("states", "continuous"))


def combination_label(method: str, memory: str, base: str | None = None) -> str:
    return f"{method.upper()}, {memory_label(memory, base)}"


def agreement(ours: tuple[str, str] | None, paper: tuple[str, str]) -> str:
    if ours is None:
        return "not measured"
    same_method, same_memory = ours[0] == paper[0], ours[1] == paper[1]
    if same_method and same_memory:
        return "agree"
    if same_method:
        return "method only"
    if same_memory:
        return "memory only"
    return "disagree"


# ----------------------------------------------------------------------------------------------------------
# aggregation
def final_return(result: dict[str, Any], k: int = FINAL_TESTS) -> float:
    means = result["eval_mean"]
    return float(np.mean(means[-k:])) if means else float("nan")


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
    """Average training cells (bit-flip curriculum, pendulum protocol) over seeds, one dict per setting."""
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
                                 train_seconds=float(np.mean([r["train_seconds"] for r in results])))
        if all(r.get("env_steps") for r in results):  # older bit-flip rows may lack the step count
            s["ms_per_step"] = 1000.0 * float(np.mean([r["train_seconds"] / r["env_steps"] for r in results]))
        if env == "bitflip":
            s["largest_n"] = float(np.mean([r["largest_n"] for r in results]))
            s["largest_n_min"] = int(min(r["largest_n"] for r in results))
            s["largest_n_max"] = int(max(r["largest_n"] for r in results))
            s["success_rate"] = float(np.mean([r["success_rate"] for r in results]))
            s["capped"] = any(r.get("capped") for r in results)  # reached the curriculum's max_n: n is a lower bound
            s["score"] = (s["largest_n"], s["success_rate"], -s["train_seconds"])
            s["per_seed"] = {int(m["config"].get("seed", 0)): (float(m["result"]["largest_n"]),
                                                                float(m["result"]["success_rate"]),
                                                                -float(m["result"]["train_seconds"])) for m in members}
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
            s["score"] = (s["final_return"], s["curve_area"], -s["train_seconds"])
            s["per_seed"] = {int(m["config"].get("seed", 0)): (
                final_return(m["result"]),
                float(np.mean(m["result"]["eval_mean"])) if m["result"]["eval_mean"] else float("nan"),
                -float(m["result"]["train_seconds"])) for m in members}
        out.append(s)
    return out


def combinations(setting_list: Sequence[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    """Per lookup-table cell, every combination's best setting, best first."""
    best: dict[tuple, dict[tuple[str, str], dict[str, Any]]] = defaultdict(dict)
    for s in setting_list:
        cell = (s["action_space"], s["state_space"], s["reward"])
        combo = (s["method"], s["memory"])
        if combo not in best[cell] or s["score"] > best[cell][combo]["score"]:
            best[cell][combo] = s
    return {cell: sorted(by_combo.values(), key=lambda s: s["score"], reverse=True) for cell, by_combo in best.items()}


CRITERIA = {"bitflip": ("largest n", "success rate", "training time"),
            "pendulum": ("final return", "curve mean", "training time")}


def decided_by(candidates: Sequence[dict[str, Any]]) -> str:
    """Which score criterion put the winner ahead of the runner-up ("only one" / "tie" when none did)."""
    if len(candidates) < 2:
        return "only one" if candidates else ""
    first, second = candidates[0], candidates[1]
    for name, a, b in zip(CRITERIA[first["env"]], first["score"], second["score"]):
        if a != b:
            return name
    return "tie"


def lead(first: dict[str, Any], second: dict[str, Any]) -> tuple[str, stats.Interval, stats.Verdict] | None:
    """How far ``first``'s setting is ahead of ``second``'s: the paired difference over the seeds both
    have, on the first score criterion where their means differ (the one that ranked them), with its
    bootstrap interval and ``stats.verdict`` ("supported" = a real lead, else "within noise").
    None when the two share no seed."""
    shared = sorted(set(first["per_seed"]) & set(second["per_seed"]))
    if not shared:
        return None
    index = next((i for i, (a, b) in enumerate(zip(first["score"], second["score"])) if a != b), 0)
    a = np.array([first["per_seed"][s][index] for s in shared], dtype=float)
    b = np.array([second["per_seed"][s][index] for s in shared], dtype=float)
    interval = stats.paired_bootstrap(a, b)
    return CRITERIA[first["env"]][index], interval, stats.verdict(interval, digits=2)


def _within_noise(result: tuple[str, stats.Interval, stats.Verdict] | None) -> bool:
    return result is None or result[2].label != stats.SUPPORTED


def lookup_table(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, str], dict[str, Any]]:
    """The paper's Table 1 computed from rows: for each (action, state, reward) our best combination,
    the paper's, their agreement (RULE 5: "within noise" when the paper's pick cannot be told from
    ours), the paper's combination's rank among ours (None if not measured) and the winner's lead over
    the runner-up (``lead``: criterion, interval, verdict; None with one candidate)."""
    ranked = combinations(settings(rows))
    table = {}
    for action, state in CELLS:
        for reward in REWARDS:
            cell = (action, state, reward)
            candidates = ranked.get(cell, [])
            ours = (candidates[0]["method"], candidates[0]["memory"]) if candidates else None
            paper = PAPER_TABLE[cell]
            rank = next((i + 1 for i, s in enumerate(candidates) if (s["method"], s["memory"]) == paper), None)
            label = agreement(ours, paper)
            if label != "agree" and rank is not None and _within_noise(lead(candidates[0], candidates[rank - 1])):
                label = "within noise"
            runner_up = lead(candidates[0], candidates[1]) if len(candidates) > 1 else None
            table[cell] = dict(ours=ours, best=candidates[0] if candidates else None, paper=paper,
                               agreement=label, paper_rank=rank, candidates=len(candidates),
                               decided_by=decided_by(candidates), lead=runner_up,
                               within_noise=len(candidates) > 1 and _within_noise(runner_up))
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
        criterion, _, v = e["lead"]
        return f"{v.label}: {criterion} {v.text}"

    scores = _table(["action", "state", "reward", "ours", "its setting", "its score", "seeds", "decided by",
                     "lead over the runner-up (paired over seeds)"],
                    ([a, s, r, ours((a, s, r)),
                      "" if table[(a, s, r)]["best"] is None else
                      f"{table[(a, s, r)]['best']['exploration']}, batch {table[(a, s, r)]['best']['batch_size']}",
                      "" if table[(a, s, r)]["best"] is None else _score_text(table[(a, s, r)]["best"]),
                      "" if table[(a, s, r)]["best"] is None else table[(a, s, r)]["best"]["seeds"],
                      table[(a, s, r)]["decided_by"], certainty((a, s, r))]
                     for a, s in CELLS for r in REWARDS))
    agree = sum(e["agreement"] == "agree" for e in table.values())
    noise = sum(e["agreement"] == "within noise" for e in table.values())
    measured = sum(e["ours"] is not None for e in table.values())
    return (f"### Ours (measured)\n\n{ours_table}\n\n### The paper's Table 1\n\n{paper_table}\n\n"
            f"### Side by side\n\n{both}\n\n{agree} of {measured} measured cells agree with the paper "
            f"(method and memory both); in {noise} more the paper's pick is within noise of ours.\n\n### The winning settings\n\n{scores}\n")


def write_report(store_path: str | Path, out_dir: str | Path, command: str | None = None,
                 figures: bool = True, keys: set[str] | None = None, title: str | None = None,
                 note: str | None = None) -> Path:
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
    parts.append(f"Generated {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} from "
                 f"`{Path(store_path).name}`: {len(rows)} finished cells, {len(failed)} failed.")
    if command:
        parts += ["", f"Made by: `{command}`"]
    if note:
        parts += ["", note]
    budgets = sorted({budget(r["config"]) for r in rows} - {""})
    if budgets:
        parts += ["", f"Protocol budgets in these cells: {'; '.join(budgets)} (bit-flip: attempts x episodes x flips; "
                  "pendulum: episodes x steps, greedy tests)."]
    parts += ["", "## The lookup table (paper Table 1 layout)", "", "How the best combination is chosen:", "", RULE, "",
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
            for s in sorted((s for s in sets if s["env"] == "bitflip"), key=lambda s: (s["reward"], [-x for x in s["score"]]))]
    if not body:
        return "No bit-flip cells in the store."
    return _table(["reward", "method", "memory", "exploration", "batch", "budget", "seeds", "largest n (mean [min, max])",
                   "success rate", "train s"], body)


def _pendulum_table(sets: Sequence[dict[str, Any]]) -> str:
    body = [(s["reward"], s["method"], s["memory"], s["exploration"], s["batch_size"], s["budget"], s["seeds"],
             f"{s['final_return']:.1f} ± {s['final_return_std']:.1f}", f"{max(s['curve_mean']):.1f}",
             f"{s['train_seconds']:.1f}")
            for s in sorted((s for s in sets if s["env"] == "pendulum"), key=lambda s: (s["reward"], [-x for x in s["score"]]))]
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
                criterion, iv, v = e["lead"]
                lead_cols = [criterion, iv.estimate, iv.low, iv.high, iv.p_value, iv.n, v.label]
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
        for s in sub:  # one curve per (method, memory, exploration): its best batch size
            k = (s["method"], s["memory"], s["exploration"])
            if k not in best or s["score"] > best[k]["score"]:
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


__all__ = ["PAPER_TABLE", "RULE", "agreement", "combination_label", "combinations", "lookup_table", "memory_label",
           "settings", "write_report", "final_return"]

