"""Fixtures shared by test files: a small saved Part A run to corrupt in different ways."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from clirun import run_cli

BITFLIP_TRAIN = ["train", "--env", "bitflip", "--n-bits", "4", "--quiet"]


@pytest.fixture(scope="session")
def bitflip_checkpoint_template(tmp_path_factory) -> Path:
    """A checkpoint of 2 bit-flip episodes (400 env steps, capacity 100000), saved once per test process."""
    ck = tmp_path_factory.mktemp("saved") / "s1"
    code, _, err = run_cli(BITFLIP_TRAIN + ["--episodes", "2", "--save", str(ck)])
    assert code == 0, err
    return ck


@pytest.fixture
def bitflip_checkpoint(bitflip_checkpoint_template, tmp_path) -> Path:
    """A fresh copy of that checkpoint, for a test to edit."""
    copy = tmp_path / "s1"
    shutil.copytree(bitflip_checkpoint_template, copy)
    return copy


def copy_as_cwd(made: Path, tmp_path: Path, monkeypatch) -> Path:
    """A fresh copy of the folder ``made`` (a module's prepared outputs) as the current folder, so that a
    test may change or add files there and default output paths (results/...) land inside it."""
    root = tmp_path / "w"
    shutil.copytree(made, root)
    monkeypatch.chdir(root)
    return root
