"""The CLI shell: one-line errors and exit codes, also where click itself is not installed.

typer >= 0.26 vendors its own click, so a plain `pip install selflearn` may have no `click` package; the
error handling must not need it (the test extra pulls click in through ray, which hid this once)."""

from __future__ import annotations

import subprocess
import sys

HIDE_CLICK = "import sys; sys.modules['click'] = None; from selflearn.cli import main; main({argv!r})"


def run_without_click(argv: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", HIDE_CLICK.format(argv=argv)], capture_output=True, text=True,
                          timeout=120)


def test_unknown_option_is_one_line_and_exit_2_without_click():
    r = run_without_click(["train", "--no-such-flag"])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "No such option: --no-such-flag" in lines[0]


def test_commands_run_without_click():
    r = run_without_click(["list"])
    assert r.returncode == 0 and "dqn" in r.stdout and "hergd" in r.stdout
    r = run_without_click(["train", "--method", "nope"])
    assert r.returncode == 2 and r.stderr.strip() == "selflearn: error: unknown method 'nope'; choose one of: ddpg, ddqn, dqn"
