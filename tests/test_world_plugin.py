"""The executing world as a plug (``--world module:Class``, ``selflearn.plan.world``; docs/fetching.md, 'A world
of your own (a real robot)'): toy worlds written into a module outside the package run whole fetch episodes
through ``run_episode`` and ``selflearn plan``; a bad world is one error line; the store keys a world of
one's own by its name while ``mujoco`` and ``analytic`` keep their keys."""

from __future__ import annotations

import json
import sys
import textwrap

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS, PluggedWorld, world_factory
from selflearn.envs.fetch.known import FetchKnownDomain
from selflearn.envs.fetch.mujoco_world import MujocoWorld
from selflearn.envs.fetch.scene import FAIL_NONE, RUNNING, SUCCESS, global_fields, objects
from selflearn.plan.contract import ContractError
from selflearn.plan.episode import run_episode
from selflearn.plan import world as W
from selflearn.plan.pomcpow import POMCPOWParams

MODULE = "toy_fetch_worlds"

#: a user's file: worlds whose "physics" is the analytic model itself (fast, and comparable)
SOURCE = '''
import numpy as np

from selflearn.envs.fetch.scene import FAILURE_NAMES, SUCCESS, global_fields
from selflearn.plan.world import WorldStep


class AnalyticSim:
    """A simulator that knows the state: the same episode as --world analytic."""

    def __init__(self, model, s):
        self.model, self.s = model, np.array(s, dtype=float)

    def observe(self, rng):
        return self.model.initial_observation(self.s, rng)

    def execute(self, a, rng):
        self.s, o, r, done = self.model.step(self.s, a, rng)
        return self.s, o, r, done


class BlindRobot:
    """A 'real robot': its own scene (not the state it is given), built once, reset every episode; it knows
    no state and reports only what it sees: the image, the grasp flag, and how an episode ended."""

    sets_state = False
    made = 0

    def __init__(self):
        BlindRobot.made += 1
        self.episodes = 0
        self.log = []

    def reset(self, model, s):
        self.model = model
        self.scene = model.initial_belief(1, np.random.default_rng(100 + self.episodes))[0]
        self.episodes += 1
        self.log = [("reset", self.scene.copy(), None)]

    def observe(self, rng=None):
        return self.model.initial_observation(self.scene, None)

    def execute(self, a, rng=None):
        self.scene, o, r, done = self.model.step(self.scene, a, None)
        self.log.append(("step", self.scene.copy(), r))
        if not done:
            return WorldStep(o)
        G = global_fields(self.scene)
        if G[1] == SUCCESS:
            return WorldStep(o, success=True)
        return {"observation": o, "failure": FAILURE_NAMES[int(G[2])] if G[2] > 0 else "other"}


class NoExecute:
    def __init__(self, model, s):
        pass

    def observe(self, rng):
        return None


class NeedsThree:
    def __init__(self, model, s, port):
        pass

    def observe(self, rng):
        return None

    def execute(self, a, rng):
        return None


class ShortSight(AnalyticSim):
    """Returns one float too few (a 64 x 64 camera cut wrongly, say)."""

    def observe(self, rng):
        return super().observe(rng)[:-1]


class OddFailure(AnalyticSim):
    def execute(self, a, rng):
        s, o, r, done = self.model.step(self.s, a, rng)
        return WorldStep(o, failure="dropped it")


class EndsSilently(AnalyticSim):
    def execute(self, a, rng):
        s, o, r, done = self.model.step(self.s, a, rng)
        return WorldStep(o, done=True)
'''


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("userworlds")
    (folder / f"{MODULE}.py").write_text(textwrap.dedent(SOURCE))
    sys.path.insert(0, str(folder))
    import importlib

    module = importlib.import_module(MODULE)
    yield module
    sys.path.remove(str(folder))
    sys.modules.pop(MODULE, None)


def _params(sims: int = 5) -> POMCPOWParams:
    return POMCPOWParams(**{**POMCPOW_DEFAULTS, "sims": sims})


def _run(world, seed: int = 3):
    return run_episode(FetchKnownDomain(), seed, _params(), None, n_particles=20,
                       problem_options={"world": world})


def test_a_simulator_world_of_ones_own_gives_the_analytic_episode(toy):
    """A plugged world that knows the state (the 4-tuple of model.step) runs the same episode, bit for bit,
    as the built-in analytic world; a class given in Python runs it too."""
    ref = _run("analytic")
    for world in (f"{MODULE}:AnalyticSim", toy.AnalyticSim):
        ep = _run(world)
        assert ep.steps == ref.steps and ep.success == ref.success
        for a, b in ((ep.states, ref.states), (ep.actions, ref.actions), (ep.observations, ref.observations),
                     (ep.rewards, ref.rewards)):
            assert np.array_equal(a, b)


