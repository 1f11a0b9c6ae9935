"""The public agent API (``from selflearn import Agent``) and ``selflearn play``; the README's example runs."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

from selflearn import Agent
from selflearn.core.errors import UserError

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    text = README.read_text()
    m = re.search(r"<!-- agent-example -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no ```python block after <!-- agent-example -->"
    return m.group(1)


def test_readme_example_runs(tmp_path):
    code = readme_example()
    assert len(code.strip().splitlines()) <= 12
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "return" in r.stdout


def test_import_selflearn_does_not_import_torch():
    r = subprocess.run([sys.executable, "-c", "import sys, selflearn; from selflearn import Agent; "
                        "print('torch' in sys.modules)"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr


@pytest.mark.parametrize("kw", [
    dict(env="pendulum", method="ddqn", steps=400),                       # 21 torques
    dict(env="pendulum", method="ddpg", steps=400),                       # [-1, 1] actor
    dict(env="bitflip", n_bits=5, method="ddpg", memory="hergd", episodes=2, reward="non-shaped"),  # sections + HERGD goal
    dict(env="bitflip", n_bits=5, method="ddqn", memory="her", episodes=2),  # goal dict input
])
def test_train_save_load_predict(tmp_path, kw):
    agent = Agent.train(eval_episodes=1, **kw)
    env = agent.make_env()
    obs, _ = env.reset(seed=3)
    action = agent.predict(obs)
    assert env.action_space.contains(action), (action, env.action_space)
    agent.save(tmp_path / "a")
    loaded = Agent.load(tmp_path / "a")
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        assert np.array_equal(loaded.predict(obs), agent.predict(obs))
    a, b = agent.evaluate(episodes=2, seed=1), loaded.evaluate(episodes=2, seed=1)
    assert a["returns"] == b["returns"]


def test_predict_converts_like_the_trainer():
    agent = Agent.train(env="pendulum", method="ddqn", steps=300, eval_episodes=1)
    env = agent.make_env()
    obs, _ = env.reset(seed=0)
    index = agent.predict_raw(obs)
    assert agent.predict(obs)[0] == pytest.approx(-1.0 + 0.1 * index, abs=1e-6)


def test_train_takes_a_config_and_keyword_overrides(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text('env = "bitflip"\nn_bits = 3\nmethod = "dqn"\nepisodes = 2\n')
    agent = Agent.train(toml, method="ddqn", eval_episodes=1)
    assert agent.config.method == "ddqn" and agent.config.n_bits == 3 and agent.result["episodes"] == 2
    assert not agent.scaled and agent.observation_scaling is None and agent.env_name == "bitflip"
    assert repr(agent) == "Agent(ddqn+expr+eg on bitflip)"


def test_load_refuses_a_folder_that_is_not_an_agent(tmp_path):
    with pytest.raises(UserError, match="not a saved agent"):
        Agent.load(tmp_path)
    with pytest.raises(UserError, match="does not exist"):
        Agent.load(tmp_path / "missing")


def test_evaluate_refuses_other_spaces():
    agent = Agent.train(env="pendulum", method="ddpg", steps=200, eval_episodes=1)
    with pytest.raises(UserError, match="differ from the agent's"):
        agent.evaluate("Pendulum-v1", episodes=1)  # torque [-2, 2] instead of the paper's [-1, 1]


def test_play_prints_statistics_and_renders_a_gif(tmp_path):
    Agent.train(env="pendulum", method="ddpg", steps=200, eval_episodes=1, max_episode_steps=30).save(tmp_path / "a")
    code, out, _ = run_cli(["play", "--load", str(tmp_path / "a"), "--episodes", "2", "--render", str(tmp_path / "frames")])
    assert code == 0 and "2 greedy episodes" in out and "return" in out
    from PIL import Image

    with Image.open(tmp_path / "frames" / "episode.gif") as gif:
        assert gif.n_frames >= 30


def test_play_bad_load_is_one_line_exit_2(tmp_path):
    code, _, err = run_cli(["play", "--load", str(tmp_path), "--episodes", "2"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "not a saved agent" in err
