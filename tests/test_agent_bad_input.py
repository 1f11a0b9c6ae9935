"""Bad input through the public agent API (``selflearn.Agent``) is one UserError that says what is wrong and
what would be right: never a numpy / gymnasium / AttributeError traceback, never a silently wrong action.
Valid input keeps giving the actions it gave before."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

from selflearn import Agent
from selflearn.core.errors import UserError
from selflearn.rl.export import random_observations
from selflearn.rl.trainer import evaluate_greedy

KINDS = {
    "bitflip": dict(env="bitflip", n_bits=4, episodes=2),                                   # MultiBinary(4)
    "her": dict(env="bitflip", n_bits=4, method="ddqn", memory="her", episodes=2),            # goal dict
    "hergd": dict(env="bitflip", n_bits=5, method="ddpg", memory="hergd", episodes=2, reward="non-shaped"),
    "cartpole": dict(env="CartPole-v1", method="dqn", steps=300),                            # Box, partly unbounded
    "pendulum": dict(env="pendulum", method="ddpg", steps=200),                              # bounded Box
    "frozenlake": dict(env="FrozenLake-v1", method="dqn", steps=300),                        # Discrete(16)
}


@pytest.fixture(scope="module")
def agents():
    return {name: Agent.train(eval_episodes=1, **kw) for name, kw in KINDS.items()}


def one_line_user_error(call, match):
    with pytest.raises(UserError, match=match) as info:
        call()
    assert type(info.value) is UserError and len(str(info.value).splitlines()) == 1, str(info.value)
    return str(info.value)


# -- 1. predict: exactly one observation of the agent's observation space ------------------------------------
def bits(*v):
    return np.array(v, dtype=np.int8)


BAD_OBSERVATIONS = [
    ("bitflip", np.zeros(3), r"observation has shape \(3,\), the agent expects \(4,\) \(MultiBinary\(4\)\)"),
    ("bitflip", 0, r"has shape \(\), the agent expects \(4,\)"),
    ("bitflip", "0101", r"must be an array of numbers of shape \(4,\).*got str '0101'"),
    ("bitflip", np.array(list("0101")), r"must be an array of numbers.*dtype <U1"),
    ("bitflip", np.zeros((2, 4)), r"has shape \(2, 4\).*a batch of 2, not one observation"),
    ("bitflip", np.zeros((1, 4)), r"has shape \(1, 4\).*a batch of 1, not one observation"),
    ("bitflip", np.zeros((4, 1)), r"has shape \(4, 1\).*reshape it to \(4,\)"),
    ("bitflip", None, r"must be an array of numbers.*got NoneType None"),
    ("bitflip", {"observation": bits(0, 1, 0, 1)}, r"got dict.*memory='her'"),
    ("bitflip", [[0, 1], [0]], r"must be an array of numbers"),                # ragged
    ("bitflip", np.array([np.nan, 0, 0, 0]), r"observation\[0\] is nan; the agent expects bits, 0 or 1"),
    ("bitflip", bits(0, 2, 0, 0), r"observation\[1\] is 2; the agent expects bits"),
    ("bitflip", bits(0, 0, -1, 0), r"observation\[2\] is -1; the agent expects bits"),
    ("bitflip", np.array([0, 0, 0, 0.5]), r"observation\[3\] is 0.5"),
    ("her", bits(0, 1, 0, 1), r"must be a dict with keys 'observation' and 'desired_goal' \(this agent is goal-cond"),
    ("her", {"observation": bits(0, 1, 0, 1)}, r"lacks 'desired_goal'"),
    ("her", {"observation": bits(0, 1, 0, 1), "desired_goal": bits(1, 1, 0)},
     r"observation\['desired_goal'\] has shape \(3,\), the agent expects \(4,\)"),
    ("her", {"observation": bits(0, 1, 0, 1), "desired_goal": bits(1, 1, 0, 0), "goal": bits(1, 1, 0, 0)},
     r"has unknown key 'goal'"),
    ("her", {"observation": bits(0, 1, 0, 1), "desired_goal": np.array([1, 1, 0, np.nan])},
     r"observation\['desired_goal'\]\[3\] is nan"),
    ("hergd", np.zeros(4), r"has shape \(4,\), the agent expects \(5,\)"),
    ("pendulum", np.array([np.nan, 0.0, 0.0]), r"observation\[0\] is nan; the agent expects finite numbers"),
    ("pendulum", np.array([1.0, 0.0, np.inf]), r"observation\[2\] is inf"),
    ("pendulum", np.array([0.0, 0.0, 100.0]), r"observation\[2\] = 100 is outside .* must lie in \[-8, 8\]"),
    ("pendulum", np.array([1.5, 0.0, 0.0]), r"observation\[0\] = 1.5 is outside .* \[-1, 1\]"),
    ("pendulum", np.zeros(1), r"has shape \(1,\), the agent expects \(3,\)"),
    ("pendulum", np.zeros(3, dtype=complex), r"must be an array of numbers"),
    ("cartpole", np.array([0.0, np.inf, 0.0, 0.0]), r"observation\[1\] is inf"),       # unbounded side: finite only
    ("cartpole", np.array([0.0, -np.nan, 0.0, 0.0]), r"observation\[1\] is nan"),
    ("cartpole", np.array([0.0, 1e39, 0.0, 0.0]), r"observation\[1\] = 1e\+39 is outside .* float32 range"),
    ("cartpole", np.array([10.0, 0.0, 0.0, 0.0]), r"observation\[0\] = 10 is outside .* \[-4.8, 4.8\]"),
    ("frozenlake", -1, r"observation -1 is outside the agent's observation space: it must be in 0..15 \(Discrete"),
    ("frozenlake", 16, r"observation 16 is outside .* 0..15"),
    ("frozenlake", 2.7, r"must be one integer in 0..15 \(Discrete\(16\)\), got float 2.7"),
    ("frozenlake", np.float64(3.0), r"must be one integer in 0..15"),
    ("frozenlake", True, r"got bool True"),
    ("frozenlake", np.array([3]), r"got an array of shape \(1,\)"),
    ("frozenlake", np.array([3, 4]), r"got an array of shape \(2,\)"),
    ("frozenlake", "3", r"got str '3'"),
    ("frozenlake", None, r"must be one integer"),
]


@pytest.mark.parametrize("kind,obs,match", BAD_OBSERVATIONS,
                         ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(BAD_OBSERVATIONS)])
@pytest.mark.parametrize("call", ["predict", "predict_raw", "network_input", "act"])
def test_predict_refuses_what_is_not_one_observation(agents, kind, obs, match, call):
    one_line_user_error(lambda: getattr(agents[kind], call)(obs), match)


def unchecked_raw(agent, obs):
    """The greedy action as before the checks: the memory's network input, the method's act."""
    trainer = agent._trainer
    return trainer.method.act(trainer.memory.policy_input(obs))


def unchecked(agent, obs):
    """``predict`` as before the checks: the raw action, then the paper's conversion."""
    raw = unchecked_raw(agent, obs)
    return np.asarray(agent._convert(raw) if agent._convert is not None else raw)