def test_a_robot_that_knows_no_state_runs_an_episode_and_records_what_it_reported(toy):
    ep = _run(f"{MODULE}:BlindRobot", seed=4)
    robot = toy.BlindRobot
    assert robot.made == 1                                    # built once, reset per episode
    log = W._INSTANCES[robot].log                             # the robot's own record of its scene
    assert 1 <= ep.steps <= 8 and len(ep.states) == ep.steps + 1 == len(log)
    assert np.isnan(objects(ep.states)).all()                 # no pose is known, the start's neither
    G = global_fields(ep.states)
    assert tuple(G[0]) == (-1.0, RUNNING, FAIL_NONE)          # hand empty (grasp flag 0), running
    truth = np.stack([s for _, s, _ in log])
    assert np.array_equal(G[:, 1:], global_fields(truth)[:, 1:])   # status and failure kind as reported
    assert np.array_equal(ep.rewards, [r for _, _, r in log[1:]])  # the task's rewards of the outcomes
    assert ep.success == (global_fields(truth[-1])[1] == SUCCESS)
    m = ep.metrics()
    json.dumps(m)                                              # NaN entries of the path are stored as NaN
    assert m["steps"] == ep.steps and m["return"] == float(ep.rewards.sum())
    _run(f"{MODULE}:BlindRobot", seed=5)
    assert robot.made == 1


