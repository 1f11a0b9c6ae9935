"""What the protocol checks of user code cost (issue 31), measured side by side in one run.

    python benchmarks/checks_cost.py [--before SRC] [--episodes 20] [--sims 100] [--rounds 3] [--steps 20000]

* **Planning** (``plan.contract``: a domain's members checked once per problem and per executed step): the
  wall time of ``--episodes`` light-dark episodes at ``--sims`` simulations, unguided POMCPOW, seeds 0..,
  each round in a fresh one-thread process, alternating this tree and ``--before`` (the ``src`` folder of a
  checkout without the checks, e.g. ``git worktree add ../before 845cc02`` and ``--before ../before/src``); the median ratio is printed.
  Without ``--before`` only this tree is timed.
* **Gymnasium envs** (``rl.checked_env.CheckedEnv``, wrapped around every env that is not a built-in one):
  ``--steps`` random-action steps of CartPole-v1, raw and wrapped, in this process; the extra microseconds
  per step are printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from bench_args import positive_int

HERE_SRC = Path(__file__).resolve().parents[1] / "src"

PLAN = """
import time, torch
torch.set_num_threads(1)
from selflearn.plan import get_domain
from selflearn.plan.episode import run_episode
from selflearn.plan.pomcpow import POMCPOWParams
domain = get_domain("lightdark")
t = time.perf_counter()
for seed in range({episodes}):
    run_episode(domain, seed, POMCPOWParams(sims={sims}))
print(time.perf_counter() - t)
"""


def plan_seconds(src: Path, episodes: int, sims: int) -> float:
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", PLAN.format(episodes=episodes, sims=sims)], env=env,
                         capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def env_step_us(steps: int) -> tuple[float, float]:
    import gymnasium as gym

    from selflearn.rl.checked_env import CheckedEnv

    def run(env) -> float:
        env.reset(seed=0)
        env.action_space.seed(0)
        t = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()
        return (time.perf_counter() - t) / steps * 1e6

    raw = gym.make("CartPole-v1", disable_env_checker=True).unwrapped
    wrapped = CheckedEnv(gym.make("CartPole-v1", disable_env_checker=True).unwrapped, "CartPole-v1")
    times = [(run(raw), run(wrapped)) for _ in range(3)]
    return statistics.median(t[0] for t in times), statistics.median(t[1] for t in times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, default=None, help="src folder of a tree without the checks")
    ap.add_argument("--episodes", type=positive_int, default=20)
    ap.add_argument("--sims", type=positive_int, default=100)
    ap.add_argument("--rounds", type=positive_int, default=3)
    ap.add_argument("--steps", type=positive_int, default=20000)
    a = ap.parse_args()
    now, before = [], []
    for _ in range(a.rounds):
        if a.before is not None:
            before.append(plan_seconds(a.before, a.episodes, a.sims))
        now.append(plan_seconds(HERE_SRC, a.episodes, a.sims))
    print(f"planning: {a.episodes} light-dark episodes at {a.sims} sims, median of {a.rounds} rounds: "
          f"{statistics.median(now):.2f} s with the checks", end="")
    if before:
        ratio = statistics.median(n / b for n, b in zip(now, before))
        print(f", {statistics.median(before):.2f} s without; ratio with/without {ratio:.3f}")
    else:
        print()
    raw, wrapped = env_step_us(a.steps)
    print(f"CartPole-v1 step: {raw:.2f} us raw, {wrapped:.2f} us through CheckedEnv (+{wrapped - raw:.2f} us)")


if __name__ == "__main__":
    from bench_args import run

    run(main)
