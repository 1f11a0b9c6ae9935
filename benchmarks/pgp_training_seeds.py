"""PGP at few simulations against unguided POMCPOW at many, over several training seeds (issue 14, item 6).

One PGP model is one draw of the training noise (initial weights, batches, VAE noise). This benchmark
trains PGP with several training seeds on the same data, evaluates each at ``--pgp-sims`` simulations per
step and unguided POMCPOW at ``--pomcpow-sims`` on the same ``--eval-episodes`` paired seeds, and prints:

* per training seed: the model's training (best step, steps run, early stopping, held-out accuracy) and
  the paired verdict "PGP@10 at least as successful as POMCPOW@100" (paired bootstrap over the episode
  seeds, McNemar, ``selflearn.runs.stats``);
* pooled: per episode seed, PGP's success averaged over the training seeds against POMCPOW's, with the
  paired bootstrap over episode seeds (the training seeds are too few to resample; their spread is
  printed beside it).

    .venv/bin/python benchmarks/pgp_training_seeds.py --out RUN [--domain lightdark] [--train-seeds 0,1,2]
        [--episodes 100] [--eval-episodes 300] [--workers 2] [--json]

The data are the pipeline's (``partB.pipeline.collect``: unguided POMCPOW at 100 simulations, seeds from
100000, so no evaluation seed is in the data), the models the pipeline's defaults with ``seed`` set; a
rerun reuses the data, the models and every stored episode under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import bench_args
from bench_args import positive_int, planning_domain, seed_list


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--domain", type=planning_domain, default="lightdark")
    ap.add_argument("--train-seeds", type=seed_list, default="0,1,2")
    ap.add_argument("--episodes", type=positive_int, default=100, help="planning episodes of data")
    ap.add_argument("--eval-episodes", type=positive_int, default=300, help="paired episode seeds (0..N-1)")
    ap.add_argument("--pgp-sims", type=positive_int, default=10)
    ap.add_argument("--pomcpow-sims", type=positive_int, default=100)
    ap.add_argument("--workers", type=positive_int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from selflearn.partB import evaluator as planning
    from selflearn.partB import pipeline as P
    from selflearn.runs import stats
    from selflearn.partB import verdicts as V
    from selflearn.runs.executor import make_executor
    from selflearn.runs.store import ResultsStore
    from selflearn.plan.history import HistoryBatch

    out = Path(args.out)
    seeds = args.train_seeds
    data = out / "data" / "histories.npz"
    t0 = time.perf_counter()
    if not data.exists() or HistoryBatch.load(data).n_episodes < args.episodes:
        data.parent.mkdir(parents=True, exist_ok=True)
        P.collect(data, args.episodes, 100, P.COLLECT_SEED, args.workers, args.domain)
    collect_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    models = {s: out / "models" / f"pgp-seed{s}" for s in seeds}
    todo = [dict(data=str(data), episodes=args.episodes, method="pgp", out=str(m), seed=s, train={})
            for s, m in models.items() if not (m / "model.safetensors").exists()]
    for info in P._train_parallel(todo, args.workers, None, progress=True):
        print(f"trained {info['dir']}: best step {info['best_step']} of {info['steps_run']}, "
              f"early stopping {'fired' if info['stopped_early'] else 'did not fire'}, {info['seconds']:.0f} s")
    train_s = time.perf_counter() - t0
    training = {}
    for s, m in models.items():
        extra = json.loads((m / "config.json").read_text()).get("extra", {})
        training[s] = dict(best_step=extra.get("best_step"), steps_run=extra.get("steps_run"),
                           stopped_early=extra.get("stopped_early"), heldout_acc=extra.get("heldout", {}).get("acc"))

    t0 = time.perf_counter()
    E = args.eval_episodes
    params = planning.domain_params(args.domain)
    base = planning.plan_configs(args.domain, "pomcpow", [args.pomcpow_sims], E, 0, params)
    learned = {s: planning.plan_configs(args.domain, "pgp", [args.pgp_sims], E, 0, params, m) for s, m in models.items()}
    with ResultsStore(out / "results.sqlite") as store:
        planning.evaluate(store, base + [c for cs in learned.values() for c in cs], make_executor(args.workers),
                          show_progress=True, description="episodes")
        base_t = V.outcomes(store, base)[("pomcpow", args.pomcpow_sims)]
        tables = {s: V.outcomes(store, cs)[("pgp", args.pgp_sims)] for s, cs in learned.items()}
    eval_s = time.perf_counter() - t0

    ep = sorted(base_t)
    b = np.array([float(base_t[i]["success"]) for i in ep])
    rows = []
    for s in seeds:
        a = np.array([float(tables[s][i]["success"]) for i in ep])
        _, _, v = stats.compare_success(a, b)
        rows.append(dict(train_seed=s, pgp=100 * a.mean(), pomcpow=100 * b.mean(), verdict=str(v), **training[s]))
    A = np.array([[float(tables[s][i]["success"]) for s in seeds] for i in ep])
    pooled_iv = stats.paired_bootstrap(A, np.repeat(b[:, None], len(seeds), axis=1))
    pooled = stats.verdict(pooled_iv, True, 100.0, "points")
    per_seed = [100 * A[:, k].mean() for k in range(len(seeds))]
    result = dict(domain=args.domain, episodes=args.episodes, eval_episodes=E, pgp_sims=args.pgp_sims,
                  pomcpow_sims=args.pomcpow_sims, rows=rows, pooled=str(pooled), pooled_label=pooled.label,
                  pgp_by_training_seed=per_seed, seconds=dict(collect=collect_s, train=train_s, evaluate=eval_s))
    if args.json:
        print(json.dumps(result, indent=1, default=str))
        return
    print(f"\n{args.domain}: PGP@{args.pgp_sims} (trained on {args.episodes} episodes) against POMCPOW@{args.pomcpow_sims}, "
          f"{len(ep)} paired episode seeds (0..{ep[-1]})\n")
    print("| training seed | best step / run | early stop | held-out acc | PGP % | POMCPOW % | paired verdict |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['train_seed']} | {r['best_step']} / {r['steps_run']} | {r['stopped_early']} | "
              f"{r['heldout_acc'] if r['heldout_acc'] is None else round(r['heldout_acc'], 3)} | {r['pgp']:.1f} | "
              f"{r['pomcpow']:.1f} | {r['verdict']} |")
    print(f"\npooled over the {len(seeds)} training seeds (PGP's success per episode seed averaged over them; "
          f"training seeds range {min(per_seed):.1f}-{max(per_seed):.1f} %): {pooled}")
    print(f"time: collect {collect_s:.0f} s, train {train_s:.0f} s, evaluate {eval_s:.0f} s")


if __name__ == "__main__":
    bench_args.run(main)
