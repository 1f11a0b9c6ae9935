"""The hostile user's round: what a user can do to selflearn from outside, each class refused in one line.

1. A user env (``module:Id``) that breaks the Gymnasium protocol (raises, info None, a string / NaN / inf
   reward, a NaN observation, an observation of another shape, the old 4-value step, a non-bool flag, no
   spaces, a constructor that raises) or a module that cannot be imported (a syntax error, an exception, a
   missing dependency): one line naming the env, the rule and where (reset or step k of episode n), exit 2,
   nothing created or changed, through ``train``, ``auto`` and the Python API (``Agent``). The checks live in
   ``selflearn.rl.checked_env.CheckedEnv``.
2. ``auto`` refuses what ``train`` refuses, with the same rule, before it recommends anything.
3. An episode that never ends: the greedy evaluation stops at ``eval_max_steps`` (default
   ``DEFAULT_EVAL_MAX_STEPS``, ``--eval-max-steps``), and Ctrl-C / SIGTERM inside an endless training episode
   or evaluation ends the run with 130 / 143 and the checkpoint kept (real signals to a child process,
   bounded by timeouts).
4. Budgets beyond any machine (``--steps 1e20``, ``--episodes 1e20``, ``auto --budget 1e20``, 10**20 from
   Python) are refused with the limit (``core.limits.MAX_ENV_STEPS``) and why, before any work.

The toy envs are ``nan_envs.Hostile`` (registered when ``nan_envs`` is imported, as a user's module would).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

import nan_envs
from nan_envs import Hostile, hostile_id
from selflearn.core.errors import NonFiniteError, UserError

TESTS = Path(__file__).resolve().parent
T = ["train", "--episodes", "2", "--quiet", "--method", "dqn", "--learning-starts", "1", "--batch-size", "2"]

MODULES = {
    "badsyntax.py": "import gymnasium as gym\ndef broken(:\n    pass\n",
    "raises_at_import.py": "import gymnasium as gym\nraise RuntimeError('licence server unreachable')\n",
    "needs_missing.py": "import selflearn_no_such_dependency\n",
    "userenvs.py": (
        "import gymnasium as gym\nimport numpy as np\n\n"
        "class NoSpaces(gym.Env):\n"
        "    action_space = gym.spaces.Discrete(2)\n"
        "    def reset(self, *, seed=None, options=None):\n        return np.zeros(2), {}\n"
        "    def step(self, a):\n        return np.zeros(2), 0.0, False, False, {}\n\n"
        "class CtorRaises(gym.Env):\n"
        "    def __init__(self):\n        raise OSError('port 5555 is busy')\n\n"
        "gym.register('NoSpaces-v0', entry_point=NoSpaces)\n"
        "gym.register('CtorRaises-v0', entry_point=CtorRaises)\n"),
}


def snapshot(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        if "__pycache__" in p.parts:
            continue
        out[str(p.relative_to(root))] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture
def work(tmp_path, monkeypatch) -> Path:
    """A scratch current folder holding the user's modules (on sys.path) and a file that must stay as it is."""
    mods = tmp_path / "mods"
    mods.mkdir()
    for name, text in MODULES.items():
        (mods / name).write_text(text)
    (tmp_path / "keep.txt").write_text("unchanged\n")
    monkeypatch.syspath_prepend(str(mods))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def refused(work: Path, argv: list[str], mentions: str) -> str:
    """Run the CLI; assert exit 2, one line ``selflearn: error: ...`` mentioning ``mentions``, no traceback and
    no file created or changed. Returns the line."""
    before = snapshot(work)
    code, out, err = run_cli(argv)
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}; stderr: {err[-2000:]}"
    assert "Traceback" not in err and "Traceback" not in out
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}: {err[-2000:]}"
    assert lines[0].startswith("selflearn: error: "), lines[0]
    assert re.search(mentions, lines[0]), f"the line should mention {mentions!r}: {lines[0]}"
    assert snapshot(work) == before, "a file was created or changed"
    return lines[0]


