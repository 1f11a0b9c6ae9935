"""Lockstep training is purely a speed-up: an agent of a group learns what it learns alone.

* one update: the same batch and parameters give the same TD errors and parameters in a group of 3 as
  alone (float tolerance: batched kernels may round differently), for DQN, DDQN, DDPG x EXPR, PPROP, HER,
  and the stacked memory samples exactly the batch each agent's own memory samples;
* K = 1: a group of one is bitwise the single-agent trainer (same seed, same learning curve);
* K = 4: the seeds' learning curves in a group and alone are statistically indistinguishable.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from selflearn.core.errors import UserError
from selflearn.rl.build import build
from selflearn.rl.config import RunConfig
from selflearn.rl.lockstep.group import LockstepGroup, partition, train_group
from selflearn.rl.trainer import train

METHODS = ("dqn", "ddqn", "ddpg")
MEMORIES = ("expr", "pprop", "her")


def small(method: str, memory: str, **kw) -> dict:
    base = dict(env="bitflip", method=method, memory=memory, n_bits=4, hidden=(16,), batch_size=8, learning_starts=20,
                max_episode_steps=30, episodes=4, eval_every=2, eval_episodes=1, capacity=500)
    if method == "ddpg":
        base["explore"] = "egc"
    base.update(kw)
    return base


def curve(result: dict) -> tuple:
    """Everything of a result that is not wall-clock time."""
    metrics = [{k: v for k, v in m.items() if k != "seconds"} for m in result["metrics"]]
    return metrics, result["eval_curve"], result["final_eval"], result["episodes"], result["env_steps"], result["updates"]


@pytest.mark.parametrize("memory", MEMORIES)
@pytest.mark.parametrize("method", METHODS)
def test_one_update_in_a_group_equals_the_update_alone(method, memory):
    torch.set_num_threads(1)
    configs = [RunConfig(**small(method, memory), seed=s, reward="shaped" if s % 2 else "non-shaped") for s in range(3)]
    group = LockstepGroup(configs)
    alone = [build(c) for c in configs]                     # fresh agents: the same initial networks
    rng = np.random.default_rng(7)
    for p, (c, parts) in enumerate(zip(configs, alone)):
        group.env.reset(p, seed=c.seed)
    obs = [parts.env.reset(seed=c.seed)[0] for c, parts in zip(configs, alone)]
    for _ in range(40):                                     # the same transitions into both memories
        state, _, desired = group.env.obs()
        if method == "ddpg":
            action = rng.uniform(-1, 1, size=(3, 1)).astype(np.float32)
        else:
            action = rng.integers(0, 4, size=3)
        reward, terminated, truncated, _ = group.env.step(action)
        next_state, next_achieved, _ = group.env.obs()
        group.memory.add(state, action, reward, next_state, terminated.astype(np.float32), desired, next_achieved)
        for p, parts in enumerate(alone):
            a = action[p] if method == "ddpg" else int(action[p])
            nxt, r, term, trunc, info = parts.env.step(a)
            assert r == reward[p] and term == terminated[p] and trunc == truncated[p]
            parts.memory.add(obs[p], a, r, nxt, term, info)
            obs[p] = nxt
    batch = group.memory.sample(8)
    singles = [parts.memory.sample(8) for parts in alone]
    for p, b in enumerate(singles):                         # the stacked memory samples each agent's own batch
        for name in ("obs", "action", "reward", "next_obs", "done", "weights", "indices"):
            np.testing.assert_array_equal(batch[name][p], getattr(b, name), err_msg=name)
    td = group.method.update(batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["done"],
                             batch["weights"])
    for p, (parts, b) in enumerate(zip(alone, singles)):
        np.testing.assert_allclose(td[p], parts.method.update(b), rtol=1e-5, atol=1e-6)
        group.method.write_back(p)
        mine, theirs = group.method.singles[p], parts.method
        for net in ("actor", "critic") if method == "ddpg" else ("q",):
            for x, y in zip(getattr(mine, net).parameters(), getattr(theirs, net).parameters()):
                torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("memory", MEMORIES)
@pytest.mark.parametrize("method", METHODS)
def test_a_group_of_one_is_bitwise_the_single_trainer(method, memory):
    config = RunConfig(**small(method, memory), seed=3)
    assert curve(train_group([config])[0]) == curve(train(config))


def test_a_group_of_one_is_bitwise_the_single_trainer_on_the_pendulum_with_hergd_and_at_full_size():
    for kw in (dict(env="pendulum", method="ddpg", memory="pprop", explore="ou", max_episode_steps=40, eval_episodes=2),
               dict(env="pendulum", method="ddqn", memory="hergd", memory_base="pprop", reward="non-shaped",
                    max_episode_steps=40, eval_episodes=2),
               dict(method="dqn", memory="hergd", memory_base="expr", reward="non-shaped"),
               dict(env="pendulum", method="ddpg", memory="expr", explore="egc", hidden=(64, 64), batch_size=64,
                    max_episode_steps=40, learning_starts=64, eval_episodes=2)):  # the grid's network size
        config = RunConfig(**{**small(kw.pop("method"), kw.pop("memory")), **kw}, seed=5)
        assert curve(train_group([config])[0]) == curve(train(config)), kw


def test_a_group_of_one_is_bitwise_the_single_trainer_on_gymnasium_envs():
    """Envs a group steps one by one (``LoopEnv``), trained and tested: CartPole reports no success (None),
    PointReach is goal-conditioned (HER over its own compute_reward) and reports success at every step."""
    for kw in (dict(env="CartPole-v1", method="dqn", memory="expr"),
               dict(env="selflearn.envs.reach:selflearn/PointReach-v0", method="ddpg", memory="her", explore="ou")):
        config = RunConfig(**{**small(kw.pop("method"), kw.pop("memory")), **kw, "max_episode_steps": 20}, seed=2)
        alone = train(config)
        assert curve(train_group([config])[0]) == curve(alone), kw
        assert (alone["success_rate"] is None) == (config.env == "CartPole-v1")


def test_learning_curves_in_a_group_and_alone_are_statistically_indistinguishable():
    """DDPG on the pendulum (continuous actions: rounding differences do propagate). Per seed, the paired
    difference of the mean training return (group - alone) must be small against the spread between
    seeds, and the pooled per-episode returns must pass a two-sample Kolmogorov-Smirnov test."""
    from scipy.stats import ks_2samp

    seeds = range(4)
    configs = [RunConfig(env="pendulum", method="ddpg", memory="expr", explore="ou", hidden=(32, 32), batch_size=16,
                         learning_starts=50, max_episode_steps=100, episodes=6, eval_every=3, eval_episodes=2, seed=s)
               for s in seeds]
    grouped = train_group(configs)
    alone = [train(c) for c in configs]
    g = np.array([[m["return"] for m in r["metrics"]] for r in grouped])
    a = np.array([[m["return"] for m in r["metrics"]] for r in alone])
    paired = g.mean(axis=1) - a.mean(axis=1)
    spread = a.mean(axis=1).std() + 1e-9
    assert np.abs(paired).max() <= 0.5 * spread, (paired, spread)
    assert ks_2samp(g.ravel(), a.ravel()).pvalue > 0.05


def test_agents_leave_the_group_when_done():
    """A callback that stops agent 1 after its first episode, and different budgets: each agent's result
    is its own (episodes, steps), the others go on."""
    configs = [RunConfig(**small("dqn", "expr", episodes=e), seed=s) for s, e in ((0, 4), (1, 4), (2, 2))]

    def stop(event):
        return event["index"] == 1 and event["episode"] == 0

    out = train_group(configs, callback=stop)
    assert [r["episodes"] for r in out] == [4, 1, 2]
    assert [r["stopped_early"] for r in out] == [False, True, False]
    single = train(configs[2])                            # its budget ran out in the group: as alone
    assert (out[2]["episodes"], out[2]["env_steps"]) == (single["episodes"], single["env_steps"])


def test_groups_are_made_of_compatible_runs_only():
    a = RunConfig(**small("dqn", "expr"), seed=0)
    b = RunConfig(**small("dqn", "expr", reward="non-shaped"), seed=1)
    c = RunConfig(**small("dqn", "expr", n_bits=5), seed=2)
    assert partition([a, b, c]) == [[0, 1], [2]]
    with pytest.raises(UserError):
        LockstepGroup([a, c])


def test_a_rerun_of_a_group_gives_the_same_cells():
    """The grid's unit of work (``partA.cells.group_job``): the same cells give the same results again,
    and a cell's curriculum follows the paper's rule (go on while an attempt of n succeeds)."""
    from selflearn.partA import presets as P
    from selflearn.partA.cells import group_job

    p = P.Preset("tiny", engine=P.LOCKSTEP, attempts=2, episodes=3, flips=30, max_n=3)
    combo = P.Combo("bitflip", "dqn", "expr", None, "eg", ("shaped",), (8,))
    cells = [P.cell_config(p, combo, "shaped", 8, s) | {"run": {"learning_starts": 20, "hidden": [16]}} for s in range(2)]
    drop = ("train_seconds", "wall_seconds", "group_wall_seconds")
    first, again = (group_job({"cells": cells})["results"] for _ in range(2))
    assert [{k: v for k, v in r.items() if k not in drop} for r in first] == \
           [{k: v for k, v in r.items() if k not in drop} for r in again]
    for r in first:
        solved = [n["successes"] > 0 for n in r["per_n"]]
        assert r["largest_n"] == sum(solved) and all(solved[:-1])          # stops after the first failed n
        assert r["attempts"] == 2 * len(r["per_n"])


def test_a_group_gives_the_same_cells_in_a_worker_process_as_in_this_one():
    """``selflearn evaluate --workers 1`` runs a group in the driver, ``--workers 2`` in a spawned worker
    (one torch thread, its own imports): the cells must not depend on which (PPROP, agents leaving)."""
    from selflearn.partA import presets as P
    from selflearn.partA.cells import group_job
    from selflearn.runs.executor import LocalExecutor

    p = P.Preset("tiny", engine=P.LOCKSTEP, attempts=2, episodes=3, flips=30, max_n=3)
    combo = P.Combo("bitflip", "ddqn", "pprop", None, "eg", ("shaped",), (8,))
    cells = [P.cell_config(p, combo, "shaped", 8, s) | {"run": {"learning_starts": 20, "hidden": [16]}} for s in range(2)]
    drop = ("train_seconds", "wall_seconds", "group_wall_seconds")
    here = group_job({"cells": cells})["results"]
    (outcome,) = list(LocalExecutor(2).map_unordered(group_job, [{"cells": cells}]))
    assert outcome.error is None, outcome.error
    assert [{k: v for k, v in r.items() if k not in drop} for r in here] == \
           [{k: v for k, v in r.items() if k not in drop} for r in outcome.result["results"]]


def test_the_curriculum_protocol_trains_its_attempts_in_lockstep_on_request(monkeypatch):
    import selflearn.rl.lockstep.group as lockstep
    from selflearn.partA.protocols import bitflip_curriculum

    groups = []
    real_train_group = lockstep.train_group

    def spy(configs, **kwargs):
        groups.append([(c.n_bits, c.seed) for c in configs])
        return real_train_group(configs, **kwargs)

    monkeypatch.setattr(lockstep, "train_group", spy)
    template = RunConfig(**small("dqn", "expr", episodes=3), seed=0)
    make = lambda n, attempt: template.replace(n_bits=n, seed=100 * n + attempt)  # noqa: E731
    heard = []
    out = bitflip_curriculum(make, attempts=3, max_n=3, lockstep=True, on_attempt=heard.append)
    # one group per curriculum step n, holding that n's three attempts
    assert groups == [[(n["n"], 100 * n["n"] + a) for a in range(3)] for n in out["per_n"]]
    assert [(h["n"], h["attempt"]) for h in heard] == [(n["n"], a) for n in out["per_n"] for a in range(3)]
    assert out["attempts"] == 3 * len(out["per_n"]) and out["largest_n"] == sum(n["successes"] > 0 for n in out["per_n"])
    groups.clear()
    alone = bitflip_curriculum(make, attempts=3, max_n=3)
    assert groups == []                                   # without lockstep every attempt trains alone
    assert len(alone["per_n"][0]["episodes_to_solve"]) == len(out["per_n"][0]["episodes_to_solve"]) == 3


@pytest.mark.parametrize("method,memory,base", [("dqn", "expr", None), ("ddqn", "pprop", None), ("ddqn", "her", "expr"),
                                                ("ddpg", "hergd", "pprop")])
def test_every_agent_of_a_group_of_eight_draws_what_it_draws_alone(method, memory, base):
    """Each agent's generators (env, exploration, memory, HER relabelling) are used with the same calls in
    the same order as alone: with exploration always on (eps = 1, actions from the exploration's generator
    only), every episode of every agent of a group of 8 (mixed rewards and budgets) is exactly its
    episode alone, and the TD errors of its updates (its own batches, drawn by its memory's generator)
    agree to float tolerance; the greedy tests (network rounding) are not compared."""
    torch.set_num_threads(1)
    extra = dict(memory_base=base) if base else {}
    configs = [RunConfig(**small(method, memory, episodes=2 + s % 3, epsilon_start=1.0, epsilon_end=1.0, **extra),
                         seed=s, reward="shaped" if s % 2 else "non-shaped") for s in range(8)]
    grouped = train_group(configs)
    for config, g in zip(configs, grouped):
        alone = train(config)
        assert (g["episodes"], g["env_steps"], g["updates"]) == (alone["episodes"], alone["env_steps"], alone["updates"])
        for mg, ma in zip(g["metrics"], alone["metrics"]):
            assert (mg["return"], mg["length"], mg["success"], mg["env_steps"]) == \
                   (ma["return"], ma["length"], ma["success"], ma["env_steps"])
            if ma["td_abs_mean"] is None:
                assert mg["td_abs_mean"] is None
            else:
                assert mg["td_abs_mean"] == pytest.approx(ma["td_abs_mean"], rel=1e-3)


@pytest.mark.parametrize("what", ["observation", "reward"])
def test_a_group_names_the_env_that_returned_a_non_finite_value_at_its_step(what):
    import gymnasium as gym

    from selflearn.core.errors import NonFiniteError

    name = f"SelflearnLockstepNan{what.title()}-v0"
    gym.register(name, entry_point="nan_envs:NanAtStepFour", kwargs=dict(what=what))
    configs = [RunConfig(env=name, method="dqn", memory="expr", episodes=2, learning_starts=50, batch_size=2,
                         seed=s) for s in (4, 5)]
    with pytest.raises(NonFiniteError, match=rf"env '{name}' returned a non-finite {what} at step 3 of episode 0 "
                                             r"\(seed 4\); the env, not the learning, needs fixing"):
        train_group(configs)


def test_a_group_stops_at_a_non_finite_action_naming_the_agent(monkeypatch):
    from selflearn.core.errors import NonFiniteError
    from selflearn.rl.lockstep.nets import StackedDDPG

    own_act = StackedDDPG.act

    def act(self, x):                        # the second agent's actor diverges
        a = own_act(self, x)
        a[1] = np.nan
        return a

    monkeypatch.setattr(StackedDDPG, "act", act)
    configs = [RunConfig(**small("ddpg", "expr"), seed=s, epsilon_start=0.0, epsilon_end=0.0) for s in (3, 8)]
    with pytest.raises(NonFiniteError, match=r"ddpg's policy chose a non-finite action at step 0 of episode 0 "
                                             r"on 'bitflip' \(seed 8\); try a smaller lr"):
        train_group(configs)


def test_a_group_of_one_keeps_the_single_agents_weight_layout():
    """K = 1 must read the same memory the same way as the single agent (some BLAS builds give other bits for
    a transposed weight block): its stacked row is the single agent's flat buffer as it is. K > 1 stores W^T."""
    from selflearn.rl.lockstep.nets import stack_methods

    methods = [build(RunConfig(**small("ddqn", "expr"), seed=s)).method for s in (1, 2)]
    one = stack_methods(methods[:1])
    assert torch.equal(one.q.flat[0], methods[0].q_flat.flat) and not one.q.transposed
    w = methods[0].q[0].weight                                     # the first layer's W (out, in)
    assert one.q.w1[0].data_ptr() == one.q.flat.data_ptr() and one.q.w1[0].stride() == w.stride()
    two = stack_methods(methods)
    assert two.q.transposed and torch.equal(two.q.w[0][0], w)      # the same numbers, through W^T storage
    assert not torch.equal(two.q.flat[0], methods[0].q_flat.flat)


def test_a_group_shrunk_to_one_agent_still_updates_as_that_agent_alone():
    """A group of two keeps its W^T storage when one agent leaves; the one left then runs the 2-D kernels on
    strided views of it, and its update must still be its update alone (float tolerance)."""
    from selflearn.rl.lockstep.nets import stack_methods
    from selflearn.rl.memory.base import Batch

    torch.set_num_threads(1)
    for method in ("ddqn", "ddpg"):
        configs = [RunConfig(**small(method, "expr"), seed=s) for s in (1, 2)]
        group = stack_methods([build(c).method for c in configs])
        alone = build(configs[1]).method
        group.keep([1])
        assert group.q.transposed if method == "ddqn" else group.critic.transposed
        rng = np.random.default_rng(3)
        n_in = alone.input_dim if method == "ddpg" else 4
        obs, next_obs = rng.random((1, 8, n_in), dtype=np.float32), rng.random((1, 8, n_in), dtype=np.float32)
        action = (rng.uniform(-1, 1, (1, 8)).astype(np.float32) if method == "ddpg"
                  else rng.integers(0, 4, (1, 8)).astype(np.int64))
        reward, done, weights = rng.random((1, 8), dtype=np.float32), np.zeros((1, 8), np.float32), np.ones((1, 8), np.float32)
        td = group.update(obs, action, reward, next_obs, done, weights)
        mine = alone.update(Batch(obs[0], action[0], reward[0], next_obs[0], done[0], weights[0], indices=np.arange(8)))
        np.testing.assert_allclose(td[0], mine, rtol=1e-5, atol=1e-6)
        group.write_back(0)
        for net in ("actor", "critic") if method == "ddpg" else ("q",):
            for x, y in zip(getattr(group.singles[0], net).parameters(), getattr(alone, net).parameters()):
                torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
