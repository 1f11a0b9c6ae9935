"""``selflearn auto``'s adaptations (``partA.auto.adapt``), each on its own: the discount from the episode
limit, the reward scale from the probe's rewards, the observation scaling of off-scale dimensions, the
exploration schedule from the winner's run; and the ``scaled`` env alias that carries the two scalings
into a run (training rewards scaled, greedy tests in the env's units, a saved agent that ``play`` and
``export`` rebuild)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from clirun import run_cli
from selflearn.core.errors import UserError
from selflearn.partA.auto import adapt as A
from selflearn.partA.auto.characterise import Characterisation, characterise


def ch_of(reward="shaped", limit=200, goal=False, **probe) -> Characterisation:
    return Characterisation("continuous", "continuous", reward, goal, 1, limit, probe=dict(probe))


@pytest.mark.parametrize("limit, gamma", [(500, 0.99), (200, 0.975), (999, 0.995), (50, 0.9), (10_000, 0.995),
                                          (None, 0.99)])
def test_discount_from_the_episode_limit(limit, gamma):
    a = A.discount(ch_of(limit=limit))
    assert a.value == gamma and a.keys == {"gamma": gamma}
    assert (f"episode limit {limit} steps" in a.evidence) if limit else ("no episode limit" in a.evidence)
    assert ("clipped" in a.evidence) == (limit == 10_000)


def test_reward_scale_only_where_returns_are_large():
    big = A.reward_scale(ch_of(reward_rms=7.1, reward_min=-16.2, reward_max=0.0), gamma=0.975)
    assert big.applied and big.value == 0.35 and big.keys == {"reward_scale": 0.35}
    assert "RMS reward 7.1" in big.evidence and "horizon 40" in big.evidence and "284" in big.evidence
    unit = A.reward_scale(ch_of(reward_rms=1.0, reward_min=1, reward_max=1), gamma=0.99)   # CartPole: 1 x 100
    assert not unit.applied and unit.value == 1.0 and unit.keys == {} and "<= 100" in unit.evidence
    tiny = A.reward_scale(ch_of(reward_rms=0.045), gamma=0.995)   # never scaled up
    assert not tiny.applied and tiny.value == 1.0
    assert not A.reward_scale(ch_of(goal=True, reward_rms=50.0), gamma=0.99).applied
    assert not A.reward_scale(ch_of(reward_rms=50.0), gamma=0.99, gym_id=False).applied


class OffScaleEnv(gym.Env):
    """Observation dims: unbounded around 1000 (std about 50), bounded +-0.07, unbounded unit-sized."""

    observation_space = spaces.Box(np.array([-np.inf, -0.07, -np.inf], np.float32),
                                   np.array([np.inf, 0.07, np.inf], np.float32))
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def _obs(self):
        r = self.np_random
        return np.array([1000 + 50 * r.standard_normal(), 0.07 * r.uniform(-1, 1), r.standard_normal()], np.float32)

    def step(self, a):
        return self._obs(), float(a), False, False, {}


def test_observation_scaling_of_off_scale_dimensions():
    ch = characterise(TimeLimit(OffScaleEnv(), 50), seed=0, episode_limit=50)
    a = A.observation_scaling(ch)
    assert a.applied
    shift, scale = a.keys["obs_shift"], a.keys["obs_scale"]
    assert 950 < shift[0] < 1050 and 35 < scale[0] < 65            # standardised by the probe
    assert shift[1] == 0.0 and scale[1] == pytest.approx(0.07)      # bounds to [-1, 1]
    assert (shift[2], scale[2]) == (0.0, 1.0)                       # unit-sized: left alone
    assert "dim 0 unbounded" in a.evidence and "dim 1 bounded" in a.evidence and "dim 2" not in a.evidence
    cartpole = A.observation_scaling(characterise(gym.make("CartPole-v1"), seed=0, episode_limit=500))
    assert not cartpole.applied and "within [0.1, 10]" in cartpole.evidence
    goal = A.observation_scaling(ch_of(goal=True))
    assert not goal.applied and "goal-conditioned" in goal.evidence


def test_exploration_schedule_from_the_winners_run():
    a = A.exploration_schedule(ch_of(reward="non-shaped"), 37_500)
    assert a.value == 7500 and a.keys == {"epsilon_decay_steps": 7500, "oua_decay_steps": 7500}
    assert "20% (non-shaped reward) of the winner's 37500-step run" in a.evidence
    assert A.exploration_schedule(ch_of(reward="shaped"), 37_500).value == 3750
    assert A.exploration_schedule(ch_of(), 2000).value == A.MIN_DECAY_STEPS
    assert not A.exploration_schedule(ch_of(), None).applied


def test_adapt_names_the_scaled_env_only_when_it_scales_and_each_can_be_switched_off():
    ch = ch_of(reward_rms=7.1, obs_low=[-1.0], obs_high=[1.0], obs_mean=[0.0], obs_std=[0.5])
    a = A.adapt(ch, {"env": "Pendulum-v1"}, 10_000)
    assert a.env_keys == {"env": "scaled", "scaled_env": "Pendulum-v1", "reward_scale": 0.35}
    assert a.gamma == 0.975 and a.run_keys == {"epsilon_decay_steps": 1000, "oua_decay_steps": 1000}
    assert [x.name for x in a.items] == ["discount", "reward scale", "observation scaling", "exploration schedule"]
    off = A.adapt(ch, {"env": "Pendulum-v1"}, 10_000, disabled=("reward", "discount", "exploration"))
    assert off.env_keys == {"env": "Pendulum-v1"} and off.gamma == A.PAPER_GAMMA
    assert off.run_keys == A.PAPER_DECAY and "off (--no-adapt)" in off.lines()[1]
    assert A.adapt(ch, {"env": "pendulum"}, 10_000).env_keys == {"env": "pendulum"}   # an alias keeps its env
    with pytest.raises(UserError, match="unknown adaptation"):
        A.adapt(ch, {"env": "Pendulum-v1"}, 10_000, disabled=("rewards",))


def test_scaled_env_scales_training_rewards_and_observations_not_the_greedy_test(tmp_path):
    import torch

    from selflearn import Agent
    from selflearn.rl.build import episode_limit, make_env
    from selflearn.rl.config import RunConfig

    torch.set_num_threads(1)
    keys = dict(env="scaled", scaled_env="MountainCar-v0", obs_scale=[1.0, 0.07], obs_shift=[0.0, 0.0],
                reward_scale=0.5, method="ddqn", memory="expr", steps=300, seed=0)
    config = RunConfig(**keys)
    train, test = make_env(config), make_env(config, evaluation=True)
    assert episode_limit(train) == 200 and train.observation_space.high[1] == pytest.approx(1.0)
    raw = gym.make("MountainCar-v0")
    o_raw, _ = raw.reset(seed=3)
    o, _ = train.reset(seed=3)
    assert o[1] == pytest.approx(o_raw[1] / 0.07) and o[0] == pytest.approx(o_raw[0])
    assert train.step(1)[1] == -0.5 and test.reset(seed=0) and test.step(1)[1] == -1.0
    agent = Agent.train(**keys, save=tmp_path / "agent")
    assert agent.config.env.name == "scaled" and Agent.load(tmp_path / "agent").config.reward_scale == 0.5
    code, out, err = run_cli(["play", "--load", str(tmp_path / "agent"), "--episodes", "1"])
    assert code == 0, err
    pytest.importorskip("onnx")
    code, _, err = run_cli(["export", "--load", str(tmp_path / "agent"), "--out", str(tmp_path / "p.onnx"),
                            "--check", "0"])
    assert code == 0, err


def test_a_scaled_agent_takes_the_inner_envs_raw_observations_in_predict_evaluate_and_onnx(tmp_path):
    """An agent of a ``scaled`` env (auto's observation scaling) faces its user as the inner env: predict takes
    MountainCar's raw observation and acts as the trained policy does on the scaled one; evaluate and play
    run on MountainCar-v0 itself; the ONNX graph takes the raw observation and gives predict's actions."""
    import torch

    from selflearn import Agent
    from selflearn.rl.build import make_env
    from selflearn.rl.config import RunConfig

    torch.set_num_threads(1)
    keys = dict(env="scaled", scaled_env="MountainCar-v0", obs_scale=[0.5, 0.07], obs_shift=[-0.3, 0.0],
                method="ddqn", memory="expr", steps=400, seed=0)
    Agent.train(**keys, save=tmp_path / "agent")
    agent = Agent.load(tmp_path / "agent")
    raw_env = gym.make("MountainCar-v0")
    assert agent.observation_space == raw_env.observation_space
    assert agent.scaled and agent.env_name == "MountainCar-v0"
    assert repr(agent) == "Agent(ddqn+expr+eg on MountainCar-v0 (scaled))"
    scaled_env = make_env(RunConfig(**keys), evaluation=True)
    trainer = agent._trainer
    for seed in range(5):
        o_raw, _ = raw_env.reset(seed=seed)
        o_scaled, _ = scaled_env.reset(seed=seed)
        assert np.array_equal(agent.network_input(o_raw), trainer.memory.policy_input(o_scaled))
        assert agent.predict(o_raw) == trainer.method.act(trainer.memory.policy_input(o_scaled))
    assert agent.evaluate("MountainCar-v0", episodes=2, seed=4)["returns"] == agent.evaluate(episodes=2, seed=4)["returns"]
    with pytest.raises(UserError, match="use the env it was trained on .'MountainCar-v0'."):
        agent.evaluate("CartPole-v1", episodes=1)
    pytest.importorskip("onnxruntime")
    from selflearn.rl.export import export_onnx, onnx_inputs, session

    # a Q network whose greedy action changes across the observation box (400 steps may leave it constant),
    # so that the graph's actions can only match predict's if it scales the raw input the same way
    weights, meta = trainer.method.state_dict()
    generator = torch.Generator().manual_seed(0)
    trainer.method.load_state_dict({k: torch.randn(v.shape, generator=generator) if k.startswith("q.") else v
                                    for k, v in weights.items()}, meta)
    path = export_onnx(agent, tmp_path / "p.onnx")
    raw_env.observation_space.seed(0)
    observations = [raw_env.reset(seed=s)[0] for s in range(20)] + [raw_env.observation_space.sample() for _ in range(80)]
    got = session(path).run(None, onnx_inputs(agent, observations))[0]
    want = [int(agent.predict(o)) for o in observations]
    assert got.tolist() == want and len(set(want)) > 1
    unscaled = session(path).run(None, onnx_inputs(agent, [((o - np.array([-0.3, 0.0])) / np.array([0.5, 0.07])).clip(
        raw_env.observation_space.low, raw_env.observation_space.high).astype(np.float32) for o in observations]))[0]
    assert unscaled.tolist() != want   # fed the scaled observation instead, the graph would act otherwise
    code, out, err = run_cli(["export", "--load", str(tmp_path / "agent"), "--out", str(tmp_path / "q.onnx"),
                              "--check", "200"])
    assert code == 0, err
    assert "on 200 of 200 random observations" in out


def test_auto_json_is_strict_json_with_its_adaptations():
    import json

    def refuse(name):
        raise AssertionError(f"{name} in the JSON: not strict JSON")

    code, out, err = run_cli(["auto", "--env", "CartPole-v1", "--json"])
    assert code == 0, err
    summary = json.loads(out.strip().splitlines()[-1], parse_constant=refuse)   # CartPole's unbounded dims: null
    assert summary["characterisation"]["probe"]["obs_high"][1] is None
    names = [a["name"] for a in summary["adaptations"]["items"]]
    assert names == ["discount", "reward scale", "observation scaling", "exploration schedule"]
    assert summary["adaptations"]["gamma"] == 0.99 and summary["adaptations"]["env_keys"] == {"env": "CartPole-v1"}
