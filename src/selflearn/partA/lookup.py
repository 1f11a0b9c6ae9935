"""The lookup table (paper Table 1) with how sure each cell is, and the paper's claims, measured.

Computed from the results store (rows of kind ``partA``, e.g. the ``paper-faithful`` or ``paper-power``
grid); nothing is typed in but the paper's own table (``PAPER_TABLE``) and claims. This is the one rule of
Part A: the shipped table, ``selflearn auto`` and every report (``partA.report``, ``partA.paper_report``)
pick their winners with it.

**Select, then confirm.** Seeds ``0 .. SELECTION_SEEDS - 1`` (0-2: the ``paper-faithful`` grid's seeds, where
every measured batch size and exploration of every candidate is in the store) *choose*; every other seed
(3-12 in the ``paper-power`` grid) *confirms*. Nothing is chosen on a confirmation seed.

**Per cell** (action space x state space x reward):

* candidates: every (method, memory) of the cell, each at its *best setting* (exploration, batch size: the
  measured ones, as the paper's section 5.3.4 tunes them to the problem) by its mean score on the
  selection seeds (ties: the paper's setting, batch 64 and its exploration, then the smaller batch);
* per-seed score, compared in order (higher is better): bit-flip: largest n solved, success rate,
  then fewer episodes to solve (the mean over successful attempts; so a tie at the curriculum's end is
  broken by learning speed, never by wall-clock time); pendulum: final greedy return (mean of the last 3
  tests), then the mean over all tests;
* the winner has the best mean score over the selection seeds; ``seeds_picking_winner`` counts the
  selection seeds whose own best candidate is the winner; the runner-up is the second best;
* the winner's lead over the runner-up and over the paper's pick: paired over the *confirmation* seeds
  (each candidate at its chosen setting), on the first criterion of the order on which the two are not tied
  on every seed; the mean with a 95% expanded BCa bootstrap interval (``stats.bca_interval``), the exact
  sign-flip p (``stats.exact_permutation_p``), Holm's correction across the cell's comparisons
  (``stats.holm``) and Hedges' g_z beside it. A lead is *measured* when its interval lies above 0 and its
  Holm p is below ``ALPHA`` (0.05). Where the store has no confirmation seeds the same numbers are given on
  the selection seeds, marked "selection" (in sample: biased upward, never a verdict);
* the verdict against the paper: "agree" (the winner is the paper's method and memory), "disagree" (it is
  not, and its lead over the paper's pick is measured on the confirmation seeds), else "within noise";
  "paper's pick not measured" while a partly run grid has no cells of the paper's combination, "not
  measured" when the cell has none at all. With ``n`` confirmation seeds the smallest p is 2 / 2^n
  (``stats.min_attainable_p``): 7 seeds are the fewest that can pass Holm over two comparisons.

**Claims** (``claims``): each a paired difference over seeds (the other factors, e.g. memories, rewards
and batch sizes, as budgets, averaged per seed), on the budgets measured on both sides on the most seeds;
the mean with its expanded BCa interval, the exact sign-flip p and g_z (``claim_test``).

**Package data**: ``write_lookup_json`` writes ``selflearn/data/lookup_table.json``, which
``selflearn auto`` reads (``partA.auto.race``: its ``cells`` rankings, the report's winner first). Schema
``SCHEMA`` = "selflearn.lookup_table/1" (``format`` 1 for ``partA.auto.race``)::

    {"schema": "selflearn.lookup_table/1", "format": 1, "generated": "<the store's last finished cell, UTC>",
     "source": "<store file name>, <grid>, <seeds> seeds, <n> cells", "rule": "<the rule above>",
     "headline": "<the sentence the README quotes>",
     "cells": {"<action>/<state>/<reward>": [           # e.g. "discrete/discrete/shaped"; best first
                {"method": "ddqn", "memory": "pprop", "base": "pprop", "explore": "eg", "batch_size": 64,
                 "label": "DDQN+PPROP+EG/b64", "score": "<the mean score on the selection seeds, as text>",
                 "seeds": <selection + confirmation seeds at that setting>, "note": "<certainty>"}, ...]},
     "table": [{"action_space": .., "state_space": .., "reward": "non-shaped" | "shaped",
                "winner": {"method": "DDQN", "memory": "PPROP", "exploration": "EG", "batch_size": 64,
                           "score": {...}, "setting_choices": <settings it was chosen among>} | null,
                "runner_up": {...} | null, "paper_pick": {...} | null, "seeds": <selection seeds>,
                "seeds_picking_winner": <int>, "confirmation_seeds": <int>,
                "difference": <the lead over the runner-up: criterion, sample ("confirmation" | "selection"),
                               seeds, estimate, low, high, level, interval, p_value, holm_p, min_attainable_p,
                               hedges_gz, cohens_dz, diffs> | null,
                "paper_difference": <the lead over the paper's pick, the same keys> | null,
                "within_noise": <bool: the lead over the runner-up is not measured>, "lead_confirmed": <bool>,
                "paper": {"method": .., "memory": ..}, "paper_rank": <int> | null, "candidates": <int>,
                "agreement" = "verdict": "agree" | "disagree" | "within noise" | "paper's pick not measured"
                                         | "not measured",
                "min_attainable_p": .., "confirmation_best": {...} | null, "note": ".."}, ... the 8 cells],
     "claims": [{"claim": .., "measure": .., "estimate": .., "low": .., "high": .., "p_value": ..,
                 "hedges_gz": .., "min_attainable_p": .., "seeds": <int>, "budgets": <int>,
                 "verdict": "supported" | "contradicted" | "within noise" | "not measured", "text": ..}, ...],
     "capped": {"runs": .., "capped": .., "max_n": [..], "by": {"<setting>": <runs>}}}

Command: ``selflearn report --grid paper-faithful --seeds 3 --store STORE --out DIR [--package-data]``
(``partA.paper_report``; ``--grid paper-power`` for the grid with the confirmation seeds).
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
from selflearn.partA.presets import REWARDS, SELECTION_SEEDS, is_selection_seed, lookup_selection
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
LEVEL = 0.95  # every interval's confidence level
ALPHA = 0.05  # a verdict needs a (Holm-adjusted) exact sign-flip p below this
DRASTIC = 0.5  # "PPROP increases the training times drastically": read as at least +50 % per env step
AGREE, DISAGREE, WITHIN_NOISE = "agree", "disagree", "within noise"
SUPPORTED, CONTRADICTED = "supported", "contradicted"
RULE = (f"Select, then confirm: seeds 0-{SELECTION_SEEDS - 1} choose, every other seed confirms. Candidates: every "
        "(method, memory) of the cell, each at the setting (exploration, batch size) with its best mean score on the "
        "selection seeds, among those measured (ties: the paper's batch 64 and exploration, then the smaller batch). "
        "Per seed, scores compared in order: bit-flip largest n, success rate, fewer episodes to solve (mean over "
        "successful attempts); pendulum final greedy return (mean of the last 3 tests), mean over all tests. Winner and "
        "runner-up: best and second-best mean score on the selection seeds. Their leads over the runner-up and over the "
        "paper's pick are paired over the confirmation seeds, on the first criterion on which the two are not tied on "
        "every seed: the mean with a 95% expanded BCa bootstrap interval, the exact sign-flip p, Holm across the cell's "
        "comparisons and Hedges' g_z. A lead is measured when its interval lies above 0 and its Holm p is below 0.05. "
        "Verdict: agree (the winner is the paper's method and memory), disagree (it is not and its lead over the "
        "paper's pick is measured), else within noise. Without confirmation seeds the leads are shown on the selection "
        "seeds (in sample, biased upward) and no verdict but agree or within noise is reachable (3 seeds: the smallest "
        "sign-flip p is 0.25).")
#: the table's cells and the verdicts, as the every-setting report (``partA.report``) states them
CELLS_AND_AGREEMENT = """\
A table cell is (action space, state space, reward): DQN/DDQN = discrete actions (21 torques on the pendulum),
DDPG = continuous actions (n sections of [-1, 1] on bit-flip); bit-flip = discrete states, pendulum =
continuous states. Verdict against the paper: "agree" when method and memory match; "disagree" when they do
not and the winner's lead over the paper's pick is measured on the confirmation seeds; otherwise "within
noise"; "paper's pick not measured" when the paper's combination has no cells in the store."""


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
# the table: candidates, each at the setting chosen on the selection seeds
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


def deciding(a: dict[str, Any], b: dict[str, Any]) -> str:
    """The first criterion on which two combinations' mean scores differ (the first one when none does)."""
    for k, x, y in zip(CRITERIA[a["env"]], a["key"], b["key"]):
        if x != y:
            return k
    return CRITERIA[a["env"]][0]


