"""The one trainer loop: results, determinism, callbacks, greedy evaluation, checkpoints and resume."""

import json

import numpy as np
import pytest
import torch

from selflearn.core.errors import NonFiniteError, UserError
from selflearn.rl.build import make_env
from selflearn.rl.config import RunConfig
from selflearn.rl.trainer import Trainer, eval_seed, evaluate_greedy, train

torch.set_num_threads(1)
SMALL = dict(n_bits=4, max_episode_steps=30, learning_starts=20, batch_size=16, hidden=(16,), eval_episodes=2)


def _strip(metrics):
    return [{k: v for k, v in m.items() if k != "seconds"} for m in metrics]


def test_result_is_json_and_has_the_contract_keys():
    r = train(RunConfig(episodes=3, **SMALL))
    json.dumps(r)
    for key in ("success_rate", "mean_return", "episodes", "env_steps", "seconds", "metrics", "eval_curve"):
        assert key in r
    assert r["episodes"] == 3 and r["env_steps"] == 90 and len(r["metrics"]) == 3
    assert r["metrics"][-1]["env_steps"] == 90 and r["updates"] == 90 - 20 + 1


def test_same_config_same_numbers():
    c = RunConfig(method="ddpg", episodes=3, **SMALL)
    a, b = train(c), train(c)
    assert _strip(a["metrics"]) == _strip(b["metrics"])
    assert a["final_eval"] == b["final_eval"]
    other = train(c.replace(seed=1))
    assert _strip(other["metrics"]) != _strip(a["metrics"])


def test_steps_budget_and_eval_curve():
    r = train(RunConfig(steps=75, eval_every=1, **SMALL))
    assert r["env_steps"] == 75 and r["episodes"] == 3               # 30 + 30 + 15
    assert [p["episode"] for p in r["eval_curve"]] == [1, 2, 3]
    assert all(p["success_rate"] in (0.0, 0.5, 1.0) for p in r["eval_curve"])


def test_an_evaluation_is_seeded_by_the_run_seed_and_its_tag_alone():
    """``Trainer.evaluate`` (and a lockstep group's tests) seed the greedy test with ``eval_seed(seed, tag)``:
    the same test again, whatever ran before it; another tag, another seed."""
    trainer = Trainer(RunConfig(target="random", episodes=1, seed=7, **SMALL))
    c = trainer.config
    first = trainer.evaluate(tag=3)
    trainer.evaluate(tag=4)
    assert trainer.evaluate(tag=3) == first == evaluate_greedy(trainer.agent, trainer.eval_env, c.eval_episodes,
                                                               seed=eval_seed(7, 3))
    assert len({eval_seed(7, tag) for tag in (-1, 0, 1, 2)} | {eval_seed(8, 0)}) == 5
    assert all(0 <= eval_seed(s, tag) < 2**31 for s in (0, 2**32 - 1) for tag in (-1, 10**6))


def test_callback_stops_early_and_sees_evaluations():
    seen = []

    def cb(event):
        seen.append(event)
        return event["episode"] == 1

    r = train(RunConfig(episodes=10, eval_every=1, **SMALL), callback=cb)
    assert r["episodes"] == 2 and r["stopped_early"] and len(seen) == 2
    assert seen[0]["eval"]["episodes"] == 2 and "agent" in seen[0]


def test_evaluate_greedy_on_bitflip_success_within_n_flips():
    config = RunConfig(n_bits=5)
    env = make_env(config, evaluation=True)

    class Oracle:  # flips the first wrong bit
        def act(self, obs):
            return int(np.flatnonzero(obs != env.unwrapped.goal)[0])

    class Stuck:
        def act(self, obs):
            return 0

    good = evaluate_greedy(Oracle(), env, episodes=3)
    assert good["success_rate"] == 1.0 and good["mean_length"] == env.unwrapped.goal.sum()
    bad = evaluate_greedy(Stuck(), env, episodes=2)
    assert bad["success_rate"] == (1.0 if env.unwrapped.goal.tolist() == [1, 0, 0, 0, 0] else 0.0)
    assert bad["mean_length"] <= 5                                   # the greedy test allows n flips


@pytest.mark.parametrize("kw", [dict(env="CartPole-v1", method="dqn"), dict(env="Pendulum-v1", method="ddpg", explore="oua"),
                                dict(env="MountainCarContinuous-v0", method="ddqn"), dict(env="pendulum", method="ddqn"),
                                dict(env="bitflip", method="ddpg", explore="egc"),
                                dict(env="gymnasium.envs.classic_control:CartPole-v1", method="ddqn")])
