"""Part A's units of work (run in a worker): one cell, or one lockstep group of cells.

``cell(config)`` runs one cell's protocol (``selflearn.partA.presets`` makes the configs) and returns its
JSON-able result:

* ``protocol="bitflip"``: the bit-flip curriculum (``protocols.bitflip_curriculum``): n = 1, 2, ...;
  ``attempts`` attempts of up to ``episodes`` episodes (``flips`` flips each) per n, greedy test after
  every episode, go on while at least one attempt of that n succeeds. Result: ``largest_n``,
  ``success_rate``, ``attempts``, ``successes``, ``train_seconds``, ``capped``, ``per_n``, ``env_steps``.
* ``protocol="pendulum"``: the pendulum protocol (``protocols.pendulum_protocol``): ``episodes`` episodes
  of ``steps`` steps, a greedy test of ``test_episodes`` episodes after every ``test_every``-th. Result:
  ``eval_episodes``, ``eval_mean``, ``eval_std``, ``train_seconds``, ``env_steps``.
* ``protocol="ou-study"``: one OU / OUA noise trace (``ou_study.ou_cell``).
* ``protocol="timing"``: the training-time study's single agent (``timing_cell``).

``group_job({"cells": [...]})`` runs the cells of one lockstep group (``presets.group_of``) together: the
same protocols, each round's agents stepped as one group (``selflearn.rl.lockstep.group.train_group``),
with per cell the keys of the single-agent result and ``train_seconds`` the cell's share of the group's
time. ``selflearn.runs.grid.run_grid`` runs it as one job whose ``members`` are its cells, one stored row each.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from selflearn.core.errors import unknown
from selflearn.partA.protocols import attempt_seed

PROTOCOLS = ("bitflip", "pendulum", "ou-study", "timing")


def run_config(c: dict[str, Any], **extra: Any):
    """The ``RunConfig`` of a training cell (bit-flip: ``n_bits`` and the attempt's ``seed`` come in
    ``extra``). Exploration decays over the whole training budget of one run, as the paper recommends
    (section 5.2)."""
    from selflearn.rl.config import RunConfig

    length = c["flips"] if c["protocol"] == "bitflip" else c["steps"]
    budget = c["episodes"] * length
    fields = dict(env=c["protocol"], method=c["method"], memory=c["memory"], memory_base=c["base"] or "expr",
                  explore=c["exploration"], reward=c["reward"], batch_size=c["batch_size"], seed=c["seed"],
                  episodes=c["episodes"], max_episode_steps=length, epsilon_decay_steps=budget, oua_decay_steps=budget)
    fields.update(c.get("run") or {})
    fields.update(extra)
    return RunConfig(**fields)


def cell(config: dict[str, Any]) -> dict[str, Any]:
    """Run one cell's protocol (in a worker) and return its JSON-able result."""
    protocol = config.get("protocol")
    if protocol == "ou-study":
        from selflearn.partA.ou_study import ou_cell

        return ou_cell(config)
    if protocol == "bitflip":
        return _bitflip_cell(config)
    if protocol == "pendulum":
        return _pendulum_cell(config)
    if protocol == "timing":
        return timing_cell(config)
    raise unknown("protocol", protocol, PROTOCOLS)


def _pendulum_cell(c: dict[str, Any]) -> dict[str, Any]:
    from selflearn.partA.protocols import pendulum_protocol

    return pendulum_protocol(run_config(c), episodes=c["episodes"], test_every=c["test_every"],
                             test_episodes=c["test_episodes"], steps=c["steps"])


def _bitflip_cell(c: dict[str, Any]) -> dict[str, Any]:
    from selflearn.partA.protocols import bitflip_curriculum

    steps = [0]

    def count_steps(attempt: dict[str, Any]) -> None:
        steps[0] += attempt["env_steps"]

    out = bitflip_curriculum(_attempt_configs(c), attempts=c["attempts"], max_n=c["max_n"], on_attempt=count_steps)
    return {**out, "env_steps": steps[0]}


def _attempt_configs(c: dict[str, Any]):
    """A bit-flip cell's attempts: attempt ``attempt`` at length n is a fresh agent with its own seed."""
    return lambda n, attempt: run_config(c, n_bits=n, seed=attempt_seed(c["seed"], n, attempt))


