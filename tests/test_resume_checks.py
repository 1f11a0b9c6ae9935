"""Bad input around `selflearn train --resume` and runs that diverge: a state.json with impossible counters is
refused as corrupt, a resume with no budget left says so (not a --learning-starts error), and a non-finite
value is blamed on the learning or the env truly, saying a checkpoint is kept only when one exists."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clirun import run_cli

BITFLIP = ["train", "--env", "bitflip", "--n-bits", "4", "--quiet"]
DIVERGING_DDPG = ["train", "--env", "pendulum", "--method", "ddpg", "--explore", "ou", "--episodes", "3", "--quiet",
                  "--lr", "1e30", "--gamma", "1", "--learning-starts", "10"]


@pytest.fixture
def ck(bitflip_checkpoint) -> Path:
    return bitflip_checkpoint    # tests/conftest.py: a fresh copy of a 2-episode bit-flip checkpoint


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("selflearn: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("edit,expect", [
    (lambda s: s.update(episode=-5), "state.json has episode -5, not a whole number >= 0"),
    (lambda s: s.update(episode=2.5), "state.json has episode 2.5, not a whole number >= 0"),
    (lambda s: s.update(episode="2"), 'state.json has episode "2", not a whole number >= 0'),
    (lambda s: s.update(env_steps=-1), "state.json has env_steps -1, not a whole number >= 0"),
    (lambda s: s.update(updates=None), "state.json has updates null, not a whole number >= 0"),
    (lambda s: s.pop("updates"), "state.json lacks its updates counter"),
    (lambda s: s.update(seconds=float("nan")), "state.json has seconds NaN, not a finite number >= 0"),
    (lambda s: s.update(episode=3), "episode 3 but 2 rows of episode metrics"),
    (lambda s: s.update(env_steps=1), "1 env steps for 2 episodes"),
    (lambda s: s.update(env_steps=401), "2 episodes done at 401 env steps, but the last metrics row is episode 1 at "
                                        "400 env steps"),
    (lambda s: s.update(episode=0, metrics=[]), "400 env steps before the first episode ended"),
])
def test_a_state_json_with_impossible_counters_is_refused(ck, edit, expect):
    state = json.loads((ck / "state.json").read_text())
    edit(state)
    (ck / "state.json").write_text(json.dumps(state))
    before = {p.name: p.read_bytes() for p in ck.iterdir()}
    code, out, err = run_cli(["train", "--quiet", "--resume", str(ck), "--episodes", "4"])
    line = _one_error_line(err)
    assert code == 2 and f"corrupt checkpoint {str(ck)!r}: state.json" in line and expect in line, line
    assert {p.name: p.read_bytes() for p in ck.iterdir()} == before, "a refused checkpoint is left as it was"


@pytest.mark.parametrize("budget,expect", [
    (["--episodes", "1"], "--episodes 1 must be more than the 2 episodes already done in the checkpoint"),
    (["--episodes", "2"], "--episodes 2 must be more than the 2 episodes already done in the checkpoint"),
    ([], "--episodes 2 must be more than the 2 episodes already done in the checkpoint"),  # the saved budget
    (["--steps", "300"], "--steps 300 must be more than the 400 env steps already done in the checkpoint"),
    (["--steps", "400"], "--steps 400 must be more than the 400 env steps already done in the checkpoint"),
])
def test_a_resume_with_no_budget_left_says_so(ck, budget, expect):
    code, _, err = run_cli(["train", "--quiet", "--resume", str(ck), *budget])
    line = _one_error_line(err)
    assert code == 2 and expect in line and "learning-starts" not in line, line
    code, _, err = run_cli(["train", "--quiet", "--resume", str(ck), "--episodes", "3"])
    assert code == 0, err


def test_a_diverging_policy_is_the_learning_and_no_checkpoint_is_claimed(tmp_path):
    out = tmp_path / "snan"
    code, _, err = run_cli(DIVERGING_DDPG + ["--save", str(out)])
    line = _one_error_line(err)
    assert code == 3, line
    assert "the learning diverged" in line and "non-finite action" in line and "smaller --lr" in line, line
    assert "env, not the learning" not in line and "is kept" not in line, line
    assert "no checkpoint was saved yet" in line and not (out / "state.json").exists()


def test_a_diverging_dqn_says_a_checkpoint_is_kept_only_when_there_is_one(tmp_path):
    code, _, err = run_cli(BITFLIP + ["--episodes", "3", "--lr", "1e30", "--save", str(tmp_path / "none")])
    line = _one_error_line(err)
    assert code == 3 and "smaller --lr" in line and "no checkpoint was saved yet" in line, line
    assert "is kept" not in line and not (tmp_path / "none" / "state.json").exists()
    ck = tmp_path / "some"
    code, _, err = run_cli(BITFLIP + ["--episodes", "3", "--lr", "1e30", "--save", str(ck), "--checkpoint-every", "1"])
    line = _one_error_line(err)
    episode = json.loads((ck / "state.json").read_text())["episode"]
    assert code == 3 and f"the last checkpoint, saved in {str(ck)!r} after {episode} episode" in line, line


def test_a_diverging_prioritized_run_names_the_learning_rate(tmp_path):
    code, _, err = run_cli(BITFLIP + ["--episodes", "3", "--lr", "1e30", "--memory", "pprop"])
    line = _one_error_line(err)
    assert code == 3 and "the learning diverged" in line and "smaller --lr" in line, line
