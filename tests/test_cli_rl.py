"""CLI: ``selflearn list``, ``train`` (success, --json, save/resume, --config) and every bad-input case."""

import json

import pytest

from selflearn.cli import main

FAST = ["--n-bits", "3", "--batch-size", "8", "--hidden", "8", "--learning-starts", "8", "--eval-episodes", "1", "--quiet"]


def run(argv, capsys):
    code = 0
    try:
        main(argv)
    except SystemExit as exc:
        code = exc.code or 0
    out, err = capsys.readouterr()
    return code, out, err


def test_list_names_everything(capsys):
    code, out, _ = run(["list"], capsys)
    assert code == 0
    for name in ("dqn", "ddqn", "ddpg", "expr", "prank", "pprop", "her", "hergd", "eg", "egc", "ou", "oua",
                 "bitflip", "pendulum", "CartPole-v1", "Valid combinations"):
        assert name in out


def test_train_json_last_line(capsys):
    code, out, _ = run(["train", "--env", "bitflip", "--method", "ddqn", "--memory", "expr", "--explore", "eg",
                        "--reward", "shaped", "--target", "random", "--episodes", "2", "--seed", "1", "--json", *FAST], capsys)
    assert code == 0
    result = json.loads(out.strip().splitlines()[-1])
    assert result["episodes"] == 2 and result["env_steps"] == 400
    assert 0.0 <= result["success_rate"] <= 1.0 and result["seconds"] > 0 and "mean_return" in result


def test_train_gym_env_with_steps_and_table_output(capsys):
    code, out, _ = run(["train", "--env", "Pendulum-v1", "--method", "ddpg", "--explore", "ou", "--steps", "60",
                        "--batch-size", "8", "--hidden", "8", "--learning-starts", "8", "--eval-episodes", "1", "--quiet"], capsys)
    assert code == 0 and "greedy mean return" in out and "60" in out


def test_save_resume_and_config_file(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text('method = "ddpg"\nexplore = "egc"\nn_bits = 3\nepisodes = 1\nbatch_size = 8\nhidden = [8]\n'
                   'learning_starts = 8\neval_episodes = 1\n')
    ck = tmp_path / "ck"
    code, out, _ = run(["train", "--config", str(cfg), "--save", str(ck), "--json", "--quiet"], capsys)
    assert code == 0 and json.loads(out.splitlines()[-1])["config"]["method"]["name"] == "ddpg"
    code, out, _ = run(["train", "--resume", str(ck), "--episodes", "2", "--json", "--quiet"], capsys)
    result = json.loads(out.splitlines()[-1])
    assert code == 0 and result["episodes"] == 2 and result["env_steps"] == 400 and result["explore"] == "egc"


@pytest.mark.parametrize("argv,expect", [
    (["train", "--method", "dqm"], "unknown method 'dqm'; choose one of: ddpg, ddqn, dqn"),
    (["train", "--memory", "fifo"], "unknown memory 'fifo'; choose one of: expr, her, hergd, pprop, prank"),
    (["train", "--explore", "boltzmann"], "unknown exploration 'boltzmann'"),
    (["train", "--method", "dqn", "--explore", "ou"], "does not work with method 'dqn'"),
    (["train", "--method", "ddpg", "--explore", "eg"], "ddpg takes --explore egc or ou or oua"),
    (["train", "--env", "pendulum", "--memory", "her"], "envs that work: bitflip"),
    (["train", "--env", "CartPole-v1", "--method", "dqn", "--memory", "her"], "needs a goal-conditioned env"),
    (["train", "--env", "NoSuchEnv-v9"], "unknown environment 'NoSuchEnv-v9'"),
    (["train", "--env", "nomodule:Foo-v0"], "unknown environment"),
    (["train", "--reward", "dense"], "bad value for reward"),
    (["train", "--target", "lut"], "bad value for target"),
    (["train", "--env", "pendulum", "--n-bits", "4"], "--n-bits applies to bitflip only"),
    (["train", "--episodes", "2", "--steps", "5"], "either --episodes or --steps"),
    (["train", "--hidden", "64,x"], "hidden must be"),
    (["train", "--batch-size", "0"], "bad value for batch_size"),
    (["train", "--env", "CartPole-v1", "--method", "dqn", "--bogus"], "No such option"),
    (["train", "--resume", "/definitely/not/here"], "does not exist"),
])
def test_bad_input_is_one_line_exit_2(argv, expect, capsys):
    code, out, err = run(argv, capsys)
    assert code == 2
    assert expect in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err + out


def test_malformed_and_unknown_key_configs(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("method = \n")
    code, _, err = run(["train", "--config", str(bad)], capsys)
    assert code == 2 and "malformed config file" in err and len(err.strip().splitlines()) == 1
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('methd = "dqn"\n')
    code, _, err = run(["train", "--config", str(unknown)], capsys)
    assert code == 2 and "unknown config key 'methd'" in err
    code, _, err = run(["train", "--config", str(tmp_path / "missing.toml")], capsys)
    assert code == 2 and "does not exist" in err


def test_missing_and_corrupt_checkpoint(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = run(["train", "--resume", str(tmp_path / "empty")], capsys)
    assert code == 2 and "config.json is missing" in err
    ck = tmp_path / "ck"
    code, *_ = run(["train", "--episodes", "1", "--save", str(ck), *FAST], capsys)
    assert code == 0
    (ck / "weights.safetensors").write_bytes(b"\x00" * 10)
    code, out, err = run(["train", "--resume", str(ck), "--episodes", "2"], capsys)
    assert code == 2 and "corrupt checkpoint" in err and "Traceback" not in err
    (ck / "config.json").write_text("{not json")
    code, _, err = run(["train", "--resume", str(ck)], capsys)
    assert code == 2 and "corrupt checkpoint" in err
