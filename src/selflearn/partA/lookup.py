"""The lookup table (paper Table 1) with how sure each cell is, and the paper's fidelity claims, measured.

Computed from the results store (rows of kind ``partA``, e.g. the ``paper-faithful`` grid); nothing is typed
in but the paper's own table (``PAPER_TABLE``) and claims. This is the one rule of Part A: the shipped table,
``selflearn auto`` and every report (``partA.report``, ``partA.paper_report``) pick their winners with it.

**Per cell** (action space x state space x reward):

* candidates: every (method, memory) at its *lookup setting*, batch 64 and the paper's exploration
  (EG for DQN/DDQN, EGC for DDPG; ``presets.lookup_selection``): one setting per combination, so
  none wins by taking the best of more noisy draws;
* per-seed score, compared in order (higher is better): bit-flip: largest n solved, success rate,
  then fewer episodes to solve (the mean over successful attempts; so a tie at the curriculum's cap is
  broken by learning speed, never by wall-clock time); pendulum: final greedy return (mean of the last 3
  tests), then the mean over all tests;
* the winner has the best mean score over the seeds; ``seeds_picking_winner`` counts the seeds whose own
  best combination is the winner; the runner-up is the second best;
* ``difference``: winner - runner-up, paired over seeds, on the first criterion where their means differ,
  with a percentile bootstrap interval over seeds and the sign-flip p (``runs.stats``);
  ``within_noise`` unless ``stats.verdict`` (the rule of every report) separates them: the interval
  excludes 0 *and* the sign-flip p is below 0.05. With 3 seeds the smallest possible p is 0.25, so every
  3-seed difference is within noise, however the bootstrap interval looks;
* ``agreement`` with the paper: "agree" (same method and memory), else "within noise" (the paper's pick
  is within noise of our winner), else "method only" / "disagree"; "paper's pick not measured" while a
  partly run grid has no cells of the paper's combination, "not measured" when the cell has none at all.

**Claims** (``CLAIMS``): each a paired difference over seeds (the other factors, e.g. memories, rewards
and batch sizes, as budgets: a resample draws whole seeds) with its interval and ``stats.verdict``.

**Package data**: ``write_lookup_json`` writes ``selflearn/data/lookup_table.json``, which
``selflearn auto`` reads (``partA.auto.race``: its ``cells`` rankings). Schema ``SCHEMA`` =
"selflearn.lookup_table/1" (``format`` 1 for ``partA.auto.race``)::

    {"schema": "selflearn.lookup_table/1", "format": 1, "generated": "<UTC time>",
     "source": "<store file name>, <grid>, <seeds> seeds, <n> cells",
     "rule": "<the selection rule above, one paragraph>",
     "cells": {"<action>/<state>/<reward>": [           # e.g. "discrete/discrete/shaped"; best first
                {"method": "ddqn", "memory": "pprop", "base": "pprop", "explore": "eg", "batch_size": 64,
                 "label": "DDQN+PPROP+EG/b64", "score": "<the mean score, as text>", "seeds": 3,
                 "note": "<certainty: seeds picking it, difference to the next, within noise or not>"}, ...]},
     "table": [{"action_space": "continuous" | "discrete", "state_space": "continuous" | "discrete",
                "reward": "non-shaped" | "shaped",
                "winner": {"method": "DDQN", "memory": "PPROP", "exploration": "EG", "batch_size": 64,
                           "score": {"largest_n": .., "success_rate": .., "episodes_to_solve": ..} or
                                    {"final_return": .., "curve_mean": ..}} | null,
                "seeds": <int>, "seeds_picking_winner": <int>,
                "runner_up": {same keys as winner} | null,
                "difference": {"criterion": "largest_n" | ..., "estimate": .., "low": .., "high": ..,
                               "p_value": .., "level": 0.95, "seeds": <int>} | null,
                "within_noise": <bool>, "paper": {"method": .., "memory": ..},
                "agreement": "agree" | "within noise" | "method only" | "disagree" | "paper's pick not measured"
                             | "not measured",
                "paper_rank": <int> | null, "candidates": <int>}, ... the 8 cells],
     "claims": [{"claim": "<text>", "measure": "<what is compared>", "estimate": .., "low": .., "high": ..,
                 "p_value": .., "seeds": <int>, "budgets": <int>, "verdict": "supported" | "contradicted" |
                 "within noise" | "not measured", "text": "<interval text>"}, ...]}

Command: ``selflearn report --grid paper-faithful --seeds 3 --store STORE --out DIR [--package-data]``
(``partA.paper_report``).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.envs.registry import ENVS
from selflearn.partA.presets import REWARDS, lookup_selection
from selflearn.rl.memory import MEMORIES
from selflearn.rl.methods import method_actions

SCHEMA = "selflearn.lookup_table/1"
PACKAGE_DATA = Path(__file__).resolve().parent.parent / "data" / "lookup_table.json"
FINAL_TESTS = 3  # a pendulum cell's final greedy return: the mean of its last FINAL_TESTS tests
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
CRITERIA = {"bitflip": ("largest_n", "success_rate", "episodes_to_solve"), "pendulum": ("final_return", "curve_mean")}
LOWER_IS_BETTER = {"episodes_to_solve"}
RULE = ("Candidates: every (method, memory) at batch 64 with the paper's exploration (EG for DQN/DDQN, EGC for "
        "DDPG), one setting each. Per seed, scores compared in order: bit-flip largest n, success rate, fewer "
        "episodes to solve (mean over successful attempts); pendulum final greedy return (mean of the last 3 "
        "tests), mean over all tests. Winner: best mean score over seeds; the difference to the runner-up is "
        "paired over seeds on the first criterion where the means differ, with a 95% percentile bootstrap "
        "interval over seeds and the paired sign-flip p; within noise unless runs.stats.verdict separates them "
        "(the interval excludes 0 and the sign-flip p is below 0.05: never with 3 seeds, whose smallest p is 0.25).")
#: the table's cells and the agreement labels, as the every-setting report (``partA.report``) states them
CELLS_AND_AGREEMENT = """\
A table cell is (action space, state space, reward): DQN/DDQN = discrete actions (21 torques on the pendulum),
DDPG = continuous actions (n sections of [-1, 1] on bit-flip); bit-flip = discrete states, pendulum =
continuous states. Agreement with the paper: "agree" when method and memory match; "within noise" when they do
not but the paper's pick is within noise of ours (the same paired difference, on the criterion that separates
the two); otherwise "method only" when the method matches, "disagree" when it does not; "paper's pick not
measured" when the paper's combination has no cells in the store."""