@pytest.mark.parametrize("kind", list(KINDS))
def test_valid_observations_give_the_same_actions_as_before(agents, kind):
    agent = agents[kind]
    env = agent.make_env()
    observations = list(random_observations(agent, 100, seed=2))
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        for _ in range(8):
            observations.append(obs)
            obs, _, terminated, truncated, _ = env.step(agent.predict(obs))
            if terminated or truncated:
                break
    for obs in observations:
        assert np.array_equal(np.asarray(agent.predict_raw(obs)), np.asarray(unchecked_raw(agent, obs)))
        assert np.array_equal(np.asarray(agent.predict(obs)), unchecked(agent, obs))
        assert np.array_equal(agent.network_input(obs), agent._trainer.memory.policy_input(obs))


@pytest.mark.parametrize("kind,obs,same_as", [
    ("bitflip", [0, 1, 0, 1], bits(0, 1, 0, 1)),                                    # a list
    ("bitflip", np.array([0.0, 1.0, 0.0, 1.0]), bits(0, 1, 0, 1)),                  # float bits
    ("bitflip", np.array([False, True, False, True]), bits(0, 1, 0, 1)),            # bool bits
    ("bitflip", bits(0, 1, 0, 1).astype(np.int64), bits(0, 1, 0, 1)),
    ("her", {"observation": bits(0, 1, 0, 1), "desired_goal": bits(1, 1, 1, 1)},    # achieved_goal left out
     {"observation": bits(0, 1, 0, 1), "achieved_goal": bits(0, 1, 0, 1), "desired_goal": bits(1, 1, 1, 1)}),
    ("cartpole", [0.1, 1e6, -0.2, -1e6], np.array([0.1, 1e6, -0.2, -1e6], np.float32)),  # unbounded: any finite
    ("cartpole", np.array([4.8, 0.0, 0.41887903, 0.0]), np.array([4.8, 0.0, 0.41887903, 0.0], np.float32)),  # bounds
    ("pendulum", np.array([1, 0, -8]), np.array([1.0, 0.0, -8.0], np.float32)),    # ints for a float Box
    ("frozenlake", np.int64(5), 5),
    ("frozenlake", np.array(5), 5),
    ("frozenlake", 0, 0),
    ("frozenlake", 15, 15),
])
def test_equivalent_valid_forms_are_accepted(agents, kind, obs, same_as):
    agent = agents[kind]
    assert np.array_equal(np.asarray(agent.predict(obs)), np.asarray(agent.predict(same_as)))
    assert np.array_equal(np.asarray(agent.predict(same_as)), unchecked(agent, same_as))


