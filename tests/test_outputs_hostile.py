"""The hostile user's round, outputs: every command that writes follows one rule (``core.fileio.claim_output``).

1. an output never lands on another run's files (another kind's output is refused always, an earlier output of
   the same kind unless the command continues it or ``--overwrite`` is given, a file of a saved folder never);
2. one writer per output: a second process writing the same output is refused, naming the first one's pid;
3. paths no output can be written at (names too long, link loops, non-UTF-8 names, ``OUT.parts`` a file) are
   refused before any work;
4. symbolic links are written through (the link stays), files get the user's umask;
5. a diverged run (exit 3) leaves a loadable checkpoint or no folder; ``auto``'s diverged winner says why;
6. a resumed ``pgp collect`` writes the same bytes as an uninterrupted one;
7. messages point the right way (a PGP model is "a PGP model, not a Part A agent"; wrong types from Python).

A refusal is exit status 2 (3 for a diverged run), one line on stderr starting ``selflearn: error:``, no
traceback, and no file created or changed (the scratch folder is compared byte for byte, hidden files too).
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
import zipfile
from contextlib import contextmanager
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from clirun import run_cli
from conftest import copy_as_cwd

from selflearn import Agent
from selflearn.core.errors import NonFiniteError, UserError
from selflearn.core.fileio import check_output_file, lock_path, output_lock

TESTS = Path(__file__).resolve().parent


# ---- helpers ---------------------------------------------------------------------------------------------
def snapshot(root: Path) -> dict[str, str]:
    """Every entry under ``root`` (hidden ones too) with the SHA-256 of its bytes ('dir' / 'link -> x')."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = f"link -> {os.readlink(p)}"
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("selflearn: error: "), err
    assert "Traceback" not in err
    return lines[0]


def refused(argv: list[str], mentions: str, root: Path, code: int = 2) -> str:
    """Run ``argv``: exit ``code``, one line matching ``mentions``, nothing under ``root`` created or changed."""
    before = snapshot(root)
    got, _, err = run_cli([str(a) for a in argv])
    line = one_line(err)
    assert got == code, err
    assert re.search(mentions, line), line
    assert snapshot(root) == before, "a refused command changed nothing"
    return line


def api_refused(call, mentions: str, root: Path, error: type = UserError) -> str:
    before = snapshot(root)
    with pytest.raises(error) as exc:
        call()
    text = str(exc.value)
    assert "\n" not in text and re.search(mentions, text), text
    assert snapshot(root) == before
    return text


HOLD = ("import sys\nfrom selflearn.core.fileio import output_lock\nwith output_lock(sys.argv[1]):\n"
        "    print('held', flush=True)\n    sys.stdin.read()\n")


@contextmanager
def held_elsewhere(path: Path):
    """The output ``path`` locked by another process (the shared helper's own lock); yields its pid."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, cwd=str(path.parent) if path.parent.exists() else None)
    try:
        assert proc.stdout.readline().strip() == "held"
        yield proc.pid
    finally:
        proc.stdin.close()
        proc.wait(30)


TRAIN = ["train", "--env", "bitflip", "--n-bits", "3", "--episodes", "2", "--eval-episodes", "1", "--quiet"]


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    """Outputs of earlier runs: a Part A checkpoint, a PGP dataset and a trained PGP model (and a folder of models)."""
    root = tmp_path_factory.mktemp("made")
    Agent.train(env="bitflip", n_bits=3, episodes=2, eval_episodes=1).save(root / "ck")
    code, _, err = run_cli(["pgp", "collect", "--episodes", "3", "--sims", "10", "--out", str(root / "h.npz")])
    assert code == 0, err
    code, _, err = run_cli(["pgp", "train", "--data", str(root / "h.npz"), "--method", "pgp", "--out",
                            str(root / "models" / "pgp"), "--steps", "4"])
    assert code == 0, err
    return root


@pytest.fixture
def work(made, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the made outputs as the current folder."""
    return copy_as_cwd(made, tmp_path, monkeypatch)


# ---- 1. an output that lands on another run's files ---------------------------------------------------------
AUTO = ["auto", "--env", "bitflip", "--n-bits", "3", "--budget", "8000", "--race", "2", "--out", "au"]