# ------------------------------------------------------------------------------------------------------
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


def final_return(result: dict[str, Any], k: int = FINAL_TESTS) -> float:
    """A pendulum cell's final greedy return: the mean of its last ``k`` test means."""
    means = result["eval_mean"]
    return float(np.mean(means[-k:])) if means else float("nan")


# ------------------------------------------------------------------------------------------------------
# per-seed figures of one cell
def episodes_to_solve(result: dict[str, Any]) -> float:
    """Mean episodes to solve over a curriculum's successful attempts (NaN when none succeeded)."""
    eps = [e for n in result.get("per_n", []) for e in n["episodes_to_solve"] if e is not None]
    return float(np.mean(eps)) if eps else float("nan")


def figures(row: dict[str, Any]) -> dict[str, float]:
    c, r = row["config"], row["result"]
    steps = r.get("env_steps") or 0
    ms = 1000.0 * float(r["train_seconds"]) / steps if steps else float("nan")
    if c["protocol"] == "bitflip":
        return dict(largest_n=float(r["largest_n"]), success_rate=float(r["success_rate"]),
                    episodes_to_solve=episodes_to_solve(r), train_seconds=float(r["train_seconds"]), ms_per_step=ms)
    return dict(final_return=final_return(r), curve_mean=float(np.mean(r["eval_mean"])) if r["eval_mean"] else float("nan"),
                train_seconds=float(r["train_seconds"]), ms_per_step=ms)