def test_plan_command_runs_a_world_of_ones_own_and_keys_it_apart(toy, tmp_path, capsys):
    from selflearn.cli import main
    from selflearn.partB import evaluator as P
    from selflearn.partB.fetch_report import ending
    from selflearn.runs.store import ResultsStore, config_key

    store = tmp_path / "s.sqlite"
    args = ["plan", "--domain", "fetch-known", "--sims", "5", "--episodes", "2", "--particles", "20",
            "--store", str(store), "--json"]
    main([*args, "--world", f"{MODULE}:BlindRobot"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 2 and out["failed"] == 0
    with ResultsStore(store) as st:
        rows = st.rows(P.KIND)
    assert len(rows) == 2 and {r["config"]["problem_options"]["world"] for r in rows} == {f"{MODULE}:BlindRobot"}
    for r in rows:
        assert ending(r["result"]) in ("success", "infeasible", "fell", "rash fetch", "non-target in goal",
                                       "out of actions")
    main([*args, "--world", f"{MODULE}:BlindRobot"])          # the same world: both episodes reused
    assert "2 of 2 episode(s) reused" in capsys.readouterr().err

    own = P.plan_configs("fetch-known", "pomcpow", [5], 1, 0, n_particles=20, world=f"{MODULE}:AnalyticSim")
    analytic = P.plan_configs("fetch-known", "pomcpow", [5], 1, 0, n_particles=20, world="analytic")
    default = P.plan_configs("fetch-known", "pomcpow", [5], 1, 0, n_particles=20)
    named = P.plan_configs("fetch-known", "pomcpow", [5], 1, 0, n_particles=20, world="mujoco")
    assert own[0]["problem_options"] == {"world": f"{MODULE}:AnalyticSim"}
    assert analytic[0]["problem_options"] == {"world": "analytic"}      # the keys of earlier runs
    assert "problem_options" not in default[0] and named == default
    keys = {config_key(c[0]) for c in (own, analytic, default)}
    assert len(keys) == 3


@pytest.mark.parametrize("world,needle", [
    ("no_such_module_xyz:Robot", "cannot import module 'no_such_module_xyz'"),
    (f"{MODULE}:Nope", f"module '{MODULE}' has no 'Nope'"),
    (f"{MODULE}:NoExecute", "NoExecute has no execute"),
    (f"{MODULE}:NeedsThree", "cannot be built as NeedsThree(model, s) and has no reset(model, s)"),
    (f"{MODULE}:ShortSight", "observe(rng) returned 2048 floats (shape (2048,)); a fetch-known observation is "
                             "2 * image**2 + 1 = 2049 floats"),
])
def test_a_bad_world_is_one_line_and_exit_2(toy, world, needle, tmp_path, capsys):
    """A name that does not resolve is refused in the driver, before the store is opened: one line. A world
    that returns a wrong observation is refused by the episode (the world is first built there): the run's
    progress line may come first, the last line is the one error, and no row is stored."""
    from selflearn.cli import main
    from selflearn.partB import evaluator as P
    from selflearn.runs.store import ResultsStore

    store = tmp_path / "x.sqlite"
    with pytest.raises(SystemExit) as exc:
        main(["plan", "--domain", "fetch-known", "--sims", "5", "--episodes", "1", "--particles", "20",
              "--world", world, "--store", str(store)])
    assert exc.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("selflearn: error:") and sum(ln.startswith("selflearn:") for ln in lines) == 1, lines
    assert needle in lines[-1] and world in lines[-1], lines[-1]
    assert "Traceback" not in "\n".join(lines) and "failed" not in "\n".join(lines)
    if world.endswith("ShortSight"):
        with ResultsStore(store) as st:
            assert st.count(P.KIND) == 0
    else:
        assert len(lines) == 1 and not store.exists()


def test_bad_reports_and_worlds_in_python(toy):
    with pytest.raises(ContractError, match="failure 'dropped it'; a fetch failure is one of 'infeasible'"):
        _run(f"{MODULE}:OddFailure")
    with pytest.raises(ContractError, match="said the episode ended .done. but not how"):
        _run(f"{MODULE}:EndsSilently")
    with pytest.raises(ContractError, match="step 1: world toy_fetch_worlds:OddFailure: execute"):
        _run(f"{MODULE}:OddFailure")
    with pytest.raises(UserError, match="NoExecute has no execute"):
        FetchKnownDomain().sample_problem(np.random.default_rng(0), world=toy.NoExecute)
    with pytest.raises(UserError, match="unknown fetch world 'gazebo'.*module:Class"):
        FetchKnownDomain().sample_problem(np.random.default_rng(0), world="gazebo")


def test_light_dark_refuses_a_world_of_ones_own(toy):
    from selflearn.partB import evaluator as P

    with pytest.raises(UserError, match="a world of your own .module:Class. applies to fetch-known, fetch-unknown"):
        P.plan_configs("lightdark", "pomcpow", [3], 1, world=f"{MODULE}:AnalyticSim")


def test_built_in_worlds_are_unchanged(toy):
    assert world_factory("mujoco") is MujocoWorld and world_factory("analytic") is None
    model, s = FetchKnownDomain().sample_problem(np.random.default_rng(0))
    assert model.world_factory is MujocoWorld
    model, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world=f"{MODULE}:AnalyticSim")
    assert isinstance(model.world(s), PluggedWorld)


def test_the_documented_example_runs(tmp_path, capsys, monkeypatch):
    """docs/fetching.md's example file and command, at a toy size (sims 5, 1 episode, 20 particles)."""
    from pathlib import Path

    from selflearn.cli import main

    text = (Path(__file__).resolve().parents[1] / "docs" / "fetching.md").read_text()
    section = text.split("## A world of your own (a real robot)", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    command = section.split("```bash\n", 1)[1].split("```", 1)[0].split()
    assert command[:3] == ["PYTHONPATH=.", "selflearn", "plan"] and "myrobot:MyRobot" in command
    (tmp_path / "myrobot.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "myrobot", raising=False)
    args = command[2:]
    for flag, value in (("--sims", "5"), ("--episodes", "1"), ("--store", str(tmp_path / "r.sqlite"))):
        args[args.index(flag) + 1] = value
    main([*args, "--particles", "20", "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["episodes"] == 1 and out["failed"] == 0
    sys.modules.pop("myrobot", None)


def test_pgp_collect_runs_in_a_world_of_ones_own_and_records_it(toy, tmp_path, capsys):
    """``selflearn pgp collect --world module:Class`` collects its histories from episodes executed in the
    user's world; the dataset's meta records the world; a bad world is one line and exit 2 before anything."""
    from selflearn.cli import main
    from selflearn.plan.history import HistoryBatch

    out = tmp_path / "h.npz"
    main(["pgp", "collect", "--domain", "fetch-known", "--episodes", "1", "--sims", "3", "--particles", "20",
          "--seed", "3", "--out", str(out), "--world", f"{MODULE}:AnalyticSim"])
    ds = HistoryBatch.load(out)
    assert ds.meta["problem_options"] == {"world": f"{MODULE}:AnalyticSim"}
    assert ds.executed.sum() == 1 and len(ds) > 1
    ref = _run_collected(tmp_path / "a.npz", "analytic")                 # the same episode as the analytic world
    assert np.array_equal(ds.select(ds.executed).actions, ref.select(ref.executed).actions)
    with pytest.raises(SystemExit) as bad:
        main(["pgp", "collect", "--domain", "fetch-known", "--episodes", "1", "--out", str(tmp_path / "b.npz"),
              "--world", f"{MODULE}:Nope"])
    assert bad.value.code == 2 and f"module '{MODULE}' has no 'Nope'" in capsys.readouterr().err
    assert not (tmp_path / "b.npz").exists()


def _run_collected(path, world):
    from selflearn.partB.pipeline import collect

    return collect(path, 1, 3, 3, domain="fetch-known", n_particles=20, progress=False, world=world)
