"""Does racing pay? ``selflearn auto --race 3 --budget B`` against the single recommended combination with
the paper's defaults (gamma 0.98, tau 0.001, lr 0.001, [64, 64], epsilon decay 5000 steps) trained on the
same total budget B, on envs selflearn's defaults were not tuned on, paired seeds.

Envs: CartPole-v1, Gymnasium's Pendulum-v1 (torque [-2, 2], 200 steps) and the goal-conditioned point reach
(``selflearn/PointReach-v0``, sparse reward, 50 steps). Both sides end with a greedy test of 20 episodes;
the figure is the greedy success rate where the env reports one (point reach), else the mean return.
The paired difference (auto - single) comes with a bootstrap interval and a sign-flip p-value
(``selflearn.runs.stats``); "within noise" when the interval contains 0.

Context (optional, ``--sb3``): Stable-Baselines3 with RL Zoo's tuned hyperparameters for the env, on the
same seeds: DQN on CartPole-v1 (Zoo: 5e4 steps) and DDPG on Pendulum-v1 (Zoo: 2e4 steps); each at the Zoo's
own budget, so it is context, not a like-for-like comparison.

    python benchmarks/auto.py [--budget 50000] [--seeds 3] [--envs cartpole,pendulum,reach] [--sb3] [--out DIR]
        [--sides auto,single,adapted]

Side ``adapted`` is an ablation: the single recommended combination with only auto's adapted discount and
tau (no race, no kept checkpoint), to show where a difference comes from.

Every finished run is appended to ``OUT/runs.jsonl`` at once; rerunning skips what is there, so a
bounded run (``timeout``) loses nothing and the summary covers what finished.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

ENVS = {"cartpole": "CartPole-v1", "pendulum": "Pendulum-v1", "reach": "selflearn.envs.reach:selflearn/PointReach-v0"}


def figure(result: dict) -> float:
    return float(result["success_rate"]) if result.get("success_rate") is not None else float(result["mean_return"])


def run_auto_side(env_id: str, budget: int, seed: int, out: Path) -> dict:
    from selflearn.partA.auto.race import run_auto

    t = time.perf_counter()
    s = run_auto({"env": env_id}, out / f"auto-{env_id.split('/')[-1]}-s{seed}", budget=budget, race=3, seeds=2,
                 seed=seed, log=lambda m: print("   ", m, flush=True))
    return {"side": "auto", "winner": s["winner"]["combination"], "params": s["winner"]["params"],
            "recommended": s["decision"]["recommended"]["label"], "plan": s["plan"],
            "final": s["final"], "figure": figure(s["final"]), "total_env_steps": s["final"]["total_env_steps"],
            "wall_s": time.perf_counter() - t}


def run_single_side(env_id: str, budget: int, seed: int) -> dict:
    from selflearn.partA.auto.race import decide_env
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import Trainer

    rec = decide_env({"env": env_id}, seed=seed).recommended
    t = time.perf_counter()
    trainer = Trainer(RunConfig(env=env_id, method=rec.method, memory=rec.memory, memory_base=rec.base,
                                explore=rec.explore, batch_size=rec.batch_size, steps=budget, seed=seed))
    trainer.run()
    test = trainer.evaluate(episodes=20, tag=-2)
    return {"side": "single", "combination": rec.label, "final": {k: test[k] for k in ("mean_return", "std_return",
                                                                                       "success_rate")},
            "figure": figure(test), "total_env_steps": trainer.env_steps, "wall_s": time.perf_counter() - t}


def run_adapted_side(env_id: str, budget: int, seed: int) -> dict:
    """Ablation: the single recommended combination with auto's adapted defaults (the discount against the
    episode length, tau 0.005; everything else the paper's), no race, no kept best checkpoint."""
    from selflearn.partA.auto.race import adapted_gamma, decide_env
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import Trainer

    decision = decide_env({"env": env_id}, seed=seed)
    rec = decision.recommended
    gamma = adapted_gamma(decision.characterisation.episode_limit)
    t = time.perf_counter()
    trainer = Trainer(RunConfig(env=env_id, method=rec.method, memory=rec.memory, memory_base=rec.base,
                                explore=rec.explore, batch_size=rec.batch_size, steps=budget, seed=seed,
                                gamma=gamma, tau=0.005))
    trainer.run()
    test = trainer.evaluate(episodes=20, tag=-2)
    return {"side": "adapted", "combination": rec.label, "params": {"gamma": gamma, "tau": 0.005},
            "final": {k: test[k] for k in ("mean_return", "std_return", "success_rate")},
            "figure": figure(test), "total_env_steps": trainer.env_steps, "wall_s": time.perf_counter() - t}


