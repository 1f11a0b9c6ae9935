"""Bit-flip with hindsight replay: DDQN+HER(EXPR) at the HER paper's settings, SB3 side by side, HERGD vs EXPR.

Three parts (``--part``), each prints its figures:

* ``compare``: goal-conditioned bit-flip at n = 15, like for like: selflearn (DDQN + HER(EXPR)) and
  Stable-Baselines3 2.x (DQN + HerReplayBuffer) train on the SAME env, first SB3's own ``BitFlippingEnv``
  (random start, fixed all-ones goal, reward 0 / -1, ends on success; selflearn loads it through the
  Gymnasium loader as ``peers.sb3_bitflip:SB3BitFlip15-v0``), then selflearn's ``BitFlipEnv`` (start at
  zeros, random goal, +-1, no end on success in training; SB3 gets the env object). SB3 is configured
  as close to ours as its options allow (``COMPARE``: soft target updates with the same tau and
  ``target_update_interval=1``, same network, lr, batch, buffer, learning starts, exploration schedule,
  train frequency 1 and gradient steps 1); every remaining difference is in ``COMPARE_DIFFERENCES`` and
  printed with the table. Printed per seed and env: greedy success over 100 test episodes (the same test
  code for both), env steps per wall second and per CPU second; the speed ratio and a paired interval
  of the success difference.
* ``sweep``: n = 10, 20, 30, 40, 50 (``--n``): train until the greedy success over 100 test episodes
  reaches ``--target`` (0.9) or the per-n time limit passes; printed: best success, env steps and wall
  seconds to reach the target (wall time includes the periodic 100-episode tests).
* ``curriculum``: the paper's curriculum (paper section 5.3.1) on non-shaped, look-up-table bit-flip (the goal is
  *not* given to the agent) for DDQN + EXPR and DDQN + HERGD(PPROP) (the paper's best discrete entry):
  the largest n each solves, the success rate and the training time.

HER paper settings (Andrychowicz et al. 2017, bit-flipping): one hidden layer of 256 ReLU units, batch
128, Adam lr 1e-3, discount 0.98, HER "future" with k = 4, episodes of n flips. One torch thread. One
update every ``--train-freq`` env steps (sweep; compare always trains every step). Exploration:
epsilon-greedy from 1 to 0.02 over the first 10% of the budget (compare) or ``--eps-steps`` env steps
(sweep). Compare prints speeds per CPU second of the process as well as per wall second: on a shared
machine the former is the robust one.

The runs recorded in docs/benchmarks.md:

    python benchmarks/bitflip_her.py --part compare --steps 20000 --seeds 0 1 2
    python benchmarks/bitflip_her.py --part sweep --n 10 20 30 40 --minutes 6 --train-freq 4
    python benchmarks/bitflip_her.py --part sweep --n 50 --minutes 25 --train-freq 4 [--seeds 1]
    python benchmarks/bitflip_her.py --part curriculum --minutes 12 --max-n 30 [--seeds 1]
    python benchmarks/bitflip_her.py --part curriculum --minutes 10 --combos hergd:expr pprop:expr
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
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


# -- compare: ours vs SB3 at n = 15, like for like ---------------------------------------------------
# Both libraries train on the SAME env (each env in turn), at the settings below; what cannot be made
# equal is listed in COMPARE_DIFFERENCES and printed with the table.
COMPARE = dict(n=15, hidden=[256], batch=128, lr=1e-3, gamma=0.98, tau=1e-3, buffer=1_000_000, learning_starts=1000,
               train_freq=1, gradient_steps=1, eps_start=1.0, eps_end=0.02, eps_fraction=0.1, her_k=4, test_episodes=100)
#: greedy tests at these env steps (and at the end), as fractions of the budget; their time is not counted in steps/s
CHECKPOINTS = (0.125, 0.25, 0.5)
COMPARE_DIFFERENCES = [
    ("method", "DDQN: the online net picks a*, the soft target net values it",
     "DQN: max over the soft target net (SB3 has no double DQN)"),
    ("loss", "mean squared TD error", "Huber (smooth L1), fixed in SB3's DQN.train"),
    ("soft target update", "after every gradient step (= every env step once learning has started)",
     "every env step (target_update_interval=1), from step 1 (the online net does not move before learning starts)"),
    ("first update", "at env step 1000 (t >= learning_starts)", "after env step 1001 (num_timesteps > learning_starts)"),
    ("network input", "[observation, desired_goal]",
     "[observation, desired_goal] through a small features extractor (SB3's default would add achieved_goal)"),
    ("gradient clipping", "none", "max_grad_norm = 1e10 (SB3's default 10 turned off)"),
    ("weight init, RNG streams", "torch default Linear init, own numpy streams", "torch default Linear init, SB3's streams"),
    ("implementation", "numpy acting, hand-written backward, fused Adam, numpy HER", "torch autograd, SB3 HerReplayBuffer"),
]


def _policy_eval(act, env, episodes: int, seed: int) -> float:
    """Greedy success over ``episodes`` test episodes of ``env`` (success = info['is_success'] at some step)."""
    wins = 0
    for i in range(episodes):
        obs, info = env.reset(seed=seed if i == 0 else None)
        success = bool(info.get("is_success", False))
        while True:
            obs, _r, terminated, truncated, info = env.step(act(obs))
            success = success or bool(info.get("is_success", False))
            if terminated or truncated:
                break
        wins += success
    return wins / episodes


def compare_env(which: str, evaluation: bool = False):
    """'sb3': SB3's BitFlippingEnv(15) (random start, goal all ones, 0/-1, ends on success); 'ours':
    selflearn's BitFlipEnv(15) (start at zeros, random goal, +-1, ends on success only in tests)."""
    n = COMPARE["n"]
    if which == "sb3":
        from stable_baselines3.common.envs import BitFlippingEnv

        return BitFlippingEnv(n_bits=n, continuous=False, max_steps=n)
    from selflearn.envs.bitflip import BitFlipEnv

    return BitFlipEnv(n_bits=n, target="random", reward="non-shaped", goal_conditioned=True, max_steps=n,
                      end_on_success=evaluation)


