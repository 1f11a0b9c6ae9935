"""Bad input to every command is one line on stderr and exit status 2, before any work, changing nothing.

Each case runs the CLI in this process (``selflearn.cli.main(argv)``) inside a scratch folder that holds
every prepared input (a foreign SQLite database, a truncated store, a truncated dataset, a checkpoint,
broken TOML files, a plain file where a folder is wanted, ...). A case passes when the command exits
with status 2, prints one or two lines on stderr starting with ``selflearn: error:`` (no traceback),
the line mentions what was wrong, and every file of the scratch folder is byte for byte what it was
(no output file, store row or table created or changed; no temporary file left). Budgets in the cases
are tiny, so a check that is missing fails the test quickly instead of running a long job.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sqlite3
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from clirun import run_cli
from conftest import copy_as_cwd

# a registered env whose module is not installed (as Reacher-v5 is without imageio)
if "test_bad_input/NeedsMissing-v0" not in gym.registry:
    gym.register("test_bad_input/NeedsMissing-v0", entry_point="selflearn_no_such_package.envs:Env")


def snapshot(root: Path) -> dict[str, str]:
    """Every file and folder under ``root`` with the SHA-256 of its bytes ('dir' for folders)."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


# ---- the scratch folder with every prepared input --------------------------------------------------------
def _foreign_db(path: Path) -> None:
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE users (id INTEGER PRIMARY KEY, name TEXT)")
    db.execute("INSERT INTO users (name) VALUES ('ada')")
    db.commit()
    db.close()


