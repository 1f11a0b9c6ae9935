"""CPU microseconds per ``update()`` of DQN and DDPG, the variants interleaved in one process.

Variants of the same update on the same batch and networks ([64, 64], batch 64): the written-out backward
with the fused Adam kernel (the default), the written-out backward with the public
``torch.optim.adam.adam(fused=True)`` wrapper around the same kernel, and ``backward="autograd"``. Each
round runs every variant for ``--updates`` updates (thread CPU time), ``--rounds`` rounds; medians and
ratios to the default are printed. Interleaving in one process keeps a shared machine's load the same
for every variant.

    python benchmarks/flat_update.py [--updates 300] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from selflearn.rl.memory.base import Batch
from selflearn.rl.methods import DDPG, DQN
from selflearn.rl.methods import networks

CASES = {"dqn": (DQN, 4, 2, True), "ddpg": (DDPG, 3, 1, False)}  # CartPole's and Pendulum's sizes


def random_batch(rng: np.random.Generator, n: int, obs_dim: int, act: int, discrete: bool) -> Batch:
    action = rng.integers(0, act, n) if discrete else rng.uniform(-1, 1, (n, act)).astype(np.float32)
    return Batch(obs=rng.normal(size=(n, obs_dim)).astype(np.float32), action=action,
                 reward=rng.normal(size=n).astype(np.float32), next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
                 done=np.zeros(n, np.float32), weights=np.ones(n, np.float32), indices=np.arange(n))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    kernel = networks._FUSED_ADAM_KERNEL
    for case, (cls, obs_dim, act, discrete) in CASES.items():
        batch = random_batch(np.random.default_rng(0), 64, obs_dim, act, discrete)
        methods = {"written-out, fused kernel": cls(obs_dim, act), "written-out, public adam()": cls(obs_dim, act),
                   "autograd, fused kernel": cls(obs_dim, act, backward="autograd")}
        times: dict[str, list[float]] = {k: [] for k in methods}
        for _ in range(args.rounds):
            for name, method in methods.items():
                networks._FUSED_ADAM_KERNEL = None if "public" in name else kernel
                for _ in range(20):
                    method.update(batch)                       # warm up
                start = time.thread_time()
                for _ in range(args.updates):
                    method.update(batch)
                times[name].append((time.thread_time() - start) / args.updates * 1e6)
        networks._FUSED_ADAM_KERNEL = kernel
        base = statistics.median(times["written-out, fused kernel"])
        for name, ts in times.items():
            med = statistics.median(ts)
            print(f"{case.upper():5s} {name:28s} {med:7.1f} us per update  ({med / base:4.2f}x the default)", flush=True)


if __name__ == "__main__":
    main()