ANOTHER_RUNS_FILES = [
    ("auto-save-onto-a-checkpoint", AUTO + ["--save", "ck"], r"--save folder 'ck' already holds a checkpoint at "
                                                              r"episode 2 of another run"),
    ("auto-save-onto-a-pgp-model", AUTO + ["--save", "models/pgp"], r"holds a PGP model \(pgp\), not a Part A"),
    ("auto-out-onto-a-checkpoint", AUTO[:-1] + ["ck"], r"auto output folder 'ck' holds a checkpoint at episode 2, not "
                                                      r"a selflearn auto run's folder"),
    ("export-onto-the-agents-weights", ["export", "--load", "ck", "--out", "ck/weights.safetensors", "--check", "0"],
     r"one of the files of a checkpoint at episode 2 in 'ck'"),
    ("export-onto-the-agents-weights-with-overwrite", ["export", "--load", "ck", "--out", "ck/weights.safetensors",
                                                       "--overwrite"], r"would break it"),
    ("export-onto-a-models-config", ["export", "--load", "ck", "--out", "models/pgp/config.json", "--overwrite"],
     r"files of a PGP model"),
    ("export-onto-an-existing-file", ["export", "--load", "ck", "--out", "h.npz"], r"'h.npz' already exists.*--overwrite"),
    ("pgp-train-onto-a-checkpoint", ["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out", "ck"],
     r"--out 'ck' holds a checkpoint at episode 2, not a PGP model"),
    ("pgp-train-all-onto-a-checkpoint", ["pgp", "train", "--data", "h.npz", "--out", "ck"], r"not a folder of PGP models"),
    ("pgp-train-all-onto-one-model", ["pgp", "train", "--data", "h.npz", "--out", "models/pgp"],
     r"holds a PGP model \(pgp\), not a folder of PGP models"),
    ("pgp-train-one-onto-a-folder-of-models", ["pgp", "train", "--data", "h.npz", "--method", "igp", "--out", "models"],
     r"holds PGP models \(pgp\), not a PGP model"),
    ("pgp-train-over-a-finished-model", ["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out", "models/pgp"],
     r"already holds a PGP model \(pgp\); .*--overwrite"),
    ("pgp-train-all-over-finished-models", ["pgp", "train", "--data", "h.npz", "--out", "models"],
     r"already holds PGP models \(pgp\).*--overwrite"),
    ("pgp-train-overwrite-still-refuses-another-kind", ["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out",
                                                        "ck", "--overwrite"], r"not a PGP model"),
    ("train-save-onto-a-pgp-model", TRAIN + ["--save", "models/pgp"], r"holds a PGP model \(pgp\), not a Part A checkpoint"),
    ("train-save-onto-an-auto-folder", TRAIN + ["--save", "auto_out"], r"holds a selflearn auto run"),
    ("train-save-onto-a-foreign-metrics-csv", TRAIN + ["--save", "logs"], r"'logs' already holds metrics.csv"),
    ("pgp-collect-onto-a-models-file", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out",
                                        "models/pgp/model.safetensors"], r"files of a PGP model"),
    ("pgp-collect-onto-a-checkpoint-file", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out",
                                            "ck/state.json"], r"files of a checkpoint"),
    ("play-render-onto-a-checkpoint", ["play", "--load", "ck", "--render", "ck"], r"holds a checkpoint at episode 2, not"),
    ("play-render-onto-earlier-frames", ["play", "--load", "ck", "--render", "frames"], r"already holds frames.*--overwrite"),
]


@pytest.mark.parametrize("name, argv, mentions", ANOTHER_RUNS_FILES, ids=[c[0] for c in ANOTHER_RUNS_FILES])
def test_an_output_never_lands_on_another_runs_files(work, name, argv, mentions):
    (work / "auto_out").mkdir()
    (work / "auto_out" / "auto.sqlite").write_bytes(b"")
    (work / "logs").mkdir()
    (work / "logs" / "metrics.csv").write_text("mine\n")
    (work / "frames").mkdir()
    (work / "frames" / "episode.gif").write_bytes(b"GIF89a")
    refused(argv, mentions, work)