def score_key(score: dict[str, float], env: str) -> tuple:
    """The score as a tuple to compare (higher is better; an unmeasured criterion, e.g. no attempt solved, is worst)."""
    out = []
    for k in CRITERIA[env]:
        v = score[k]
        out.append(-math.inf if not math.isfinite(v) else (-v if k in LOWER_IS_BETTER else v))
    return tuple(out)


def training_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r["config"].get("protocol") in ("bitflip", "pendulum") and r.get("result")]


# ------------------------------------------------------------------------------------------------------
# the table
def combo_stats(members: list[dict[str, Any]]) -> dict[str, Any]:
    """One setting's rows (one per seed) scored by the rule: per-seed figures, the mean score and its ``key``."""
    env = members[0]["config"]["protocol"]
    per_seed = {int(m["config"]["seed"]): figures(m) for m in members}
    mean = {k: float(np.nanmean([f[k] for f in per_seed.values()])) if any(math.isfinite(f[k]) for f in per_seed.values())
            else float("nan") for k in CRITERIA[env]}
    c = members[0]["config"]
    return dict(method=c["method"].upper(), memory=memory_label(c["memory"], c.get("base")),
                exploration=c["exploration"].upper(), batch_size=int(c["batch_size"]), env=env,
                per_seed=per_seed, score=mean, key=score_key(mean, env))


def _public(s: dict[str, Any] | None) -> dict[str, Any] | None:
    if s is None:
        return None
    return dict(method=s["method"], memory=s["memory"], exploration=s["exploration"], batch_size=s["batch_size"],
                score={k: (None if not math.isfinite(v) else v) for k, v in s["score"].items()})


def paired(a: dict[str, Any], b: dict[str, Any], criterion: str):
    """``a`` - ``b`` on ``criterion``, paired over their shared seeds (``stats.paired_bootstrap``; None without one)."""
    from selflearn.runs.stats import paired_bootstrap

    seeds = sorted(set(a["per_seed"]) & set(b["per_seed"]))
    x = np.array([a["per_seed"][s][criterion] for s in seeds], dtype=float)
    y = np.array([b["per_seed"][s][criterion] for s in seeds], dtype=float)
    return paired_bootstrap(x, y) if seeds else None


def deciding(a: dict[str, Any], b: dict[str, Any]) -> str:
    """The first criterion on which two combinations' mean scores differ (the first one when none does)."""
    for k, x, y in zip(CRITERIA[a["env"]], a["key"], b["key"]):
        if x != y:
            return k
    return CRITERIA[a["env"]][0]


def _interval_dict(iv, criterion: str) -> dict[str, Any] | None:
    if iv is None:
        return None
    f = lambda v: None if not math.isfinite(v) else float(v)  # noqa: E731
    return dict(criterion=criterion, estimate=f(iv.estimate), low=f(iv.low), high=f(iv.high), p_value=f(iv.p_value),
                level=iv.level, seeds=iv.n)


def within_noise(iv) -> bool:
    """Within noise unless ``stats.verdict`` separates the two (the one rule of every report: the paired
    interval excludes 0 and the sign-flip p is below 0.05; never with 3 seeds, whose smallest p is 0.25)."""
    from selflearn.runs.stats import WITHIN_NOISE, verdict

    return iv is None or verdict(iv).label == WITHIN_NOISE


