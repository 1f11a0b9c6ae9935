"""Probe a trained PGP guide on an object-fetching domain (issue 28): does its policy cover the action box,
and does its value rank the nodes the search asks about?

Fresh episodes (seeds from ``--seed``, default 10000: not in the training data, which starts at 100000)
are planned by unguided POMCPOW with every simulated history recorded, in the domain's default world.
At each executed decision point the model reads the executed history:

* **policy**, at the decision points with the hand full (where the VAE proposes a PLACE): ``--proposals``
  decoded placements (clipped to the action box as the guide does) against as many uniform PLACE
  candidates (the model's ``sample_policy_actions``, the distribution the VAE is trained on): the x/y
  spread (root mean square distance to their centroid, sqrt(var x + var y), per decision point, then
  averaged), the share in the goal square, and the share feasible in the true state (the analytic PLACE
  rule, ``envs.fetch.guide.place_feasible``);
* **value**, at every executed decision point: the distinct non-terminal nodes of the search tree below
  the root (the nodes the search asks V about), a node labelled success when a simulated history through
  it reached the goal (it lies in a success subtree), failure otherwise; the AUC of V between the two,
  within each tree (averaged over the trees that hold both) and pooled over all trees;
* the held-out preference accuracy over non-terminal pairs (``pgp.train.heldout_nonterminal_pairs``: the
  training's held-out episodes, recomputed from the model's dataset, ``--data`` or the path it recorded).

Targets of issue 28: spread >= 30 % of uniform's, more proposals feasible in the true state than
uniform's, AUC >= 0.75.

    .venv/bin/python benchmarks/guide_probe.py --model DIR [--episodes N] [--seed S] [--sims 50]

Without ``--episodes``, episodes are run until ``--points`` (50) decision points with the hand full were
probed (at most ``--max-episodes``). One torch thread.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import bench_args
from bench_args import positive_int

FIRST_SEED = 10_000


def spread(A: np.ndarray) -> float:
    """x/y spread of actions (m, 4): the root mean square distance of (x, y) to their centroid."""
    xy = np.asarray(A, float)[:, 1:3]
    return float(np.sqrt(xy.var(axis=0).sum())) if len(xy) else float("nan")


def in_goal(A: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Which actions (m, 4) place inside the goal square (centre goal[:2], half-extents goal[2:4])."""
    A = np.asarray(A, float)
    return (np.abs(A[:, 1] - goal[0]) <= goal[2]) & (np.abs(A[:, 2] - goal[1]) <= goal[3])


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(V of a random positive > V of a random negative), ties counted half (Mann-Whitney)."""
    pos, neg = np.asarray(pos, float), np.asarray(neg, float)
    if not len(pos) or not len(neg):
        return float("nan")
    allv = np.concatenate([pos, neg])
    order = allv.argsort(kind="mergesort")
    ranks = np.empty(len(allv))
    sorted_v = allv[order]
    i = 0
    while i < len(allv):  # average ranks of ties
        j = i
        while j + 1 < len(allv) and sorted_v[j + 1] == sorted_v[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2.0 + 1.0
        i = j + 1
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2.0) / (len(pos) * len(neg)))


def tree_nodes(sim, prefix: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct non-terminal nodes below the root of the tree of decision point ``prefix``:
    (row, depth) of one history through each and whether any history through it reached the goal."""
    rows = np.flatnonzero((sim.prefix == prefix) & ~sim.executed)
    first = {}
    label: dict[bytes, bool] = {}
    for r in rows:
        L = int(sim.lengths[r])
        for t in range(prefix + 1, L):  # t < L: not the last node of its history (never valued by V)
            key = sim.actions[r, :t].tobytes() + sim.obs_ids[r, :t + 1].tobytes()
            if key not in first:
                first[key] = (r, t)
                label[key] = False
            label[key] = label[key] or bool(sim.success[r])
    keys = list(first)
    return (np.array([first[k][0] for k in keys], np.int64), np.array([first[k][1] for k in keys], np.int64),
            np.array([label[k] for k in keys], bool))


def node_values(model, ds, rows: np.ndarray, t: np.ndarray, chunk: int = 256) -> np.ndarray:
    """V of nodes (rows, t) of a HistoryBatch, by the torch model (one pass per chunk)."""
    import torch

    from selflearn.pgp.train import _encode_nodes

    out = []
    with torch.no_grad():
        for s in range(0, len(rows), chunk):
            z, _, _ = _encode_nodes(model, ds, rows[s:s + chunk], t[s:s + chunk])
            out.append(model.net.value(z).numpy())
    return np.concatenate(out) if out else np.zeros(0)