def test_agent_save_and_train_refuse_another_kinds_folder_and_never_suggest_resume(work):
    agent = Agent.load("ck")
    text = api_refused(lambda: agent.save(work / "models" / "pgp"), r"holds a PGP model \(pgp\), not a Part A", work)
    assert "--resume" not in text
    api_refused(lambda: Agent.train(env="bitflip", n_bits=3, episodes=2, save=work / "models"),
                r"holds PGP models \(pgp\), not a Part A checkpoint", work)
    api_refused(lambda: agent.save(work / "models" / "pgp" / "config.json"), r"is a file, not a folder", work)


def test_export_onnx_refuses_an_existing_file_unless_overwrite_and_never_a_checkpoint_file(work):
    from selflearn.rl.export import export_onnx, session

    agent = Agent.load("ck")
    (work / "p.onnx").write_bytes(b"old")
    api_refused(lambda: export_onnx(agent, work / "p.onnx"), r"already exists.*overwrite=True", work)
    api_refused(lambda: export_onnx(agent, work / "ck" / "weights.safetensors", overwrite=True), r"would break it", work)
    export_onnx(agent, work / "p.onnx", overwrite=True)
    session(work / "p.onnx")   # an ONNX model now
    assert Agent.load("ck").config.env == "bitflip"


def test_overwrite_replaces_the_same_kind_and_the_command_own_output_is_continued(work):
    code, _, err = run_cli(["export", "--load", "ck", "--out", "p.onnx", "--check", "0"])
    assert code == 0, err
    refused(["export", "--load", "ck", "--out", "p.onnx", "--check", "0"], r"already exists", work)
    code, _, err = run_cli(["export", "--load", "ck", "--out", "p.onnx", "--check", "0", "--overwrite"])
    assert code == 0, err
    code, _, err = run_cli(["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out", "models/pgp", "--steps", "4",
                            "--overwrite"])
    assert code == 0, err
    # an unfinished save (stopped before its weights were written) loses nothing: trained again without --overwrite
    (work / "models" / "pgp" / "model.safetensors").unlink()
    code, _, err = run_cli(["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out", "models/pgp", "--steps", "4"])
    assert code == 0, err
    # train --resume continues its own checkpoint
    code, _, err = run_cli(["train", "--resume", "ck", "--save", "ck", "--episodes", "3", "--quiet"])
    assert code == 0, err


def test_auto_rerun_with_the_same_save_continues_and_replaces_the_copy_whole(tmp_path):
    from selflearn.partA.auto import race as auto

    keys = {"env": "bitflip", "n_bits": 3, "reward": "shaped"}
    first = auto.run_auto(keys, tmp_path / "a", budget=8000, race=2, save=tmp_path / "agent", log=lambda m: None)
    before = sorted(p.name for p in (tmp_path / "agent").iterdir())
    again = auto.run_auto(keys, tmp_path / "a", budget=8000, race=2, save=tmp_path / "agent", log=lambda m: None)
    assert again["final"] == first["final"] and sorted(p.name for p in (tmp_path / "agent").iterdir()) == before
    assert "metrics.csv" not in before and Agent.load(tmp_path / "agent").config.method == first["winner"]["run"]["method"]
    # a --save folder whose checkpoint is no longer the race's winner (continued with train --resume) is refused
    code, _, err = run_cli(["train", "--resume", str(tmp_path / "agent"), "--steps", "5200", "--quiet"])
    assert code == 0, err
    with pytest.raises(UserError, match="already holds a checkpoint .* of another run, which the race's winner would"):
        auto.run_auto(keys, tmp_path / "a", budget=8000, race=2, save=tmp_path / "agent", log=lambda m: None)


# ---- 2. two processes writing the same output at once --------------------------------------------------------
LOCKED = [
    ("train-save", lambda w: TRAIN + ["--save", "out"]),
    ("train-resume", lambda w: ["train", "--resume", "out", "--episodes", "5", "--quiet"]),
    ("pgp-collect", lambda w: ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "out"]),
    ("pgp-train", lambda w: ["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out", "out", "--steps", "4"]),
    ("pgp-train-all", lambda w: ["pgp", "train", "--data", "h.npz", "--out", "out", "--steps", "4"]),
    ("export", lambda w: ["export", "--load", "ck", "--out", "out", "--check", "0"]),
    ("auto-save", lambda w: AUTO + ["--save", "out"]),
    ("play-render", lambda w: ["play", "--load", "ck", "--episodes", "1", "--render", "out"]),
]


