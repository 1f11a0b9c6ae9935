"""Learning quality of the Part A core (issue 2), printed per seed.

1. DDPG + EXPR + OU on Gymnasium's Pendulum-v1: mean greedy return (10 episodes) after every 10
   episodes (2000 env steps) up to 20k env steps; target: >= -200 within 20k steps on 3 of 3 seeds
   (rl-baselines3-zoo's DDPG: about -152 at 20k).
2. DDQN + EXPR + EG, shaped reward, bit-flip n = 8: the paper's protocol (greedy test after each
   training episode, success = target within n flips), 50-episode budget; target: solved on >= 3 of 5 seeds.

    python benchmarks/learning.py [--part pendulum|bitflip|both] [--seeds-pendulum 3] [--seeds-bitflip 5]
Any RunConfig key can be overridden per part, e.g. ``--pendulum-set tau=0.005``.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from selflearn.rl.config import RunConfig
from selflearn.rl.trainer import train


def _overrides(pairs: list[str]) -> dict:
    out = {}
    for p in pairs:
        k, v = p.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def pendulum(seeds: int, extra: dict) -> list[dict]:
    rows = []
    for seed in range(seeds):
        c = RunConfig(**{**dict(env="Pendulum-v1", method="ddpg", memory="expr", explore="ou", steps=20_000,
                                batch_size=64, hidden=(64, 64), learning_starts=1000, eval_every=10, eval_episodes=10,
                                seed=seed), **extra})
        start = time.perf_counter()
        r = train(c)
        curve = [(p["env_steps"], round(p["mean_return"], 1)) for p in r["eval_curve"]]
        best = max([p["mean_return"] for p in r["eval_curve"]] + [r["mean_return"]])
        rows.append(dict(seed=seed, final=r["mean_return"], best=best, reached=best >= -200,
                         seconds=time.perf_counter() - start, curve=curve))
        print(f"pendulum-v1 ddpg+expr+ou seed {seed}: final greedy return {r['mean_return']:.1f}, best within 20k "
              f"{best:.1f} ({'>= -200' if best >= -200 else 'below -200'}), {rows[-1]['seconds']:.0f} s; curve {curve}",
              flush=True)
    print(f"pendulum-v1: {sum(r['reached'] for r in rows)}/{len(rows)} seeds reached -200 within 20k steps; "
          f"final returns {[round(r['final'], 1) for r in rows]}", flush=True)
    return rows


def bitflip(seeds: int, extra: dict, n_bits: int = 8) -> list[dict]:
    rows = []
    for seed in range(seeds):
        c = RunConfig(**{**dict(env="bitflip", n_bits=n_bits, reward="shaped", method="ddqn", memory="expr", explore="eg",
                                episodes=50, eval_every=1, eval_episodes=1, seed=seed), **extra})
        solved_at: list[int] = []

        def stop(event, solved_at=solved_at):
            if event["eval"] is not None and event["eval"]["success_rate"] == 1.0:
                solved_at.append(event["episode"] + 1)
                return True
            return False

        start = time.perf_counter()
        r = train(c, callback=stop)
        rows.append(dict(seed=seed, solved=bool(solved_at), episode=solved_at[0] if solved_at else None,
                         seconds=time.perf_counter() - start))
        print(f"bitflip n={n_bits} ddqn+expr+eg shaped seed {seed}: "
              f"{'solved after episode ' + str(solved_at[0]) if solved_at else 'not solved in 50 episodes'} "
              f"({rows[-1]['seconds']:.1f} s)", flush=True)
    print(f"bitflip n={n_bits}: solved on {sum(r['solved'] for r in rows)}/{len(rows)} seeds within 50 episodes", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", default="both", choices=["pendulum", "bitflip", "both"])
    parser.add_argument("--seeds-pendulum", type=int, default=3)
    parser.add_argument("--seeds-bitflip", type=int, default=5)
    parser.add_argument("--pendulum-set", nargs="*", default=[])
    parser.add_argument("--bitflip-set", nargs="*", default=[])
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.part in ("bitflip", "both"):
        bitflip(args.seeds_bitflip, _overrides(args.bitflip_set))
    if args.part in ("pendulum", "both"):
        pendulum(args.seeds_pendulum, _overrides(args.pendulum_set))


if __name__ == "__main__":
    main()