def ours_compare(which: str, steps: int, seed: int) -> dict[str, Any]:
    """selflearn DDQN + HER(EXPR); on SB3's env through the Gymnasium loader (``module:Id``)."""
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import Trainer

    c = COMPARE
    env = "peers.sb3_bitflip:SB3BitFlip15-v0" if which == "sb3" else "bitflip"
    extra = dict(n_bits=c["n"], target="random", reward="non-shaped") if which == "ours" else {}
    config = RunConfig(env=env, max_episode_steps=c["n"], method="ddqn", memory="her", memory_base="expr",
                       hidden=tuple(c["hidden"]), batch_size=c["batch"], lr=c["lr"], gamma=c["gamma"], tau=c["tau"],
                       capacity=c["buffer"], learning_starts=c["learning_starts"], train_freq=c["train_freq"],
                       gradient_steps=c["gradient_steps"], her_strategy="future", her_k=c["her_k"], explore="eg",
                       epsilon_start=c["eps_start"], epsilon_end=c["eps_end"],
                       epsilon_decay_steps=int(c["eps_fraction"] * steps), steps=steps, eval_episodes=1, seed=seed, **extra)
    trainer = Trainer(config)
    marks = [int(f * steps) for f in CHECKPOINTS]
    curve: dict[int, float] = {}
    spent = dict(wall=0.0, cpu=0.0)

    def test_at_marks(event: dict[str, Any]) -> None:  # episodes end at env-step multiples of n; test once past a mark
        while marks and event["env_steps"] >= marks[0]:
            w0, c0 = time.perf_counter(), time.process_time()
            curve[marks.pop(0)] = _policy_eval(event["agent"].act, compare_env(which, evaluation=True), c["test_episodes"],
                                               12345 + seed)
            spent["wall"] += time.perf_counter() - w0
            spent["cpu"] += time.process_time() - c0

    cpu = time.process_time()
    out = trainer.run(callback=test_at_marks)
    cpu = time.process_time() - cpu - spent["cpu"]
    curve[steps] = _policy_eval(trainer.agent.act, compare_env(which, evaluation=True), c["test_episodes"], 12345 + seed)
    return dict(success=curve[steps], curve=curve, steps_per_s=out["env_steps"] / (out["seconds"] - spent["wall"]),
                steps_per_cpu_s=out["env_steps"] / cpu)


def _obs_goal_extractor():
    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class ObsGoalExtractor(BaseFeaturesExtractor):
        """[flatten(observation), flatten(desired_goal)]: the same network input as selflearn's HER."""

        def __init__(self, observation_space: spaces.Dict):
            dim = sum(int(np.prod(observation_space[k].shape)) for k in ("observation", "desired_goal"))
            super().__init__(observation_space, features_dim=dim)

        def forward(self, obs):
            return th.cat([th.flatten(obs["observation"], 1).float(), th.flatten(obs["desired_goal"], 1).float()], dim=1)

    return ObsGoalExtractor