@pytest.mark.parametrize("name, argv", LOCKED, ids=[c[0] for c in LOCKED])
def test_a_second_writer_is_refused_naming_the_first_ones_pid(work, name, argv):
    if name == "train-resume":
        import shutil

        shutil.copytree(work / "ck", work / "out")
    with held_elsewhere(work / "out") as pid:
        line = refused(argv(work), rf"'out' is being written by another process \(pid {pid}\)", work)
    assert "wait for it to end" in line
    assert not lock_path(work / "out").exists()


def test_a_second_writer_from_python_is_refused_too(work):
    from selflearn.rl.export import export_onnx

    agent = Agent.load("ck")
    with held_elsewhere(work / "a") as pid:
        api_refused(lambda: agent.save(work / "a"), rf"being written by another process \(pid {pid}\)", work)
        api_refused(lambda: Agent.train(env="bitflip", n_bits=3, episodes=2, save=work / "a"), rf"pid {pid}", work)
        api_refused(lambda: export_onnx(agent, work / "a"), rf"pid {pid}", work)
    agent.save(work / "a")   # free again: the lock went with the holder, and the file with its block
    assert not lock_path(work / "a").exists()


def test_two_train_processes_on_one_save_folder_one_is_refused_the_other_keeps_its_run(tmp_path):
    save = tmp_path / "run"
    cmd = [sys.executable, "-c", "from selflearn.cli import main; main()", "train", "--env", "CartPole-v1", "--steps",
           "1000000", "--quiet", "--save", str(save)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not lock_path(save).exists():
            assert first.poll() is None and time.monotonic() < deadline, first.stderr.read() if first.poll() else "slow"
            time.sleep(0.2)
        code, _, err = run_cli(["train", "--env", "CartPole-v1", "--steps", "500", "--quiet", "--save", str(save)])
        assert code == 2 and f"(pid {first.pid})" in one_line(err)
        first.send_signal(signal.SIGTERM)   # the first run saves its last finished episode and stops
        _, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 143, err
    assert Agent.load(save).config.env == "CartPole-v1" and not lock_path(save).exists()


def test_the_lock_is_held_again_inside_the_same_process_and_freed_after(tmp_path):
    with output_lock(tmp_path / "x"):
        with output_lock(tmp_path / "x"):
            assert lock_path(tmp_path / "x").read_text().strip() == str(os.getpid())
        assert lock_path(tmp_path / "x").exists()
    assert not lock_path(tmp_path / "x").exists()


# ---- 3. paths no output can be written at ------------------------------------------------------------------------
LONG = "n" * 250          # fits NAME_MAX (255) but not the temporary file and lock beside it
LONGER = "n" * 300        # longer than any name
BAD = os.fsdecode(b"bad\xff")   # a name that is not UTF-8, as Python hands it over from the command line

PATHS = [
    ("train-save-name-too-long", TRAIN + ["--save", LONG], r"name of 250 bytes.*at most 241"),
    ("train-save-component-too-long", TRAIN + ["--save", f"{LONGER}/run"], r"name of 300 bytes"),
    ("export-name-too-long", ["export", "--load", "ck", "--out", LONG + ".onnx"], r"name of 255 bytes"),
    ("collect-name-too-long", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", LONG + ".npz"],
     r"name of 254 bytes"),
    ("pgp-train-name-too-long", ["pgp", "train", "--data", "h.npz", "--out", LONG], r"name of 250 bytes"),
    ("auto-save-name-too-long", AUTO + ["--save", LONG], r"name of 250 bytes"),
    ("play-render-name-too-long", ["play", "--load", "ck", "--render", LONGER], r"name of 300 bytes"),
    ("train-save-link-loop", TRAIN + ["--save", "loop"], r"'loop' goes through a symbolic link loop"),
    ("train-save-inside-a-link-loop", TRAIN + ["--save", "loop/run"], r"symbolic link loop"),
    ("export-link-loop", ["export", "--load", "ck", "--out", "loop"], r"symbolic link loop"),
    ("collect-link-loop", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "loop"], r"symbolic link loop"),
    ("pgp-train-link-loop", ["pgp", "train", "--data", "h.npz", "--out", "loop"], r"symbolic link loop"),
    ("train-save-not-utf8", TRAIN + ["--save", BAD], r"'bad\\udcff' is not UTF-8 text"),
    ("export-not-utf8", ["export", "--load", "ck", "--out", BAD + ".onnx"], r"not UTF-8"),
    ("collect-not-utf8", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", BAD + ".npz"], r"not UTF-8"),
    ("pgp-train-not-utf8", ["pgp", "train", "--data", "h.npz", "--out", BAD], r"not UTF-8"),
    ("auto-save-not-utf8", AUTO + ["--save", BAD], r"not UTF-8"),
    ("collect-parts-is-a-file", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "d.npz"],
     r"'d.npz.parts', the folder beside --out dataset 'd.npz' where the finished episodes .* is a file, not a folder"),
    ("collect-parts-name-too-long", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "n" * 243],
     r"name of 243 bytes"),
]


