"""Faults around `selflearn train --save`: Ctrl-C / SIGTERM save a checkpoint at the last finished episode
(and a resumed run equals an uninterrupted one), a periodic checkpoint is taken by default, a full disk
keeps the last good checkpoint and leaves no temporary file, and per-episode metrics are a CSV file."""

from __future__ import annotations

import csv
import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from clirun import run_cli

RUN = ["train", "--env", "bitflip", "--n-bits", "5", "--method", "ddqn", "--memory", "expr", "--seed", "7",
       "--quiet"]
EPISODES = 36


def _cli(argv: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "from selflearn.cli import main; main()", *argv],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _csv_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _wait_rows(path: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while len(_csv_rows(path)) < n and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before the signal could be sent: " + proc.communicate()[1][-500:]
    assert len(_csv_rows(path)) >= n


def _comparable(result: dict) -> dict:
    metrics = [{k: v for k, v in m.items() if k != "seconds"} for m in result["metrics"]]
    final = {k: v for k, v in result["final_eval"].items()}
    return {"metrics": metrics, "final": final, "episodes": result["episodes"], "env_steps": result["env_steps"]}


def _json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def _files(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.mark.slow
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_saves_the_last_finished_episode_and_resume_equals_an_uninterrupted_run(tmp_path, sig, code):
    ck = tmp_path / "ck"
    proc = _cli(RUN + ["--episodes", str(EPISODES), "--save", str(ck)])
    _wait_rows(ck / "metrics.csv", 4, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    state = json.loads((ck / "state.json").read_text())
    done = int(state["episode"])
    assert 4 <= done < EPISODES
    assert f"checkpoint of episode {done} saved in {str(ck)!r}" in lines[0]
    assert "--resume" in lines[0]
    assert len(_csv_rows(ck / "metrics.csv")) == done, "the CSV holds exactly the checkpoint's episodes"
    assert not [p for p in ck.iterdir() if p.name.endswith(".tmp")]
    code, out, err = run_cli(["train", "--quiet", "--json", "--resume", str(ck), "--episodes", str(EPISODES)])
    assert code == 0, err
    resumed = _json(out)
    code, out, err = run_cli(RUN + ["--json", "--episodes", str(EPISODES), "--save", str(tmp_path / "whole")])
    assert code == 0, err
    whole = _json(out)
    assert _comparable(resumed) == _comparable(whole)
    assert len(_csv_rows(ck / "metrics.csv")) == EPISODES


@pytest.mark.slow
def test_with_save_a_checkpoint_is_taken_every_10_episodes_by_default(tmp_path):
    ck = tmp_path / "ck"
    proc = _cli(RUN + ["--episodes", str(EPISODES), "--save", str(ck)])
    _wait_rows(ck / "metrics.csv", 12, proc)
    proc.kill()  # no chance to save anything: what is there was saved periodically
    proc.communicate(timeout=60)
    state = json.loads((ck / "state.json").read_text())
    assert int(state["episode"]) in (10, 20, 30)


def test_a_full_disk_keeps_the_last_checkpoint_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    ck = tmp_path / "ck"
    code, _, err = run_cli(RUN + ["--episodes", "2", "--save", str(ck)])
    assert code == 0, err
    before = _files(ck)
    real_open = open

    def full_disk_open(file, mode="r", *args, **kwargs):  # every new file in the checkpoint folder: disk full
        if any(c in mode for c in "wax") and Path(file).parent == ck:
            raise OSError(errno.ENOSPC, "No space left on device", str(file))
        return real_open(file, mode, *args, **kwargs)

    import builtins

    from selflearn.rl import checkpoint

    monkeypatch.setattr(builtins, "open", full_disk_open)
    monkeypatch.setattr(Path, "write_text", lambda self, *a, **k: full_disk_open(self, "w"))
    monkeypatch.setattr(Path, "write_bytes", lambda self, *a, **k: full_disk_open(self, "wb"))
    for name in dir(checkpoint):
        if name.startswith("save_") and callable(getattr(checkpoint, name)) and name != "save_checkpoint":
            monkeypatch.setattr(checkpoint, name, lambda *a, **k: full_disk_open(ck / ".x.tmp", "wb"))
    code, _, err = run_cli(["train", "--quiet", "--resume", str(ck), "--episodes", "3"])
    monkeypatch.undo()
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "no space left on the device" in lines[0], err
    after = _files(ck)
    log = (after.pop("metrics.csv"), before.pop("metrics.csv"))  # the log records every finished episode
    assert after == before, "the last good checkpoint is intact and no temporary file is left"
    assert log[0] != log[1] and len(_csv_rows(ck / "metrics.csv")) == 3
    code, _, err = run_cli(["train", "--quiet", "--resume", str(ck), "--episodes", "3"])  # disk freed again
    assert code == 0, err
    assert json.loads((ck / "state.json").read_text())["episode"] == 3 and len(_csv_rows(ck / "metrics.csv")) == 3


def test_save_writes_per_episode_metrics_as_csv(tmp_path):
    ck = tmp_path / "ck"
    code, out, err = run_cli(RUN + ["--json", "--episodes", "3", "--save", str(ck)])
    assert code == 0, err
    rows = _csv_rows(ck / "metrics.csv")
    metrics = _json(out)["metrics"]
    assert [int(r["episode"]) for r in rows] == [m["episode"] for m in metrics] == [0, 1, 2]
    assert [float(r["return"]) for r in rows] == pytest.approx([m["return"] for m in metrics])
    assert {"episode", "return", "length", "env_steps", "success", "td_abs_mean", "seconds"} <= set(rows[0])
    mask = os.umask(0)
    os.umask(mask)
    modes = {p.name: p.stat().st_mode & 0o777 for p in ck.iterdir()}
    assert set(modes.values()) == {0o666 & ~mask}, f"written like any file, not 0600 temporaries: {modes}"


def test_an_env_that_returns_nan_is_named_as_the_cause(tmp_path):
    import gymnasium as gym

    from selflearn.core.errors import NonFiniteError
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train

    gym.register("SelflearnNanObs-v0", entry_point="nan_envs:NanAtStepFour")
    config = RunConfig(env="SelflearnNanObs-v0", method="dqn", memory="expr", episodes=2, learning_starts=1,
                       batch_size=2)
    with pytest.raises(NonFiniteError, match=r"env 'SelflearnNanObs-v0' returned a non-finite observation at step 3") as e:
        train(config)
    assert "lr" not in str(e.value), "not a learning-rate problem"
