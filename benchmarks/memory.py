"""Replay memory cycles per second: ours (PPROP, PRANK, EXPR) side by side with cpprb (C++).

One *cycle* is what the trainer does per env step with a prioritized memory: add one transition,
sample a batch of 64 (indices + importance weights + the transition arrays), and update the 64
priorities with new |TD errors|. Capacity 100k, memory pre-filled to capacity (so the ring buffer
overwrites), transitions of a 4-float observation (CartPole-sized), alpha 0.6, beta annealed from 0.4.
cpprb's ``PrioritizedReplayBuffer`` is the peer (proportional, sum-tree, C++); its uniform
``ReplayBuffer`` is shown for EXPR. Rounds alternate between the memories; the median of ``--rounds``
is printed with the ratio ours / cpprb. Rates are per CPU second of the process (``time.process_time``),
which other jobs on a shared machine disturb far less than wall time.

    python benchmarks/memory.py [--cycles 20000] [--rounds 3] [--capacity 100000]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from gymnasium import spaces

from selflearn.rl.memory.base import ReplayMemory, UniformSampler
from selflearn.rl.memory.prioritized import ProportionalSampler, RankSampler

OBS_DIM = 4
BATCH = 64


def ours(kind: str, capacity: int, cycles: int, seed: int = 0) -> float:
    sampler = {"pprop": lambda: ProportionalSampler(capacity, total_steps=capacity + cycles),
               "prank": lambda: RankSampler(capacity, total_steps=capacity + cycles),
               "expr": UniformSampler}[kind]()
    memory = ReplayMemory(spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32), spaces.Discrete(2), capacity,
                          sampler=sampler, seed=seed)
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((1024, OBS_DIM)).astype(np.float32)
    for i in range(capacity):  # fill: every slot once
        memory.add(obs[i % 1024], i % 2, 1.0, obs[(i + 1) % 1024], False)
    td = rng.random((256, BATCH))
    memory.sample(BATCH)  # compile / warm up outside the clock
    start = time.process_time()
    for i in range(cycles):
        memory.add(obs[i % 1024], i % 2, 1.0, obs[(i + 1) % 1024], False)
        batch = memory.sample(BATCH)
        memory.update_priorities(batch.indices, td[i % 256])
    return cycles / (time.process_time() - start)


def cpprb(kind: str, capacity: int, cycles: int, seed: int = 0) -> float:
    from cpprb import PrioritizedReplayBuffer, ReplayBuffer

    env_dict = {"obs": {"shape": OBS_DIM}, "act": {"dtype": np.int64}, "rew": {}, "next_obs": {"shape": OBS_DIM},
                "done": {}}
    buffer = PrioritizedReplayBuffer(capacity, env_dict, alpha=0.6) if kind == "pprop" else ReplayBuffer(capacity, env_dict)
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((1024, OBS_DIM)).astype(np.float32)
    for i in range(capacity):
        buffer.add(obs=obs[i % 1024], act=i % 2, rew=1.0, next_obs=obs[(i + 1) % 1024], done=0.0)
    td = rng.random((256, BATCH))
    total = capacity + cycles
    start = time.process_time()
    for i in range(cycles):
        buffer.add(obs=obs[i % 1024], act=i % 2, rew=1.0, next_obs=obs[(i + 1) % 1024], done=0.0)
        if kind == "pprop":
            beta = 0.4 + 0.6 * min(1.0, (capacity + i) / total)  # the same schedule as ours
            batch = buffer.sample(BATCH, beta=beta)
            buffer.update_priorities(batch["indexes"], td[i % 256])
        else:
            buffer.sample(BATCH)
    return cycles / (time.process_time() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20_000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--capacity", type=int, default=100_000)
    args = parser.parse_args()
    cases = [("ours pprop", lambda: ours("pprop", args.capacity, args.cycles)),
             ("cpprb PrioritizedReplayBuffer", lambda: cpprb("pprop", args.capacity, args.cycles)),
             ("ours prank", lambda: ours("prank", args.capacity, args.cycles)),
             ("ours expr", lambda: ours("expr", args.capacity, args.cycles)),
             ("cpprb ReplayBuffer", lambda: cpprb("expr", args.capacity, args.cycles))]
    rates: dict[str, list[float]] = {name: [] for name, _ in cases}
    for _ in range(args.rounds):
        for name, run in cases:
            rates[name].append(run())
    med = {name: statistics.median(r) for name, r in rates.items()}
    print(f"capacity {args.capacity}, batch {BATCH}, {args.cycles} cycles x {args.rounds} rounds "
          f"(add + sample + update priorities; median cycles per CPU second)")
    for name, r in rates.items():
        print(f"  {name:32s} {med[name]:10.0f} cycles/s   (rounds: {', '.join(f'{x:.0f}' for x in r)})")
    peer = med["cpprb PrioritizedReplayBuffer"]
    print(f"ratio ours pprop / cpprb prioritized: {med['ours pprop'] / peer:.2f}x")
    print(f"ratio ours prank / cpprb prioritized: {med['ours prank'] / peer:.2f}x")
    print(f"ratio ours expr  / cpprb uniform:     {med['ours expr'] / med['cpprb ReplayBuffer']:.2f}x")


if __name__ == "__main__":
    main()
