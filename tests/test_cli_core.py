"""The CLI shell: one-line errors and exit codes, also where click itself is not installed.

typer >= 0.26 vendors its own click, so a plain `pip install selflearn` may have no `click` package; the
error handling must not need it (the test extra pulls click in through ray, which hid this once)."""

from __future__ import annotations

import re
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


def test_each_command_is_one_paragraph_in_its_groups_help(monkeypatch):
    """The command lists of ``selflearn --help`` and ``selflearn pgp --help`` show each docstring's first
    paragraph as one paragraph: rich wraps it to the terminal, and no line break of the source splits it
    (on a terminal wide enough, each command is one line)."""
    import inspect

    from selflearn.cli import app
    from tests.clirun import run_cli

    def commands(group):
        yield from group.registered_commands
        for sub in group.registered_groups:
            yield from commands(sub.typer_instance)

    listed = list(commands(app))
    assert len(listed) == 14  # list train demo plan evaluate report play export auto; pgp's four; fetch check
    monkeypatch.setenv("COLUMNS", "400")
    monkeypatch.setenv("TERMINAL_WIDTH", "400")
    for argv, group in ((["--help"], app), (["pgp", "--help"], None)):
        code, out, _ = run_cli(argv)
        assert code == 0
        group = group or next(g.typer_instance for g in app.registered_groups if g.name == "pgp")
        for command in group.registered_commands:
            first = " ".join(inspect.getdoc(command.callback).split("\n\n")[0].split())
            name = command.name or command.callback.__name__.replace("_", "-")
            row = [line for line in out.splitlines() if re.search(rf"│ {name} +\S", line)]
            assert len(row) == 1 and first in " ".join(row[0].split()), (name, row)