def ranked(rows: Iterable[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """Per (action, state, reward) cell, every combination at its lookup setting (``combo_stats``), best first."""
    by: dict[tuple, dict[tuple, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in training_rows(rows):
        c = r["config"]
        if lookup_selection(c):
            by[(action_space(c["method"]), state_space(c["protocol"]), c["reward"])][(c["method"], c["memory"], c.get("base"))].append(r)
    return {cell: sorted((combo_stats(m) for m in combos.values()), key=lambda s: s["key"], reverse=True)
            for cell, combos in by.items()}


def _score_text(s: dict[str, Any]) -> str:
    m = s["score"]
    if s["env"] == "bitflip":
        eps = "n/a" if not math.isfinite(m["episodes_to_solve"]) else f"{m['episodes_to_solve']:.1f}"
        return f"bitflip n={m['largest_n']:.1f}, success {100 * m['success_rate']:.0f}%, {eps} episodes to solve"
    return f"pendulum return {m['final_return']:.1f} (curve mean {m['curve_mean']:.1f})"


def rankings(rows: Iterable[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """``partA.auto.race``'s rankings: per "action/state/reward" cell every combination at its lookup
    setting, best first, with its mean score and how sure the order is (``note``)."""
    out = {}
    for cell, combos in ranked(rows).items():
        order = []
        for i, s in enumerate(combos):
            memory = s["memory"].lower()
            name, base = (memory.rstrip(")").split("(", 1) if "(" in memory else (memory, memory))
            note = ""
            if i + 1 < len(combos):
                nxt = combos[i + 1]
                crit = deciding(s, nxt)
                iv = paired(s, nxt, crit)
                note = (f"vs next ({nxt['method']}, {nxt['memory']}): {crit} "
                        f"{'within noise' if within_noise(iv) else 'ahead'}"
                        + ("" if iv is None else f" ({iv.estimate:+.2f} [{iv.low:+.2f}, {iv.high:+.2f}])"))
            label = f"{s['method']}+{s['memory']}+{s['exploration']}/b{s['batch_size']}"
            order.append(dict(method=s["method"].lower(), memory=name, base=base, explore=s["exploration"].lower(),
                              batch_size=s["batch_size"], label=label, score=_score_text(s),
                              seeds=len(s["per_seed"]), note=note))
        out["/".join(cell)] = order
    return out


def lookup_table(rows: Iterable[dict[str, Any]], by_cell: dict[tuple, list[dict[str, Any]]] | None = None
                 ) -> list[dict[str, Any]]:
    """The 8 cells of the table, each with its winner, its certainty and the paper's pick (module
    docstring); ``by_cell``: ``ranked(rows)``, when the caller has it already."""
    by_cell = ranked(rows) if by_cell is None else by_cell
    out = []
    for action, state in CELLS:
        for reward in REWARDS:
            cell = (action, state, reward)
            paper = PAPER_TABLE[cell]
            combos = by_cell.get(cell, [])
            entry: dict[str, Any] = dict(action_space=action, state_space=state, reward=reward,
                                         paper=dict(method=paper[0], memory=paper[1]), candidates=len(combos),
                                         winner=None, runner_up=None, seeds=0, seeds_picking_winner=0,
                                         difference=None, within_noise=None, agreement="not measured", paper_rank=None)
            if combos:
                win = combos[0]
                seeds = sorted(win["per_seed"])
                picks = 0
                for s in seeds:
                    here = [c for c in combos if s in c["per_seed"]]
                    best = max(here, key=lambda c: score_key(c["per_seed"][s], c["env"]))
                    picks += best is win
                entry.update(winner=_public(win), seeds=len(seeds), seeds_picking_winner=picks)
                if len(combos) > 1:
                    run = combos[1]
                    crit = deciding(win, run)
                    iv = paired(win, run, crit)
                    entry.update(runner_up=_public(run), difference=_interval_dict(iv, crit), within_noise=within_noise(iv))
                ours = (win["method"], win["memory"])
                rank = next((i + 1 for i, c in enumerate(combos) if (c["method"], c["memory"]) == paper), None)
                entry["paper_rank"] = rank
                if ours == paper:
                    entry["agreement"] = "agree"
                elif rank is None:  # a partly run grid: the paper's combination has no cells yet
                    entry["agreement"] = "paper's pick not measured"
                else:
                    theirs = combos[rank - 1] if rank else None
                    tied = theirs is not None and within_noise(paired(win, theirs, deciding(win, theirs)))
                    entry["agreement"] = "within noise" if tied else ("method only" if ours[0] == paper[0] else "disagree")
            out.append(entry)
    return out


# ------------------------------------------------------------------------------------------------------
# the paper's claims
Select = Callable[[dict[str, Any]], bool]


def _matrix(rows: Sequence[dict[str, Any]], select: Select, budget: Callable[[dict[str, Any]], tuple],
            measure: Callable[[list[dict[str, Any]]], float]) -> dict[tuple, dict[int, float]]:
    """{budget: {seed: measure(rows of that budget and seed)}} over the selected rows."""
    acc: dict[tuple, dict[int, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        c = r["config"]
        if select(c):
            acc[budget(c)][int(c["seed"])].append(r)
    return {b: {s: measure(rs) for s, rs in by_seed.items()} for b, by_seed in acc.items()}


def _pair(a: dict[tuple, dict[int, float]], b: dict[tuple, dict[int, float]]):
    budgets = sorted(set(a) & set(b), key=str)
    seeds = sorted({s for k in budgets for s in a[k]} & {s for k in budgets for s in b[k]})
    A = np.array([[a[k].get(s, np.nan) for k in budgets] for s in seeds], dtype=float)
    B = np.array([[b[k].get(s, np.nan) for k in budgets] for s in seeds], dtype=float)
    return A, B, len(budgets)


def _mean_of(field: str) -> Callable[[list[dict[str, Any]]], float]:
    def f(rs):
        vals = [figures(r)[field] for r in rs]
        vals = [v for v in vals if math.isfinite(v)]
        return float(np.mean(vals)) if vals else float("nan")
    return f


#: why a time claim is not judged on cells trained in lockstep: a group's wall time is shared among the
#: agents active at each moment, so a cell's time depends on its group's size, not only on its method
LOCKSTEP_TIME_NOTE = ("not measured here: these cells were trained in lockstep groups, whose wall time is shared "
                      "among the group's agents, so per-cell time depends on group size; per-step costs of single "
                      "agents are in benchmarks/throughput.py and benchmarks/memory.py")


def timing_rows(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The training-time study's cells (``presets.timing_configs``: single agents, fixed budget)."""
    return [r for r in rows if r["config"].get("protocol") == "timing" and r.get("result")]


def _timing_mean(rs: list[dict[str, Any]]) -> float:
    return float(np.mean([float(r["result"]["ms_per_step"]) for r in rs]))


def _claim(text: str, measure_text: str, rows, sel_a: Select, sel_b: Select, budget, field: str,
           higher_is_better: bool = True, kind: str = "difference", scale: float = 1.0, unit: str = "") -> dict[str, Any]:
    from selflearn.runs.stats import SUPPORTED, WITHIN_NOISE, CONTRADICTED, paired_bootstrap, verdict

    measure = _timing_mean if kind == "timing" else _mean_of(field)
    A, B, nb = _pair(_matrix(rows, sel_a, budget, measure), _matrix(rows, sel_b, budget, measure))
    base = dict(claim=text, measure=measure_text, budgets=nb, seeds=int(A.shape[0]) if A.size else 0)
    if kind == "time" and any(r["config"].get("engine") == "lockstep" for r in rows if sel_a(r["config"]) or sel_b(r["config"])):
        return {**base, "estimate": None, "low": None, "high": None, "p_value": None, "verdict": "not measured",
                "text": LOCKSTEP_TIME_NOTE}
    if not A.size:
        return {**base, "estimate": None, "low": None, "high": None, "p_value": None, "verdict": "not measured",
                "text": "not measured (no paired cells in the store)"}
    iv = paired_bootstrap(A, B)
    v = verdict(iv, higher_is_better, scale=scale, unit=unit, digits=2)
    label = v.label
    if kind == "no improvement":  # "A does not improve on B": fine unless A is measurably better
        label = CONTRADICTED if label == SUPPORTED else (SUPPORTED if label == CONTRADICTED else WITHIN_NOISE)
        label = {SUPPORTED: "supported", CONTRADICTED: "contradicted", WITHIN_NOISE: "within noise (consistent)"}[label]
    f = lambda x: None if not math.isfinite(x) else float(x)  # noqa: E731
    return {**base, "estimate": f(iv.estimate), "low": f(iv.low), "high": f(iv.high), "p_value": f(iv.p_value),
            "verdict": label, "text": v.text}


def claims(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = list(rows)
    timed = timing_rows(rows)
    rows = training_rows(rows)
    bit = lambda c: c["protocol"] == "bitflip"  # noqa: E731
    pend = lambda c: c["protocol"] == "pendulum"  # noqa: E731
    mem = lambda c: memory_label(c["memory"], c.get("base"))  # noqa: E731
    out = [
        _claim("DDQN solves bit-flip more consistently than DQN", "success rate, DDQN - DQN (budgets: memory x reward x batch)",
               rows, lambda c: bit(c) and c["method"] == "ddqn", lambda c: bit(c) and c["method"] == "dqn",
               lambda c: (mem(c), c["reward"], c["batch_size"]), "success_rate", scale=100.0, unit="points"),
        _claim("Shaping helps DQN and DDQN on bit-flip", "largest n, shaped - non-shaped (budgets: method x memory x batch)",
               rows, lambda c: bit(c) and c["method"] in ("dqn", "ddqn") and c["reward"] == "shaped",
               lambda c: bit(c) and c["method"] in ("dqn", "ddqn") and c["reward"] == "non-shaped",
               lambda c: (c["method"], mem(c), c["batch_size"]), "largest_n", unit="bits"),
        _claim("HER/HERGD are worse than EXPR/PPROP with shaped rewards (bit-flip)",
               "largest n, mean of EXPR and PPROP - mean of HER and HERGD, shaped (budgets: method x batch)",
               rows, lambda c: bit(c) and c["reward"] == "shaped" and c["memory"] in ("expr", "pprop"),
               lambda c: bit(c) and c["reward"] == "shaped" and c["memory"] in ("her", "hergd"),
               lambda c: (c["method"], c["batch_size"]), "largest_n", unit="bits"),
        *(_time_claims(timed) if timed else _time_claims(rows, "time")),
        _claim("DDPG is best on the pendulum (shaped reward)", "final greedy return, DDPG (EGC) - DDQN (budgets: memory)",
               rows, lambda c: pend(c) and c["reward"] == "shaped" and c["method"] == "ddpg" and c["exploration"] == "egc",
               lambda c: pend(c) and c["reward"] == "shaped" and c["method"] == "ddqn", lambda c: (mem(c),), "final_return"),
        _claim("DDPG beats DQN on the pendulum (shaped reward)", "final greedy return, DDPG (EGC) - DQN (budgets: memory)",
               rows, lambda c: pend(c) and c["reward"] == "shaped" and c["method"] == "ddpg" and c["exploration"] == "egc",
               lambda c: pend(c) and c["reward"] == "shaped" and c["method"] == "dqn", lambda c: (mem(c),), "final_return"),
        _claim("EGC beats OU on the pendulum (DDPG)", "final greedy return, EGC - OU (budgets: memory x reward)", rows,
               lambda c: pend(c) and c["method"] == "ddpg" and c["exploration"] == "egc",
               lambda c: pend(c) and c["method"] == "ddpg" and c["exploration"] == "ou",
               lambda c: (mem(c), c["reward"]), "final_return"),
        _claim("OUA does not improve on OU (DDPG, pendulum)", "final greedy return, OUA - OU (budgets: memory x reward)",
               rows, lambda c: pend(c) and c["method"] == "ddpg" and c["exploration"] == "oua",
               lambda c: pend(c) and c["method"] == "ddpg" and c["exploration"] == "ou",
               lambda c: (mem(c), c["reward"]), "final_return", kind="no improvement"),
    ]
    return out


def _time_claims(rows: Sequence[dict[str, Any]], kind: str = "timing") -> list[dict[str, Any]]:
    """The paper's two time claims: on the training-time study's single-agent cells (``kind`` "timing"),
    else on training cells (``kind`` "time": refused with ``LOCKSTEP_TIME_NOTE`` for lockstep cells)."""
    env = (lambda c: c["env"]) if kind == "timing" else (lambda c: c["protocol"])  # noqa: E731
    rest = (lambda c: ()) if kind == "timing" else (lambda c: (c["exploration"], c["reward"], c["batch_size"]))  # noqa: E731
    study = "single agents trained alone, 4000 env steps" if kind == "timing" else "training cells"
    mem = lambda c: memory_label(c["memory"], c.get("base"))  # noqa: E731
    return [
        _claim("PPROP costs more training time than EXPR", f"ms per env step, PPROP - EXPR ({study}; budgets: env x method)",
               rows, lambda c: c["memory"] == "pprop", lambda c: c["memory"] == "expr",
               lambda c: (env(c), c["method"], *rest(c)), "ms_per_step", higher_is_better=True, unit="ms", kind=kind),
        _claim("DDPG costs more training time than DDQN", f"ms per env step, DDPG - DDQN ({study}; budgets: env x memory; "
               "DDPG with the paper's EGC)", rows,
               lambda c: c["method"] == "ddpg" and c["exploration"] == "egc", lambda c: c["method"] == "ddqn",
               lambda c: (env(c), mem(c), *rest(c)), "ms_per_step", unit="ms", kind=kind),
    ]


# ------------------------------------------------------------------------------------------------------
# output
def document(rows: Sequence[dict[str, Any]], store_name: str, preset: str | None, seeds: int | None) -> dict[str, Any]:
    rows = list(rows)
    source = f"{store_name}, {preset or 'every cell'}" + (f", {seeds} seeds" if seeds else "") + f", {len(rows)} cells"
    return dict(schema=SCHEMA, format=1, generated=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                source=source, rule=RULE, cells=rankings(rows), table=lookup_table(rows), claims=claims(rows))


def write_lookup_json(doc: dict[str, Any], path: str | Path) -> Path:
    from selflearn.core.fileio import atomic_write_text

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    return path


def _num(v: Any, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:+.{digits}f}"


def markdown(doc: dict[str, Any]) -> str:
    names = {"continuous": "cont.", "discrete": "disc."}
    lines = ["| action | state | reward | ours (exploration, batch) | seeds picking it | runner-up | winner - runner-up "
             "[95% CI], sign-flip p | within noise | paper | vs paper (paper's pick rank) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for e in doc["table"]:
        w, r, d = e["winner"], e["runner_up"], e["difference"]
        ours = "not measured" if w is None else f"**{w['method']}, {w['memory']}** ({w['exploration']}, {w['batch_size']})"
        run = "" if r is None else f"{r['method']}, {r['memory']}"
        diff = "" if d is None else (f"{d['criterion']}: {_num(d['estimate'])} [{_num(d['low'])}, {_num(d['high'])}], "
                                     f"p = {d['p_value'] if d['p_value'] is None else round(d['p_value'], 2)}")
        rank = "" if e["paper_rank"] is None else f" ({e['paper_rank']}/{e['candidates']})"
        lines.append(f"| {names[e['action_space']]} | {names[e['state_space']]} | {e['reward']} | {ours} | "
                     f"{e['seeds_picking_winner']}/{e['seeds']} | {run} | {diff} | "
                     f"{'' if e['within_noise'] is None else ('yes' if e['within_noise'] else 'no')} | "
                     f"{e['paper']['method']}, {e['paper']['memory']} | {e['agreement']}{rank} |")
    counts = defaultdict(int)
    for e in doc["table"]:
        counts[e["agreement"]] += 1
    lines += ["", "Agreement with the paper: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + ".", "",
              "| the paper's claim | measured as | verdict | estimate [95% CI; paired bootstrap over seeds, sign-flip p] | seeds x budgets |",
              "|---|---|---|---|---|"]
    for c in doc["claims"]:
        lines.append(f"| {c['claim']} | {c['measure']} | {c['verdict']} | {c['text']} | {c['seeds']} x {c['budgets']} |")
    return "\n".join(lines) + "\n"