def test_any_gymnasium_env_trains(kw):
    r = train(RunConfig(steps=120, learning_starts=32, batch_size=16, hidden=(16,), eval_episodes=1, eval_max_steps=50, **kw))
    assert r["env_steps"] == 120 and r["updates"] > 0 and np.isfinite(r["mean_return"])


def test_checkpoint_round_trip(tmp_path):
    c = RunConfig(method="ddpg", episodes=2, **SMALL)
    t = Trainer(c)
    t.run(save_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json", "memory.safetensors", "state.json", "weights.safetensors"]
    u = Trainer(c)
    u.load(tmp_path)
    x = np.ones(u.memory.input_dim, np.float32)
    assert np.array_equal(t.method.act(x), u.method.act(x))
    for k in t.memory.storage.data:
        assert np.array_equal(t.memory.storage.data[k], u.memory.storage.data[k])
    assert u.episode == 2 and u.env_steps == 60


@pytest.mark.parametrize("kw", [dict(method="ddqn", target="random"), dict(method="ddpg", explore="ou"),
                                dict(env="pendulum", method="ddpg", explore="oua", max_episode_steps=20),
                                dict(method="ddqn", memory="pprop"), dict(method="dqn", memory="her", target="random")])
def test_resume_continues_the_same_run(tmp_path, kw):
    c = RunConfig(**{**SMALL, "episodes": 5, **kw})
    straight = train(c)
    first = train(c, save_dir=tmp_path, callback=lambda e: e["episode"] == 1)  # interrupted after 2 episodes
    assert first["episodes"] == 2
    resumed = train(c, resume_dir=tmp_path)
    assert resumed["episodes"] == 5
    assert _strip(resumed["metrics"]) == _strip(straight["metrics"])
    assert resumed["final_eval"] == straight["final_eval"]


def test_resume_refuses_another_config_and_may_extend_the_budget(tmp_path):
    c = RunConfig(episodes=2, **SMALL)
    train(c, save_dir=tmp_path)
    with pytest.raises(UserError, match="another config"):
        train(c.replace(lr=0.01), resume_dir=tmp_path)
    r = train(c.replace(episodes=3), resume_dir=tmp_path)
    assert r["episodes"] == 3


def test_corrupt_or_missing_checkpoint(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        train(RunConfig(**SMALL), resume_dir=tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="config.json is missing"):
        train(RunConfig(**SMALL), resume_dir=tmp_path / "empty")
    c = RunConfig(episodes=1, **SMALL)
    good = tmp_path / "good"
    train(c, save_dir=good)
    (good / "weights.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(UserError, match="corrupt checkpoint"):
        train(c, resume_dir=good)
    other = tmp_path / "other"
    train(c, save_dir=other)
    train(c, save_dir=good)
    (good / "memory.safetensors").write_bytes((other / "memory.safetensors").read_bytes())  # mixed saves
    with pytest.raises(UserError, match="another save"):
        train(c, resume_dir=good)
    (good / "state.json").write_text("{")
    with pytest.raises(UserError, match="corrupt checkpoint"):
        train(c, resume_dir=good)


def test_non_finite_td_stops_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    c = RunConfig(episodes=4, **SMALL)
    t = Trainer(c)
    t.run(save_dir=tmp_path)  # good checkpoint after 4 episodes
    before = (tmp_path / "weights.safetensors").read_bytes()
    t2 = Trainer(c.replace(episodes=6))
    t2.load(tmp_path)
    monkeypatch.setattr(t2.method, "update", lambda batch: np.full(len(batch.indices), np.nan, np.float32))
    with pytest.raises(NonFiniteError, match="non-finite"):
        t2.run(save_dir=tmp_path, checkpoint_every=1)
    assert (tmp_path / "weights.safetensors").read_bytes() == before


def test_her_needs_a_goal_env():
    with pytest.raises(UserError, match="envs that work: bitflip"):
        train(RunConfig(env="CartPole-v1", method="dqn", memory="her", steps=10))
    env = make_env(RunConfig(memory="her", n_bits=3))
    assert set(env.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}


def test_evaluate_greedy_counts_success_reached_within_max_steps_on_a_training_env():
    from selflearn.envs.bitflip import BitFlipEnv

    env = BitFlipEnv(n_bits=3)  # training form: 200 flips, does not end on success
    goal = env.goal

    class Oracle:
        def act(self, obs):
            wrong = np.flatnonzero(obs != goal)
            return int(wrong[0]) if len(wrong) else 0     # at the target it flips away again

    r = evaluate_greedy(Oracle(), env, episodes=1, max_steps=3)
    assert r["success_rate"] == 1.0 and r["mean_length"] == 3
    assert evaluate_greedy(Oracle(), env, episodes=1, max_steps=int(goal.sum()) - 1)["success_rate"] == 0.0 or goal.sum() == 1
