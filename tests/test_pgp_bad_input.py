"""Bad input to the PGP commands (Part B) is one line on stderr and exit status 2, before any work.

A tiny dataset and three trained models (pgp, sf-pgp, igp) are made once; each corrupt model folder is a
copy of the trained pgp folder with one edit, planned with ``selflearn plan --planner pgp --model``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from clirun import run_cli


def refused(argv: list[str], *mentions: str) -> str:
    """Run ``selflearn argv``: exit 2, one stderr line 'selflearn: error: ...' naming each of ``mentions``."""
    code, _, err = run_cli(argv)
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1 and lines[0].startswith("selflearn: error:"), err
    assert "Traceback" not in err
    for m in mentions:
        assert m in lines[0], (m, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pgp")
    code, _, err = run_cli(["pgp", "collect", "--episodes", "3", "--sims", "10", "--out", str(root / "h.npz")])
    assert code == 0, err
    code, _, err = run_cli(["pgp", "train", "--data", str(root / "h.npz"), "--out", str(root / "m"), "--steps", "4"])
    assert code == 0, err
    return root


def _plan(model: Path, store: Path) -> list[str]:
    return ["plan", "--planner", "pgp", "--model", str(model), "--sims", "3", "--episodes", "1", "--store", str(store)]


def _edited(trained: Path, tmp_path: Path, **edit) -> Path:
    d = tmp_path / "pgp"
    shutil.copytree(trained / "m" / "pgp", d)
    cfg = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**cfg, **edit}))  # float("nan") is written as JSON NaN
    return d


def test_the_trained_model_plans(trained, tmp_path):
    code, _, err = run_cli(_plan(trained / "m" / "pgp", tmp_path / "p.sqlite"))
    assert code == 0, err


@pytest.mark.parametrize("edit, mentions", [
    (dict(action_low="x"), ("action_low", "finite numbers")),
    (dict(action_low=[float("nan"), float("nan")]), ("action_low", "finite numbers")),
    (dict(action_high=[2.0]), ("action_high", "list of 2 finite numbers")),
    (dict(calibration=None), ("calibration", "finite numbers a and b")),
    (dict(calibration={"a": float("inf"), "b": 0.0}), ("calibration", "finite numbers a and b")),
    (dict(calibration={"a": 1.0, "b": float("nan")}), ("calibration", "finite numbers a and b")),
])
def test_a_model_folder_with_a_corrupt_config_is_refused(trained, tmp_path, edit, mentions):
    d = _edited(trained, tmp_path, **edit)
    refused(_plan(d, tmp_path / "p.sqlite"), "config.json", *mentions)
    assert not (tmp_path / "p.sqlite").exists()


def test_the_weights_of_another_model_copied_into_a_folder_are_refused(trained, tmp_path):
    d = _edited(trained, tmp_path)
    shutil.copy(trained / "m" / "igp" / "model.safetensors", d / "model.safetensors")
    refused(_plan(d, tmp_path / "p.sqlite"), "model.safetensors", "belongs to another save")
    assert not (tmp_path / "p.sqlite").exists()


@pytest.mark.parametrize("lr", ["inf", "-inf", "nan"])
def test_train_refuses_a_non_finite_learning_rate_up_front(trained, tmp_path, lr):
    refused(["pgp", "train", "--data", str(trained / "h.npz"), "--out", str(tmp_path / "m"), "--lr", lr,
             "--steps", "5"], "--lr", "finite number > 0")
    assert not (tmp_path / "m").exists()


def test_train_names_the_flag_and_its_range_for_a_zero_learning_rate(trained, tmp_path):
    line = refused(["pgp", "train", "--data", str(trained / "h.npz"), "--out", str(tmp_path / "m"), "--lr", "0"],
                   "--lr must be > 0", "got 0.0")
    assert "tau" not in line and "beta" not in line


def test_train_config_refuses_every_non_finite_or_out_of_range_float():
    from selflearn.core.errors import UserError
    from selflearn.pgp.train import TrainConfig

    for name, bad in (("tau", float("inf")), ("beta", float("nan")), ("weight_decay", float("inf")),
                      ("weight_decay", -1.0), ("success_pair_prob", 1.5), ("heldout_fraction", 1.0),
                      ("heldout_fraction", float("nan"))):
        with pytest.raises(UserError, match=f"training setting {name} must be"):
            TrainConfig(**{name: bad})


@pytest.mark.parametrize("quick", [[], ["--quick"]])
@pytest.mark.parametrize("flag, mentions", [
    (["--keep-failures", "0"], ("--keep-failures", "(0, 1]")),
    (["--keep-failures", "nan"], ("--keep-failures", "(0, 1]")),
    (["--episodes", "0"], ("--episodes", ">= 1")),
    (["--eval-episodes", "0"], ("--eval-episodes", ">= 1")),
    (["--data-sizes", "0"], ("--data-sizes",)),
    (["--sims", "0"], ("--sims",)),
    (["--study-sims", "x"], ("--study-sims",)),
])
def test_run_checks_every_flag_even_those_quick_replaces(tmp_path, quick, flag, mentions):
    refused(["pgp", "run", "--out", str(tmp_path / "r"), "--workers", "1", *quick, *flag], *mentions)
    assert not (tmp_path / "r").exists()


def test_run_checks_the_training_settings_before_collecting(tmp_path):
    from selflearn.core.errors import UserError
    from selflearn.partB.pipeline import PipelineConfig

    with pytest.raises(UserError, match="--lr must be a finite number"):
        PipelineConfig.quick(out=str(tmp_path / "r"), train=dict(lr=float("inf"))).check()


@pytest.mark.parametrize("flags, named", [
    (["--episodes", "5"], "--episodes"),
    (["--eval-episodes", "5", "--sims", "10"], "--sims, --eval-episodes"),
    (["--data-sizes", "10", "--study-sims", "40"], "--data-sizes, --study-sims"),
])
def test_run_refuses_a_budget_that_quick_would_drop(tmp_path, flags, named):
    refused(["pgp", "run", "--out", str(tmp_path / "r"), "--workers", "1", "--quick", *flags], named, "--quick")
    assert not (tmp_path / "r").exists()


def test_run_quick_keeps_the_share_of_failures_it_is_given(tmp_path, monkeypatch):
    import selflearn.partB.pipeline as pipeline

    seen = []

    def fake_run(cfg, **_):
        seen.append(cfg)
        return {"claims": []}

    monkeypatch.setattr(pipeline, "run_pipeline", fake_run)
    for argv, share in ((["--keep-failures", "0.25"], 0.25), ([], 1.0)):
        code, _, err = run_cli(["pgp", "run", "--out", str(tmp_path / "r"), "--workers", "1", "--quick", *argv])
        assert code == 0, err
        assert seen[-1].keep_failures == share and seen[-1].episodes == pipeline.PipelineConfig.quick().episodes
