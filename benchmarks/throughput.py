"""Env steps per second: selflearn vs Stable-Baselines3, side by side at the same settings.

Settings (issue 2): train every env step, batch 64, hidden [64, 64], one torch thread, learning starts
after 1000 steps; DQN on CartPole-v1 and DDPG on Pendulum-v1. Each measurement runs in its own
subprocess (fresh interpreter, one thread), ours (written-out backward), ours with ``backward="autograd"``
(the same flat buffers, the same fused Adam, only the gradient computed by torch's autograd) and SB3's
alternating, ``--repeats`` times; the median steps/s of each and the ratios are printed, per wall-clock
second and per CPU second of the process (the second is the fairer figure on a machine that other jobs
share). ``manual / autograd`` is how much of the speed the written-out backward gives.

SB3 runs our algorithm's settings (see ``sb3``: lr, gamma, soft tau 1e-3 after every update with
``target_update_interval=1``, epsilon schedule, OU theta/sigma/dt, network, batch, buffer, learning
starts, train frequency, gradient steps). Differences that remain: SB3's DQN clips the gradient norm at
10 (``max_grad_norm``; ours does not clip); SB3's DDPG squashes the actor with tanh and rescales to the
env's bounds, as ours does, but adds the OU noise to the rescaled action's [-1, 1] form before clipping,
as ours; SB3 evaluates nothing during ``learn`` (ours runs ``eval_episodes=1`` greedy episode at the
end, included in its time); the random streams differ.

``--before SRC`` adds a fourth peer: ours as it was in another source tree (e.g. ``git worktree add
OLD_TREE HEAD~1``, then ``--before OLD_TREE/src``), to check that a change kept the speed.

    python benchmarks/throughput.py [--steps 6000] [--repeats 3] [--no-sb3] [--before SRC]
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


def ours(case: str, steps: int, backward: str = "manual") -> float:
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train

    env, method, explore = CASES[case]
    extra = {} if backward == "manual" else {"backward": backward}   # the default: any source tree runs it
    config = RunConfig(env=env, method=method, explore=explore, steps=steps, batch_size=64, hidden=(64, 64),
                       learning_starts=LEARNING_STARTS, train_freq=1, eval_episodes=1, capacity=100_000, seed=0, **extra)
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
    # SB3 set to our algorithm's settings (the paper's, section 5.2): lr 1e-3, gamma 0.98, a soft target
    # update with tau 1e-3 after every update, [64, 64], batch 64, 100k buffer, learning starts 1000, one
    # gradient step per env step; DQN's epsilon 1.0 -> 0.05 linearly over 5000 steps (ours: EG's default);
    # DDPG's OU noise theta 0.15, sigma 0.3, dt 1 on the [-1, 1] action (ours: OU's defaults).
    common = dict(learning_starts=LEARNING_STARTS, train_freq=1, gradient_steps=1, batch_size=64, buffer_size=100_000,
                  learning_rate=1e-3, gamma=0.98, tau=1e-3,
                  policy_kwargs=dict(net_arch=[64, 64]), seed=0, verbose=0, device="cpu")
    if method == "dqn":
        model = DQN("MlpPolicy", env, target_update_interval=1, exploration_initial_eps=1.0, exploration_final_eps=0.05,
                    exploration_fraction=min(1.0, 5000 / steps), **common)
    else:
        noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.3 * np.ones(1), theta=0.15, dt=1.0)
        model = DDPG("MlpPolicy", env, action_noise=noise, **common)
    start, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - start), steps / (time.process_time() - cpu)


def ours_autograd(case: str, steps: int) -> float:
    return ours(case, steps, backward="autograd")


def before(case: str, steps: int) -> float:
    """Ours from the ``--before`` source tree (the subprocess imports selflearn from there; the default
    backward, so that a tree without the ``backward`` key runs too)."""
    return ours(case, steps)


def measure(which: str, case: str, steps: int, src: str | None = None) -> tuple[float, float]:
    """Run one measurement in a fresh single-threaded interpreter: (steps per wall second, per CPU second).
    ``src``: import selflearn from this source tree instead of the installed one."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if src is not None:
        env["PYTHONPATH"] = os.path.abspath(src)
    code = (f"import torch; torch.set_num_threads(1); import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
            f"import throughput as t; print(t.{which}({case!r}, {steps}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    wall, cpu = out.stdout.strip().splitlines()[-1].strip("()").split(",")
    return float(wall), float(cpu)


def _median(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return statistics.median(x for x, _ in runs), statistics.median(c for _, c in runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cases", default="dqn,ddpg")
    parser.add_argument("--no-sb3", action="store_true", help="only ours: written-out backward vs autograd")
    parser.add_argument("--before", metavar="SRC", help="also measure ours from this source tree (the code before a change)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    which = ("ours", "ours_autograd") + (() if args.no_sb3 else ("sb3",)) + (("before",) if args.before else ())
    rows = []
    for case in args.cases.split(","):
        runs: dict[str, list[tuple[float, float]]] = {w: [] for w in which}
        for _ in range(args.repeats):
            for w in which:                         # alternating, so that every peer meets the same load
                runs[w].append(measure(w, case, args.steps, args.before if w == "before" else None))
        med = {w: _median(r) for w, r in runs.items()}
        env_id, method, _ = CASES[case]
        row = dict(case=f"{method.upper()} on {env_id}", **{w: med[w][0] for w in which},
                   **{f"{w}_cpu": med[w][1] for w in which}, **{f"{w}_all": [round(x) for x, _ in runs[w]] for w in which})
        row["manual_over_autograd"] = med["ours"][0] / med["ours_autograd"][0]
        row["manual_over_autograd_cpu"] = med["ours"][1] / med["ours_autograd"][1]
        line = (f"{method.upper():5s} {env_id:13s} manual {med['ours'][0]:7.0f} steps/s  autograd "
                f"{med['ours_autograd'][0]:7.0f}  manual/autograd {row['manual_over_autograd']:4.2f}x "
                f"(CPU {row['manual_over_autograd_cpu']:4.2f}x)")
        if "sb3" in med:
            for w in ("ours", "ours_autograd"):
                row[f"{w}_over_sb3"] = med[w][0] / med["sb3"][0]
                row[f"{w}_over_sb3_cpu"] = med[w][1] / med["sb3"][1]
            line += (f"  | SB3 {med['sb3'][0]:7.0f}: manual/SB3 {row['ours_over_sb3']:4.2f}x "
                     f"(CPU {row['ours_over_sb3_cpu']:4.2f}x), autograd/SB3 {row['ours_autograd_over_sb3']:4.2f}x "
                     f"(CPU {row['ours_autograd_over_sb3_cpu']:4.2f}x)")
        if "before" in med:
            row["ours_over_before"] = med["ours"][0] / med["before"][0]
            row["ours_over_before_cpu"] = med["ours"][1] / med["before"][1]
            line += (f"  | before {med['before'][0]:7.0f}: now/before {row['ours_over_before']:4.2f}x "
                     f"(CPU {row['ours_over_before_cpu']:4.2f}x)")
        line += "  (wall runs: " + ", ".join(f"{w} {row[f'{w}_all']}" for w in which) + ")"
        rows.append(row)
        print(line, flush=True)
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
