"""Stable-Baselines3 with RL Zoo's published hyperparameters (rl-baselines3-zoo ``hyperparams/dqn.yml``,
``ddpg.yml``, ``her.yml``), for ``benchmarks/auto.py``'s held-out suite. Needs the ``bench`` extra.

Every entry is the Zoo's, except the number of steps: the benchmark gives every side the same budget
(``n_timesteps`` in the Zoo: CartPole 5e4, Acrobot 1e5, MountainCar 1.2e5, Pendulum 2e4,
MountainCarContinuous 3e5). Schedules the Zoo states as fractions (``exploration_fraction``) stay
fractions of the budget given. PointReach (selflearn's goal-conditioned env) has no Zoo entry: it gets
DDPG + HER with the DDPG settings of the Zoo's ``her.yml`` (the commented DDPG block of parking-v0:
gamma 0.95, lr 1e-3, normal noise 0.2, [256, 256, 256], batch 256, 4 future goals).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

ZOO: dict[str, dict[str, Any]] = {
    # dqn.yml, "Almost Tuned"
    "CartPole-v1": dict(algo="dqn", learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                        gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                        exploration_fraction=0.16, exploration_final_eps=0.04, net_arch=[256, 256]),
    # dqn.yml, "Tuned"
    "Acrobot-v1": dict(algo="dqn", learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0,
                       gamma=0.99, target_update_interval=250, train_freq=4, gradient_steps=-1,
                       exploration_fraction=0.12, exploration_final_eps=0.1, net_arch=[256, 256]),
    "MountainCar-v0": dict(algo="dqn", learning_rate=4e-3, batch_size=128, buffer_size=10_000, learning_starts=1000,
                           gamma=0.98, target_update_interval=600, train_freq=16, gradient_steps=8,
                           exploration_fraction=0.2, exploration_final_eps=0.07, net_arch=[256, 256]),
    # ddpg.yml
    "Pendulum-v1": dict(algo="ddpg", gamma=0.98, buffer_size=200_000, learning_starts=10_000, noise="normal",
                        noise_std=0.1, gradient_steps=1, train_freq=1, learning_rate=1e-3, net_arch=[400, 300]),
    "MountainCarContinuous-v0": dict(algo="ddpg", noise="ornstein-uhlenbeck", noise_std=0.5, gradient_steps=1,
                                     train_freq=1, learning_rate=1e-3, batch_size=256, net_arch=[400, 300]),
    # her.yml's DDPG settings (no Zoo entry for this env)
    "selflearn.envs.reach:selflearn/PointReach-v0": dict(algo="ddpg-her", gamma=0.95, learning_rate=1e-3,
                                                         buffer_size=1_000_000, batch_size=256, noise="normal",
                                                         noise_std=0.2, net_arch=[256, 256, 256], n_sampled_goal=4),
}


def available() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return False
    return True


def train_and_test(env_id: str, budget: int, seed: int, test_episodes: int = 20) -> dict[str, Any]:
    """Train SB3 with the Zoo's settings for ``env_id`` on ``budget`` steps; a greedy test of ``test_episodes``."""
    import gymnasium as gym
    import torch
    from stable_baselines3 import DDPG, DQN, HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    torch.set_num_threads(1)
    z = dict(ZOO[env_id])
    algo, net = z.pop("algo"), z.pop("net_arch")
    env = gym.make(env_id)
    t = time.perf_counter()
    if algo == "dqn":
        model = DQN("MlpPolicy", env, policy_kwargs=dict(net_arch=net), seed=seed, device="cpu", verbose=0, **z)
    else:
        d = int(np.prod(env.action_space.shape))
        kind, std = z.pop("noise"), z.pop("noise_std")
        noise = (NormalActionNoise(np.zeros(d), std * np.ones(d)) if kind == "normal"
                 else OrnsteinUhlenbeckActionNoise(np.zeros(d), std * np.ones(d)))
        extra: dict[str, Any] = {}
        if algo == "ddpg-her":
            extra = dict(replay_buffer_class=HerReplayBuffer,
                         replay_buffer_kwargs=dict(n_sampled_goal=z.pop("n_sampled_goal"), goal_selection_strategy="future"))
        model = DDPG("MultiInputPolicy" if algo == "ddpg-her" else "MlpPolicy", env, action_noise=noise,
                     policy_kwargs=dict(net_arch=net), seed=seed, device="cpu", verbose=0, **z, **extra)
    model.learn(int(budget))
    train_s = time.perf_counter() - t
    test = gym.make(env_id)
    returns, successes = [], []
    for i in range(test_episodes):
        obs, info = test.reset(seed=10_000 + 100 * seed + i)
        total, done, success = 0.0, False, None
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = test.step(action)
            total += float(r)
            if "is_success" in info:
                success = bool(info["is_success"]) or bool(success)
            done = term or trunc
        returns.append(total)
        successes.append(success)
    rate = None if any(s is None for s in successes) else float(np.mean(successes))
    return {"mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)), "success_rate": rate,
            "env_steps": int(budget), "train_s": train_s}
