"""Env steps per second: selflearn vs Stable-Baselines3, side by side at the same settings.

Settings (issue 2): train every env step, batch 64, hidden [64, 64], one torch thread, learning starts
after 1000 steps; DQN on CartPole-v1 and DDPG on Pendulum-v1. Each measurement runs in its own
subprocess (fresh interpreter, one thread), ours and SB3's alternating, ``--repeats`` times; the median
steps/s of each and the ratio are printed.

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
    result = train(config)
    return result["env_steps"] / result["seconds"]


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
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - start)


def measure(which: str, case: str, steps: int) -> float:
    """Run one measurement in a fresh single-threaded interpreter."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    code = (f"import torch; torch.set_num_threads(1); import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
            f"import throughput as t; print(t.{which}({case!r}, {steps}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    return float(out.stdout.strip().splitlines()[-1])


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
        m, s = statistics.median(mine), statistics.median(theirs)
        env_id, method, explore = CASES[case]
        rows.append(dict(case=f"{method.upper()} on {env_id}", ours=m, sb3=s, ratio=m / s,
                         ours_all=[round(x) for x in mine], sb3_all=[round(x) for x in theirs]))
        print(f"{method.upper():5s} {env_id:13s} selflearn {m:7.0f} steps/s  SB3 {s:7.0f} steps/s  ratio {m / s:4.2f}x  "
              f"(runs: ours {rows[-1]['ours_all']}, sb3 {rows[-1]['sb3_all']})", flush=True)
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
