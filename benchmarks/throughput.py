"""Env steps per second: selflearn vs Stable-Baselines3, side by side at the same settings.

Settings (issue 2): train every env step, batch 64, hidden [64, 64], one torch thread, learning starts
after 1000 steps; DQN on CartPole-v1 and DDPG on Pendulum-v1. Each measurement runs in its own
subprocess (fresh interpreter, one thread), ours and SB3's alternating, ``--repeats`` times; the median
steps/s of each and the ratio are printed, per wall-clock second and per CPU second of the process (the
second is the fairer figure on a machine that other jobs share).

    python benchmarks/throughput.py [--steps 6000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

CASES = {"dqn": ("CartPole-v1", "dqn", "eg"), "ddpg": ("Pendulum-v1", "ddpg", "ou")}
LEARNING_STARTS = 1000


def ours(case: str, steps: int) -> float:
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train

    env, method, explore = CASES[case]
    config = RunConfig(env=env, method=method, explore=explore, steps=steps, batch_size=64, hidden=(64, 64),
                       learning_starts=LEARNING_STARTS, train_freq=1, eval_episodes=1, capacity=100_000, seed=0)
    cpu = time.process_time()
    result = train(config)
    cpu = time.process_time() - cpu
    return result["env_steps"] / result["seconds"], result["env_steps"] / cpu


def sb3(case: str, steps: int) -> float:
    import gymnasium as gym
    from stable_baselines3 import DDPG, DQN
    from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
    import numpy as np

    env_id, method, _ = CASES[case]
    env = gym.make(env_id)
    common = dict(learning_starts=LEARNING_STARTS, train_freq=1, gradient_steps=1, batch_size=64, buffer_size=100_000,
                  policy_kwargs=dict(net_arch=[64, 64]), seed=0, verbose=0, device="cpu")
    if method == "dqn":
        model = DQN("MlpPolicy", env, **common)
    else:
        noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.3 * np.ones(1))
        model = DDPG("MlpPolicy", env, action_noise=noise, **common)
    start, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def measure(which: str, case: str, steps: int) -> tuple[float, float]:
    """Run one measurement in a fresh single-threaded interpreter: (steps per wall second, per CPU second)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    code = (f"import torch; torch.set_num_threads(1); import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
            f"import throughput as t; print(t.{which}({case!r}, {steps}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    wall, cpu = out.stdout.strip().splitlines()[-1].strip("()").split(",")
    return float(wall), float(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", default="dqn,ddpg")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    for case in args.cases.split(","):
        mine, theirs = [], []
        for _ in range(args.repeats):
            mine.append(measure("ours", case, args.steps))
            theirs.append(measure("sb3", case, args.steps))
        m, s = statistics.median(x for x, _ in mine), statistics.median(x for x, _ in theirs)
        mc, sc = statistics.median(c for _, c in mine), statistics.median(c for _, c in theirs)
        env_id, method, explore = CASES[case]
        rows.append(dict(case=f"{method.upper()} on {env_id}", ours=m, sb3=s, ratio=m / s, ours_cpu=mc, sb3_cpu=sc,
                         ratio_cpu=mc / sc, ours_all=[round(x) for x, _ in mine], sb3_all=[round(x) for x, _ in theirs]))
        print(f"{method.upper():5s} {env_id:13s} selflearn {m:7.0f} steps/s  SB3 {s:7.0f} steps/s  ratio {m / s:4.2f}x  "
              f"| per CPU-second: {mc:7.0f} vs {sc:7.0f}, ratio {mc / sc:4.2f}x  "
              f"(wall runs: ours {rows[-1]['ours_all']}, sb3 {rows[-1]['sb3_all']})", flush=True)
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