def run_sb3_side(env_key: str, seed: int) -> dict | None:
    """RL Zoo's tuned hyperparameters (rl-baselines3-zoo hyperparams/dqn.yml, ddpg.yml)."""
    import gymnasium as gym
    from stable_baselines3 import DDPG, DQN
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.noise import NormalActionNoise

    t = time.perf_counter()
    if env_key == "cartpole":
        env, steps = gym.make("CartPole-v1"), 50_000
        model = DQN("MlpPolicy", env, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                    gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                    exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]), seed=seed, device="cpu")
    elif env_key == "pendulum":
        env, steps = gym.make("Pendulum-v1"), 20_000
        model = DDPG("MlpPolicy", env, gamma=0.98, buffer_size=200_000, learning_starts=10_000,
                     action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), gradient_steps=1, train_freq=1,
                     learning_rate=1e-3, policy_kwargs=dict(net_arch=[400, 300]), seed=seed, device="cpu")
    else:
        return None
    model.learn(steps)
    mean, std = evaluate_policy(model, gym.make(ENVS[env_key]), n_eval_episodes=20, deterministic=True)
    return {"side": "sb3-zoo", "final": {"mean_return": float(mean), "std_return": float(std), "success_rate": None},
            "figure": float(mean), "total_env_steps": steps, "wall_s": time.perf_counter() - t}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=50_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--envs", default="cartpole,pendulum,reach")
    p.add_argument("--sb3", action="store_true", help="also run SB3 with RL Zoo's tuned hyperparameters (context)")
    p.add_argument("--sides", default="auto,single",
                   help="auto, single (paper defaults), adapted (single with auto's adapted gamma and tau)")
    p.add_argument("--out", type=Path, default=Path("results/bench-auto"))
    args = p.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "runs.jsonl"
    done = {}
    if log.is_file():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[(r["env"], r["side"], r["seed"], r["budget"])] = r
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    seeds = [100 * i for i in range(args.seeds)]  # the race uses seed and seed + 1 for its two seeds per arm
    sides = [x.strip() for x in args.sides.split(",") if x.strip()] + (["sb3-zoo"] if args.sb3 else [])
    for side in sides:
        for seed in seeds:
            for env in envs:
                key = (env, side, seed, args.budget)
                if key in done:
                    continue
                print(f"{env} {side} seed {seed}", flush=True)
                if side == "auto":
                    r = run_auto_side(ENVS[env], args.budget, seed, args.out)
                elif side == "single":
                    r = run_single_side(ENVS[env], args.budget, seed)
                elif side == "adapted":
                    r = run_adapted_side(ENVS[env], args.budget, seed)
                else:
                    r = run_sb3_side(env, seed)
                    if r is None:
                        continue
                r.update(env=env, seed=seed, budget=args.budget)
                done[key] = r
                with log.open("a") as f:
                    f.write(json.dumps(r, default=float) + "\n")
                print(f"  -> {r['figure']:.3f} in {r['wall_s']:.0f}s", flush=True)
    summarise(done, envs, seeds, args.budget)


def summarise(done: dict, envs: list[str], seeds: list[int], budget: int) -> None:
    from selflearn.runs.stats import paired_bootstrap, verdict

    print(f"\n| env | figure | auto (race 3, budget {budget}) | single recommended, paper defaults | auto - single "
          f"[95% CI], p | verdict | SB3 + RL Zoo hyperparameters (context) | auto winners |")
    print("|---|---|---|---|---|---|---|---|")
    for env in envs:
        pairs = [(done[(env, "auto", s, budget)], done[(env, "single", s, budget)]) for s in seeds
                 if (env, "auto", s, budget) in done and (env, "single", s, budget) in done]
        sb3 = [done[(env, "sb3-zoo", s, budget)]["figure"] for s in seeds if (env, "sb3-zoo", s, budget) in done]
        if not pairs:
            continue
        a = np.array([x["figure"] for x, _ in pairs])
        b = np.array([y["figure"] for _, y in pairs])
        what = "success rate" if pairs[0][0]["final"].get("success_rate") is not None else "mean return"
        interval = paired_bootstrap(a, b)
        v = verdict(interval)
        winners = "; ".join(f"{x['winner']} (g {x['params']['gamma']:.3f}, tau {x['params']['tau']:.3g}, "
                            f"lr {x['params']['lr']:.2g}, w {x['params']['width']})" for x, _ in pairs)
        print(f"| {env} ({len(pairs)} seeds) | greedy {what}, 20 episodes | {a.mean():.2f} ({', '.join(f'{x:.2f}' for x in a)}) "
              f"| {b.mean():.2f} ({', '.join(f'{x:.2f}' for x in b)}) | {_interval_text(interval)} | {_verdict_text(v)} "
              f"| {'-' if not sb3 else f'{np.mean(sb3):.2f} ({len(sb3)} seeds)'} | {winners} |")


def _interval_text(interval) -> str:
    return interval.text(digits=2)


def _verdict_text(v) -> str:
    return v.label


if __name__ == "__main__":
    main()
