"""The ICAART paper's experiment protocols (section 5.3), one function each, over ``selflearn.rl.trainer.train``.

``bitflip_curriculum`` (paper 5.3.1): start at n = 1. An *attempt* is one fresh agent trained
for up to ``episodes`` (50) episodes of ``flips`` (200) flips; after every episode its greedy policy is
tested on the look-up-table target, which it must reach within n flips; the attempt succeeds at the first
passed test and stops there. ``attempts`` (5) attempts per n; if at least one succeeded, go on to n + 1.
Reported: the largest n solved, the success rate (successful attempts / attempts, over every n tried)
and the training time (seconds spent in ``train``, summed over attempts, tests included).

``pendulum_protocol`` (paper 5.3.3): 250 episodes of 300 steps; after every 10th episode the
greedy policy is tested on 20 episodes; the mean and standard deviation of their summed rewards make the
learning curve and its shaded band.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from selflearn.core.errors import UserError

ATTEMPTS = 5  # paper 5.3.1: "After five tries ..."
EPISODES = 50  # "... fails to solve a certain bit vector within 50 episodes"
FLIPS = 200  # "... each episode, which is exactly after 200 bit flips"
MAX_N = 30  # the longest bit vector the curriculum goes to
PENDULUM_EPISODES = 250  # paper 5.3.3: 250 episodes of 300 steps, 20 greedy test episodes after every 10th
PENDULUM_STEPS = 300
TEST_EVERY = 10
TEST_EPISODES = 20
# An attempt's seed is (seed * SEED_STRIDE + n * N_STRIDE + attempt) mod SEED_MODULUS: the strides are primes
# larger than any attempt count (resp. any n times N_STRIDE), so distinct (seed, n, attempt) get distinct seeds.
SEED_STRIDE = 1_000_003
N_STRIDE = 1_009
SEED_MODULUS = 2**31


def attempt_seed(seed: int, n: int, attempt: int) -> int:
    """A distinct, reproducible seed for every (seed, n, attempt): each attempt is a fresh agent."""
    return (seed * SEED_STRIDE + n * N_STRIDE + attempt) % SEED_MODULUS


def curriculum_config(template: Any, n: int, attempt: int, episodes: int = EPISODES, flips: int = FLIPS) -> Any:
    """The ``RunConfig`` of attempt ``attempt`` at length ``n``, from a template config.

    Epsilon (and OUA) decay over the attempt's whole budget, ``episodes * flips`` steps, as the paper
    recommends (section 5.2: exploration ends at the end of the learning procedure).
    """
    budget = episodes * flips
    return template.replace(env="bitflip", n_bits=n, seed=attempt_seed(template.seed, n, attempt), episodes=episodes,
                            steps=None, max_episode_steps=flips, epsilon_decay_steps=budget, oua_decay_steps=budget)


def bitflip_curriculum(make_config: Callable[[int, int], Any] | Any, attempts: int = ATTEMPTS, max_n: int = MAX_N,
                       start_n: int = 1, time_limit_s: float | None = None,
                       on_attempt: Callable[[dict[str, Any]], None] | None = None, lockstep: bool = False) -> dict[str, Any]:
    """Run the paper's bit-flip curriculum (see the module docstring) for one cell.

    ``make_config(n, attempt)`` gives each attempt's ``RunConfig`` (its ``episodes`` and
    ``max_episode_steps`` are the attempt's budget); a ``RunConfig`` instead is used as a template via
    ``curriculum_config`` (50 episodes of 200 flips, a fresh seed per attempt). The greedy test after
    each episode is one episode on the eval env (the fixed table target, within n flips, ending on
    success). ``time_limit_s`` stops the curriculum after the n during which the limit passed (that n
    still counts); ``on_attempt`` hears about every finished attempt. ``lockstep=True`` trains the attempts
    of each n together as one lockstep group (``selflearn.rl.lockstep.group``: the same agents, one batched update;
    an attempt that solves leaves the group), with each attempt's ``seconds`` its share of the group's time.

    Returns ``largest_n`` (0 if n = 1 failed), ``success_rate``, ``attempts``, ``successes``,
    ``train_seconds``, ``wall_seconds``, ``capped`` (max_n solved: the curriculum did not end by a
    failure), ``stopped_by_time`` and ``per_n`` (per n: successes and episodes-to-solve per attempt,
    None for a failed attempt).
    """
    if not callable(make_config):
        template = make_config
        make_config = lambda n, attempt: curriculum_config(template, n, attempt)  # noqa: E731
    return bitflip_curricula([make_config], [attempts], [max_n], start_n=start_n, time_limit_s=time_limit_s,
                             on_attempt=on_attempt, lockstep=lockstep)[0]


def bitflip_curricula(make_configs: Sequence[Callable[[int, int], Any]], attempts: Sequence[int],
                      max_n: Sequence[int], start_n: int = 1, time_limit_s: float | None = None,
                      on_attempt: Callable[[dict[str, Any]], None] | None = None,
                      lockstep: bool = False) -> list[dict[str, Any]]:
    """The bit-flip curriculum of several cells at once, each as ``bitflip_curriculum`` runs it alone.

    Cell i makes its attempts with ``make_configs[i](n, attempt)``, ``attempts[i]`` of them per n, up to
    ``max_n[i]``. At every n the attempts of every cell still going are trained: one after another with
    the single-agent trainer, or with ``lockstep=True`` as one lockstep group (the attempts in cell order,
    then attempt order); an attempt stops at its first passed greedy test, a cell goes on to n + 1 when at
    least one of its attempts succeeded. ``on_attempt`` hears every finished attempt (``cell``, ``n``,
    ``attempt``, ``solved_after``, ``seconds``, ``env_steps``); ``time_limit_s`` stops every cell after the
    n during which the limit passed. One result per cell, with ``bitflip_curriculum``'s keys.
    """
    from selflearn.rl.trainer import train

    cells = range(len(make_configs))
    if (not make_configs or any(a < 1 for a in attempts) or any(m < 1 for m in max_n)
            or not all(1 <= start_n <= m for m in max_n)):
        raise UserError(f"need attempts >= 1 and 1 <= start_n <= max_n, got attempts={', '.join(map(str, attempts))}, "
                        f"start_n={start_n}, max_n={', '.join(map(str, max_n))}")
    state = [dict(largest=start_n - 1, total=0, successes=0, seconds=0.0, per_n=[], going=True) for _ in cells]
    stopped_by_time = False
    wall_start = time.perf_counter()
    for n in range(start_n, max(max_n) + 1):
        members = [i for i in cells if state[i]["going"] and n <= max_n[i]]
        if not members:
            break
        configs, owners = [], []
        for i in members:
            for attempt in range(attempts[i]):
                config = make_configs[i](n, attempt)
                if config.env != "bitflip" or config.n_bits != n or config.target != "table":
                    raise UserError("the bit-flip curriculum needs env='bitflip', target='table' and n_bits = n")
                configs.append(config.replace(eval_every=1, eval_episodes=1, eval_max_steps=n))
                owners.append((i, attempt))
        hits: dict[int, int] = {}

        def stop_when_solved(event: dict[str, Any], index: int | None = None) -> bool:
            # the greedy test after this episode: the table target within n flips
            if event["eval"] is not None and event["eval"]["success_rate"] == 1.0:
                hits[event["index"] if index is None else index] = event["episode"] + 1
                return True
            return False

        if lockstep:
            from selflearn.rl.lockstep.group import train_group

            outs = train_group(configs, callback=stop_when_solved)
        else:
            outs = [train(c, callback=lambda e, j=j: stop_when_solved(e, j)) for j, c in enumerate(configs)]
        solved: dict[int, list[int | None]] = {i: [] for i in members}
        for j, ((i, attempt), out) in enumerate(zip(owners, outs)):
            state[i]["seconds"] += float(out["seconds"])
            solved[i].append(hits.get(j))
            if on_attempt is not None:
                on_attempt(dict(cell=i, n=n, attempt=attempt, solved_after=solved[i][-1], seconds=float(out["seconds"]),
                                env_steps=int(out["env_steps"])))
        for i in members:
            s = state[i]
            ok = sum(e is not None for e in solved[i])
            s["total"] += attempts[i]
            s["successes"] += ok
            s["per_n"].append(dict(n=n, successes=ok, episodes_to_solve=solved[i]))
            if ok == 0:
                s["going"] = False
            else:
                s["largest"] = n
        if time_limit_s is not None and time.perf_counter() - wall_start >= time_limit_s:
            going = [i for i in members if state[i]["going"] and n < max_n[i]]
            if going:
                stopped_by_time = True
                break
    wall = time.perf_counter() - wall_start
    return [dict(largest_n=s["largest"], success_rate=s["successes"] / s["total"], attempts=s["total"],
                 successes=s["successes"], train_seconds=s["seconds"], wall_seconds=wall, capped=s["largest"] == max_n[i],
                 stopped_by_time=stopped_by_time and s["going"] and s["largest"] < max_n[i], per_n=s["per_n"])
            for i, s in zip(cells, state)]


# --------------------------------------------------------------------------------------------------------
# Pendulum protocol (paper section 5.3.3)
def pendulum_protocol(config: Any, episodes: int = PENDULUM_EPISODES, test_every: int = TEST_EVERY,
                      test_episodes: int = TEST_EPISODES, steps: int = PENDULUM_STEPS) -> dict[str, Any]:
    """The paper's pendulum protocol: ``episodes`` (250) training episodes of ``steps`` (300) steps; after
    every ``test_every``-th (10th) episode the greedy policy is tested on ``test_episodes`` (20) episodes and
    the mean and standard deviation of their summed rewards are recorded (the learning curve with its
    shaded band, paper Figures 8 and 9).

    ``config`` gives method, memory, exploration, reward, batch size and seed; the budget and test
    fields are set here. Returns ``eval_episodes`` (the training episode after which each test ran),
    ``eval_mean``, ``eval_std``, ``train_seconds`` (wall time of the run, its tests included),
    ``env_steps`` and ``steps_per_second``.
    """
    from selflearn.rl.trainer import train

    if test_every < 1 or test_episodes < 1 or episodes < 1 or steps < 1:
        raise UserError("pendulum protocol: episodes, steps, test_every and test_episodes must all be >= 1")
    run = config.replace(episodes=episodes, steps=None, max_episode_steps=steps,
                         eval_every=test_every, eval_episodes=test_episodes, eval_max_steps=steps)
    out = train(run)
    curve = out["eval_curve"]
    return dict(eval_episodes=[int(e["episode"]) for e in curve], eval_mean=[float(e["mean_return"]) for e in curve],
                eval_std=[float(e["std_return"]) for e in curve], train_seconds=float(out["seconds"]),
                env_steps=int(out["env_steps"]), steps_per_second=out["steps_per_second"], episodes=int(out["episodes"]))


__all__ = ["bitflip_curriculum", "bitflip_curricula", "curriculum_config", "attempt_seed", "ATTEMPTS", "EPISODES", "FLIPS", "MAX_N",
           "PENDULUM_EPISODES", "PENDULUM_STEPS", "TEST_EVERY", "TEST_EPISODES", "pendulum_protocol"]
