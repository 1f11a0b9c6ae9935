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
100000, so no evaluation seed is in the data), the models the pipeline's defaults with ``seed`` set, in the
pipeline's layout (``OUT/models/seed-K/pgp``, ``partB.pipeline.model_roots``; a folder of an earlier run of
this benchmark, ``OUT/models/pgp-seedK``, is reused as it is); the training is ``pipeline.train_step`` and the
pooling ``partB.verdicts.pool``, the code ``selflearn pgp run --train-seeds`` uses. A rerun reuses the data,
the models and every stored episode under ``--out``.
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
    from selflearn.partB import verdicts as V
    from selflearn.pgp.checkpoint import is_complete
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
    cfg = P.PipelineConfig(out=str(out), domain=args.domain, episodes=args.episodes, planners=("pgp",), study_methods=(),
                           data_sizes=(), train_seeds=tuple(seeds), workers=args.workers)
    models = {s: (out / "models" / f"pgp-seed{s}" if is_complete(out / "models" / f"pgp-seed{s}") else root / "pgp")
              for s, root in P.model_roots(out / "models", seeds).items()}
    P.train_step(cfg, out / "models", data, print, [P.ModelJob("pgp", args.episodes, m, s, cfg.default_phase)
                                                    for s, m in models.items()])
    train_s = time.perf_counter() - t0
    training = {}
    for s, m in models.items():
        extra = P.model_summary(m)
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
        tables = {s: V.outcomes(store, base + cs) for s, cs in learned.items()}
    eval_s = time.perf_counter() - t0

    a_key, b_key = ("pgp", args.pgp_sims), ("pomcpow", args.pomcpow_sims)
    claim = f"PGP@{args.pgp_sims} at least as successful as POMCPOW@{args.pomcpow_sims}"
    rows = []
    for s in seeds:
        c = V.success_claim(tables[s], a_key, b_key, claim)
        t = tables[s]
        ep = sorted(t[b_key])
        rows.append(dict(train_seed=s, pgp=100 * np.mean([float(t[a_key][i]["success"]) for i in ep]),
                         pomcpow=100 * np.mean([float(t[b_key][i]["success"]) for i in ep]), verdict=c["verdict"],
                         **training[s]))
    pooled_table = V.pool([tables[s] for s in seeds])
    ep = sorted(pooled_table[b_key])
    pooled_claim = V.success_claim(pooled_table, a_key, b_key, claim)
    pooled = pooled_claim["verdict"]
    per_seed = [100 * r for r in (V.per_seed_rates(pooled_table, a_key, ep) or [np.mean(
        [float(pooled_table[a_key][i]["success"]) for i in ep])])]
    pooled_label = pooled.split(" (")[0]
    result = dict(domain=args.domain, episodes=args.episodes, eval_episodes=E, pgp_sims=args.pgp_sims,
                  pomcpow_sims=args.pomcpow_sims, rows=rows, pooled=pooled, pooled_label=pooled_label,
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