# -- 2. evaluate: an env and whole numbers ----------------------------------------------------------------
@pytest.mark.parametrize("env,match", [
    (5, r"env must be None .* or an env instance .*; got int 5"),
    ({}, r"got dict \{\}"),
    (gym.make, r"got function"),
    (gym.Env, r"got the class Env \(pass an instance\)"),
])
def test_evaluate_refuses_what_is_not_an_env(agents, env, match):
    one_line_user_error(lambda: agents["bitflip"].evaluate(env, episodes=1), match)
    one_line_user_error(lambda: agents["bitflip"].check_env(env), match)


@pytest.mark.parametrize("arg,value", [
    ("episodes", "2"), ("episodes", 1.5), ("episodes", float("nan")), ("episodes", float("inf")), ("episodes", True),
    ("episodes", 0), ("episodes", -1), ("episodes", None),
    ("seed", -1), ("seed", 1.5), ("seed", "a"), ("seed", 2**64), ("seed", True), ("seed", float("nan")),
    ("max_steps", 0), ("max_steps", -3), ("max_steps", 2.5), ("max_steps", "x"), ("max_steps", True),
])
def test_evaluate_refuses_bad_numbers(agents, arg, value):
    what = {"episodes": r"episodes must be a whole number >= 1", "seed": r"seed must be",
            "max_steps": r"max_steps must be a whole number >= 1 .* or None"}[arg]
    args = {"episodes": 1, "max_steps": None, "seed": 0, arg: value}
    text = one_line_user_error(lambda: agents["bitflip"].evaluate(**args), what)
    assert "got" in text
    env = agents["bitflip"].make_env()
    one_line_user_error(lambda: evaluate_greedy(agents["bitflip"], env, **args), what)


def test_evaluate_takes_numpy_ints_and_no_seed(agents):
    agent = agents["pendulum"]
    a = agent.evaluate(episodes=np.int64(2), seed=np.int64(3), max_steps=np.int32(5))
    b = agent.evaluate(episodes=2, seed=3, max_steps=5)
    assert a["returns"] == b["returns"] and a["mean_length"] == 5.0
    assert agent.evaluate(episodes=1, seed=None)["episodes"] == 1


# -- 3. save: never over another run -------------------------------------------------------------------------
def checkpoint_id(folder):
    return json.loads((folder / "state.json").read_text())["checkpoint_id"]


def test_save_refuses_a_folder_holding_another_run(agents, tmp_path):
    agents["bitflip"].save(tmp_path / "a")
    before = checkpoint_id(tmp_path / "a")
    one_line_user_error(lambda: agents["cartpole"].save(tmp_path / "a"),
                        r"agent folder .* already holds a checkpoint at episode 2 of another run")
    assert checkpoint_id(tmp_path / "a") == before and Agent.load(tmp_path / "a").config.env == "bitflip"


def test_save_rewrites_the_agents_own_checkpoint(agents, tmp_path):
    agent = agents["bitflip"]
    agent.save(tmp_path / "a")
    agent.save(tmp_path / "b")
    agent.save(tmp_path / "a")                      # still its own: rewritten in place
    loaded = Agent.load(tmp_path / "b")
    loaded.save(tmp_path / "b")                     # the folder it was loaded from
    obs = bits(0, 1, 1, 0)
    assert Agent.load(tmp_path / "b").predict(obs) == agent.predict(obs)
    one_line_user_error(lambda: loaded.save(tmp_path / "a"), r"already holds a checkpoint")  # not loaded's own


def test_save_refuses_its_own_folder_once_another_run_replaced_it(agents, tmp_path):
    agents["bitflip"].save(tmp_path / "a")
    shutil.rmtree(tmp_path / "a")
    agents["hergd"].save(tmp_path / "a")
    one_line_user_error(lambda: agents["bitflip"].save(tmp_path / "a"), r"already holds a checkpoint")
    assert Agent.load(tmp_path / "a").config.memory == "hergd"