def heldout_nonterminal_accuracy(ck, data: str | None) -> tuple[float, str]:
    """The held-out preference accuracy of V over non-terminal pairs, recomputed on the model's dataset
    (its training split); (nan, why) when the dataset is not there."""
    from selflearn.pgp.train import TrainConfig, heldout_nonterminal_pairs, pair_accuracy, split_rows
    from selflearn.plan.history import HistoryBatch

    path = data or ck.dataset.get("path")
    if not path or not Path(path).exists():
        recorded = (ck.extra.get("heldout") or {}).get("acc_nt")
        if isinstance(recorded, (int, float)):
            return float(recorded), "as recorded at training (dataset not found)"
        return float("nan"), "dataset not found (give --data)"
    ds = HistoryBatch.load(path)
    episodes = (ck.dataset.get("summary") or {}).get("episodes")  # a model trained on the first N episodes
    if isinstance(episodes, int) and episodes < ds.n_episodes:
        ds = ds.subset_episodes(episodes)
    cfg = TrainConfig(method="pgp", seed=int(ck.train.get("seed", 0)),
                      heldout_fraction=float(ck.train.get("heldout_fraction", 0.1)),
                      heldout_pairs=int(ck.train.get("heldout_pairs", 1024)))
    split = split_rows(ds, cfg)
    pairs = heldout_nonterminal_pairs(ds, split.heldout, cfg)
    if pairs is None:
        return float("nan"), "no non-terminal success node in the held-out episodes"
    acc = pair_accuracy(ck.model, ds, pairs)
    where = "training data (too little to hold out)" if split.heldout_is_train else \
        f"{len(np.unique(ds.episode[split.heldout]))} held-out episodes"
    return acc["acc"], f"{len(pairs)} pairs of {where}"


def probe(model_dir: str | Path, episodes: int | None = None, seed: int = FIRST_SEED, sims: int = 50,
          proposals: int = 64, points: int = 50, max_episodes: int = 100, data: str | None = None,
          method: str = "pgp", domain: str | None = None, log=print) -> dict[str, Any]:
    """Run the probe (module docstring); returns its figures, logging a line per episode."""
    import torch

    torch.set_num_threads(1)
    from selflearn.core.errors import UserError
    from selflearn.partB import evaluator as planning
    from selflearn.pgp.guides import load_guide_checkpoint
    from selflearn.pgp.networks import FastEncoder
    from selflearn.plan.episode import run_episode

    ck = load_guide_checkpoint(model_dir, method)
    model = ck.model.eval()
    domain = domain or ck.dataset.get("domain")
    if not isinstance(domain, str) or not domain.startswith("fetch"):
        raise UserError(f"the probe reads placements of an object-fetching domain; the model was trained on "
                        f"{domain!r} (give --domain)")
    from selflearn.envs.fetch.guide import place_feasible
    from selflearn.envs.fetch.scene import PLACE

    dom = planning.get_domain(domain)
    params = planning.domain_params(domain, None, sims)
    guide = planning.make_guide({"planner": "pomcpow"}, dom, params)  # the domain's own samplers (FetchGuide)
    fast = FastEncoder(model)
    rng = np.random.default_rng(seed)
    pol: dict[str, list[float]] = {k: [] for k in ("spread", "spread_u", "goal", "goal_u", "feas", "feas_u")}
    within, pos_all, neg_all = [], [], []
    n_points = n_trees = 0
    ran = 0
    start = time.perf_counter()
    limit = episodes if episodes is not None else max_episodes
    pmodel, _ = dom.sample_problem(np.random.default_rng(0))  # the action box, goal and image size
    low, high = np.asarray(pmodel.action_low, float), np.asarray(pmodel.action_high, float)
    goal = np.asarray(pmodel.goal, float)
    r = pmodel.image ** 2
    for k in range(limit):
        if episodes is None and len(pol["spread"]) >= points:
            break
        ep = run_episode(dom, seed + k, params, guide, record=True)
        ran += 1
        sim = ep.simulated
        for t in range(ep.steps):
            n_points += 1
            # the value: the tree's distinct non-terminal nodes, success subtree or not
            if sim is not None and len(sim):
                rows, depth, ok = tree_nodes(sim, t)
                if len(rows):
                    v = node_values(model, sim, rows, depth)
                    pos_all.append(v[ok])
                    neg_all.append(v[~ok])
                    if ok.any() and (~ok).any():
                        within.append(auc(v[ok], v[~ok]))
                        n_trees += 1
            # the policy: at decision points with the hand full
            if ep.observations[t][2 * r] <= 0.5:
                continue
            s = ep.states[t]
            if not np.isfinite(s).all():
                continue
            state = fast.encode(ep.goal, ep.actions[:t], ep.observations[:t + 1])
            A = fast.decode(state[0], rng.standard_normal((proposals, model.vae.latent_dim))).astype(float)
            A = np.clip(A, low, high)
            A[:, 0] = PLACE
            U = np.asarray(pmodel.sample_policy_actions(proposals, rng), float)
            pol["spread"].append(spread(A))
            pol["spread_u"].append(spread(U))
            pol["goal"].append(float(in_goal(A, goal).mean()))
            pol["goal_u"].append(float(in_goal(U, goal).mean()))
            pol["feas"].append(float(place_feasible(s, A).mean()))
            pol["feas_u"].append(float(place_feasible(s, U).mean()))
        log(f"episode seed {seed + k}: {ep.steps} steps, {'success' if ep.success else 'failure'}; "
            f"{len(pol['spread'])} hand-full decision points so far")
    mean = {k: float(np.mean(v)) if v else float("nan") for k, v in pol.items()}
    pos = np.concatenate(pos_all) if pos_all else np.zeros(0)
    neg = np.concatenate(neg_all) if neg_all else np.zeros(0)
    acc_nt, acc_note = heldout_nonterminal_accuracy(ck, data)
    out = dict(model=str(model_dir), method=method, domain=domain, first_seed=seed, episodes=ran, sims=sims,
               proposals=proposals, decision_points=n_points, hand_full_points=len(pol["spread"]),
               spread_cm=100 * mean["spread"], uniform_spread_cm=100 * mean["spread_u"],
               spread_ratio=mean["spread"] / mean["spread_u"] if mean["spread_u"] > 0 else float("nan"),
               goal_share=mean["goal"], uniform_goal_share=mean["goal_u"],
               feasible_share=mean["feas"], uniform_feasible_share=mean["feas_u"],
               heldout_nonterminal_accuracy=acc_nt, heldout_note=acc_note,
               auc_within_tree=float(np.mean(within)) if within else float("nan"), trees_with_both=n_trees,
               auc_pooled=auc(pos, neg), success_nodes=int(len(pos)), failure_nodes=int(len(neg)),
               seconds=time.perf_counter() - start)
    out["targets"] = dict(spread=bool(out["spread_ratio"] >= 0.30),
                          feasible=bool(out["feasible_share"] > out["uniform_feasible_share"]),
                          auc=bool(out["auc_within_tree"] >= 0.75))
    return out


