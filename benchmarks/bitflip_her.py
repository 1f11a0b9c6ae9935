"""Bit-flip with hindsight replay: DDQN+HER(EXPR) at the HER paper's settings, SB3 side by side, HERGD vs EXPR.

Three parts (``--part``), each prints its figures:

* ``compare``: random-target, goal-conditioned bit-flip at n = 15, the same env-step budget (20k) for
  ours (DDQN + HER(EXPR)) and Stable-Baselines3 2.x (DQN + HerReplayBuffer on its BitFlippingEnv).
  SB3 runs twice: as in SPEC A.6 (train every step, batch 64, [64, 64]) and at exactly our settings.
  Printed: greedy success over 100 test episodes (target within n flips), env steps/s, and ratios.
* ``sweep``: n = 10, 20, 30, 40, 50 (``--n``): train until the greedy success over 100 test episodes
  reaches ``--target`` (0.9) or the per-n time limit passes; printed: best success, env steps and wall
  seconds to reach the target (wall time includes the periodic 100-episode tests).
* ``curriculum``: the paper's curriculum (SPEC A.5) on non-shaped, look-up-table bit-flip (the goal is
  *not* given to the agent) for DDQN + EXPR and DDQN + HERGD(PPROP) (the paper's best discrete entry):
  the largest n each solves, the success rate and the training time.

HER paper settings (Andrychowicz et al. 2017, bit-flipping): one hidden layer of 256 ReLU units, batch
128, Adam lr 1e-3, discount 0.98, HER "future" with k = 4, episodes of n flips. One torch thread. One
update every ``--train-freq`` env steps (the recorded figures use 4 and, for compare, also 1).
Exploration: epsilon-greedy from 1 to 0.02 over the first ``--eps-fraction`` of the budget (compare) or
``--eps-steps`` env steps (sweep). Compare prints speeds per CPU second of the process as well as per
wall second: on a shared machine the former is the robust one.

The runs recorded in docs/benchmarks.md:

    python benchmarks/bitflip_her.py --part compare --steps 20000 --train-freq 4 --seeds 0 1
    python benchmarks/bitflip_her.py --part compare --steps 20000 --train-freq 1 --seeds 0
    python benchmarks/bitflip_her.py --part sweep --n 10 20 30 40 --minutes 6 --train-freq 4
    python benchmarks/bitflip_her.py --part sweep --n 50 --minutes 25 --train-freq 4 [--seeds 1]
    python benchmarks/bitflip_her.py --part curriculum --minutes 12 --max-n 30 [--seeds 1]
    python benchmarks/bitflip_her.py --part curriculum --minutes 10 --combos hergd:expr pprop:expr
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
import torch

HER_PAPER = dict(hidden=(256,), batch_size=128, lr=1e-3, gamma=0.98, her_strategy="future", her_k=4)


def her_config(n: int, steps: int, seed: int, train_freq: int, eps_fraction: float, eps_steps: int | None = None,
               **extra: Any):
    from selflearn.rl.config import RunConfig

    fields = dict(env="bitflip", n_bits=n, target="random", reward="non-shaped", max_episode_steps=n,
                  method="ddqn", memory="her", memory_base="expr", steps=steps, learning_starts=1000,
                  train_freq=train_freq, capacity=1_000_000, explore="eg", epsilon_start=1.0, epsilon_end=0.02,
                  epsilon_decay_steps=eps_steps or max(1, int(eps_fraction * steps)), eval_episodes=100, seed=seed, **HER_PAPER)
    fields.update(extra)
    return RunConfig(**fields)


def greedy_success(agent, env, episodes: int = 100, seed: int = 12345) -> float:
    from selflearn.rl.trainer import evaluate_greedy

    return float(evaluate_greedy(agent, env, episodes, seed=seed)["success_rate"])


# -- compare: ours vs SB3 at n = 15 ------------------------------------------------------------------
def ours_compare(n: int, steps: int, seed: int, train_freq: int, eps_fraction: float) -> dict[str, Any]:
    from selflearn.rl.trainer import Trainer

    trainer = Trainer(her_config(n, steps, seed, train_freq, eps_fraction))
    cpu = time.process_time()
    out = trainer.run()
    cpu = time.process_time() - cpu
    success = greedy_success(trainer.agent, trainer.eval_env)
    return dict(success=success, steps_per_s=out["env_steps"] / out["seconds"], steps_per_cpu_s=out["env_steps"] / cpu)


def sb3_compare(n: int, steps: int, seed: int, net: list[int], batch: int, train_freq: int,
                eps_fraction: float) -> dict[str, Any]:
    from stable_baselines3 import DQN, HerReplayBuffer
    from stable_baselines3.common.envs import BitFlippingEnv

    env = BitFlippingEnv(n_bits=n, continuous=False, max_steps=n)
    model = DQN("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
                learning_rate=1e-3, gamma=0.98, batch_size=batch, buffer_size=1_000_000, learning_starts=1000,
                train_freq=train_freq, gradient_steps=1, exploration_fraction=eps_fraction,
                exploration_initial_eps=1.0, exploration_final_eps=0.02, policy_kwargs=dict(net_arch=net),
                seed=seed, device="cpu", verbose=0)
    start, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    test = BitFlippingEnv(n_bits=n, continuous=False, max_steps=n)
    test.reset(seed=12345)
    wins = 0
    for _ in range(100):
        obs, _ = test.reset()
        for _t in range(n):
            action, _ = model.predict(obs, deterministic=True)
            obs, _r, terminated, truncated, info = test.step(action)
            if terminated or truncated:
                break
        wins += bool(info.get("is_success", False))
    return dict(success=wins / 100, steps_per_s=steps / seconds, steps_per_cpu_s=steps / cpu)


def part_compare(args) -> None:
    n, steps = 15, args.steps
    rows = []
    for seed in args.seeds:
        ours = ours_compare(n, steps, seed, args.train_freq, args.eps_fraction)
        spec = sb3_compare(n, steps, seed, [64, 64], 64, 1, args.eps_fraction)
        same = sb3_compare(n, steps, seed, [256], 128, args.train_freq, args.eps_fraction)
        rows.append((seed, ours, spec, same))
        print(f"seed {seed}: ours success {ours['success']:.0%} {ours['steps_per_cpu_s']:.0f} steps/cpu-s | "
              f"SB3 (SPEC settings) {spec['success']:.0%} {spec['steps_per_cpu_s']:.0f} steps/cpu-s | "
              f"SB3 (our settings) {same['success']:.0%} {same['steps_per_cpu_s']:.0f} steps/cpu-s", flush=True)
    mean = lambda k, i: float(np.mean([r[i][k] for r in rows]))  # noqa: E731
    print(f"\nn = {n}, {steps} env steps, seeds {args.seeds}; greedy success over 100 test episodes; speed in env "
          f"steps per CPU second of the training process (robust on a shared machine) and per wall second")
    labels = [f"ours DDQN+HER(EXPR) [256] batch 128 train_freq {args.train_freq}",
              "SB3 DQN+HER [64,64] batch 64 train_freq 1 (SPEC A.6)",
              f"SB3 DQN+HER [256] batch 128 train_freq {args.train_freq} (ours)"]
    for i, label in enumerate(labels, start=1):
        print(f"  {label:55s} success {mean('success', i):4.0%}  {mean('steps_per_cpu_s', i):6.0f} steps/cpu-s  "
              f"{mean('steps_per_s', i):6.0f} steps/s")
    for key in ("steps_per_cpu_s", "steps_per_s"):
        print(f"  ratio ours / SB3 ({key}): SPEC settings {mean(key, 1) / mean(key, 2):.2f}x, "
              f"our settings {mean(key, 1) / mean(key, 3):.2f}x")


# -- sweep: n = 10 .. 50 -----------------------------------------------------------------------------
def part_sweep(args) -> None:
    from selflearn.rl.trainer import Trainer

    results = []
    for n in args.n:
        limit = args.minutes * 60.0
        steps = args.max_steps
        trainer = Trainer(her_config(n, steps, args.seeds[0], args.train_freq, args.eps_fraction,
                                     eps_steps=args.eps_steps, eval_every=args.test_every))
        start = time.perf_counter()
        state = dict(best=0.0, reached_at=None, reached_s=None)

        def watch(event: dict[str, Any]) -> bool:
            ev = event["eval"]
            if ev is not None:
                success = float(ev["success_rate"])
                state["best"] = max(state["best"], success)
                print(f"  n={n} episode {event['episode'] + 1} steps {event['env_steps']} "
                      f"{time.perf_counter() - start:.0f}s greedy success {success:.0%}", flush=True)
                if success >= args.target and state["reached_at"] is None:
                    state["reached_at"], state["reached_s"] = event["env_steps"], time.perf_counter() - start
                    return True
            return time.perf_counter() - start > limit

        out = trainer.run(callback=watch)
        row = dict(n=n, best=state["best"], target=args.target, steps_to_target=state["reached_at"],
                   seconds_to_target=state["reached_s"], env_steps=out["env_steps"],
                   wall_seconds=time.perf_counter() - start, train_steps_per_s=out["env_steps"] / out["seconds"])
        results.append(row)
        print(json.dumps(row), flush=True)
    print(f"\nDDQN+HER(EXPR), random target, HER paper settings, train_freq {args.train_freq}, greedy test of 100 "
          f"episodes every {args.test_every} episodes, limit {args.minutes} min per n")
    for r in results:
        reached = (f"reached {r['target']:.0%} after {r['steps_to_target']} env steps, {r['seconds_to_target']:.0f} s"
                   if r["steps_to_target"] is not None else f"did not reach {r['target']:.0%} in {r['wall_seconds']:.0f} s")
        print(f"  n = {r['n']:2d}: best greedy success {r['best']:.0%}; {reached}")


# -- curriculum: HERGD vs EXPR -----------------------------------------------------------------------
def part_curriculum(args) -> None:
    from selflearn.experiments.protocols import bitflip_curriculum
    from selflearn.rl.config import RunConfig

    combos = [("expr", "expr"), ("hergd", "pprop")]
    if args.combos:
        combos = [tuple(c.split(":")) for c in args.combos]
    rows = []
    for memory, base in combos:
        template = RunConfig(env="bitflip", target="table", reward="non-shaped", method="ddqn", memory=memory,
                             memory_base=base, batch_size=args.batch, hidden=(64, 64), learning_starts=args.batch,
                             explore="eg", epsilon_end=0.05, capacity=100_000, seed=args.seeds[0])

        def report(a: dict[str, Any]) -> None:
            print(f"  {memory}({base}) n={a['n']} attempt {a['attempt']}: "
                  f"{'solved after ' + str(a['solved_after']) + ' episodes' if a['solved_after'] else 'failed'} "
                  f"({a['seconds']:.1f} s)", flush=True)

        out = bitflip_curriculum(template, attempts=5, max_n=args.max_n, time_limit_s=args.minutes * 60.0,
                                 on_attempt=report)
        rows.append((memory, base, out))
        print(json.dumps({"memory": memory, "base": base, **{k: v for k, v in out.items() if k != "per_n"}}), flush=True)
    print(f"\nbit-flip curriculum (paper 5.3.1), non-shaped, table target, DDQN [64,64] batch {args.batch}, "
          f"5 attempts x 50 episodes x 200 flips, limit {args.minutes} min each")
    for memory, base, out in rows:
        name = f"{memory.upper()}({base.upper()})" if memory in ("her", "hergd") else memory.upper()
        note = " (stopped by the time limit)" if out["stopped_by_time"] else ""
        print(f"  {name:12s} largest n solved {out['largest_n']}{note}; success rate {out['success_rate']:.0%} "
              f"({out['successes']}/{out['attempts']}); training time {out['train_seconds']:.0f} s")


def main() -> None:
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["compare", "sweep", "curriculum"], required=True)
    parser.add_argument("--steps", type=int, default=20_000, help="compare: env-step budget")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--train-freq", type=int, default=1, help="one update every this many env steps")
    parser.add_argument("--eps-fraction", type=float, default=0.1, help="epsilon decays over this budget fraction")
    parser.add_argument("--eps-steps", type=int, default=20_000, help="sweep: epsilon decays over these env steps")
    parser.add_argument("--n", type=int, nargs="+", default=[10, 20, 30, 40, 50])
    parser.add_argument("--minutes", type=float, default=6.0, help="sweep: per n; curriculum: per memory")
    parser.add_argument("--max-steps", type=int, default=2_000_000, help="sweep: step budget per n")
    parser.add_argument("--test-every", type=int, default=100, help="sweep: episodes between 100-episode tests")
    parser.add_argument("--target", type=float, default=0.9)
    parser.add_argument("--max-n", type=int, default=30)
    parser.add_argument("--batch", type=int, default=64, help="curriculum batch size")
    parser.add_argument("--combos", nargs="*", help="curriculum memory:base pairs, e.g. expr:expr hergd:pprop")
    args = parser.parse_args()
    {"compare": part_compare, "sweep": part_sweep, "curriculum": part_curriculum}[args.part](args)


if __name__ == "__main__":
    main()
