"""One PGP training step on image observations: each distinct image through the CNN once, against every
position through it (the code before), side by side in one process.

A batch of 128 preference pairs reads 256 histories x up to 9 positions of 2 x 32 x 32 images; the
histories of one search tree share their executed prefix and many nodes, and the padding is one zero
image, so only about a third of the positions hold distinct images. This script collects (or reuses) a
small fetching dataset, then alternates the two ways of encoding for ``--repeats`` rounds of ``--steps``
gradient steps each (same batches, same model, one torch thread) and prints the median seconds per step,
their ratio and the distinct share of the positions.

    .venv/bin/python benchmarks/pgp_train_step.py [--data FILE] [--domain fetch-known] [--episodes 20]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

import bench_args
from bench_args import positive_int, planning_domain


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="results/bench-train-step/histories.npz")
    ap.add_argument("--domain", type=planning_domain, default="fetch-known")
    ap.add_argument("--episodes", type=positive_int, default=20)
    ap.add_argument("--steps", type=positive_int, default=10)
    ap.add_argument("--repeats", type=positive_int, default=3)
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from selflearn.partB import pipeline as P
    from selflearn.pgp import train as T
    from selflearn.pgp.networks import GuideModel
    from selflearn.plan.history import HistoryBatch

    path = Path(args.data)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        P.collect(path, args.episodes, 100, P.COLLECT_SEED, 2, args.domain)
    ds = HistoryBatch.load(path)
    cfg = T.TrainConfig(method="pgp")
    torch.manual_seed(0)
    model = GuideModel(T.net_config_for(ds, cfg.net))
    if model.net.obs_enc is None:
        raise SystemExit(f"{args.domain} has no image observations: nothing to compare")
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    sampler, keep = P.policy_actions(args.domain)
    split = T.split_rows(ds, cfg)
    rng = np.random.default_rng(0)
    pairs = [T.PairSampler(ds, split.train, "pgp", 0.5, rng).sample(cfg.batch_pairs) for _ in range(args.steps)]
    ds.observation_ids()  # computed once per dataset (timed apart below)

    every_position = T._encode_nodes

    def encode_all(model_, ds_, hist, t):  # the code before: every position through the CNN
        g, a, o = ds_.gather(hist, int(t.max()))
        z = model_.net.encode(torch.from_numpy(g), torch.from_numpy(a), torch.from_numpy(o))
        idx, tt = torch.arange(len(hist)), torch.from_numpy(t)
        return z[idx, tt + 1], z[idx, tt], torch.from_numpy(a)[idx, tt]

    def run(encode) -> float:
        T._encode_nodes = encode
        gen = torch.Generator().manual_seed(0)
        start = time.perf_counter()
        for p in pairs:
            loss, _ = T._pgp_step(model, ds, None, cfg, sampler, np.random.default_rng(1), gen, p, keep)
            T._gradient_step(model, opt, loss)
        return (time.perf_counter() - start) / len(pairs)

    times = {"distinct": [], "every": []}
    for _ in range(args.repeats):
        times["distinct"].append(run(every_position))
        times["every"].append(run(encode_all))
    T._encode_nodes = every_position
    p = pairs[0]
    hist, t = np.concatenate([p.hist_i, p.hist_j]), np.concatenate([p.t_i, p.t_j])
    _, _, distinct, index = ds.gather_distinct(hist, int(t.max()))
    fresh = HistoryBatch.load(path)
    start = time.perf_counter()
    fresh.observation_ids()
    ids_s = time.perf_counter() - start
    d, e = statistics.median(times["distinct"]), statistics.median(times["every"])
    print(f"{args.domain}: {len(ds)} histories; a batch of {cfg.batch_pairs} pairs holds {len(distinct)} distinct images "
          f"in {index.size} positions ({100 * len(distinct) / index.size:.0f} %)")
    print(f"seconds per PGP training step (median of {args.repeats} x {args.steps}): distinct images {d:.3f}, "
          f"every position {e:.3f}; ratio {e / d:.2f}x")
    print(f"observation ids of the whole dataset (once per training run): {ids_s:.1f} s")


if __name__ == "__main__":
    bench_args.run(main)