def report(r: dict[str, Any]) -> str:
    def f(x, fmt="{:.3f}"):
        return "n/a" if not (isinstance(x, (int, float)) and math.isfinite(x)) else fmt.format(x)

    ok = lambda b: "met" if b else "missed"  # noqa: E731
    t = r["targets"]
    return "\n".join([
        f"model {r['model']} ({r['method']}, {r['domain']}): {r['episodes']} fresh episodes from seed {r['first_seed']} "
        f"(unguided POMCPOW at {r['sims']} simulations, the domain's samplers), {r['decision_points']} decision points, "
        f"{r['hand_full_points']} with the hand full, {r['proposals']} proposals each",
        f"  x/y spread: proposals {f(r['spread_cm'], '{:.1f}')} cm, uniform {f(r['uniform_spread_cm'], '{:.1f}')} cm, "
        f"ratio {f(r['spread_ratio'], '{:.2f}')} (target >= 0.30: {ok(t['spread'])})",
        f"  in the goal square: proposals {f(100 * r['goal_share'], '{:.1f}')} %, uniform "
        f"{f(100 * r['uniform_goal_share'], '{:.1f}')} %",
        f"  feasible in the true state: proposals {f(100 * r['feasible_share'], '{:.1f}')} %, uniform "
        f"{f(100 * r['uniform_feasible_share'], '{:.1f}')} % (target: above uniform: {ok(t['feasible'])})",
        f"  held-out non-terminal preference accuracy: {f(r['heldout_nonterminal_accuracy'])} ({r['heldout_note']})",
        f"  AUC of V, success vs failure subtree nodes: within trees {f(r['auc_within_tree'])} over "
        f"{r['trees_with_both']} trees (target >= 0.75: {ok(t['auc'])}), pooled {f(r['auc_pooled'])} "
        f"({r['success_nodes']} success, {r['failure_nodes']} failure nodes)",
        f"  {r['seconds']:.0f} s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help="a PGP model folder (or a models folder holding pgp/)")
    ap.add_argument("--method", default="pgp", choices=("pgp", "sf-pgp", "igp"))
    ap.add_argument("--episodes", type=positive_int, default=None,
                    help="fresh episodes (default: until --points hand-full decision points)")
    ap.add_argument("--seed", type=int, default=FIRST_SEED, help="first episode seed (keep apart from the data's)")
    ap.add_argument("--sims", type=positive_int, default=50, help="simulations per step of the probe's episodes")
    ap.add_argument("--proposals", type=positive_int, default=64)
    ap.add_argument("--points", type=positive_int, default=50)
    ap.add_argument("--max-episodes", type=positive_int, default=100)
    ap.add_argument("--data", default=None, help="the model's dataset (default: the path its checkpoint records)")
    ap.add_argument("--domain", default=None, help="default: the model's dataset's domain")
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args()
    if args.seed < 0:
        ap.error("argument --seed: must be >= 0")
    r = probe(args.model, args.episodes, args.seed, args.sims, args.proposals, args.points, args.max_episodes,
              args.data, args.method, args.domain, log=lambda line: print(line, file=sys.stderr))
    print(report(r))
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1))


if __name__ == "__main__":
    bench_args.run(main)