def _preference(c: dict[str, Any]) -> tuple:
    """Ties between settings of equal mean score: the paper's setting (batch 64, its exploration) first, then
    the smaller batch, then the exploration's name (a fixed order, so the choice is reproducible)."""
    return (0 if lookup_selection(c) else 1, int(c["batch_size"]), str(c["exploration"]))


def candidates(rows: Iterable[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """Per (action, state, reward) cell its candidates, best first (module docstring): every (method, memory)
    at the setting (exploration, batch size) with the best mean score on the selection seeds, as
    ``combo_stats`` of its selection rows plus ``confirm`` (``combo_stats`` of that setting's rows on the
    other seeds, or None), ``settings`` (how many settings it was measured at on the selection seeds),
    ``setting`` (exploration, batch size) and ``candidate`` (method, memory, base)."""
    by: dict[tuple, dict[tuple, dict[tuple, list[dict[str, Any]]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in training_rows(rows):
        c = r["config"]
        cell = (action_space(c["method"]), state_space(c["protocol"]), c["reward"])
        by[cell][(c["method"], c["memory"], c.get("base"))][(c["exploration"], int(c["batch_size"]))].append(r)
    out = {}
    for cell, combos in by.items():
        found = []
        for cand, settings in combos.items():
            chosen = {st: [r for r in rs if is_selection_seed(r["config"]["seed"])] for st, rs in settings.items()}
            chosen = {st: rs for st, rs in chosen.items() if rs}
            if not chosen:  # measured on confirmation seeds only: it was never selectable
                continue
            scored = {st: combo_stats(rs) for st, rs in chosen.items()}
            best = sorted(scored, key=lambda st: _preference(chosen[st][0]["config"]))
            best = max(best, key=lambda st: scored[st]["key"])  # max keeps the first of equals: the preferred one
            rest = [r for r in settings[best] if not is_selection_seed(r["config"]["seed"])]
            found.append(dict(scored[best], confirm=combo_stats(rest) if rest else None, settings=len(scored),
                              setting=best, candidate=cand))
        found.sort(key=lambda s: (s["method"], s["memory"]))
        found.sort(key=lambda s: s["key"], reverse=True)
        out[cell] = found
    return out


def ranked(rows: Iterable[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """``candidates``: what every report ranks (the settings report uses the selection scores)."""
    return candidates(rows)


# ------------------------------------------------------------------------------------------------------
# paired comparisons
def per_seed_diffs(a: dict[str, Any], b: dict[str, Any], criterion: str, seeds: Sequence[int]) -> np.ndarray:
    """``a`` - ``b`` on ``criterion`` per seed, oriented so that positive means ``a`` is better."""
    sign = -1.0 if criterion in LOWER_IS_BETTER else 1.0
    return np.array([sign * (a["per_seed"][s][criterion] - b["per_seed"][s][criterion]) for s in seeds], dtype=float)


def comparison_criterion(a: dict[str, Any], b: dict[str, Any], seeds: Sequence[int]) -> str:
    """The first criterion of the rule's order on which the two are not tied on every seed compared (a tie
    on every seed says nothing; the next criterion decides, as the rule does seed by seed)."""
    for k in CRITERIA[a["env"]]:
        d = per_seed_diffs(a, b, k, seeds)
        d = d[np.isfinite(d)]
        if d.size and np.any(d != 0.0):
            return k
    return CRITERIA[a["env"]][0]


def compare(a: dict[str, Any] | None, b: dict[str, Any] | None, sample: str) -> dict[str, Any] | None:
    """``a`` against ``b`` paired over their shared seeds (``comparison_criterion``): the mean lead with its
    95% expanded BCa interval, the exact sign-flip p, Hedges' g_z and Cohen's d_z, and the smallest p that
    many seeds can give (``stats.min_attainable_p``). None without a shared seed."""
    from selflearn.runs import stats

    if a is None or b is None:
        return None
    seeds = sorted(set(a["per_seed"]) & set(b["per_seed"]))
    if not seeds:
        return None
    crit = comparison_criterion(a, b, seeds)
    d = per_seed_diffs(a, b, crit, seeds)
    d = d[np.isfinite(d)]
    iv = stats.bca_interval(d, LEVEL, stats.RESAMPLES, stats.SEED, expand=True) if d.size else None
    p = stats.exact_permutation_p(d) if d.size else float("nan")
    f = lambda v: None if v is None or not math.isfinite(v) else float(v)  # noqa: E731
    return dict(criterion=crit, sample=sample, seeds=int(d.size), estimate=f(iv.estimate) if iv else None,
                low=f(iv.low) if iv else None, high=f(iv.high) if iv else None, level=LEVEL,
                interval="95% expanded BCa bootstrap over seeds", p_value=f(p), holm_p=f(p),
                min_attainable_p=stats.min_attainable_p(int(d.size)), hedges_gz=f(stats.hedges_gz(d)),
                cohens_dz=f(stats.cohens_dz(d)), diffs=[float(x) for x in d])


def significant(c: dict[str, Any] | None) -> bool:
    """A lead that is measured: its interval lies above 0 and its Holm-adjusted p is below ``ALPHA``."""
    return (c is not None and c["low"] is not None and c["low"] > 0.0 and c["holm_p"] is not None
            and c["holm_p"] < ALPHA)


def _holm_cell(comparisons: Sequence[dict[str, Any] | None]) -> None:
    """Holm's correction across one cell's comparisons (in place: ``holm_p``); an unmeasurable p counts as 1."""
    from selflearn.runs.stats import holm

    real = [c for c in comparisons if c is not None]
    adjusted = holm([1.0 if c["p_value"] is None else c["p_value"] for c in real])
    for c, q in zip(real, adjusted):
        c["holm_p"] = float(q)


def _score_text(s: dict[str, Any]) -> str:
    m = s["score"]
    if s["env"] == "bitflip":
        eps = "n/a" if not math.isfinite(m["episodes_to_solve"]) else f"{m['episodes_to_solve']:.1f}"
        return f"bitflip n={m['largest_n']:.1f}, success {100 * m['success_rate']:.0f}%, {eps} episodes to solve"
    return f"pendulum return {m['final_return']:.1f} (curve mean {m['curve_mean']:.1f})"


def _cmp_text(c: dict[str, Any] | None) -> str:
    if c is None:
        return "not measured"
    f = lambda v: "n/a" if v is None else f"{v:+.2f}"  # noqa: E731
    g = "n/a" if c["hedges_gz"] is None else (f"{c['hedges_gz']:+.2f}" if math.isfinite(c["hedges_gz"]) else "inf")
    p = "n/a" if c["p_value"] is None else f"{c['p_value']:.2g}"
    q = "n/a" if c["holm_p"] is None else f"{c['holm_p']:.2g}"
    return (f"{c['criterion']} {f(c['estimate'])} [{f(c['low'])}, {f(c['high'])}], {c['seeds']} {c['sample']} seeds, "
            f"p = {p} (Holm {q}), g_z = {g}")


def rankings(rows: Iterable[dict[str, Any]], by_cell: dict[tuple, list[dict[str, Any]]] | None = None
             ) -> dict[str, list[dict[str, Any]]]:
    """``partA.auto.race``'s rankings: per "action/state/reward" cell every candidate at its chosen setting,
    best first (the report's winner first), with its score on the selection seeds and how sure the order
    is (``note``: the lead over the next on the confirmation seeds where the store has them)."""
    by_cell = candidates(rows) if by_cell is None else by_cell
    out = {}
    for cell, combos in sorted(by_cell.items()):
        order = []
        for i, s in enumerate(combos):
            memory = s["memory"].lower()
            name, base = (memory.rstrip(")").split("(", 1) if "(" in memory else (memory, memory))
            note = f"setting chosen on seeds 0-{SELECTION_SEEDS - 1} among {s['settings']}"
            if i + 1 < len(combos):
                nxt = combos[i + 1]
                c = compare(s["confirm"], nxt["confirm"], "confirmation") or compare(s, nxt, "selection")
                _holm_cell([c])
                note += (f"; vs next ({nxt['method']}, {nxt['memory']}): "
                         f"{'ahead' if significant(c) else 'within noise'} ({_cmp_text(c)})")
            label = f"{s['method']}+{s['memory']}+{s['exploration']}/b{s['batch_size']}"
            seeds = len(s["per_seed"]) + (0 if s["confirm"] is None else len(s["confirm"]["per_seed"]))
            order.append(dict(method=s["method"].lower(), memory=name, base=base, explore=s["exploration"].lower(),
                              batch_size=s["batch_size"], label=label, score=_score_text(s), seeds=seeds, note=note))
        out["/".join(cell)] = order
    return out


def lookup_table(rows: Iterable[dict[str, Any]], by_cell: dict[tuple, list[dict[str, Any]]] | None = None
                 ) -> list[dict[str, Any]]:
    """The 8 cells of the table (module docstring), each with its winner chosen on the selection seeds, its
    lead over the runner-up and over the paper's pick measured on the confirmation seeds (on the selection
    seeds, marked so, where the store has no confirmation seeds), Holm across the cell's comparisons, and
    the verdict; ``by_cell``: ``candidates(rows)``, when the caller has it already."""
    from selflearn.runs.stats import min_attainable_p

    by_cell = candidates(rows) if by_cell is None else by_cell
    out = []
    for action, state in CELLS:
        for reward in REWARDS:
            cell = (action, state, reward)
            paper = PAPER_TABLE[cell]
            combos = by_cell.get(cell, [])
            entry: dict[str, Any] = dict(action_space=action, state_space=state, reward=reward,
                                         paper=dict(method=paper[0], memory=paper[1]), candidates=len(combos),
                                         winner=None, runner_up=None, paper_pick=None, seeds=0, seeds_picking_winner=0,
                                         confirmation_seeds=0, difference=None, paper_difference=None,
                                         within_noise=None, lead_confirmed=None, agreement="not measured",
                                         verdict="not measured", paper_rank=None, min_attainable_p=None,
                                         confirmation_best=None, note="")
            out.append(entry)
            if not combos:
                continue
            win = combos[0]
            seeds = sorted(win["per_seed"])
            picks = 0
            for s in seeds:
                here = [c for c in combos if s in c["per_seed"]]
                best = max(here, key=lambda c: score_key(c["per_seed"][s], c["env"]))
                picks += best is win
            rank = next((i + 1 for i, c in enumerate(combos) if (c["method"], c["memory"]) == paper), None)
            theirs = combos[rank - 1] if rank else None
            run = combos[1] if len(combos) > 1 else None

            def measured(other):
                if other is None:
                    return None
                return compare(win["confirm"], other["confirm"], "confirmation") or compare(win, other, "selection")

            lead = measured(run)
            vs_paper = None if theirs is None or theirs is win else (lead if theirs is run else measured(theirs))
            _holm_cell([lead] + ([vs_paper] if vs_paper is not None and vs_paper is not lead else []))
            conf = [c for c in combos if c["confirm"] is not None]
            n_conf = 0 if win["confirm"] is None else len(win["confirm"]["per_seed"])
            entry.update(winner=_public(win), runner_up=_public(run), paper_pick=_public(theirs), seeds=len(seeds),
                         seeds_picking_winner=picks, confirmation_seeds=n_conf, difference=lead,
                         paper_difference=vs_paper, paper_rank=rank,
                         within_noise=None if lead is None else not significant(lead),
                         lead_confirmed=None if lead is None else (significant(lead) and lead["sample"] == "confirmation"),
                         min_attainable_p=min_attainable_p(n_conf if n_conf else len(seeds)),
                         confirmation_best=None if not conf else _public(max(conf, key=lambda c: c["confirm"]["key"])["confirm"]))
            entry["winner"]["setting_choices"] = win["settings"]
            if (win["method"], win["memory"]) == paper:
                verdict = AGREE
            elif theirs is None:  # a partly run grid: the paper's combination has no cells yet
                verdict = "paper's pick not measured"
            elif vs_paper is not None and vs_paper["sample"] == "confirmation" and significant(vs_paper):
                verdict = DISAGREE
            else:
                verdict = WITHIN_NOISE
            if vs_paper is not None and vs_paper["sample"] == "confirmation" and vs_paper["high"] is not None \
                    and vs_paper["high"] < 0.0 and vs_paper["holm_p"] < ALPHA:
                entry["note"] = "the paper's pick did better on the confirmation seeds: the selection did not hold up"
            entry.update(agreement=verdict, verdict=verdict)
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
    """The paired (seeds, budgets) matrices of a claim: the budgets measured on both sides on the most seeds,
    on those seeds (so every seed of a claim averages the same budgets; in a store whose lookup candidates
    have more seeds than the rest, a claim that has them on both sides is judged on them)."""
    budgets = sorted(set(a) & set(b), key=str)
    seeds_of = {k: frozenset(a[k]) & frozenset(b[k]) for k in budgets}
    most = max((len(v) for v in seeds_of.values()), default=0)
    budgets = [k for k in budgets if most and len(seeds_of[k]) == most]
    seeds = sorted(frozenset.intersection(*[seeds_of[k] for k in budgets])) if budgets else []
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


def _seed_diffs(A: np.ndarray, B: np.ndarray, relative: bool = False) -> np.ndarray:
    """One paired difference per seed: the mean over the seed's budgets of A - B (or A / B - 1), NaN budgets left out."""
    D = (A / B - 1.0) if relative else (A - B)
    with np.errstate(all="ignore"):
        ok = np.isfinite(D)
        count = ok.sum(axis=1)
        d = np.where(count > 0, np.where(ok, D, 0.0).sum(axis=1) / np.maximum(count, 1), np.nan)
    return d[np.isfinite(d)]


def claim_test(d: np.ndarray, higher_is_better: bool = True, threshold: float = 0.0) -> dict[str, Any]:
    """A claim's paired test on its per-seed differences ``d``: the mean with its 95% expanded BCa interval,
    the exact sign-flip p of "no difference from ``threshold``", Hedges' g_z and the verdict: "supported"
    when the interval lies wholly on the claimed side of ``threshold`` and p < ``ALPHA``, "contradicted"
    when wholly on the other side and p < ``ALPHA``, else "within noise"."""
    from selflearn.runs import stats

    iv = stats.bca_interval(d, LEVEL, stats.RESAMPLES, stats.SEED, expand=True)
    p = stats.exact_permutation_p(d - threshold) if d.size else float("nan")
    g = stats.hedges_gz(d - threshold)
    label = WITHIN_NOISE
    if math.isfinite(iv.low) and math.isfinite(iv.high) and p < ALPHA:
        above, below = iv.low > threshold, iv.high < threshold
        if above or below:
            label = SUPPORTED if above == higher_is_better else CONTRADICTED
    f = lambda x: None if x is None or not math.isfinite(x) else float(x)  # noqa: E731
    return dict(estimate=f(iv.estimate), low=f(iv.low), high=f(iv.high), p_value=f(p), hedges_gz=f(g), seeds=int(d.size),
                min_attainable_p=stats.min_attainable_p(int(d.size)), verdict=label)


def _claim_text(t: dict[str, Any], scale: float = 1.0, unit: str = "", digits: int = 2) -> str:
    f = lambda x: "n/a" if x is None else f"{scale * x:+.{digits}f}"  # noqa: E731
    u = f" {unit}" if unit else ""
    g = "n/a" if t["hedges_gz"] is None else f"{t['hedges_gz']:+.2f}"
    p = "n/a" if t["p_value"] is None else f"{t['p_value']:.2g}"
    return (f"{f(t['estimate'])}{u} [95% CI {f(t['low'])}, {f(t['high'])}; expanded BCa over {t['seeds']} seeds, "
            f"exact sign-flip p = {p}, g_z = {g}]")


def _claim(text: str, measure_text: str, rows, sel_a: Select, sel_b: Select, budget, field: str,
           higher_is_better: bool = True, kind: str = "difference", scale: float = 1.0, unit: str = "",
           threshold: float = 0.0) -> dict[str, Any]:
    measure = _timing_mean if kind in ("timing", "relative") else _mean_of(field)
    A, B, nb = _pair(_matrix(rows, sel_a, budget, measure), _matrix(rows, sel_b, budget, measure))
    base = dict(claim=text, measure=measure_text, budgets=nb, seeds=int(A.shape[0]) if A.size else 0)
    empty = dict(estimate=None, low=None, high=None, p_value=None, hedges_gz=None, min_attainable_p=None)
    if kind == "time" and any(r["config"].get("engine") == "lockstep" for r in rows if sel_a(r["config"]) or sel_b(r["config"])):
        return {**base, **empty, "verdict": "not measured", "text": LOCKSTEP_TIME_NOTE}
    d = _seed_diffs(A, B, relative=kind == "relative") if A.size else np.array([])
    if not d.size:
        return {**base, **empty, "verdict": "not measured", "text": "not measured (no paired cells in the store)"}
    t = claim_test(d, higher_is_better, threshold)
    label = t.pop("verdict")
    if kind == "no improvement":  # "A does not improve on B": fine unless A is measurably better
        label = {SUPPORTED: "contradicted", CONTRADICTED: "supported", WITHIN_NOISE: "within noise (consistent)"}[label]
    return {**base, **t, "seeds": t["seeds"], "verdict": label, "text": _claim_text(t, scale, unit)}


def _best_claim(rows, field: str) -> dict[str, Any]:
    """"HERGD(PPROP) is best for discrete states with the non-shaped reward": HERGD(PPROP) against each other
    memory of the paper on bit-flip non-shaped (budgets: method x batch), Holm across the three; supported
    when it leads all three (each interval above 0, Holm p < ALPHA), contradicted when it trails any one so."""
    from selflearn.runs.stats import holm

    bit = lambda c: c["protocol"] == "bitflip" and c["reward"] == "non-shaped"  # noqa: E731
    mem = lambda c: memory_label(c["memory"], c.get("base"))  # noqa: E731
    parts = []
    for other in ("EXPR", "PPROP", "HER(EXPR)"):
        parts.append((other, _claim("", "", rows, lambda c: bit(c) and mem(c) == "HERGD(PPROP)",
                                    lambda c, o=other: bit(c) and mem(c) == o,
                                    lambda c: (c["method"], c["batch_size"]), field, unit="bits")))
    measured = [(o, c) for o, c in parts if c["p_value"] is not None]
    base = dict(claim="HERGD(PPROP) is the best memory for discrete states with the non-shaped reward (bit-flip)",
                measure="largest n, HERGD(PPROP) - each of EXPR, PPROP, HER(EXPR), non-shaped (budgets: method x "
                        "batch; Holm across the three)",
                budgets=min((c["budgets"] for _, c in measured), default=0),
                seeds=min((c["seeds"] for _, c in measured), default=0))
    if not measured:
        return {**base, "estimate": None, "low": None, "high": None, "p_value": None, "hedges_gz": None,
                "min_attainable_p": None, "verdict": "not measured", "text": "not measured (no paired cells in the store)"}
    adjusted = holm([c["p_value"] for _, c in measured])
    lead = [c["low"] is not None and c["low"] > 0 and q < ALPHA for (_, c), q in zip(measured, adjusted)]
    trail = [c["high"] is not None and c["high"] < 0 and q < ALPHA for (_, c), q in zip(measured, adjusted)]
    verdict = CONTRADICTED if any(trail) else (SUPPORTED if len(measured) == 3 and all(lead) else WITHIN_NOISE)
    worst_i = min(range(len(measured)), key=lambda i: measured[i][1]["estimate"])
    worst = measured[worst_i][1]
    text = "; ".join(f"- {o}: {c['text']}, Holm p = {q:.2g}" for (o, c), q in zip(measured, adjusted))
    return {**base, **{k: worst[k] for k in ("estimate", "low", "high", "hedges_gz", "min_attainable_p")},
            "p_value": float(adjusted[worst_i]), "verdict": verdict, "text": text}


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
        _best_claim(rows, "largest_n"),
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
    """The paper's time claims: on the training-time study's single-agent cells (``kind`` "timing": every
    method x EXPR/PPROP at the same batch size, 64), else on training cells (``kind`` "time": refused with
    ``LOCKSTEP_TIME_NOTE`` for lockstep cells). PPROP's cost is judged twice: that it costs more per env
    step (ms), and that it costs drastically more, read as at least ``DRASTIC`` (+50 %) per step."""
    env = (lambda c: c["env"]) if kind == "timing" else (lambda c: c["protocol"])  # noqa: E731
    rest = (lambda c: ()) if kind == "timing" else (lambda c: (c["exploration"], c["reward"], c["batch_size"]))  # noqa: E731
    study = "single agents trained alone at batch 64, 4000 env steps" if kind == "timing" else "training cells"
    mem = lambda c: memory_label(c["memory"], c.get("base"))  # noqa: E731
    out = [
        _claim("PPROP costs more training time than EXPR", f"ms per env step, PPROP - EXPR ({study}; budgets: env x method)",
               rows, lambda c: c["memory"] == "pprop", lambda c: c["memory"] == "expr",
               lambda c: (env(c), c["method"], *rest(c)), "ms_per_step", higher_is_better=True, unit="ms", kind=kind),
    ]
    if kind == "timing":
        out.append(_claim(f"PPROP increases the training time drastically (by at least {100 * DRASTIC:.0f}% per step)",
                          f"ms per env step, PPROP / EXPR - 1 ({study}; budgets: env x method), against "
                          f"+{100 * DRASTIC:.0f}%", rows, lambda c: c["memory"] == "pprop",
                          lambda c: c["memory"] == "expr", lambda c: (env(c), c["method"]), "ms_per_step",
                          kind="relative", scale=100.0, unit="%", threshold=DRASTIC))
    out.append(_claim("DDPG costs more training time than DDQN", f"ms per env step, DDPG - DDQN ({study}; budgets: env x "
                      "memory; DDPG with the paper's EGC)", rows,
                      lambda c: c["method"] == "ddpg" and c["exploration"] == "egc", lambda c: c["method"] == "ddqn",
                      lambda c: (env(c), mem(c), *rest(c)), "ms_per_step", unit="ms", kind=kind))
    return out


# ------------------------------------------------------------------------------------------------------
# output
def capped_runs(rows: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """How many bit-flip runs reached their curriculum's end (``max_n``, the compute bound) and where: such a
    run's largest n is a lower bound, and two of them are ranked by the rule's next criteria (success rate,
    then fewer episodes to solve)."""
    bit = [r for r in training_rows(rows) if r["config"]["protocol"] == "bitflip"]
    hit = [r for r in bit if r["result"].get("capped")]
    by: dict[str, int] = defaultdict(int)
    for r in hit:
        c = r["config"]
        by[f"{c['method'].upper()}, {memory_label(c['memory'], c.get('base'))}, {c['reward']}, "
           f"batch {c['batch_size']}, max n {c['max_n']}"] += 1
    return dict(runs=len(bit), capped=len(hit), max_n=sorted({int(r["config"]["max_n"]) for r in bit}), by=dict(sorted(by.items())))


def counts(doc: dict[str, Any]) -> dict[str, Any]:
    """The verdict counts a headline quotes: cells by verdict, claims by verdict."""
    cells: dict[str, int] = defaultdict(int)
    for e in doc["table"]:
        cells[e["verdict"]] += 1
    claim_counts: dict[str, int] = defaultdict(int)
    for c in doc["claims"]:
        claim_counts[c["verdict"]] += 1
    return dict(cells=dict(cells), claims=dict(claim_counts))


def headline(doc: dict[str, Any]) -> str:
    """The one sentence the README and the docs quote about the table (generated, never typed)."""
    from selflearn.runs.stats import min_attainable_p, seeds_needed

    n = counts(doc)
    cells, claim_counts = n["cells"], n["claims"]
    rest = [k for k in cells if k not in (AGREE, DISAGREE, WITHIN_NOISE)]
    cell_text = (f"{cells.get(AGREE, 0)} of {len(doc['table'])} cells agree, {cells.get(DISAGREE, 0)} disagree, "
                 f"{cells.get(WITHIN_NOISE, 0)} within noise" + "".join(f", {cells[k]} {k}" for k in sorted(rest)))
    noise = sum(v for k, v in claim_counts.items() if k.startswith(WITHIN_NOISE))
    consistent = claim_counts.get("within noise (consistent)", 0)
    others = [k for k in claim_counts if k not in (SUPPORTED, CONTRADICTED) and not k.startswith(WITHIN_NOISE)]
    claim_text = (f"{claim_counts.get(SUPPORTED, 0)} supported, {claim_counts.get(CONTRADICTED, 0)} contradicted, "
                  f"{noise} within noise" + (f" ({consistent} of them consistent with the claim)" if consistent else "")
                  + "".join(f", {claim_counts[k]} {k}" for k in sorted(others)))
    conf = [e["confirmation_seeds"] for e in doc["table"] if e["winner"] is not None]
    sel = max((e["seeds"] for e in doc["table"]), default=0)
    if conf and min(conf) > 0:
        span = f"{min(conf)}" if min(conf) == max(conf) else f"{min(conf)}-{max(conf)}"
        seeds = (f"Winners were chosen on seeds 0-{SELECTION_SEEDS - 1} and their leads measured on {span} "
                 f"confirmation seeds (smallest attainable sign-flip p {min_attainable_p(min(conf)):.2g}).")
    elif conf and max(conf) > 0:   # a store still growing: some winners confirmed, some not yet
        confirmed = [c for c in conf if c > 0]
        span = f"{min(confirmed)}" if min(confirmed) == max(confirmed) else f"{min(confirmed)}-{max(confirmed)}"
        seeds = (f"Winners were chosen on seeds 0-{SELECTION_SEEDS - 1}; {len(confirmed)} of {len(conf)} have their "
                 f"leads measured on {span} confirmation seeds, and the other {len(conf) - len(confirmed)}, with "
                 f"none yet, can be only agree or within noise (the store is not finished).")
    else:
        seeds = (f"With {sel} seeds and no confirmation seeds no verdict but agree or within noise is reachable (the "
                 f"smallest attainable sign-flip p is {min_attainable_p(sel):.2g}; a verdict needs p < {ALPHA:g}, "
                 f"{seeds_needed(ALPHA)} seeds, 7 with Holm over a cell's two comparisons).")
    return (f"Against the paper's Table 1 ({doc['source']}): {cell_text}. {seeds} Of the paper's "
            f"{len(doc['claims'])} claims: {claim_text}.")


def document(rows: Sequence[dict[str, Any]], store_name: str, preset: str | None, seeds: int | None,
             generated: str | None = None) -> dict[str, Any]:
    """The lookup document (module docstring); ``generated`` is the time it stands for (the report gives the
    store's last finished cell, so the file regenerates byte for byte), default now."""
    rows = list(rows)
    source = f"{store_name}, {preset or 'every cell'}" + (f", {seeds} seeds" if seeds else "") + f", {len(rows)} cells"
    by_cell = candidates(rows)
    doc = dict(schema=SCHEMA, format=1, generated=generated or _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               source=source, rule=RULE, cells=rankings(rows, by_cell), table=lookup_table(rows, by_cell),
               claims=claims(rows), capped=capped_runs(rows))
    doc["headline"] = headline(doc)
    return doc


def write_lookup_json(doc: dict[str, Any], path: str | Path) -> Path:
    from selflearn.core.fileio import atomic_write_text

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    return path


def markdown(doc: dict[str, Any]) -> str:
    names = {"continuous": "cont.", "discrete": "disc."}
    lines = ["| action | state | reward | winner (exploration, batch; settings tried) | seeds picking it | runner-up | "
             "lead over the runner-up | paper's pick (rank) | lead over the paper's pick | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for e in doc["table"]:
        w, r, pp = e["winner"], e["runner_up"], e["paper_pick"]
        ours = "not measured" if w is None else (f"**{w['method']}, {w['memory']}** ({w['exploration']}, {w['batch_size']}; "
                                                 f"{w['setting_choices']})")
        run = "" if r is None else f"{r['method']}, {r['memory']} ({r['exploration']}, {r['batch_size']})"
        rank = "" if e["paper_rank"] is None else f" ({e['paper_rank']}/{e['candidates']})"
        if pp is not None and w is not None and (pp["method"], pp["memory"]) == (w["method"], w["memory"]):
            vs = "(the winner)"
        elif e["paper_difference"] is e["difference"] or (pp is not None and r is not None and pp == r):
            vs = "(the runner-up)"
        else:
            vs = _cmp_text(e["paper_difference"]) if pp is not None else ""
        lead = "" if e["difference"] is None else _cmp_text(e["difference"])
        verdict = e["verdict"] + (f" ({e['note']})" if e["note"] else "")
        lines.append(f"| {names[e['action_space']]} | {names[e['state_space']]} | {e['reward']} | {ours} | "
                     f"{e['seeds_picking_winner']}/{e['seeds']} | {run} | {lead} | "
                     f"{e['paper']['method']}, {e['paper']['memory']}{rank} | {vs} | {verdict} |")
    n = counts(doc)
    lines += ["", "Verdicts: " + ", ".join(f"{v} {k}" for k, v in sorted(n["cells"].items())) + ".", ""]
    cap = doc.get("capped")
    if cap:
        lines += [f"Runs that reached the curriculum's end (max n {', '.join(map(str, cap['max_n']))}, the compute bound): "
                  f"{cap['capped']} of {cap['runs']} bit-flip runs"
                  + (": " + "; ".join(f"{k}: {v}" for k, v in cap["by"].items()) if cap["by"] else "")
                  + ". Their largest n is a lower bound; two such runs are ranked by success rate, then fewer episodes "
                  "to solve.", ""]
    lines += ["| the paper's claim | measured as | verdict | estimate [95% CI; expanded BCa over seeds, exact sign-flip p, "
              "Hedges' g_z] | seeds x budgets |", "|---|---|---|---|---|"]
    for c in doc["claims"]:
        lines.append(f"| {c['claim']} | {c['measure']} | {c['verdict']} | {c['text']} | {c['seeds']} x {c['budgets']} |")
    return "\n".join(lines) + "\n"
