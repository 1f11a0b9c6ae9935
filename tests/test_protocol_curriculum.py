"""The paper's bit-flip curriculum (paper section 5.3.1): control flow against a scripted trainer, then real runs."""

from __future__ import annotations

import pytest
import torch

import selflearn.rl.trainer as trainer_module
from selflearn.core.errors import UserError
from selflearn.partA.protocols import attempt_seed, bitflip_curricula, bitflip_curriculum, curriculum_config
from selflearn.rl.config import RunConfig

torch.set_num_threads(1)


class ScriptedTrain:
    """Stands in for ``train``: attempt (n, k) passes its greedy test after ``script[n][k]`` episodes (None: never)."""

    def __init__(self, script):
        self.script = script
        self.calls = []

    def __call__(self, config, callback=None, **_):
        n = config.n_bits
        k = sum(1 for c in self.calls if c.n_bits == n)
        self.calls.append(config)
        solve_at = self.script.get(n, [None] * 5)[k]
        episodes = 0
        for episode in range(config.episodes):
            episodes += 1
            ok = solve_at is not None and episode + 1 >= solve_at
            event = {"episode": episode, "eval": {"success_rate": 1.0 if ok else 0.0}}
            if callback(event) is True:
                break
        return {"seconds": 0.5 * episodes, "env_steps": episodes * config.max_episode_steps}


def test_curriculum_goes_on_while_one_attempt_of_n_succeeds(monkeypatch):
    fake = ScriptedTrain({1: [1, 1, 2, 1, 1], 2: [None, None, None, 4, None], 3: [None] * 5})
    monkeypatch.setattr(trainer_module, "train", fake)
    template = RunConfig(env="bitflip", memory="hergd", reward="non-shaped", seed=3)
    out = bitflip_curriculum(template, attempts=5, max_n=10)
    assert out["largest_n"] == 2
    assert out["attempts"] == 15 and out["successes"] == 6
    assert out["success_rate"] == pytest.approx(6 / 15)
    assert [p["episodes_to_solve"] for p in out["per_n"]] == [[1, 1, 2, 1, 1], [None, None, None, 4, None], [None] * 5]
    assert not out["capped"] and not out["stopped_by_time"]
    # training time is the sum over attempts: 6 episodes at n=1, 3 failed attempts of 50, one of 4, ...
    assert out["train_seconds"] == pytest.approx(0.5 * (6 + 4 * 50 + 4 + 5 * 50))
    # every attempt is a fresh agent with the paper's budget and a greedy test after each episode
    assert len({c.seed for c in fake.calls}) == len(fake.calls) == 15
    for c in fake.calls:
        assert (c.episodes, c.max_episode_steps, c.eval_every, c.eval_episodes, c.eval_max_steps) == (50, 200, 1, 1, c.n_bits)
        assert c.memory == "hergd" and c.epsilon_decay_steps == 50 * 200
    assert fake.calls[0].seed == attempt_seed(3, 1, 0)


def test_curriculum_stops_at_max_n_and_on_time(monkeypatch):
    monkeypatch.setattr(trainer_module, "train", ScriptedTrain({n: [1] * 5 for n in range(1, 9)}))
    template = RunConfig(env="bitflip", reward="non-shaped")
    capped = bitflip_curriculum(template, attempts=2, max_n=3)
    assert capped["largest_n"] == 3 and capped["capped"] and capped["success_rate"] == 1.0
    timed = bitflip_curriculum(template, attempts=2, max_n=8, start_n=2, time_limit_s=0.0)
    assert timed["largest_n"] == 2 and timed["stopped_by_time"] and timed["attempts"] == 2


def test_curriculum_refuses_bad_input():
    with pytest.raises(UserError):
        bitflip_curriculum(RunConfig(env="bitflip"), attempts=0)
    with pytest.raises(UserError):
        bitflip_curriculum(lambda n, a: RunConfig(env="bitflip", n_bits=n, target="random"), attempts=1, max_n=1)


def _small(memory: str, base: str = "expr"):
    template = RunConfig(env="bitflip", method="ddqn", memory=memory, memory_base=base, reward="non-shaped",
                         batch_size=32, hidden=(32,), learning_starts=32, seed=1)
    return lambda n, attempt: curriculum_config(template, n, attempt, episodes=6, flips=30)


@pytest.mark.parametrize("memory, base", [("expr", "expr"), ("hergd", "pprop")])
def test_curriculum_end_to_end_is_reproducible(memory, base):
    a = bitflip_curriculum(_small(memory, base), attempts=2, max_n=3)
    b = bitflip_curriculum(_small(memory, base), attempts=2, max_n=3)
    assert a["largest_n"] >= 1  # n = 1 is one flip: solved within a few episodes
    assert a["per_n"] == b["per_n"] and a["largest_n"] == b["largest_n"]
    assert a["train_seconds"] > 0 and a["attempts"] == 2 * len(a["per_n"])
    assert a["success_rate"] == a["successes"] / a["attempts"]


def test_several_cells_at_once_are_each_the_curriculum_alone(monkeypatch):
    """``bitflip_curricula`` over cells of different scripts and budgets gives each cell what
    ``bitflip_curriculum`` gives it alone (the scripted trainer counts attempts per n across all cells, so
    each cell runs against its own fake), and tells on_attempt which cell an attempt belongs to."""
    scripts = [{1: [1, 1], 2: [None, 3], 3: [None, None]}, {1: [2, None, 1], 2: [None, None, None]}]
    budgets = [dict(attempts=2, max_n=4), dict(attempts=3, max_n=2)]

    def maker(i):
        template = RunConfig(env="bitflip", seed=i)
        return lambda n, attempt: curriculum_config(template, n, attempt, episodes=4, flips=10)

    alone = []
    for i, script in enumerate(scripts):
        monkeypatch.setattr(trainer_module, "train", ScriptedTrain(script))
        alone.append(bitflip_curriculum(maker(i), **budgets[i]))

    fakes = [ScriptedTrain(s) for s in scripts]

    def by_cell(config, callback=None, **kw):  # each attempt to its own cell's scripted trainer (cell i: seed i)
        cell = next(i for i in range(2) for n in range(1, 5) for k in range(3) if config.seed == attempt_seed(i, n, k))
        return fakes[cell](config, callback, **kw)

    monkeypatch.setattr(trainer_module, "train", by_cell)
    heard = []
    together = bitflip_curricula([maker(0), maker(1)], attempts=[2, 3], max_n=[4, 2], on_attempt=heard.append)
    for a, b in zip(alone, together):
        assert {k: v for k, v in a.items() if k != "wall_seconds"} == {k: v for k, v in b.items() if k != "wall_seconds"}
    assert {h["cell"] for h in heard} == {0, 1}
    assert [h for h in heard if h["cell"] == 1 and h["n"] == 2] and not [h for h in heard if h["cell"] == 1 and h["n"] > 2]
