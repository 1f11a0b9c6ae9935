"""The unguided fetch sweep's page (``fetch_report --sweep``): tables and target checks computed from stored rows."""

from __future__ import annotations

import math

import pytest

from selflearn.envs.fetch.scene import FAIL_INFEASIBLE, FAIL_NONE, FAIL_RASH, FAILURE, RUNNING, SUCCESS
from selflearn.partB.fetch_report import plot_sweep_page, sweep_checks, sweep_markdown, wilson


def _row(seed: int, sims: int, end: str, domain: str = "fetch-known") -> dict:
    status, failure = {"success": (SUCCESS, FAIL_NONE), "infeasible": (FAILURE, FAIL_INFEASIBLE),
                       "rash": (FAILURE, FAIL_RASH), "out": (RUNNING, FAIL_NONE)}[end]
    steps = 4 if end == "success" else 2
    return {"config": {"domain": domain, "planner": "pomcpow", "params": {"sims": sims}, "seed": seed},
            "result": {"path": [[0.0] * 3, [-1, status, failure]], "steps": steps,
                       "plan_seconds_per_step": 0.01 * sims, "sims_total": sims * steps}}


def _store(at100: list[str], at400: list[str]) -> list[dict]:
    return ([_row(i, 100, e) for i, e in enumerate(at100)] + [_row(i, 400, e) for i, e in enumerate(at400)]
            + [_row(0, 100, "success", domain="fetch-unknown")])


def test_wilson_matches_known_values():
    lo, hi = wilson(6, 10)
    assert lo == pytest.approx(0.3127, abs=1e-3) and hi == pytest.approx(0.8318, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0
    assert all(math.isnan(v) for v in wilson(0, 0))


def test_checks_say_met_when_the_targets_hold():
    stored = _store(["success"] * 6 + ["out"] * 4, ["success"] * 8 + ["rash"] * 2)
    checks = sweep_checks(stored, "fetch-known")
    assert "**met**, 6 / 10 = 60 %" in checks[0]
    assert "infeasible" in checks[1] and "**met**, 0 / 10" in checks[1]
    assert "**present**, 2 in all (2 at 400" in checks[2]
    assert "400 against 100" in checks[3] and "+20 points" in checks[3] and "2 vs 0 discordant" in checks[3]


def test_checks_say_by_how_much_a_target_is_missed():
    stored = _store(["success"] * 2 + ["infeasible"] * 8, ["success"] * 2 + ["infeasible"] * 8)
    checks = sweep_checks(stored, "fetch-known")
    assert "missed by 35 points" in checks[0] and "whole interval is below" in checks[0]
    assert "missed by 70 points" in checks[1]
    assert "**none** in any budget" in checks[2]


def test_checks_without_the_target_budget_say_so():
    assert "no pomcpow episodes at 100" in sweep_checks([_row(0, 10, "success")], "fetch-known")[0]


def test_page_lists_every_budget_and_only_its_domain(tmp_path):
    stored = _store(["success", "out"], ["success", "success"])
    page = sweep_markdown(stored, "fetch-known", note="made on a test machine")
    assert page.splitlines()[0] == "# fetch-known: unguided POMCPOW against simulations per step"
    assert "made on a test machine" in page
    assert "| 100 | 2 | 50 [" in page and "| 400 | 2 | 100 [" in page
    row100 = next(line for line in page.splitlines() if line.startswith("| 100 | 2 |"))
    assert row100.endswith("| 1.000 ± 0.000 | 100 |")       # sims per second = all sims / all planning seconds
    other = sweep_markdown(stored, "fetch-unknown")
    assert "| 100 | 1 | 100 [" in other and "| 400 |" not in other
    assert plot_sweep_page(stored, "fetch-known", tmp_path / "u.png").stat().st_size > 0


def test_a_missing_store_is_one_error_line_and_status_2(tmp_path):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "selflearn.partB.fetch_report", str(tmp_path / "none.sqlite"), "--sweep"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "does not exist" in lines[0] and "Traceback" not in out.stderr