@pytest.mark.parametrize("name, argv, mentions", PATHS, ids=[c[0] for c in PATHS])
def test_a_path_no_output_can_be_written_at_is_refused_before_any_work(work, name, argv, mentions):
    os.symlink("loop", work / "loop")
    (work / "d.npz.parts").write_text("not a folder\n")
    refused(argv, mentions, work)


def test_paths_from_python_are_checked_the_same_way(work):
    agent = Agent.load("ck")
    os.symlink("loop", work / "loop")
    api_refused(lambda: agent.save(work / LONGER), r"name of 300 bytes", work)
    api_refused(lambda: agent.save(work / "loop"), r"symbolic link loop", work)
    api_refused(lambda: agent.save(work / BAD), r"not UTF-8", work)
    api_refused(lambda: agent.save(work / "nul\x00"), r"NUL", work)
    check_output_file(work / ("n" * 241))          # the longest name that leaves room beside it
    with pytest.raises(UserError, match="at most 241"):
        check_output_file(work / ("n" * 242))


# ---- 4. symbolic links and permissions -------------------------------------------------------------------------------
def test_an_output_that_is_a_link_is_written_through_and_the_link_stays(work):
    from selflearn.rl.export import session

    (work / "target.onnx").write_bytes(b"old")
    os.symlink("target.onnx", work / "link.onnx")
    refused(["export", "--load", "ck", "--out", "link.onnx", "--check", "0"], r"'link.onnx' already exists", work)
    code, _, err = run_cli(["export", "--load", "ck", "--out", "link.onnx", "--check", "0", "--overwrite"])
    assert code == 0, err
    assert (work / "link.onnx").is_symlink() and os.readlink(work / "link.onnx") == "target.onnx"
    session(work / "target.onnx")
    os.symlink("made-by-export.onnx", work / "dangling.onnx")      # a link to nothing yet creates its target
    code, _, err = run_cli(["export", "--load", "ck", "--out", "dangling.onnx", "--check", "0"])
    assert code == 0, err
    assert (work / "dangling.onnx").is_symlink() and (work / "made-by-export.onnx").is_file()
    (work / "real").mkdir()
    os.symlink("real", work / "linked")
    code, _, err = run_cli(TRAIN + ["--save", "linked"])
    assert code == 0, err
    assert (work / "linked").is_symlink() and (work / "real" / "state.json").is_file()
    Agent.load("linked").save(work / "linked")                        # its own checkpoint, through the link
    assert (work / "linked").is_symlink() and Agent.load("real").config.n_bits == 3
    refused(TRAIN + ["--save", "linked"], r"already holds a checkpoint", work)   # the rule looks through the link


def test_outputs_are_written_with_the_users_umask(work):
    from selflearn.partA.auto import race as auto

    old = os.umask(0o027)
    try:
        for argv in (TRAIN + ["--save", "run"], ["export", "--load", "ck", "--out", "p.onnx", "--check", "0"],
                     ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "d2.npz"],
                     ["pgp", "train", "--data", "h.npz", "--method", "pgp", "--out", "m2", "--steps", "4"],
                     ["play", "--load", "ck", "--episodes", "1", "--render", "frames"]):
            code, _, err = run_cli(argv)
            assert code == 0, err
        Agent.load("ck").save(work / "saved")
        auto.run_auto({"env": "bitflip", "n_bits": 3, "reward": "shaped"}, work / "au", budget=8000, race=2,
                      save=work / "winner", log=lambda m: None)
    finally:
        os.umask(old)
    files = [work / "p.onnx", work / "d2.npz"] + [p for d in ("run", "m2", "saved", "winner", "frames")
                                                  for p in (work / d).rglob("*") if p.is_file()]
    modes = {str(p.relative_to(work)): oct(p.stat().st_mode & 0o777) for p in files}
    assert set(modes.values()) == {oct(0o640)}, modes
    folders = {d: oct((work / d).stat().st_mode & 0o777) for d in ("run", "m2", "saved", "winner", "frames")}
    assert set(folders.values()) == {oct(0o750)}, folders