def test_save_refuses_a_part_of_a_checkpoint(agents, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "weights.safetensors").write_bytes(b"x")
    one_line_user_error(lambda: agents["bitflip"].save(tmp_path / "a"), r"already holds a checkpoint of another")
    assert (tmp_path / "a" / "weights.safetensors").read_bytes() == b"x"


def test_save_to_a_file_is_refused(agents, tmp_path):
    (tmp_path / "f").write_text("keep")
    one_line_user_error(lambda: agents["bitflip"].save(tmp_path / "f"), r"'.*f' is a file, not a folder")
    one_line_user_error(lambda: agents["bitflip"].save(tmp_path / "f" / "sub"), r"is a file, not a folder")
    assert (tmp_path / "f").read_text() == "keep"


def test_save_into_an_empty_or_unrelated_folder_works(agents, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "notes.txt").write_text("mine")
    agents["bitflip"].save(tmp_path / "a")
    assert Agent.load(tmp_path / "a").config.env == "bitflip" and (tmp_path / "a" / "notes.txt").exists()


def test_train_refuses_to_save_over_a_checkpoint(agents, tmp_path):
    agents["bitflip"].save(tmp_path / "a")
    before = checkpoint_id(tmp_path / "a")
    one_line_user_error(lambda: Agent.train(env="bitflip", n_bits=3, episodes=2, eval_episodes=1, save=tmp_path / "a"),
                        r"save folder .* already holds a checkpoint at episode 2 .* Agent.load")
    assert checkpoint_id(tmp_path / "a") == before
    (tmp_path / "f").write_text("keep")
    one_line_user_error(lambda: Agent.train(env="bitflip", n_bits=3, episodes=2, eval_episodes=1, save=tmp_path / "f"),
                        r"is a file, not a folder")


def test_train_with_save_then_save_again_to_the_same_folder(tmp_path):
    agent = Agent.train(env="bitflip", n_bits=3, episodes=2, eval_episodes=1, save=tmp_path / "a")
    agent.save(tmp_path / "a")  # its own checkpoint
    assert Agent.load(tmp_path / "a").config.n_bits == 3


# -- 4, 5. load: a corrupt checkpoint is one UserError --------------------------------------------------------
@pytest.fixture(scope="module")
def saved(agents, tmp_path_factory):
    folder = tmp_path_factory.mktemp("saved") / "bitflip"
    agents["bitflip"].save(folder)
    return folder


def copy_of(saved, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(saved, folder)
    return folder


def test_load_config_that_is_not_utf8(saved, tmp_path):
    folder = copy_of(saved, tmp_path)
    (folder / "config.json").write_bytes(b"\xff\xfe\x00")
    one_line_user_error(lambda: Agent.load(folder), r"corrupt checkpoint .*config.json is not valid JSON \(not UTF-8")


@pytest.mark.parametrize("env_rng", [
    lambda r: {**r, "bit_generator": "Nope"},
    lambda r: {**r, "bit_generator": "SeedSequence"},
    lambda r: {**r, "bit_generator": "default_rng"},
    lambda r: {**r, "bit_generator": "seed"},
    lambda r: {**r, "bit_generator": 5},
    lambda r: {k: v for k, v in r.items() if k != "bit_generator"},
    lambda r: {**r, "state": 5},
    lambda r: [1, 2],
    lambda r: None,
], ids=["unknown", "seedsequence", "function", "np-random-seed", "number", "no-name", "bad-state", "list", "null"])
def test_load_refuses_a_bad_env_generator_state(saved, tmp_path, env_rng):
    folder = copy_of(saved, tmp_path)
    state = json.loads((folder / "state.json").read_text())
    state["env_rng"] = env_rng(state["env_rng"])
    (folder / "state.json").write_text(json.dumps(state))
    one_line_user_error(lambda: Agent.load(folder), r"corrupt checkpoint .*it does not match its config")


def test_a_good_copy_still_loads(saved, tmp_path):
    agent = Agent.load(copy_of(saved, tmp_path))
    assert agent.predict(bits(1, 0, 1, 0)) == Agent.load(saved).predict(bits(1, 0, 1, 0))


def test_a_batch_larger_than_the_replay_capacity_is_refused_from_python_too():
    """No budget can fill a memory beyond its capacity: the run would act and never learn."""
    from selflearn.core.errors import UserError

    with pytest.raises(UserError, match=r"batch_size 100 is larger than the replay capacity 10"):
        Agent.train(env="bitflip", n_bits=4, batch_size=100, capacity=10, episodes=2, learning_starts=0)
