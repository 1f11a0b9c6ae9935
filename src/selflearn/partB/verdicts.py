"""The PGP experiment's verdicts from paired episodes: every claim through ``selflearn.runs.stats``.

Every planner and budget is evaluated on the same episode seeds, so each comparison pairs seed i of one
planner with seed i of the other (same problem, start and noise streams):

* success: paired bootstrap of the success-rate difference over seeds, McNemar's exact test at a
  single budget; over several budgets the per-seed differences are averaged over the budgets first
  (the budgets share their seeds, they are not independent samples);
* steps: compared only on the seeds where both planners succeeded (per budget), then averaged;
* each verdict is "supported", "contradicted" or "within noise" (the interval contains 0, or the
  sign-flip p is not below 0.05), printed with its interval.

``outcomes(store, configs)`` reads the stored episodes per (planner, budget) and seed;
``paired_claims(sweep, study)`` returns the claims as ``{"claim", "measured", "verdict"}`` rows.

Several training seeds (issue 28 item 6): a learned planner is trained once per training seed on the same
data, and every model is evaluated on the same paired episode seeds. ``pool(tables)`` joins the tables of
the training seeds (one ``outcomes`` table each, the unlearned baseline's episodes shared) into one table
whose entry for (learned planner, budget, episode seed) is the mean over the training seeds: ``success``
the share of the training seeds' models that succeeded there, ``steps`` the mean steps of those that
succeeded (NaN where none did; the steps comparisons count an episode seed as a success where any did),
``return`` the mean return; the per-training-seed successes are kept beside it (``per_seed``). Every
comparison then runs on the pooled table as on a single seed's: the paired bootstrap over episode seeds
(the training seeds are too few to resample: the interval speaks for these models); McNemar's test needs
0/1 outcomes, so a pooled comparison gives the bootstrap with its sign-flip p alone, and the measured
text prints each training seed's success rate beside the pooled one. One training seed: ``pool`` returns
its table as it is, so a single-seed report reads as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from selflearn.runs import stats

#: the smallest budget the comparisons between planners read (1 simulation per step is noise)
MIN_COMPARED_SIMS = 10

Table = dict[tuple[str, int], dict[int, dict[str, Any]]]


def outcomes(store: Any, configs: Sequence[dict[str, Any]]) -> Table:
    """{(planner, sims): {seed: episode metrics}} for the stored episodes of ``configs``."""
    from selflearn.partB.evaluator import stored_results
    from selflearn.runs.store import config_key

    by_key = stored_results(store, configs)
    table: Table = {}
    for c in configs:
        res = by_key.get(config_key(c))
        if res is not None:
            table.setdefault((c["planner"], int(c["params"]["sims"])), {})[int(c["seed"])] = res
    return table


def pool(tables: Sequence[Table], learned: Sequence[str] = ("pgp", "sf-pgp", "igp")) -> Table:
    """One table from the tables of several training seeds (see the module's text): the entries of the
    planners in ``learned`` averaged per episode seed over the tables (on the seeds every table holds),
    the others (the baseline, the same episodes in every table) taken from the first table."""
    tables = [t for t in tables]
    if len(tables) == 1:
        return tables[0]
    if not tables:
        return {}
    out: Table = {}
    keys = sorted({k for t in tables for k in t}, key=lambda k: (k[0], k[1]))
    for key in keys:
        if key[0] not in learned:
            first = next(t for t in tables if key in t)
            out[key] = first[key]
            continue
        if not all(key in t for t in tables):
            continue
        seeds = sorted(set.intersection(*(set(t[key]) for t in tables)))
        out[key] = {s: pooled_entry([t[key][s] for t in tables]) for s in seeds}
    return out


def pooled_entry(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The mean over training seeds of one episode seed's results (``pool``)."""
    success = [float(r["success"]) for r in results]
    won = [float(r["steps"]) for r in results if r["success"]]
    return dict(success=float(np.mean(success)), steps=float(np.mean(won)) if won else float("nan"),
                **{"return": float(np.mean([float(r["return"]) for r in results]))},
                per_seed=success, pooled=len(results))


def is_pooled(table: Table, key: tuple[str, int]) -> bool:
    """Whether ``table``'s entries of ``key`` are means over several training seeds (``pool``)."""
    entries = table.get(key) or {}
    return any(int(e.get("pooled", 1)) > 1 for e in entries.values())


def per_seed_rates(table: Table, key: tuple[str, int], seeds: Sequence[int] | None = None) -> list[float] | None:
    """Each training seed's success rate (a fraction) of a pooled entry over ``seeds`` (default: all); None
    for an entry of one training seed."""
    if not is_pooled(table, key):
        return None
    entries = table[key]
    seeds = sorted(entries) if seeds is None else seeds
    per = np.array([entries[s]["per_seed"] for s in seeds], dtype=float)
    return [float(x) for x in per.mean(axis=0)]


def _seed_text(table: Table, key: tuple[str, int], seeds: Sequence[int]) -> str:
    rates = per_seed_rates(table, key, seeds)
    if rates is None:
        return ""
    return f"; {key[0]}@{key[1]} per training seed: " + ", ".join(f"{100 * r:.0f}" for r in rates) + " %"


def _matrix(table: Table, planner: str, budgets: Sequence[int], seeds: Sequence[int], field: str) -> np.ndarray:
    return np.array([[float(table[(planner, b)][s][field]) for b in budgets] for s in seeds])


def _common_seeds(table: Table, keys: Sequence[tuple[str, int]]) -> list[int]:
    sets = [set(table[k]) for k in keys if k in table]
    if not keys or len(sets) < len(keys):
        return []
    return sorted(set.intersection(*sets))


def success_claim(table: Table, a: tuple[str, int], b: tuple[str, int], claim: str) -> dict[str, str] | None:
    """'a succeeds more often than b' at one budget each: interval, McNemar, verdict."""
    seeds = _common_seeds(table, [a, b])
    if not seeds:
        return None
    sa = _matrix(table, a[0], [a[1]], seeds, "success")[:, 0]
    sb = _matrix(table, b[0], [b[1]], seeds, "success")[:, 0]
    pooled = max((int(e.get("pooled", 1)) for k in (a, b) for e in table[k].values()), default=1)
    if pooled > 1:  # means over training seeds: the bootstrap and its sign-flip p (McNemar needs 0/1)
        v = stats.verdict(stats.success_difference(sa, sb), True, scale=100.0, unit="points")
        seeds_text = f" ({len(seeds)} paired seeds, each learned planner's success the mean over {pooled} training seeds"
        seeds_text += _seed_text(table, a, seeds) + _seed_text(table, b, seeds) + ")"
    else:
        _, _, v = stats.compare_success(sa, sb)
        seeds_text = f" ({len(seeds)} paired seeds)"
    return dict(claim=claim, measured=f"{a[0]}@{a[1]} {100 * sa.mean():.0f} %, {b[0]}@{b[1]} {100 * sb.mean():.0f} %"
                                      + seeds_text, verdict=str(v))


def over_budgets(table: Table, a: str, b: str, budgets: Sequence[int], field: str) -> stats.Interval | None:
    """Paired difference a - b of ``field`` ('success', 'return' or 'steps'), averaged over budgets per seed."""
    budgets = [s for s in budgets if (a, s) in table and (b, s) in table]
    if not budgets:
        return None
    seeds = _common_seeds(table, [(a, s) for s in budgets] + [(b, s) for s in budgets])
    if not seeds:
        return None
    if field == "steps":
        return stats.steps_difference(_matrix(table, a, budgets, seeds, "steps"), _matrix(table, a, budgets, seeds, "success"),
                                      _matrix(table, b, budgets, seeds, "steps"), _matrix(table, b, budgets, seeds, "success"))
    return stats.paired_bootstrap(_matrix(table, a, budgets, seeds, field), _matrix(table, b, budgets, seeds, field))


def steps_claim(table: Table, a: tuple[str, int], b: tuple[str, int], claim: str) -> dict[str, str] | None:
    """'a needs fewer steps than b', on the seeds where both succeeded: interval and verdict."""
    seeds = _common_seeds(table, [a, b])
    if not seeds:
        return None
    sa, sb = (_matrix(table, p, [s], seeds, "success") for p, s in (a, b))
    both = int(((sa > 0) & (sb > 0)).sum())
    iv = stats.steps_difference(_matrix(table, a[0], [a[1]], seeds, "steps"), sa,
                                _matrix(table, b[0], [b[1]], seeds, "steps"), sb)
    return dict(claim=claim, measured=f"{a[0]}@{a[1]} - {b[0]}@{b[1]}, steps on the {both} of {len(seeds)} paired seeds "
                                      "where both succeeded", verdict=str(stats.verdict(iv, False, unit="steps")))


def top_budget_claims(sweep: Table) -> list[dict[str, str]]:
    """The fetching targets, at the largest budget: PGP's success >= IGP's and >= unguided POMCPOW's, and
    PGP's steps <= IGP's (on the seeds where both succeeded)."""
    budgets = sorted({s for p, s in sweep if p == "pgp"})
    if not budgets:
        return []
    top, out = budgets[-1], []
    for other in ("igp", "pomcpow"):
        c = success_claim(sweep, ("pgp", top), (other, top),
                          f"target: at {top} simulations PGP succeeds at least as often as {other.upper()}")
        if c:
            out.append(c)
    c = steps_claim(sweep, ("pgp", top), ("igp", top), f"target: at {top} simulations PGP needs no more steps than IGP")
    if c:
        out.append(c)
    return out


def paired_claims(sweep: Table, study: dict[int, Table] | None = None) -> list[dict[str, str]]:
    """The targets and the slides' claims that compare planners, each with its paired interval."""
    out: list[dict[str, str]] = []
    budgets = sorted({s for _, s in sweep if s >= MIN_COMPARED_SIMS})
    top = max(budgets) if budgets else None
    if top is not None:
        c = success_claim(sweep, ("pgp", 10), ("pomcpow", top),
                          f"target: PGP with 10 simulations at least as successful as POMCPOW with {top}")
        if c:
            out.append(c)
    # PGP >= IGP at every budget >= 10, and fewer steps
    per = []
    for s in budgets:
        c = success_claim(sweep, ("pgp", s), ("igp", s), "")
        if c:
            per.append(f"{s}: {c['verdict'].split(' (')[0]}")
    iv = over_budgets(sweep, "pgp", "igp", budgets, "success")
    ivs = over_budgets(sweep, "pgp", "igp", budgets, "steps")
    if iv is not None and ivs is not None:
        out.append(dict(claim="target: PGP's success rate >= IGP's at every budget from 10 up, and fewer steps",
                        measured="success per budget: " + "; ".join(per),
                        verdict=f"success over budgets: {stats.verdict(iv, True, 100, 'points')}; steps over budgets "
                                f"(seeds where both succeeded): {stats.verdict(ivs, False, unit='steps')}"))
    for g in ("pgp", "sf-pgp"):
        ivs = over_budgets(sweep, g, "igp", budgets, "steps")
        if ivs is not None:
            out.append(dict(claim=f"slides: {g.upper()} reaches the goal in fewer steps than IGP",
                            measured=f"steps {g} - igp over budgets {budgets[0]}..{budgets[-1]}, seeds where both succeeded",
                            verdict=str(stats.verdict(ivs, False, unit="steps"))))
    others = [o for o in ("sf-pgp", "igp", "pomcpow") if any((o, s) in sweep for s in budgets)]
    parts, labels = [], []
    for o in others:
        iv = over_budgets(sweep, "pgp", o, budgets, "success")
        if iv is not None:
            v = stats.verdict(iv, True, 100, "points")
            parts.append(f"vs {o}: {v}")
            labels.append(v.label)
    if labels:
        label = (stats.SUPPORTED if all(x == stats.SUPPORTED for x in labels) else
                 stats.CONTRADICTED if any(x == stats.CONTRADICTED for x in labels) else stats.WITHIN_NOISE)
        out.append(dict(claim="slides: PGP has the highest success rate",
                        measured=f"success of PGP minus each other planner, averaged over budgets {budgets[0]}..{budgets[-1]}",
                        verdict=f"{label} ({'; '.join(parts)})"))
    if study:
        small = min(study)
        sims = sorted({s for _, s in study[small]})
        for s in sims:
            c = success_claim(study[small], ("pgp", s), ("igp", s),
                              f"slides: preference learning is more robust than regression with little data "
                              f"({small} planning episodes, {s} simulations)")
            if c:
                out.append(c)
        for n in sorted(study):  # the larger data sizes: the same paired comparison, no claim of the slides
            if n == small:
                continue
            for s in sorted({s for _, s in study[n]}):
                c = success_claim(study[n], ("pgp", s), ("igp", s),
                                  f"data-size study: PGP against IGP with {n} planning episodes ({s} simulations)")
                if c:
                    out.append(c)
    return out
