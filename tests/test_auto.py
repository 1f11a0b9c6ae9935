"""``selflearn auto``: the characterisation, the decision on each of the eight cells of the paper's table
(on the env that produced the cell), a tiny race end to end that resumes after an interruption, and the
bad inputs (one line, exit 2)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit

from clirun import run_cli
from selflearn.envs.bitflip import BitFlipEnv
from selflearn.envs.pendulum import PaperPendulumEnv
from selflearn.core.errors import UserError
from selflearn.partA.auto import race as auto
from selflearn.partA.auto.characterise import characterise
from selflearn.partA.lookup import CELLS, PAPER_TABLE
from selflearn.partA.presets import REWARDS
from selflearn.rl.build import adapt_actions


def cell_env(action: str, state: str, reward: str):
    """The env that produced a cell of the paper's table, as the method sees it: bit-flip (n = 8) for
    discrete states, the paper's pendulum for continuous ones, with the paper's action conversion where
    the method's kind differs from the env's (DDPG's n sections on bit-flip, DDQN's 21 torques)."""
    if state == "discrete":
        env = BitFlipEnv(n_bits=8, reward=reward)
        return (adapt_actions(env, "ddpg") if action == "continuous" else env), 200
    env = TimeLimit(PaperPendulumEnv(reward=reward), max_episode_steps=300)
    return (adapt_actions(env, "ddqn") if action == "discrete" else env), 300


def measured_entry(cell):
    """The measured table's entry for ``cell``: the top of the shipped table's ranking (the paper's where
    the table has no ranking for it, as ``auto`` falls back)."""
    source = auto.measured_source()
    assert source is not None and source[0] == "selflearn/data/lookup_table.json", "the package ships its table"
    rankings = auto.load_table("measured")[1]
    if cell not in rankings:
        return PAPER_TABLE[cell]
    top = rankings[cell][0]
    return top.method.upper(), (f"{top.memory.upper()}({top.base.upper()})" if top.memory in ("her", "hergd")
                                else top.memory.upper())


def test_without_its_package_data_the_measured_table_falls_back_to_the_papers(monkeypatch, tmp_path):
    monkeypatch.setattr(auto, "_package_data", lambda: None)
    assert auto.measured_source() is None
    table, rankings, source = auto.load_table("measured")
    assert table == "paper" and "no measured table" in source and rankings == auto.paper_rankings()
    other = tmp_path / "lookup_table.json"
    other.write_text('{"format": 0, "rows": []}')           # a file of another format is passed over too
    monkeypatch.setattr(auto, "_package_data", lambda: other)
    assert auto.measured_source() is None and auto.load_table("measured")[0] == "paper"


@pytest.mark.parametrize("cell", [(a, s, r) for a, s in CELLS for r in REWARDS], ids="/".join)
def test_decision_equals_the_table_on_the_env_of_each_cell(cell):
    env, limit = cell_env(*cell)
    ch = characterise(env, seed=0, episode_limit=limit)
    assert ch.cell == cell, ch.evidence
    decision = auto.decide(ch, "measured", "bitflip" if cell[1] == "discrete" else "pendulum")
    rec = decision.recommended
    label = f"{rec.memory.upper()}({rec.base.upper()})" if rec.memory in ("her", "hergd") else rec.memory.upper()
    assert (rec.method.upper(), label) == measured_entry(cell)
    paper = auto.decide(ch, "paper", "bitflip" if cell[1] == "discrete" else "pendulum").recommended
    plabel = f"{paper.memory.upper()}({paper.base.upper()})" if paper.memory in ("her", "hergd") else paper.memory.upper()
    assert (paper.method.upper(), plabel) == PAPER_TABLE[cell]


def test_characterisation_of_gymnasium_envs():
    ch = characterise(gym.make("CartPole-v1"), seed=0)
    assert ch.cell == ("discrete", "continuous", "non-shaped") and ch.probe["distinct_rewards"] == 1
    ch = characterise(gym.make("Pendulum-v1"), seed=0)
    assert ch.cell == ("continuous", "continuous", "shaped") and ch.probe["distinct_rewards"] > 100
    ch = characterise(gym.make("FrozenLake-v1"), seed=0)
    assert ch.state_space == "discrete" and ch.reward == "non-shaped"


class IntegerBoxEnv(gym.Env):
    """A float Box observation that only ever holds integers: discrete by probing."""

    observation_space = spaces.Box(0.0, 10.0, (2,), np.float32)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = np.zeros(2, np.float32)
        return self.s.copy(), {}

    def step(self, a):
        self.s = np.clip(self.s + (int(a) - 1), 0, 10).astype(np.float32)
        return self.s.copy(), float(self.s.sum()) / 20.0, False, bool(self.s[0] >= 10), {}


def test_integer_valued_box_is_discrete_by_probing():
    ch = characterise(TimeLimit(IntegerBoxEnv(), 50), seed=0)
    assert ch.state_space == "discrete" and "integer-valued" in " ".join(ch.evidence)
    assert ch.reward == "shaped"


def test_goal_conditioned_env_gets_her():
    d = auto.decide_env({"env": "selflearn.envs.reach:selflearn/PointReach-v0"})
    assert d.characterisation.goal_conditioned
    assert all(c.memory == "her" for c in d.ranking)


def test_plan_race_halves_and_fits_the_budget():
    plan = auto.plan_race(50_000, 3, 2, episode_limit=500)
    assert plan.rungs[0] == plan.arms and all(b == max(1, a // 2) for a, b in zip(plan.rungs, plan.rungs[1:]))
    assert plan.race_steps <= 15_000 and plan.r0 >= 1000 and plan.race_steps + plan.final_steps == 50_000
    # the saved agent's own run (its race rungs, continued) gets most of the budget
    assert plan.winner_steps == plan.last_rung_steps + plan.final_steps and plan.winner_steps >= 0.7 * 50_000
    assert (plan.arms, plan.wide, plan.r0, plan.rungs, plan.race_steps, plan.winner_steps) == (3, 0, 2500, [3], 15_000,
                                                                                             37_500)
    # with the wide-network arm: 3 combinations and the top one at width 256, 4 arms of 1250 steps, the best 2 to 2500
    wide = auto.plan_race(50_000, 3, 2, episode_limit=500, wide=True)
    assert (wide.arms, wide.wide, wide.r0, wide.rungs, wide.race_steps, wide.winner_steps) == (
        4, 1, 1250, [4, 2], 15_000, 37_500)
    big = auto.plan_race(100_000, 3, 2, episode_limit=200)   # room for one wave of TPE proposals
    assert (big.sets, big.wide, big.rungs, big.r0) == (2, 0, [6, 3], 1666) and big.winner_steps >= 0.7 * 100_000
    assert auto.plan_race(100_000, 3, 2, episode_limit=200, wide=True).rungs == [7, 3]
    small = auto.plan_race(8000, 2, 2, episode_limit=200)    # the smallest budgets: the race may take up to half
    assert small.sets == 1 and small.r0 == 1000 and small.race_steps == 4000
    # the wide arm is left out where it does not fit, and a single combination (its sets race) gets none
    assert auto.plan_race(8000, 2, 2, episode_limit=200, wide=True).arms == 2
    assert auto.plan_race(12_000, 2, 2, episode_limit=200, wide=True).wide == 1
    assert auto.plan_race(50_000, 1, 2, episode_limit=500, wide=True).wide == 0
    with pytest.raises(UserError, match="too small"):
        auto.plan_race(3000, 3, 2, episode_limit=200)


class Interrupted(BaseException):
    """Like Ctrl-C (not an Exception, so the executor does not store it as a failed job)."""


def test_race_end_to_end_resumes_after_interruption(tmp_path, monkeypatch):
    keys = {"env": "bitflip", "n_bits": 3, "reward": "shaped"}  # greedy tests of 3 flips: cheap
    calls = []
    real = auto.race_job
    armed = [True]

    def interrupted(job):
        calls.append(job)
        if armed[0] and len(calls) == 3:
            raise Interrupted
        return real(job)

    monkeypatch.setattr(auto, "race_job", interrupted)
    with pytest.raises(Interrupted):
        auto.run_auto(keys, tmp_path / "a", budget=8000, race=2, log=lambda m: None)
    # every connection to the store is closed when run_auto ends, Optuna's too: no -wal / -shm left behind
    assert sorted(p.name for p in (tmp_path / "a").glob("auto.sqlite*")) == ["auto.sqlite"]
    from selflearn.runs.store import ResultsStore

    with ResultsStore(tmp_path / "a" / "auto.sqlite") as store:
        assert store.count("auto-run") == 2
    calls.clear()
    armed[0] = False
    resumed = auto.run_auto(keys, tmp_path / "a", budget=8000, race=2, save=tmp_path / "agent", log=lambda m: None)
    assert len(calls) == 3  # the two unfinished rung-0 runs and the winner's training, nothing twice
    monkeypatch.setattr(auto, "race_job", real)
    fresh = auto.run_auto(keys, tmp_path / "b", budget=8000, race=2, log=lambda m: None)
    assert sorted(p.name for p in (tmp_path / "b").glob("auto.sqlite*")) == ["auto.sqlite"]
    assert resumed["winner"]["combination"] == fresh["winner"]["combination"]
    assert resumed["final"]["mean_return"] == fresh["final"]["mean_return"]
    assert resumed["final"]["total_env_steps"] == 8000
    assert (tmp_path / "a" / "report.md").is_file() and (tmp_path / "a" / "learning_curves.png").is_file()
    assert sorted(a["status"] for a in resumed["race"]) == ["dropped at rung 0", "winner"]
    from selflearn import Agent

    agent = Agent.load(tmp_path / "agent")
    assert agent.config.method == resumed["winner"]["run"]["method"]


def test_auto_json_without_budget():
    code, out, _ = run_cli(["auto", "--env", "pendulum", "--reward", "non-shaped", "--json"])
    assert code == 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["characterisation"]["cell"] == ["continuous", "continuous", "non-shaped"]
    assert summary["decision"]["recommended"]["method"] == "ddpg"


class MultiBinaryActionEnv(gym.Env):
    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.MultiBinary(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, a):
        return np.zeros(2, np.float32), 0.0, False, True, {}


if "test_auto/MultiBinaryAction-v0" not in gym.registry:
    gym.register("test_auto/MultiBinaryAction-v0", entry_point=MultiBinaryActionEnv)


@pytest.mark.parametrize("argv, words", [
    (["auto", "--env", "NoSuchEnv-v0"], "unknown environment"),
    (["auto", "--env", "Blackjack-v1"], "Tuple is not supported"),
    (["auto", "--env", "test_auto/MultiBinaryAction-v0"], "MultiBinary"),
    (["auto", "--env", "CartPole-v1", "--budget", "2000"], "too small for a race"),
    (["auto", "--env", "CartPole-v1", "--table", "guess"], "unknown table"),
    (["auto", "--env", "CartPole-v1", "--reward", "shaped"], "applies to bitflip and pendulum only"),
])
def test_bad_input_is_one_line_exit_2(argv, words):
    code, _, err = run_cli(argv)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], err