# ---- 5. a diverged run leaves a loadable checkpoint or no folder ----------------------------------------------------
class HugeFromEpisode(gym.Env):
    """Five-step episodes whose rewards from episode ``at`` on are 1e300: finite, but not in the float32 replay
    memory, so the learning diverges (non-finite TD errors) at the next update."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, at: int = 0):
        self.at, self.episode, self.t = at, -1, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        huge = self.episode >= self.at
        return np.full(2, 0.1 * self.t, np.float32), 1e300 if huge else 0.0, False, self.t >= 5, {}


for _at in (0, 3):
    if f"test_outputs_hostile/HugeFrom{_at}-v0" not in gym.registry:
        gym.register(f"test_outputs_hostile/HugeFrom{_at}-v0", entry_point=HugeFromEpisode, kwargs={"at": _at})

DIVERGE = ["train", "--episodes", "8", "--learning-starts", "1", "--batch-size", "2", "--quiet"]


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")
def test_a_run_that_diverges_before_its_first_checkpoint_leaves_no_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env = ["--env", "test_outputs_hostile/HugeFrom0-v0"]
    refused(DIVERGE + env + ["--save", "runs/new"], r"the learning diverged", tmp_path, code=3)  # no runs/ either
    (tmp_path / "empty").mkdir()
    refused(DIVERGE + env + ["--save", "empty"], r"the learning diverged", tmp_path, code=3)
    assert list((tmp_path / "empty").iterdir()) == [], "the folder as it was: no metrics.csv without a checkpoint"
    api_refused(lambda: Agent.train(env="test_outputs_hostile/HugeFrom0-v0", episodes=8, learning_starts=1,
                                    batch_size=2, save=tmp_path / "api"), r"the learning diverged", tmp_path, NonFiniteError)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")
def test_a_run_that_diverges_after_a_checkpoint_leaves_that_checkpoint_loadable(tmp_path):
    save = tmp_path / "run"
    code, _, err = run_cli(DIVERGE + ["--env", "test_outputs_hostile/HugeFrom3-v0", "--checkpoint-every", "1",
                                      "--save", str(save)])
    assert code == 3 and "the learning diverged" in one_line(err)
    agent = Agent.load(save)
    assert json.loads((save / "state.json").read_text())["episode"] >= 3 and agent.config.episodes == 8


def test_auto_says_why_its_winner_failed_to_train_exits_3_and_the_rerun_keeps_the_winner_as_raced(tmp_path, monkeypatch):
    from selflearn.partA.auto import race as auto

    real = auto.race_job

    def diverging(job):
        if job.get("final") and not job.get("after_divergence"):
            raise NonFiniteError("the learning diverged: non-finite TD error at step 3 of episode 7 (ddqn on bitflip); "
                                 "lower the learning rate")
        return real(job)

    monkeypatch.setattr(auto, "race_job", diverging)
    monkeypatch.chdir(tmp_path)
    argv = ["auto", "--env", "bitflip", "--n-bits", "3", "--reward", "shaped", "--budget", "8000", "--race", "2",
            "--out", "au", "--save", "agent"]
    code, _, err = run_cli(argv)
    line = err.strip().splitlines()[-1]   # after the race's progress lines: one line for the failure
    assert "Traceback" not in err and line.startswith("selflearn: error: ")
    assert code == 3 and re.search(r"training the winner \S+ stopped: the learning diverged: non-finite TD error .*; "
                                   r"rerun the same command to save the winner as the race left it \(\d+ env steps\)",
                                   line), line
    assert not (tmp_path / "agent").exists(), "exit 3 copies nothing"
    code, out, err = run_cli(argv + ["--json"])
    assert code == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["final"]["kept"].startswith("the race's checkpoint at") and "diverged" in summary["final"]["kept"]
    assert Agent.load(tmp_path / "agent").config.env == "bitflip"


# ---- 6. a resumed pgp collect equals an uninterrupted one, byte for byte ------------------------------------------
def test_a_resumed_collection_writes_the_same_bytes_as_an_uninterrupted_one(tmp_path, monkeypatch):
    from selflearn.partB import evaluator as planning
    from selflearn.partB.pipeline import collect

    collect(tmp_path / "whole.npz", episodes=3, sims=5, seed=300, workers=1, progress=False)
    real, ran = planning.collect_job, []

    def stop_at_the_second(config):
        if len(ran) == 1:
            raise KeyboardInterrupt
        ran.append(config["seed"])
        return real(config)

    monkeypatch.setattr(planning, "collect_job", stop_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        collect(tmp_path / "cut.npz", episodes=3, sims=5, seed=300, workers=1, progress=False)
    monkeypatch.setattr(planning, "collect_job", real)
    time.sleep(2.1)   # the zip format's clock ticks every 2 s: a timestamp in the file would show
    resumed = collect(tmp_path / "cut.npz", episodes=3, sims=5, seed=300, workers=1, progress=False)
    assert (tmp_path / "cut.npz").read_bytes() == (tmp_path / "whole.npz").read_bytes()
    assert resumed.meta["collect_seconds"] > 0 and not (tmp_path / "cut.npz.parts").exists()
    with zipfile.ZipFile(tmp_path / "cut.npz") as z:
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_two_collections_by_the_command_give_the_same_file(tmp_path):
    argv = ["pgp", "collect", "--episodes", "2", "--sims", "4", "--seed", "7"]
    assert run_cli(argv + ["--out", str(tmp_path / "a.npz")])[0] == 0
    time.sleep(2.1)
    assert run_cli(argv + ["--out", str(tmp_path / "b.npz"), "--workers", "2"])[0] == 0
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()


# ---- 7. messages that point the right way ----------------------------------------------------------------------------
WRONG_WAY = [
    ("play-a-pgp-model", ["play", "--load", "models/pgp"], r"'models/pgp' is a PGP model, not a Part A agent"),
    ("export-a-pgp-model", ["export", "--load", "models/pgp", "--out", "p.onnx"], r"is a PGP model, not a Part A agent"),
    ("train-resume-a-pgp-model", ["train", "--resume", "models/pgp", "--episodes", "3"], r"a PGP model, not a Part A agent"),
    ("play-a-folder-of-pgp-models", ["play", "--load", "models"], r"holds PGP models \(pgp\), not a Part A agent"),
    ("play-an-auto-folder", ["play", "--load", "auto_out"], r"auto run's folder, not a Part A agent.*auto_out/final"),
]


@pytest.mark.parametrize("name, argv, mentions", WRONG_WAY, ids=[c[0] for c in WRONG_WAY])
def test_a_pgp_model_given_where_an_agent_goes_is_named_as_such(work, name, argv, mentions):
    (work / "auto_out").mkdir()
    (work / "auto_out" / "auto.sqlite").write_bytes(b"")
    line = refused(argv, mentions, work)
    assert "corrupt" not in line and "unknown method" not in line
    if "pgp" in name:
        assert "plan --planner pgp --model" in line


def test_agent_load_of_a_pgp_model_and_wrong_types_are_one_user_error(work):
    from selflearn.rl.export import export_onnx

    text = api_refused(lambda: Agent.load(work / "models" / "pgp"), r"is a PGP model, not a Part A agent", work)
    assert "corrupt" not in text
    agent = Agent.load("ck")
    for call, what in ((lambda: Agent.load(5), "agent folder must be a path .* got int 5"),
                       (lambda: Agent.load(None), "got NoneType None"),
                       (lambda: Agent.load(["ck"]), "got list"),
                       (lambda: agent.save(3.5), "agent folder must be a path .* got float 3.5"),
                       (lambda: Agent.train(env="bitflip", episodes=2, save=7), "save folder must be a path"),
                       (lambda: export_onnx(agent, 5), "must be a path")):
        api_refused(call, what, work)