# ---- 1. a user env that breaks the Gymnasium protocol ------------------------------------------------------
# (kind, what the line says: the rule it broke and where)
PROTOCOL = [
    ("raise-on-reset", r"raised RuntimeError: the simulator is not connected \(at nan_envs\.py line \d+\) in reset of "
                       r"episode 0 \(seed 0\).*must not raise"),
    ("raise-on-step", r"raised ValueError: joint limit exceeded \(at nan_envs\.py line \d+\) in step 1 of episode 0"),
    ("info-none", r"returned info None \(a NoneType\) after reset of episode 0.*info a dict"),
    ("step-info-none", r"returned info None \(a NoneType\) at step 0 of episode 0.*info a dict"),
    ("string-reward", r"returned the reward '1\.0' \(a str\) at step 0 of episode 0.*one real number"),
    ("nan-reward", r"returned a non-finite reward at step 1 of episode 0.*must be a finite number, got nan"),
    ("inf-reward", r"returned a non-finite reward at step 1 of episode 0.*must be a finite number, got inf"),
    ("nan-observation", r"returned a non-finite observation at step 1 of episode 0.*finite numbers"),
    ("wrong-shape", r"returned an observation of shape \(3,\) at step 1 of episode 0.*declared observation_space "
                    r"Box\(-1\.0, 1\.0, \(2,\), float32\)"),
    ("reset-wrong-shape", r"returned an observation of shape \(3,\) after reset of episode 0.*Box\(-1\.0, 1\.0, \(2,\)"),
    ("four-values", r"returned 4 values from step \(the old gym API.*five values \(observation, reward, terminated, "
                    r"truncated, info\)"),
    ("bad-terminated", r"returned terminated 'no' \(a str\) at step 0 of episode 0.*booleans"),
]
# user modules and envs that cannot even be built: (env id, what the line says)
UNBUILDABLE = [
    ("badsyntax:Env-v0", r"module 'badsyntax' of environment 'badsyntax:Env-v0' has a syntax error at badsyntax\.py "
                         r"line 2"),
    ("raises_at_import:Env-v0", r"importing module 'raises_at_import'.*raised RuntimeError: licence server unreachable "
                                r"\(at raises_at_import\.py line 2\)"),
    ("needs_missing:Env-v0", r"needs the package 'selflearn_no_such_dependency', which is not installed"),
    ("userenvs:NoSpaces-v0", r"'userenvs:NoSpaces-v0' has no usable observation_space.*gymnasium\.spaces\.Space"),
    ("userenvs:CtorRaises-v0", r"'userenvs:CtorRaises-v0' raised OSError: port 5555 is busy \(at userenvs\.py line \d+\) "
                               r"while it was made"),
]


@pytest.mark.parametrize("kind, says", PROTOCOL, ids=[k for k, _ in PROTOCOL])
def test_train_refuses_an_env_that_breaks_the_protocol_in_one_line(work, kind, says):
    line = refused(work, T + ["--env", hostile_id(kind), "--save", "ck"], re.escape(repr(hostile_id(kind))) + ".*" + says)
    assert "the env, not the learning, needs fixing" in line and "no checkpoint was saved yet" in line


@pytest.mark.parametrize("env, says", UNBUILDABLE, ids=[e for e, _ in UNBUILDABLE])
def test_train_refuses_a_module_or_env_that_cannot_be_built(work, env, says):
    refused(work, T + ["--env", env, "--save", "ck"], says)


@pytest.mark.parametrize("kind, says", PROTOCOL, ids=[k for k, _ in PROTOCOL])
def test_the_agent_api_refuses_the_same_env_with_the_same_line(tmp_path, kind, says):
    from selflearn import Agent

    with pytest.raises(UserError, match=says) as e:
        Agent.train(env=hostile_id(kind), method="dqn", episodes=2, learning_starts=1, batch_size=2,
                    save=tmp_path / "ck")
    assert "\n" not in str(e.value) and not (tmp_path / "ck").exists()
    if "non-finite" in says:  # a broken contract (exit 2) that callers catching NonFiniteError still catch
        assert isinstance(e.value, NonFiniteError)