def sb3_compare(which: str, steps: int, seed: int) -> dict[str, Any]:
    """SB3 DQN + HerReplayBuffer configured as close to ours as its options allow (see COMPARE_DIFFERENCES)."""
    from stable_baselines3 import DQN, HerReplayBuffer

    c = COMPARE
    model = DQN("MultiInputPolicy", compare_env(which), replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs=dict(n_sampled_goal=c["her_k"], goal_selection_strategy="future"),
                learning_rate=c["lr"], gamma=c["gamma"], batch_size=c["batch"], buffer_size=c["buffer"],
                learning_starts=c["learning_starts"], train_freq=c["train_freq"], gradient_steps=c["gradient_steps"],
                tau=c["tau"], target_update_interval=1, max_grad_norm=1e10,
                exploration_fraction=c["eps_fraction"], exploration_initial_eps=c["eps_start"],
                exploration_final_eps=c["eps_end"],
                policy_kwargs=dict(net_arch=list(c["hidden"]), features_extractor_class=_obs_goal_extractor()),
                seed=seed, device="cpu", verbose=0)
    from stable_baselines3.common.callbacks import BaseCallback

    act = lambda obs: int(model.predict(obs, deterministic=True)[0])  # noqa: E731
    curve: dict[int, float] = {}
    spent = dict(wall=0.0, cpu=0.0)

    class TestAtMarks(BaseCallback):
        def __init__(self):
            super().__init__()
            self.marks = [int(f * steps) for f in CHECKPOINTS]

        def _on_step(self) -> bool:  # tested at the first episode end past a mark, as for ours
            done = bool(self.locals.get("dones", [False])[0])
            while done and self.marks and self.num_timesteps >= self.marks[0]:
                w0, c0 = time.perf_counter(), time.process_time()
                curve[self.marks.pop(0)] = _policy_eval(act, compare_env(which, evaluation=True), c["test_episodes"],
                                                        12345 + seed)
                spent["wall"] += time.perf_counter() - w0
                spent["cpu"] += time.process_time() - c0
            return True

    start, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps, callback=TestAtMarks())
    seconds, cpu = time.perf_counter() - start - spent["wall"], time.process_time() - cpu - spent["cpu"]
    curve[steps] = _policy_eval(act, compare_env(which, evaluation=True), c["test_episodes"], 12345 + seed)
    return dict(success=curve[steps], curve=curve, steps_per_s=steps / seconds, steps_per_cpu_s=steps / cpu)


def _success_cell(values: list[float]) -> str:
    """'97% (95, 98, 99)': the mean over seeds, then each seed."""
    return f"{100 * np.mean(values):.0f}% ({', '.join(f'{100 * v:.0f}' for v in values)})"


def part_compare(args) -> None:
    from selflearn.runs.stats import paired_bootstrap, verdict

    c = COMPARE
    print(f"settings (both libraries): n = {c['n']}, {args.steps} env steps, net {c['hidden']}, batch {c['batch']}, "
          f"Adam lr {c['lr']}, gamma {c['gamma']}, soft target tau {c['tau']} every step, buffer {c['buffer']}, "
          f"learning starts {c['learning_starts']}, train every {c['train_freq']} step(s) x {c['gradient_steps']} "
          f"gradient step(s), epsilon {c['eps_start']} -> {c['eps_end']} over the first {c['eps_fraction']:.0%}, "
          f"HER future k = {c['her_k']}; greedy success over {c['test_episodes']} test episodes (same test code)", flush=True)
    rows: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for which in args.envs:
        for seed in args.seeds:  # alternate the libraries so both see the same load
            for lib, fn in (("selflearn", ours_compare), ("SB3", sb3_compare)):
                r = fn(which, args.steps, seed)
                rows.setdefault((which, lib), []).append(r)
                print(f"env {which} seed {seed} {lib:9s}: success {r['success']:.0%} (curve "
                      f"{', '.join(f'{k}: {v:.0%}' for k, v in sorted(r['curve'].items()))}), {r['steps_per_s']:.0f} steps/s, "
                      f"{r['steps_per_cpu_s']:.0f} steps/cpu-s", flush=True)
    marks = sorted(next(iter(rows.values()))[0]["curve"])
    print(f"\n| env | library | " + " | ".join(f"greedy success at {m} steps (seeds {', '.join(map(str, args.seeds))})"
                                          for m in marks) + " | env steps / s | env steps / CPU s |")
    print("|---|---|" + "---|" * len(marks) + "---|---|")
    for (which, lib), rs in rows.items():
        cells = [_success_cell([r["curve"][m] for r in rs]) for m in marks]
        print(f"| {which} | {lib} | " + " | ".join(cells) +
              f" | {np.median([r['steps_per_s'] for r in rs]):,.0f} | {np.median([r['steps_per_cpu_s'] for r in rs]):,.0f} |")
    for which in args.envs:
        a, b = rows[(which, "selflearn")], rows[(which, "SB3")]
        speed = [x["steps_per_s"] / y["steps_per_s"] for x, y in zip(a, b)]
        cpu = [x["steps_per_cpu_s"] / y["steps_per_cpu_s"] for x, y in zip(a, b)]
        iv = paired_bootstrap([[x["curve"][m] for m in marks] for x in a], [[y["curve"][m] for m in marks] for y in b])
        print(f"env {which}: speed ratio selflearn / SB3 {np.median(speed):.2f}x wall (per seed "
              f"{', '.join(f'{s:.2f}' for s in speed)}), {np.median(cpu):.2f}x CPU (per seed "
              f"{', '.join(f'{s:.2f}' for s in cpu)}); greedy success selflearn - SB3, averaged over the test points "
              f"per seed: {verdict(iv, scale=100, unit='points')}")
    print("\n| what | selflearn | SB3 |\n|---|---|---|")
    for what, ours, theirs in COMPARE_DIFFERENCES:
        print(f"| {what} | {ours} | {theirs} |")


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
    from selflearn.partA.protocols import bitflip_curriculum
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
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/peers (the SB3 env's Gymnasium id)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["compare", "sweep", "curriculum"], required=True)
    parser.add_argument("--steps", type=int, default=20_000, help="compare: env-step budget")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--envs", nargs="+", choices=["sb3", "ours"], default=["sb3", "ours"],
                        help="compare: the env(s) both libraries train on")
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
