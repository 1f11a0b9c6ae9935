"""ONNX export: onnxruntime gives agent.predict's action on 1000 random observations, for every kind of
network input and action conversion; observations that cannot be flattened are refused (exit 2)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from selflearn import Agent
from selflearn.cli import main
from selflearn.core.errors import UserError

from selflearn.rl.export import _policy_network, export_onnx, onnx_inputs, random_observations, session


class MultiDiscreteObsEnv(gym.Env):
    """A trainable env whose observation (MultiDiscrete) the ONNX graph does not flatten."""

    observation_space = spaces.MultiDiscrete([3, 4])
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.array([0, 0]), {}

    def step(self, action):
        return np.array([int(action), 1]), 0.0, False, True, {}


if "test_export/MultiDiscreteObs-v0" not in gym.registry:
    gym.register("test_export/MultiDiscreteObs-v0", entry_point=MultiDiscreteObsEnv, max_episode_steps=5)


CASES = {
    "ddqn-torques": dict(env="pendulum", method="ddqn", steps=300),
    "ddpg-rescale": dict(env="MountainCarContinuous-v0", method="ddpg", steps=300),
    "ddpg-sections-hergd": dict(env="bitflip", n_bits=6, method="ddpg", memory="hergd", episodes=2, reward="shaped"),
    "ddqn-her-goal": dict(env="bitflip", n_bits=6, method="ddqn", memory="her", episodes=2),
    "dqn-discrete-obs": dict(env="FrozenLake-v1", method="dqn", steps=300),
    "dqn-cartpole": dict(env="CartPole-v1", method="dqn", steps=300, hidden=(32, 16, 8)),
}


def _onnx_matches_predict(agent, path) -> np.ndarray:
    """Export ``agent``, run the graph on 1000 random observations and check it gives ``agent.predict``'s
    actions; returns those actions."""
    export_onnx(agent, path)
    observations = random_observations(agent, 1000, seed=1)
    got = session(path).run(None, onnx_inputs(agent, observations))[0]
    want = np.stack([agent.predict(o) for o in observations])
    assert got.shape == want.shape and got.dtype == want.dtype
    if want.dtype.kind in "iu":
        assert np.array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    return want


@pytest.mark.parametrize("name", list(CASES))
def test_onnxruntime_gives_the_same_actions(tmp_path, name):
    agent = Agent.train(eval_episodes=1, **CASES[name])
    _onnx_matches_predict(agent, tmp_path / "trained.onnx")
    # A short training run can leave a policy that picks one action on every random observation (the
    # CartPole and bit-flip DDPG cases do), where equal actions say little about the graph. So the same
    # agent's policy network is also given random weights (in place: predict reads the same buffer),
    # which must give varied actions, and the graph must still agree with predict.
    network, _ = _policy_network(agent._trainer.method)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in network.parameters():
            p.copy_(torch.randn(p.shape, generator=generator) * 0.5)
    want = _onnx_matches_predict(agent, tmp_path / "random.onnx")
    assert len(np.unique(want, axis=0)) >= 2


def test_hergd_goal_is_part_of_the_graph(tmp_path):
    agent = Agent.train(env="bitflip", n_bits=4, method="ddqn", memory="hergd", reward="shaped", episodes=2, eval_episodes=1)
    memory = agent._trainer.memory
    assert memory.known  # shaped reward: discovered at the first step
    path = export_onnx(agent, tmp_path / "p.onnx")
    observations = random_observations(agent, 300, seed=2)
    got = session(path).run(None, onnx_inputs(agent, observations))[0]
    assert np.array_equal(got, np.stack([agent.predict(o) for o in observations]))


def test_export_command_prints_size_and_latency(tmp_path, capsys):
    Agent.train(env="CartPole-v1", method="ddqn", steps=300, eval_episodes=1).save(tmp_path / "a")
    with pytest.raises(SystemExit) as exc:
        main(["export", "--load", str(tmp_path / "a"), "--out", str(tmp_path / "p.onnx"), "--check", "200"])
        raise SystemExit(0)
    out = capsys.readouterr().out
    assert (exc.value.code or 0) == 0
    assert "KiB" in out and "latency per action" in out and "on 200 of 200 random observations" in out


def test_unflattenable_observation_is_refused(tmp_path, capsys):
    agent = Agent.train(env="test_export/MultiDiscreteObs-v0", method="dqn", steps=50, learning_starts=10,
                        batch_size=8, eval_episodes=1)
    with pytest.raises(UserError, match="cannot be flattened"):
        export_onnx(agent, tmp_path / "p.onnx")
    agent.save(tmp_path / "a")
    with pytest.raises(SystemExit) as exc:
        main(["export", "--load", str(tmp_path / "a"), "--out", str(tmp_path / "p.onnx")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1 and "MultiDiscrete" in err
    assert not (tmp_path / "p.onnx").exists()