@pytest.mark.parametrize("env, says", UNBUILDABLE, ids=[e for e, _ in UNBUILDABLE])
def test_the_agent_api_refuses_a_module_or_env_that_cannot_be_built(work, env, says):
    from selflearn import Agent

    with pytest.raises(UserError, match=says):
        Agent.train(env=env, method="dqn", episodes=2)


@pytest.mark.parametrize("kind", ["nan-reward", "wrong-shape", "step-info-none", "raise-on-step"])
def test_agent_evaluate_holds_an_env_instance_to_the_protocol(kind):
    from selflearn import Agent

    agent = Agent.train(env=hostile_id("ok"), method="dqn", episodes=1, learning_starts=1, batch_size=2,
                        eval_episodes=1)
    with pytest.raises(UserError, match=r"^the env 'Hostile' .* step (0|1) of evaluation episode 0 \(seed 0\)|"
                                        r"^the env 'Hostile' .* step (0|1) of evaluation episode 0;"):
        agent.evaluate(Hostile(kind), episodes=1)


def test_an_env_that_bends_nothing_that_matters_still_trains(work):
    """A numpy float32 reward, a list observation and 0/1 integer flags are within the protocol."""
    code, out, err = run_cli(T + ["--env", hostile_id("lenient"), "--json"])
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["episodes"] == 2 and result["env_steps"] == 20


def test_selflearn_own_envs_are_not_wrapped_and_gym_envs_are():
    from selflearn.rl.build import make_env
    from selflearn.rl.checked_env import find_checked
    from selflearn.rl.config import RunConfig

    assert find_checked(make_env(RunConfig(env="bitflip"))) is None
    assert find_checked(make_env(RunConfig(env="pendulum", method="ddpg"))) is None
    assert find_checked(make_env(RunConfig(env="CartPole-v1"))) is not None
    assert find_checked(make_env(RunConfig(env=hostile_id("ok")), evaluation=True))._role == "evaluation"


# ---- 2. auto applies the checks train applies, before it recommends anything -------------------------------
@pytest.mark.parametrize("kind, says", PROTOCOL, ids=[k for k, _ in PROTOCOL])
def test_auto_refuses_what_train_refuses_with_the_same_rule(work, kind, says):
    auto = refused(work, ["auto", "--env", hostile_id(kind)], says.replace("episode 0", "probe episode 0"))
    assert "recommended" not in auto
    code, _, err = run_cli(T + ["--env", hostile_id(kind)])
    train = err.strip().splitlines()[0]
    rule = lambda line: line.split("needs fixing: ", 1)[1].split("; no checkpoint")[0]  # noqa: E731
    assert code == 2 and rule(auto) == rule(train), (auto, train)


@pytest.mark.parametrize("env, says", UNBUILDABLE[:3], ids=[e for e, _ in UNBUILDABLE[:3]])
def test_auto_refuses_a_module_that_cannot_be_imported(work, env, says):
    refused(work, ["auto", "--env", env], says)


@pytest.mark.parametrize("kind", ["nan-reward", "wrong-shape"])
def test_an_auto_race_on_a_broken_env_creates_no_output_folder(work, kind):
    refused(work, ["auto", "--env", hostile_id(kind), "--budget", "20000", "--out", "au"], r"probe episode 0")


@pytest.mark.parametrize("kind", ["nan-reward", "wrong-shape", "string-reward"])
def test_the_python_auto_api_refuses_before_deciding(tmp_path, kind):
    from selflearn.partA.auto.race import decide_env, run_auto

    with pytest.raises(UserError, match=r"probe episode 0"):
        decide_env({"env": hostile_id(kind)})
    with pytest.raises(UserError, match=r"probe episode 0"):
        run_auto({"env": hostile_id(kind)}, tmp_path / "au", budget=20000, log=lambda *a: None)
    assert not (tmp_path / "au").exists()