def _write_store(path: Path, rows: int) -> None:
    from selflearn.runs.store import ResultsStore

    with ResultsStore(path) as store:
        for i in range(rows):
            store.put("partA", {"x": i}, {"curve": list(range(40))})


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("inputs")
    _foreign_db(root / "foreign.db")
    (root / "notdb.sqlite").write_text("name,score\nada,3\n")
    _write_store(root / "big.sqlite", 300)
    whole = (root / "big.sqlite").read_bytes()
    (root / "trunc.sqlite").write_bytes(whole[: len(whole) // 2])
    (root / "big.sqlite").unlink()
    _write_store(root / "store.sqlite", 0)
    from selflearn.runs.store import ResultsStore
    with ResultsStore(root / "nofields.sqlite") as store:   # a finished bit-flip cell whose result lost its fields
        store.put("partA", {"protocol": "bitflip", "reward": "shaped", "method": "dqn", "memory": "expr",
                            "exploration": "eg", "batch_size": 64, "seed": 0}, {"curve": []})
    (root / "afile").write_text("not a folder\n")
    (root / "adir").mkdir()
    (root / "emptydir").mkdir()
    # datasets: a truncated .npz, a text file, a valid .npz of something else
    np.savez(root / "full.npz", meta=np.array(json.dumps({"format": "selflearn.pgp.dataset/1"})),
             act=np.random.default_rng(0).random((20000, 2)).astype(np.float32))
    whole = (root / "full.npz").read_bytes()
    (root / "t.npz").write_bytes(whole[: len(whole) // 3])
    (root / "full.npz").unlink()
    (root / "notnpz.npz").write_text("hello\n")
    np.savez(root / "other.npz", weights=np.zeros(3))
    assert zipfile.is_zipfile(root / "other.npz") and not zipfile.is_zipfile(root / "t.npz")
    # TOML run configs
    (root / "syntax.toml").write_text("method = \n")
    (root / "unknown.toml").write_text('method = "ddqn"\nno_such_key = 3\n')
    (root / "nan.toml").write_text('method = "ddqn"\nlr = nan\n')
    (root / "ok.toml").write_text('method = "dqn"\nepisodes = 2\n')
    (root / "base5.toml").write_text('memory = {name = "her", base = 5}\n')
    (root / "lr_true.toml").write_text("lr = true\n")
    (root / "ou_with_eg.toml").write_text("ou_sigma = 0.1\n")
    (root / "end_on_success_1.toml").write_text("end_on_success = 1\n")
    # a checkpoint of a tiny run, and copies of it broken in different ways
    code, _, err = run_cli(["train", "--env", "bitflip", "--n-bits", "4", "--method", "ddqn", "--episodes", "2",
                            "--capacity", "1000", "--quiet", "--save", str(root / "ck")])
    assert code == 0, err
    for name in ("ck_dqn", "ck_badjson"):
        (root / name).mkdir()
        for f in (root / "ck").iterdir():
            (root / name / f.name).write_bytes(f.read_bytes())
    cfg = json.loads((root / "ck_dqn" / "config.json").read_text())
    _rename_method(cfg, "dqn")
    (root / "ck_dqn" / "config.json").write_text(json.dumps(cfg, indent=2))
    (root / "ck_badjson" / "config.json").write_text("{not json")
    return root


def _rename_method(cfg: dict, name: str) -> None:
    if isinstance(cfg.get("method"), dict):
        cfg["method"]["name"] = name
    else:
        cfg["method"] = name


@pytest.fixture
def work(inputs, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the inputs as the current folder (defaults like results/ land here and are seen)."""
    return copy_as_cwd(inputs, tmp_path, monkeypatch)


# ---- the cases: (argv, what the one line must mention) ---------------------------------------------------
T = ["train", "--episodes", "2", "--quiet"]  # a tiny budget: a missing check fails fast
TB = T + ["--env", "bitflip", "--n-bits", "4"]
PLAN = ["plan", "--episodes", "1", "--sims", "2", "--store", "s.sqlite"]
EVAL = ["evaluate", "--limit", "1", "--workers", "1", "--store", "e.sqlite"]
REPORT = ["report", "--store", "store.sqlite", "--out", "rep", "--no-figures"]
COLLECT = ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "d.npz"]
PTRAIN = ["pgp", "train", "--data", "t.npz", "--out", "models", "--steps", "2"]
RUN = ["pgp", "run", "--quick", "--workers", "1", "--out", "pgp"]
PLAY = ["play", "--load", "ck"]
EXPORT = ["export", "--load", "ck", "--out", "p.onnx"]
AUTO = ["auto", "--env", "CartPole-v1"]
RACE = AUTO + ["--budget", "20000", "--out", "au"]

CASES: list[tuple[str, list[str], str]] = [
    # -- train: names and combinations
    ("train-unknown-method", T + ["--method", "nope"], r"unknown method 'nope'"),
    ("train-unknown-memory", T + ["--memory", "nope"], r"memory 'nope'"),
    ("train-unknown-explore", T + ["--explore", "nope"], r"nope"),
    ("train-unknown-gym-env", T + ["--env", "NoSuchEnv-v9"], r"NoSuchEnv-v9"),
    ("train-dqn-with-ou", T + ["--method", "dqn", "--explore", "ou"], r"ou"),
    ("train-her-on-pendulum", T + ["--env", "pendulum", "--memory", "her"], r"her"),
    ("train-unknown-reward", TB + ["--reward", "weird"], r"reward|weird"),
    ("train-unknown-target", TB[:-2] + ["--target", "weird"], r"target|weird"),
    ("train-n-bits-on-pendulum", T + ["--env", "pendulum", "--n-bits", "8"], r"n-bits|n_bits"),
    ("train-base-without-transform", TB + ["--memory", "expr", "--base", "pprop"], r"base"),
    ("train-unknown-set-key", TB + ["--set", "no_such_key=1"], r"no_such_key"),
    ("train-malformed-set", TB + ["--set", "alpha"], r"alpha|key=value|KEY=VALUE"),
    # -- train: numbers out of range or not finite
    ("train-n-bits-0", T + ["--n-bits", "0"], r"n.bits"),
    ("train-n-bits-negative", T + ["--n-bits", "-3"], r"n.bits"),
    ("train-n-bits-too-big", T + ["--n-bits", "100000"], r"memory|n.bits|too"),
    ("train-capacity-too-big", TB + ["--capacity", "100000000000"], r"memory|capacity"),
    ("train-hidden-too-big", TB + ["--hidden", "200000,200000"], r"memory|hidden"),
    ("train-hidden-not-numbers", TB + ["--hidden", "abc"], r"hidden"),
    ("train-hidden-zero", TB + ["--hidden", "0,64"], r"hidden"),
    ("train-lr-nan", TB + ["--lr", "nan"], r"lr"),
    ("train-lr-inf", TB + ["--lr", "inf"], r"lr"),
    ("train-lr-negative", TB + ["--lr", "-0.1"], r"lr"),
    ("train-gamma-above-1", TB + ["--gamma", "1.5"], r"gamma"),
    ("train-gamma-nan", TB + ["--gamma", "nan"], r"gamma"),
    ("train-tau-0", TB + ["--tau", "0"], r"tau"),
    ("train-tau-above-1", TB + ["--tau", "2"], r"tau"),
    ("train-batch-size-0", TB + ["--batch-size", "0"], r"batch"),
    ("train-batch-size-never-updates", TB + ["--batch-size", "1000000"], r"batch"),
    ("train-episodes-0", ["train", "--quiet", "--episodes", "0"], r"episodes"),
    ("train-steps-0", ["train", "--quiet", "--steps", "0"], r"steps"),
    ("train-episodes-and-steps", ["train", "--quiet", "--episodes", "2", "--steps", "5"], r"episodes.*steps|steps.*episodes"),
    ("train-seed-negative", TB + ["--seed", "-1"], r"seed"),
    ("train-seed-20-digits", TB + ["--seed", "12345678901234567890"], r"seed"),
    ("train-eval-episodes-0", TB + ["--eval-episodes", "0"], r"eval"),
    ("train-eval-every-negative", TB + ["--eval-every", "-1"], r"eval"),
    ("train-learning-starts-negative", TB + ["--learning-starts", "-1"], r"learning"),
    ("train-checkpoint-every-negative", TB + ["--save", "ck2", "--checkpoint-every", "-1"], r"checkpoint"),
    ("train-checkpoint-every-without-save", TB + ["--checkpoint-every", "1"], r"--save"),
    ("train-alpha-inf", TB + ["--memory", "pprop", "--set", "alpha=inf"], r"alpha"),
    ("train-ou-mu-nan", T + ["--env", "pendulum", "--method", "ddpg", "--explore", "ou", "--set", "ou_mu=nan"], r"ou_mu"),
    ("train-ou-sigma-inf", T + ["--env", "pendulum", "--method", "ddpg", "--explore", "ou", "--set", "ou_sigma=inf"],
     r"ou_sigma"),
    ("train-episodes-not-a-number", ["train", "--episodes", "abc"], r"episodes"),
    ("train-unknown-flag", ["train", "--no-such-flag"], r"no-such-flag"),
    # -- train: config files, checkpoints, output folders
    ("train-config-missing", T + ["--config", "missing.toml"], r"missing.toml"),
    ("train-config-syntax", T + ["--config", "syntax.toml"], r"syntax.toml"),
    ("train-config-unknown-key", T + ["--config", "unknown.toml"], r"no_such_key"),
    ("train-config-nan", T + ["--config", "nan.toml"], r"lr"),
    ("train-resume-missing", T + ["--resume", "nock"], r"nock"),
    ("train-resume-empty-folder", T + ["--resume", "emptydir"], r"emptydir"),
    ("train-resume-bad-json", T + ["--resume", "ck_badjson"], r"ck_badjson"),
    ("train-resume-config-edited", ["train", "--quiet", "--episodes", "3", "--resume", "ck_dqn"], r"ck_dqn"),
    ("train-resume-with-config", ["train", "--quiet", "--episodes", "3", "--resume", "ck", "--config", "ok.toml"],
     r"--config"),
    ("train-resume-other-method", ["train", "--quiet", "--episodes", "3", "--resume", "ck", "--method", "dqn"], r"method"),
    ("train-save-proc", TB + ["--save", "/proc/selflearn-ck"], r"/proc/selflearn-ck"),
    ("train-save-is-a-file", TB + ["--save", "afile"], r"afile"),
    ("train-save-under-a-file", TB + ["--save", "afile/ck"], r"afile"),
    # -- plan
    ("plan-unknown-domain", PLAN + ["--domain", "nope"], r"nope"),
    ("plan-unknown-planner", PLAN + ["--planner", "nope"], r"nope"),
    ("plan-sims-abc", ["plan", "--episodes", "1", "--store", "s.sqlite", "--sims", "abc"], r"sims"),
    ("plan-sims-0", ["plan", "--episodes", "1", "--store", "s.sqlite", "--sims", "0"], r"sims"),
    ("plan-sims-negative-in-list", ["plan", "--episodes", "1", "--store", "s.sqlite", "--sims", "2,-5"], r"sims"),
    ("plan-episodes-0", ["plan", "--sims", "2", "--store", "s.sqlite", "--episodes", "0"], r"episodes"),
    ("plan-seed-negative", PLAN + ["--seed", "-1"], r"seed"),
    ("plan-seed-huge", PLAN + ["--seed", "123456789012345678901"], r"seed"),
    ("plan-particles-0", PLAN + ["--particles", "0"], r"particles"),
    ("plan-workers-0", PLAN + ["--workers", "0"], r"workers"),
    ("plan-param-not-a-number", PLAN + ["--param", "c=abc"], r"\bc\b"),
    ("plan-param-unknown", PLAN + ["--param", "nope=1"], r"nope"),
    ("plan-param-malformed", PLAN + ["--param", "c"], r"NAME=VALUE|c"),
    ("plan-param-nan", PLAN + ["--param", "c=nan"], r"\bc\b"),
    ("plan-param-negative-k", PLAN + ["--param", "k_a=-1"], r"k_a"),
    ("plan-model-with-pomcpow", PLAN + ["--planner", "pomcpow", "--model", "adir"], r"--model"),
    ("plan-learned-without-model", PLAN + ["--planner", "pgp"], r"--model"),
    ("plan-model-missing", PLAN + ["--planner", "pgp", "--model", "nomodel"], r"nomodel"),
    ("plan-store-foreign", ["plan", "--episodes", "1", "--sims", "2", "--store", "foreign.db"], r"foreign.db"),
    ("plan-store-not-sqlite", ["plan", "--episodes", "1", "--sims", "2", "--store", "notdb.sqlite"], r"notdb.sqlite"),
    ("plan-store-truncated", ["plan", "--episodes", "1", "--sims", "2", "--store", "trunc.sqlite"], r"truncated"),
    ("plan-store-proc", ["plan", "--episodes", "1", "--sims", "2", "--store", "/proc/s.sqlite"], r"/proc/s.sqlite"),
    ("plan-store-folder", ["plan", "--episodes", "1", "--sims", "2", "--store", "adir"], r"adir"),
    ("plan-plot-proc", PLAN + ["--plot", "/proc/plots"], r"/proc/plots"),
    ("plan-plot-is-a-file", PLAN + ["--plot", "afile"], r"afile"),
    # -- evaluate
    ("evaluate-unknown-grid", EVAL + ["--grid", "nope"], r"nope"),
    ("evaluate-seeds-0", EVAL + ["--seeds", "0"], r"seeds"),
    ("evaluate-workers-0", ["evaluate", "--limit", "1", "--store", "e.sqlite", "--workers", "0"], r"workers"),
    ("evaluate-limit-0", ["evaluate", "--workers", "1", "--store", "e.sqlite", "--limit", "0"], r"limit"),
    ("evaluate-max-hours-0", ["evaluate", "--workers", "1", "--store", "e.sqlite", "--max-hours", "0"], r"--max-hours must be a positive"),
    ("evaluate-max-hours-nan", ["evaluate", "--workers", "1", "--store", "e.sqlite", "--max-hours", "nan"], r"--max-hours must be a positive"),
    ("plan-max-hours-negative", ["plan", "--episodes", "1", "--sims", "1", "--max-hours", "-2"], r"--max-hours must be a positive"),
    ("evaluate-store-foreign", ["evaluate", "--limit", "1", "--workers", "1", "--store", "foreign.db"], r"foreign.db"),
    ("evaluate-store-not-sqlite", ["evaluate", "--limit", "1", "--workers", "1", "--store", "notdb.sqlite"], r"notdb"),
    ("evaluate-store-truncated", ["evaluate", "--limit", "1", "--workers", "1", "--store", "trunc.sqlite"], r"truncated"),
    ("evaluate-store-proc", ["evaluate", "--limit", "1", "--workers", "1", "--store", "/proc/e.sqlite"], r"/proc/e"),
    ("evaluate-report-proc", EVAL + ["--report", "/proc/rep"], r"/proc/rep"),
    ("evaluate-report-is-a-file", EVAL + ["--report", "afile"], r"afile"),
    # -- report
    ("report-store-missing", ["report", "--store", "none.sqlite", "--out", "rep"], r"none.sqlite"),
    ("report-store-foreign", ["report", "--store", "foreign.db", "--out", "rep"], r"foreign.db"),
    ("report-store-not-sqlite", ["report", "--store", "notdb.sqlite", "--out", "rep"], r"notdb"),
    ("report-store-truncated", ["report", "--store", "trunc.sqlite", "--out", "rep"], r"truncated"),
    ("report-out-proc", ["report", "--store", "store.sqlite", "--out", "/proc/rep"], r"/proc/rep"),
    ("report-out-is-a-file", ["report", "--store", "store.sqlite", "--out", "afile"], r"afile"),
    ("report-unknown-grid", REPORT + ["--grid", "nope"], r"nope"),
    ("report-seeds-0", REPORT + ["--grid", "quick", "--seeds", "0"], r"seeds"),
    ("report-without-out", ["report", "--store", "store.sqlite"], r"--out"),
    # -- demo
    ("demo-out-proc", ["demo", "--out", "/proc/demo"], r"/proc/demo"),
    ("demo-out-is-a-file", ["demo", "--out", "afile"], r"afile"),
    ("demo-workers-0", ["demo", "--out", "demo", "--workers", "0"], r"workers"),
    ("demo-nothing-to-run", ["demo", "--out", "demo", "--no-part-a", "--no-part-b", "--no-fetch"], r"nothing to run"),
    # -- pgp collect
    ("collect-episodes-0", ["pgp", "collect", "--sims", "2", "--out", "d.npz", "--episodes", "0"], r"episodes"),
    ("collect-sims-0", ["pgp", "collect", "--episodes", "1", "--out", "d.npz", "--sims", "0"], r"sims"),
    ("collect-seed-negative", COLLECT + ["--seed", "-1"], r"seed"),
    ("collect-seed-huge", COLLECT + ["--seed", "123456789012345678901"], r"seed"),
    ("collect-out-proc", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "/proc/d.npz"], r"/proc/d.npz"),
    ("collect-out-is-a-folder", ["pgp", "collect", "--episodes", "1", "--sims", "2", "--out", "adir"], r"adir"),
    ("collect-keep-failures-0", COLLECT + ["--keep-failures", "0"], r"keep-failures"),
    ("collect-keep-failures-nan", COLLECT + ["--keep-failures", "nan"], r"keep-failures"),
    ("collect-workers-0", COLLECT + ["--workers", "0"], r"workers"),
    ("collect-param-not-a-number", COLLECT + ["--param", "c=abc"], r"\bc\b"),
    ("collect-unknown-domain", COLLECT + ["--domain", "nope"], r"nope"),
    # -- pgp train
    ("ptrain-data-missing", ["pgp", "train", "--data", "none.npz", "--out", "models"], r"none.npz"),
    ("ptrain-data-truncated", ["pgp", "train", "--data", "t.npz", "--out", "models"], r"t.npz"),
    ("ptrain-data-not-npz", ["pgp", "train", "--data", "notnpz.npz", "--out", "models"], r"notnpz.npz"),
    ("ptrain-data-other-npz", ["pgp", "train", "--data", "other.npz", "--out", "models"], r"other.npz"),
    ("ptrain-unknown-method", PTRAIN + ["--method", "nope"], r"nope"),
    ("ptrain-episodes-0", PTRAIN + ["--episodes", "0"], r"episodes"),
    ("ptrain-steps-0", ["pgp", "train", "--data", "t.npz", "--out", "models", "--steps", "0"], r"steps"),
    ("ptrain-lr-nan", PTRAIN + ["--lr", "nan"], r"lr"),
    ("ptrain-lr-negative", PTRAIN + ["--lr", "-1"], r"lr"),
    ("ptrain-seed-negative", PTRAIN + ["--seed", "-1"], r"seed"),
    ("ptrain-out-proc", ["pgp", "train", "--data", "t.npz", "--out", "/proc/models"], r"/proc/models"),
    ("ptrain-out-is-a-file", ["pgp", "train", "--data", "t.npz", "--out", "afile"], r"afile"),
    # -- pgp run
    ("run-quick-sims-abc", RUN + ["--sims", "abc"], r"sims"),
    ("run-quick-episodes-0", RUN + ["--episodes", "0"], r"episodes"),
    ("run-workers-0", ["pgp", "run", "--quick", "--out", "pgp", "--workers", "0"], r"workers"),
    ("run-eval-episodes-0", ["pgp", "run", "--out", "pgp", "--workers", "1", "--eval-episodes", "0"], r"eval-episodes"),
    ("run-unknown-domain", ["pgp", "run", "--quick", "--out", "pgp", "--workers", "1", "--domain", "fetch-nope"],
     r"unknown domain 'fetch-nope'.*fetch-known"),
    ("run-data-sizes-zero", ["pgp", "run", "--out", "pgp", "--workers", "1", "--episodes", "10",
                             "--data-sizes", "0,50"], r"data-sizes"),  # a size above --episodes extends the data
    ("run-keep-failures-2", ["pgp", "run", "--out", "pgp", "--workers", "1", "--keep-failures", "2"], r"keep-failures"),
    ("run-steps-0", RUN + ["--steps", "0"], r"steps"),
    ("run-eval-episodes-beyond-the-seeds", ["pgp", "run", "--out", "pgp", "--workers", "1", "--eval-episodes",
                                            "5000000000"], r"--eval-episodes 5000000000 needs that many paired seeds"),
    ("run-sims-abc", ["pgp", "run", "--out", "pgp", "--workers", "1", "--sims", "abc"], r"sims"),
    ("run-out-proc", ["pgp", "run", "--quick", "--workers", "1", "--out", "/proc/pgp"], r"/proc/pgp"),
    ("run-out-is-a-file", ["pgp", "run", "--quick", "--workers", "1", "--out", "afile"], r"afile"),
    ("ptrain-unknown-option-names-the-whole-command", ["pgp", "train", "--bogus"], r"see 'selflearn pgp train --help'"),
    ("list-unknown-option", ["list", "--bogus"], r"see 'selflearn list --help'"),
    ("train-set-key-of-an-unused-exploration", TB + ["--set", "ou_sigma=-5"],
     r"--set ou_sigma is a parameter of explore ou and explore oua, which this run does not use"),
    ("train-set-key-of-an-unused-memory", TB + ["--set", "alpha=5"], r"alpha is a parameter of memory prank"),
    ("train-set-key-of-another-env", T + ["--env", "pendulum", "--method", "ddpg", "--set", "n_bits=5"],
     r"applies to bitflip only, not to env 'pendulum'"),
    ("train-config-key-of-an-unused-exploration", TB + ["--config", "ou_with_eg.toml"],
     r"'ou_with_eg.toml': key ou_sigma is a parameter of explore ou"),
    ("train-config-bool-for-a-number", TB + ["--config", "lr_true.toml"], r"lr: must be a number, not the boolean true"),
    ("train-config-number-for-a-bool", TB + ["--config", "end_on_success_1.toml"],
     r"end_on_success: must be true or false, not the number 1"),
    ("train-config-is-a-folder", T + ["--config", "adir"], r"config file 'adir' is a folder, not a file"),
    ("play-agent-is-a-file", ["play", "--load", "afile"], r"agent folder 'afile' is a file, not a folder"),
    ("ptrain-data-is-a-folder", ["pgp", "train", "--data", "adir", "--out", "models"], r"'adir' is a folder, not a file"),
    ("train-env-whose-dependency-is-missing", T + ["--env", "test_bad_input/NeedsMissing-v0"],
     r"'test_bad_input/NeedsMissing-v0' needs a package that is not installed.*pip install selflearn_no_such_package"),
    ("train-empty-method", TB + ["--method", ""], r"method name is empty; choose one of: dqn"),
    ("train-empty-env", T + ["--env", ""], r"env name is empty"),
    ("train-empty-base", TB + ["--memory", "her", "--base", ""], r"memory base name is empty"),
    ("plan-time-budget-inf", PLAN + ["--param", "time_budget=inf"], r"time_budget must be a finite number"),
    ("evaluate-seeds-huge", EVAL + ["--seeds", "100000000"], r"--seeds must be in 1\.\.1000"),
    ("evaluate-ray-unreachable", EVAL + ["--ray-address", "127.0.0.1:1"], r"cannot reach the Ray cluster at '127.0.0.1:1'"),
    ("evaluate-ray-address-malformed", EVAL + ["--ray-address", "nonsense"], r"must look like host:port"),
    ("collect-out-exists", COLLECT[:-1] + ["afile"], r"--out dataset 'afile' already exists"),
    ("report-seeds-without-grid", REPORT + ["--seeds", "3"], r"--seeds applies only with --grid"),
    ("report-cell-without-its-fields", ["report", "--store", "nofields.sqlite", "--out", "rep", "--no-figures"],
     r"damaged: cell \w+ has no result train_seconds, largest_n, success_rate"),
    ("train-save-over-a-checkpoint", TB + ["--save", "ck"], r"'ck' already holds a checkpoint at episode 2.*--resume ck"),
    # -- module:Name objects that are not components of their kind
    ("train-memory-module", TB + ["--memory", "os:path"], r"'os:path' is not a memory: it is a module"),
    ("train-memory-class-without-sampler-methods", TB + ["--memory", "collections:OrderedDict"],
     r"OrderedDict has no on_add"),
    ("train-method-function", TB + ["--method", "os:getcwd"], r"'os:getcwd' is not a method"),
    ("train-explore-function", TB + ["--explore", "os:getcwd"], r"'os:getcwd' is not an exploration"),
    ("train-config-memory-base-number", TB + ["--config", "base5.toml"], r"memory base must be a name"),
    ("plan-domain-module", PLAN + ["--domain", "os:path"], r"'os:path' is not a domain"),
    ("plan-domain-class-without-sample-problem", PLAN + ["--domain", "selflearn.core.errors:UserError"],
     r"UserError has no sample_problem"),
    ("plan-planner-wrong-signature", PLAN + ["--planner", "os:getcwd"],
     r"cannot be called as getcwd\(domain, params, model_dir\)"),
    # -- play
    ("play-missing-agent", ["play", "--load", "nowhere"], r"nowhere"),
    ("play-corrupt-config", ["play", "--load", "ck_badjson"], r"ck_badjson"),
    ("play-episodes-0", PLAY + ["--episodes", "0"], r"episodes"),
    ("play-seed-negative", PLAY + ["--seed", "-1"], r"--seed.*not negative"),
    ("play-unknown-env", PLAY + ["--env", "NoSuchEnv-v0"], r"unknown environment 'NoSuchEnv-v0'"),
    ("play-env-of-other-spaces", PLAY + ["--env", "CartPole-v1"],
     r"differ from the agent's.*trained on \('bitflip'\)"),
    ("play-render-proc", PLAY + ["--render", "/proc/frames"], r"/proc/frames"),
    ("play-render-is-a-file", PLAY + ["--render", "afile"], r"afile"),
    # -- export
    ("export-missing-agent", ["export", "--load", "nowhere", "--out", "p.onnx"], r"nowhere"),
    ("export-corrupt-config", ["export", "--load", "ck_badjson", "--out", "p.onnx"], r"ck_badjson"),
    ("export-out-proc", ["export", "--load", "ck", "--out", "/proc/p.onnx"], r"/proc/p.onnx"),
    ("export-check-negative", EXPORT + ["--check", "-1"], r"--check must be >= 0"),
    ("export-check-abc", EXPORT + ["--check", "abc"], r"check"),
    # -- auto (the decision alone writes nothing; with --budget every setting is checked before the probe)
    ("auto-unknown-env", ["auto", "--env", "NoSuchEnv-v0"], r"unknown environment 'NoSuchEnv-v0'"),
    ("auto-unknown-table", AUTO + ["--table", "nope"], r"unknown table 'nope'.*measured"),
    ("auto-reward-on-a-gym-env", AUTO + ["--reward", "shaped"], r"--reward applies to bitflip"),
    ("auto-n-bits-0", ["auto", "--env", "bitflip", "--n-bits", "0"], r"n_bits"),
    ("auto-seed-negative", AUTO + ["--seed", "-1"], r"--seed.*not negative"),
    ("auto-budget-negative", AUTO + ["--budget", "-5", "--out", "au"], r"--budget must be"),
    ("auto-budget-too-small", AUTO + ["--budget", "5000", "--out", "au"], r"give --budget \d+"),
    ("auto-seeds-1", RACE + ["--seeds", "1"], r"seeds"),
    ("auto-race-0", RACE + ["--race", "0"], r"--race"),
    ("auto-workers-0", RACE + ["--workers", "0"], r"--workers"),
    ("auto-last-seed-too-large", RACE + ["--seed", "4294967295"], r"paired seeds"),
    ("auto-out-proc", AUTO + ["--budget", "20000", "--out", "/proc/au"], r"/proc/au"),
    ("auto-out-is-a-file", AUTO + ["--budget", "20000", "--out", "afile"], r"afile"),
    ("auto-save-is-a-file", RACE + ["--save", "afile"], r"--save folder 'afile' is a file"),
    ("auto-race-flags-without-budget", AUTO + ["--race", "-1", "--workers", "0"],
     r"--race, --workers apply only to a race: add --budget"),
    ("auto-save-without-budget", AUTO + ["--save", "afile"], r"--save applies only to a race"),
    # -- fetch check
    ("fetch-unknown-domain", ["fetch", "check", "--domain", "nope"], r"unknown fetch domain 'nope'.*fetch-known"),
    ("fetch-pairs-0", ["fetch", "check", "--pairs", "0"], r"--pairs"),
    ("fetch-seed-negative", ["fetch", "check", "--pairs", "2", "--seed", "-1"], r"--seed.*not negative"),
    ("fetch-unknown-option", ["fetch", "check", "--episodes", "3"], r"see 'selflearn fetch check --help'"),
    # -- an empty path is the current folder to pathlib, never what was meant
    ("train-save-empty", ["train", "--save", "", "--episodes", "1"], r"--save was given an empty path"),
    ("train-resume-empty-with-equals", ["train", "--resume="], r"--resume was given an empty path"),
    ("auto-save-empty", RACE + ["--save", ""], r"--save was given an empty path"),
    ("report-out-empty", ["report", "--out", ""], r"--out was given an empty path"),
    ("pgp-run-out-empty", ["pgp", "run", "--out", "", "--quick"], r"--out was given an empty path"),
    ("play-render-empty", ["play", "--load", "agent", "--render", ""], r"--render was given an empty path"),
]


def test_there_are_at_least_80_distinct_cases():
    names = [name for name, _, _ in CASES]
    assert len(names) == len(set(names)), "case names are unique"
    argvs = [tuple(argv) for _, argv, _ in CASES]
    assert len(argvs) == len(set(argvs)), "each case is a different input"
    assert len(CASES) >= 80
    commands = {argv[0] if argv[0] not in ("pgp", "fetch") else " ".join(argv[:2]) for argv in argvs}
    assert commands >= {"list", "train", "plan", "evaluate", "report", "demo", "play", "export", "auto", "pgp collect",
                        "pgp train", "pgp run", "fetch check"}


@pytest.mark.parametrize("name, argv, mentions", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_changes_nothing(work, name, argv, mentions):
    before = snapshot(work)
    code, out, err = run_cli(argv)
    lines = err.strip().splitlines()
    assert code == 2, f"exit {code}; stderr: {err[-2000:]}"
    assert "Traceback" not in err and "Traceback" not in out
    assert 1 <= len(lines) <= 2, f"expected one or two lines on stderr, got {len(lines)}: {err[-2000:]}"
    assert lines[0].startswith("selflearn: error: "), lines[0]
    assert re.search(mentions, err), f"the line should mention {mentions!r}: {lines[0]}"
    assert snapshot(work) == before, "an output file, store row, table or temporary file was created or changed"


def test_a_foreign_sqlite_file_is_byte_identical_after_report_evaluate_and_plan(work):
    path = work / "foreign.db"
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    for argv in (["report", "--store", "foreign.db", "--out", "rep"],
                 ["evaluate", "--limit", "1", "--workers", "1", "--store", "foreign.db"],
                 ["plan", "--episodes", "1", "--sims", "2", "--store", "foreign.db"]):
        code, _, err = run_cli(argv)
        assert code == 2 and "another program, with tables: users" in err, err
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    db = sqlite3.connect(path)
    assert [r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")] == ["users"]
    db.close()
    assert not [p for p in work.iterdir() if p.name.startswith("foreign.db-")], "no journal or WAL left beside it"


def test_opening_a_valid_store_for_reading_changes_no_byte(work):
    path = work / "store.sqlite"
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    code, _, err = run_cli(["report", "--store", "store.sqlite", "--out", "rep", "--no-figures"])
    assert code == 0, err
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert (work / "rep" / "report.md").is_file()
    assert os.listdir(work / "rep") and not [p for p in (work / "rep").iterdir() if p.name.endswith(".tmp")]


def test_reading_a_store_that_holds_cells_creates_nothing_beside_it(tmp_path):
    """A report reads a store with finished cells and no driver attached as an immutable file: no -shm or
    -wal file is left beside it (a read-only WAL reader would leave both)."""
    import shutil

    store = tmp_path / "p.sqlite"
    shutil.copy(Path(__file__).parents[1] / "docs" / "results" / "partA-paper" / "partA-paper.sqlite", store)
    before = hashlib.sha256(store.read_bytes()).hexdigest()
    code, _, err = run_cli(["report", "--store", str(store), "--out", str(tmp_path / "rep"), "--no-figures"])
    assert code == 0, err
    assert hashlib.sha256(store.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.sqlite", "rep"]


def test_only_path_flags_of_the_named_command_are_checked_for_empty_values():
    from selflearn.cli import _empty_path

    assert _empty_path(["train", "--save", "."]) is None                  # the current folder, said so
    assert _empty_path(["pgp", "run", "--study-sims", "", "--quick"]) is None   # an empty list of budgets
    assert _empty_path(["pgp", "run", "--out", ""]) == "--out"
    assert _empty_path(["pgp", "collect", "--out="]) == "--out"
    assert _empty_path(["train", "--config", "", "--save", ""]) == "--config"
    assert _empty_path(["list", "--save", ""]) is None                   # not a flag of list: typer's own error
