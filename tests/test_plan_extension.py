"""A user's own domain and planner, named from outside the package (``module:Name``), with no other file
touched: this test module defines a toy domain and two toy guide factories, and runs them through
``selflearn plan`` (the CLI, in a subprocess and in worker processes) and through the Python API.
It also checks that stored results are keyed by the content of a model, not by its folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.partB import evaluator as P
from selflearn.runs.executor import LocalExecutor
from selflearn.runs.store import ResultsStore

HERE = Path(__file__).resolve().parent
MODULE = Path(__file__).stem  # importable as a top-level module: tests/ is on sys.path (and PYTHONPATH below)
GOAL = 5.0


class Line:
    """A robot on a line starting at 0 must reach GOAL (within 0.5); it observes its position exactly."""

    state_dim = action_dim = obs_dim = 1
    discount, horizon = 1.0, 12
    action_low, action_high = np.array([-1.0]), np.array([1.0])
    goal = np.array([GOAL])

    def initial_belief(self, n, rng):
        return np.zeros((n, 1))

    def initial_observation(self, s, rng):
        return s.copy()

    def step(self, s, a, rng):
        sp = s + np.clip(a, -1.0, 1.0)
        done = abs(sp[0] - GOAL) <= 0.5
        return sp, sp.copy(), (10.0 if done else -1.0), done

    def step_batch(self, S, A, rng):
        SP = S + np.clip(A, -1.0, 1.0)
        done = np.abs(SP[:, 0] - GOAL) <= 0.5
        return SP, SP.copy(), np.where(done, 10.0, -1.0), done

    def obs_loglik(self, o, S, a, SP):
        return -0.5 * ((o[0] - SP[:, 0]) / 0.1) ** 2

    def obs_lik(self, o, s, a, sp):
        return float(np.exp(-0.5 * ((o[0] - sp[0]) / 0.1) ** 2))

    def sample_action(self, rng, hint=False):
        return rng.uniform(-1.0, 1.0, 1)

    def is_success(self, s):
        return abs(s[0] - GOAL) <= 0.5

    is_terminal = is_success


class ToyDomain:
    """The line, always the same problem."""

    name = "toy-line"

    def sample_problem(self, rng, **options):
        return Line(), np.zeros(1)


class StepRight:
    """A guide that always proposes a step of ``size`` to the right and values every node at 0."""

    def __init__(self, size: float):
        self.size = size

    def propose_action(self, node, rng):
        return np.array([self.size])

    def value(self, node, state, rng):
        return 0.0


def toy_factory(domain, params, model_dir):
    """A user's planner: the unit step to the right."""
    return StepRight(1.0)


def toy_learned(domain, params, model_dir):
    """A user's *learned* planner: its step size is its model, read from ``model_dir/model.json``."""
    return StepRight(json.loads((Path(model_dir) / "model.json").read_text())["step"])


toy_learned.registry_info = {"needs_model": True}


def run_cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-c", "from selflearn.cli import main; main()", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=300, env=env)


def last_json(out) -> dict:
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_cli_plans_on_a_user_domain_with_a_user_planner_in_worker_processes(tmp_path):
    out = run_cli("plan", "--domain", f"{MODULE}:ToyDomain", "--planner", f"{MODULE}:toy_factory", "--sims", "4",
                  "--episodes", "2", "--workers", "2", "--json", "--plot", str(tmp_path / "plots"),
                  "--store", str(tmp_path / "s.sqlite"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    res = last_json(out)
    # five unit steps from 0 reach 5: the toy guide, not a uniform one, chose every action
    assert res["success_rate"] == 1.0 and res["mean_steps"] == 5.0 and res["episodes"] == 2
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        "plan_ToyDomain_toy_factory.png", "trajectory_ToyDomain_toy_factory_4sims_seed0.png"]


def test_python_api_plans_on_a_user_domain_with_a_user_planner(tmp_path):
    configs = P.plan_configs(f"{MODULE}:ToyDomain", f"{MODULE}:toy_factory", [3], 2, seed=0)
    with ResultsStore(tmp_path / "s.sqlite") as store:
        assert P.evaluate(store, configs, LocalExecutor(1), show_progress=False).failed == 0
        row = P.summarise(store, configs)[0]
    assert row["planner"] == f"{MODULE}:toy_factory" and row["success_rate"] == 1.0 and row["mean_steps"] == 5.0
    path = P.plan_episode_job(configs[0])["path"]
    assert [p[0] for p in path] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


def test_bad_references_are_one_clear_error():
    with pytest.raises(UserError, match="cannot import module 'no_such_module'"):
        P.plan_configs("no_such_module:Domain", "pomcpow", [3], 1)
    with pytest.raises(UserError, match="has no 'Nope'"):
        P.plan_configs(f"{MODULE}:Nope", "pomcpow", [3], 1)
    with pytest.raises(UserError, match="needs --model"):
        P.plan_configs(f"{MODULE}:ToyDomain", f"{MODULE}:toy_learned", [3], 1)


def test_results_are_keyed_by_the_model_content_not_its_folder(tmp_path, capsys):
    """Retraining into the same folder gives fresh results; the same model in another folder is reused."""
    from selflearn.cli import main

    def plan(model_dir: Path) -> dict:
        main(["plan", "--domain", f"{MODULE}:ToyDomain", "--planner", f"{MODULE}:toy_learned", "--sims", "3",
              "--episodes", "2", "--json", "--store", str(tmp_path / "s.sqlite"), "--model", str(model_dir)])
        return json.loads(capsys.readouterr().out.strip().splitlines()[-1])

    model = tmp_path / "model"
    model.mkdir()
    (model / "model.json").write_text(json.dumps({"step": 1.0}))
    first = plan(model)
    (model / "model.json").write_text(json.dumps({"step": 0.5}))           # "retrained" into the same folder
    second = plan(model)
    assert first["mean_steps"] == 5.0 and second["mean_steps"] == 9.0      # fresh (9 half steps reach 4.5), not the stale 5
    moved = tmp_path / "elsewhere"
    model.rename(moved)
    assert plan(moved)["points"] == second["points"]
    with ResultsStore(tmp_path / "s.sqlite") as store:
        rows = store.rows(P.KIND)
    assert len(rows) == 4  # 2 episodes x 2 model versions; the moved model ran nothing new
    assert all("model_dir" not in r["config"] and len(r["config"]["model"]) == 16 for r in rows)