# ---- 3. an episode that never ends --------------------------------------------------------------------------
def test_the_greedy_evaluation_of_an_endless_env_stops_at_its_cap():
    from selflearn.rl.config import DEFAULT_EVAL_MAX_STEPS
    from selflearn.rl.trainer import evaluate_greedy

    class Zero:
        def act(self, obs):
            return 0

    ev = evaluate_greedy(Zero(), Hostile("endless"), episodes=2, seed=0)
    assert ev["mean_length"] == DEFAULT_EVAL_MAX_STEPS == 10_000
    assert evaluate_greedy(Zero(), Hostile("endless"), episodes=1, max_steps=7)["mean_length"] == 7


def test_eval_max_steps_caps_the_evaluation_of_an_endless_env(work):
    code, out, err = run_cli(T[:1] + ["--quiet", "--env", hostile_id("endless"), "--steps", "300", "--eval-max-steps",
                                      "25", "--eval-episodes", "2", "--json"])
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["env_steps"] == 300 and result["final_eval"]["mean_length"] == 25


def test_the_default_cap_ends_the_evaluation_of_an_endless_env(work):
    code, out, err = run_cli(T[:1] + ["--quiet", "--env", hostile_id("endless"), "--steps", "300", "--eval-episodes",
                                      "1", "--json"])
    assert code == 0, err
    assert json.loads(out.strip().splitlines()[-1])["final_eval"]["mean_length"] == 10_000


def test_agent_evaluate_on_an_endless_env_ends():
    from selflearn import Agent

    agent = Agent.train(env=hostile_id("endless"), method="dqn", steps=100, learning_starts=1, batch_size=2,
                        eval_episodes=1, eval_max_steps=5)
    assert agent.evaluate(Hostile("endless"), episodes=1)["mean_length"] == 10_000
    assert agent.evaluate(hostile_id("endless"), episodes=1)["mean_length"] == 5  # its own eval_max_steps
    assert agent.evaluate(hostile_id("endless"), episodes=1, max_steps=3)["mean_length"] == 3


DRIVER = "import sys; from selflearn.cli import main; main(sys.argv[1:])"