def timing_cell(c: dict[str, Any]) -> dict[str, Any]:
    """Train one agent alone for ``steps`` env steps (the single-agent trainer, no greedy tests until the
    end); its wall time per env step is the cell's cost (``train_seconds`` covers the training loop only)."""
    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import train

    fields = dict(env=c["env"], method=c["method"], memory=c["memory"], explore=c["exploration"],
                  reward=c["reward"], batch_size=c["batch_size"], seed=c["seed"], steps=c["steps"],
                  epsilon_decay_steps=c["steps"], eval_episodes=1)
    if c["env"] == "bitflip":
        fields["n_bits"] = c["n_bits"]
    r = train(RunConfig(**fields))
    return dict(train_seconds=float(r["seconds"]), env_steps=int(r["env_steps"]),
                ms_per_step=1000.0 * float(r["seconds"]) / max(1, int(r["env_steps"])))


# ------------------------------------------------------------------------------------------------------
# lockstep groups
def curriculum_lockstep(cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's bit-flip curriculum for several cells at once (``protocols.bitflip_curricula`` with
    ``lockstep=True``): at every n, the attempts of every cell still going train as one lockstep group. Per
    cell the keys of the single-agent result, with ``train_seconds`` the cell's share of the group's wall
    time, plus ``group_wall_seconds``, ``env_steps`` and ``lockstep_cells``."""
    from selflearn.partA.protocols import bitflip_curricula

    steps = [0] * len(cells)

    def count_steps(attempt: dict[str, Any]) -> None:
        steps[attempt["cell"]] += attempt["env_steps"]

    outs = bitflip_curricula([_attempt_configs(c) for c in cells], attempts=[int(c["attempts"]) for c in cells],
                             max_n=[int(c["max_n"]) for c in cells], on_attempt=count_steps, lockstep=True)
    return [dict(largest_n=o["largest_n"], success_rate=o["success_rate"], attempts=o["attempts"],
                 successes=o["successes"], train_seconds=o["train_seconds"], wall_seconds=o["wall_seconds"],
                 group_wall_seconds=o["wall_seconds"], capped=o["capped"], stopped_by_time=False, per_n=o["per_n"],
                 env_steps=n_steps, lockstep_cells=len(cells)) for o, n_steps in zip(outs, steps)]


def pendulum_lockstep(cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's pendulum protocol (``protocols.pendulum_protocol``) for several cells as one lockstep group."""
    from selflearn.rl.lockstep.group import train_group

    start = time.perf_counter()
    configs = [run_config(c).replace(episodes=c["episodes"], steps=None, max_episode_steps=c["steps"],
                                     eval_every=c["test_every"], eval_episodes=c["test_episodes"],
                                     eval_max_steps=c["steps"]) for c in cells]
    out = train_group(configs)
    wall = time.perf_counter() - start
    results = []
    for r in out:
        curve = r["eval_curve"]
        results.append(dict(eval_episodes=[int(e["episode"]) for e in curve], eval_mean=[float(e["mean_return"]) for e in curve],
                            eval_std=[float(e["std_return"]) for e in curve], train_seconds=float(r["seconds"]),
                            env_steps=int(r["env_steps"]), steps_per_second=r["steps_per_second"],
                            episodes=int(r["episodes"]), group_wall_seconds=wall, lockstep_cells=len(cells)))
    return results


def group_members(job: dict[str, Any]) -> list[dict[str, Any]]:
    """The cells of a ``group_job`` job (``run_grid``'s ``members``)."""
    return job["cells"]


def group_job(job: dict[str, Any]) -> dict[str, Any]:
    """Executor job: ``{"cells": [...]}`` in, ``{"results": [...], "seconds": [...]}`` out, one result per
    cell in order, and each cell's stored seconds: its ``train_seconds`` (None, the job's wall time, where
    a result has none: an OU trace)."""
    cells = job["cells"]
    protocol = cells[0].get("protocol")
    if protocol in ("ou-study", "timing"):  # no lockstep: the cells one after another
        results = [cell(c) for c in cells]
    elif protocol == "bitflip":
        results = curriculum_lockstep(cells)
    elif protocol == "pendulum":
        results = pendulum_lockstep(cells)
    else:
        raise unknown("protocol", protocol, PROTOCOLS)
    return {"results": results, "seconds": [r.get("train_seconds") for r in results]}