def _signal_a_training(tmp_path: Path, sig: int, extra: list[str]) -> tuple[int, str, Path]:
    """Start ``selflearn train --save ck`` on the endless env in a child process, send ``sig`` once the env has
    run 100 steps of one episode, and return (exit status, stderr, the checkpoint folder). Every wait is
    bounded: a child that does not start or stop in time is killed and the test fails."""
    mark, ck = tmp_path / "inside-an-episode", tmp_path / "ck"
    env = {**os.environ, "HOSTILE_MARK": str(mark),
           "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    argv = ["train", "--env", hostile_id("endless"), "--quiet", "--save", str(ck), "--capacity", "1000", *extra]
    child = subprocess.Popen([sys.executable, "-c", DRIVER, *argv], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        while not mark.exists():
            assert child.poll() is None, f"the run ended before the endless episode: {child.communicate()[1][-2000:]}"
            assert time.monotonic() < deadline, "the run did not start its endless episode within 90 s"
            time.sleep(0.05)
        child.send_signal(sig)
        _, err = child.communicate(timeout=60)
    except BaseException:
        child.kill()
        child.communicate()
        raise
    return child.returncode, err, ck


@pytest.mark.parametrize("sig, code, name", [(signal.SIGINT, 130, r"Ctrl-C \(SIGINT\)"), (signal.SIGTERM, 143, "SIGTERM")],
                         ids=["SIGINT", "SIGTERM"])
def test_a_signal_inside_an_endless_training_episode_stops_the_run_and_keeps_a_checkpoint(tmp_path, sig, code, name):
    status, err, ck = _signal_a_training(tmp_path, sig, ["--episodes", "5"])
    lines = err.strip().splitlines()
    assert status == code, err[-2000:]
    assert "Traceback" not in err and len(lines) == 1, err[-2000:]
    assert re.search(rf"interrupted by {name} during episode 0, which had not ended 3 s later .* was cut at step \d+: "
                     rf"checkpoint of episode 1 saved in '.*ck'; continue with 'selflearn train --resume", lines[0]), lines[0]
    state = json.loads((ck / "state.json").read_text())
    assert state["episode"] == 1 and state["env_steps"] >= 100
    # the checkpoint is a usable one: the run continues from it (a budget of steps ends the endless episode)
    cmd = ["train", "--quiet", "--resume", str(ck), "--steps", str(state["env_steps"] + 50), "--json"]
    done = subprocess.run([sys.executable, "-c", DRIVER, *cmd], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONPATH": str(TESTS)})
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["env_steps"] == state["env_steps"] + 50


def test_a_signal_inside_an_endless_evaluation_stops_the_run_and_keeps_a_checkpoint(tmp_path):
    """Training episodes of 50 steps (--max-episode-steps), greedy tests after each whose episodes run (almost)
    for ever: the signal arrives inside the first test, which is dropped; the finished episode is kept."""
    status, err, ck = _signal_a_training(tmp_path, signal.SIGINT, ["--episodes", "5", "--max-episode-steps", "50",
                                                                   "--eval-every", "1", "--eval-max-steps", "1e9"])
    line = err.strip().splitlines()[-1]
    assert status == 130 and "Traceback" not in err, err[-2000:]
    assert re.search(r"during the greedy evaluation after episode 1, which had not ended 3 s later and was dropped.*"
                     r"checkpoint of episode 1 saved", line), line
    assert json.loads((ck / "state.json").read_text())["episode"] == 1


# ---- 4. budgets beyond any machine ----------------------------------------------------------------------------
BEYOND = r"is more than any machine can run: a run may take at most 10\*\*12 = 1000000000000"
BUDGETS = [
    (["train", "--steps", "1e20"], r"--steps 1e20 " + BEYOND + r" env steps \(about 12 days"),
    (["train", "--steps", "100000000000000000000"], r"--steps 100000000000000000000 " + BEYOND),
    (["train", "--episodes", "1e20"], r"--episodes 1e20 " + BEYOND + r" episodes, each at least one env step"),
    (["train", "--episodes", "100000000000000000000"], r"--episodes 100000000000000000000 " + BEYOND),
    (["train", "--env", "bitflip", "--episodes", "10000000000"],
     r"10000000000 episodes of up to 200 steps plan 2000000000000 env steps, more than any machine can run"),
    (["train", "--eval-episodes", "1e15"], r"--eval-episodes 1e15 " + BEYOND),
    (["train", "--eval-episodes", "100000000000"], r"eval_episodes 100000000000 of up to 10000 steps plan"),
    (["train", "--eval-max-steps", "1e13"], r"--eval-max-steps 1e13 " + BEYOND),
    (["train", "--max-episode-steps", "1e20"], r"--max-episode-steps 1e20 " + BEYOND),
    (["train", "--steps", "2.5"], r"--steps must be a whole number of env steps, got '2\.5', which has a fraction"),
    (["train", "--steps", "nan"], r"--steps must be a finite whole number"),
    (["train", "--steps", "inf"], r"--steps must be a finite whole number"),
    (["train", "--steps", "0"], r"--steps must be a whole number of env steps >= 1, got 0"),
    (["train", "--steps", "lots"], r"--steps must be a whole number of env steps such as 20000"),
    (["auto", "--env", "CartPole-v1", "--budget", "1e20"], r"--budget 1e20 " + BEYOND),
    (["auto", "--env", "CartPole-v1", "--budget", "100000000000000000000", "--out", "au"],
     r"--budget 100000000000000000000 " + BEYOND),
    (["auto", "--env", "CartPole-v1", "--budget", "2.5e4.1"], r"--budget must be a whole number"),
]


@pytest.mark.parametrize("argv, says", BUDGETS, ids=[" ".join(a) for a, _ in BUDGETS])
def test_a_budget_beyond_any_machine_is_refused_at_once(work, argv, says):
    start = time.monotonic()
    refused(work, argv + (["--quiet"] if argv[0] == "train" else []), says)
    assert time.monotonic() - start < 20, "refused before any work"


def test_a_budget_in_float_notation_that_is_whole_is_taken(work):
    code, out, err = run_cli(["train", "--quiet", "--env", "bitflip", "--n-bits", "4", "--steps", "3e2",
                              "--learning-starts", "10", "--json"])
    assert code == 0, err
    assert json.loads(out.strip().splitlines()[-1])["env_steps"] == 300


@pytest.mark.parametrize("kwargs, says", [
    (dict(steps=10**20), r"steps 100000000000000000000 " + BEYOND),
    (dict(steps=1e20), r"steps 1e\+20 " + BEYOND),
    (dict(episodes=10**13), r"episodes 10000000000000 " + BEYOND),
    (dict(episodes=10**11), r"100000000000 episodes of up to 200 steps plan"),
    (dict(eval_episodes=10**12), r"eval_episodes 1000000000000 of up to 10000 steps plan"),
    (dict(steps=np.int64(10**15)), r"steps 1000000000000000 " + BEYOND),
], ids=["steps-int", "steps-float", "episodes", "episodes-times-limit", "eval-episodes", "numpy-int"])
def test_the_agent_api_refuses_a_budget_beyond_any_machine(tmp_path, kwargs, says):
    from selflearn import Agent

    start = time.monotonic()
    with pytest.raises(UserError, match=says):
        Agent.train(env="bitflip", save=tmp_path / "ck", **kwargs)
    assert time.monotonic() - start < 20 and not (tmp_path / "ck").exists()


def test_auto_and_the_greedy_test_refuse_a_budget_beyond_any_machine(tmp_path):
    from selflearn import Agent
    from selflearn.partA.auto.race import check_race_request, run_auto
    from selflearn.rl.trainer import evaluate_greedy

    with pytest.raises(UserError, match=r"--budget 100000000000000000000 " + BEYOND):
        check_race_request(10**20, 3, 2, 1, tmp_path / "au")
    with pytest.raises(UserError, match=r"--budget 1000000000001 " + BEYOND):
        run_auto({"env": "CartPole-v1"}, tmp_path / "au", budget=10**12 + 1, log=lambda *a: None)
    with pytest.raises(UserError, match=r"--budget must be a whole number of env steps"):
        run_auto({"env": "CartPole-v1"}, tmp_path / "au", budget=2e4, log=lambda *a: None)
    assert not (tmp_path / "au").exists()
    agent = Agent.train(env="bitflip", n_bits=4, episodes=1, eval_episodes=1)
    with pytest.raises(UserError, match=r"1000000000 greedy episodes of up to 10000 steps plan .* more than any machine"):
        agent.evaluate(episodes=10**9)
    with pytest.raises(UserError, match=r"more than any machine"):
        evaluate_greedy(agent, agent.make_env(), 10, max_steps=10**12)


def test_the_shared_budget_check_and_parser():
    from selflearn.core.limits import MAX_ENV_STEPS, check_budget, parse_budget

    assert MAX_ENV_STEPS == 10**12
    assert [parse_budget(t, "--steps") for t in ("20000", "20_000", "2e4", "2.0e4", "+5", "1e12")] == \
        [20000, 20000, 20000, 20000, 5, 10**12]
    assert check_budget(np.int64(7), "x") == 7 and type(check_budget(np.int64(7), "x")) is int
    for bad in ("1e12000", "1000000000001", "9007199254740993", "1e16"):
        with pytest.raises(UserError, match="more than any machine can run"):
            parse_budget(bad, "--steps")
    for bad in (1.0, True, "3", None, 10**20):
        with pytest.raises(UserError, match=r"^x "):
            check_budget(bad, "x")
