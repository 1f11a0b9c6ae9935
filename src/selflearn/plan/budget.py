"""Planning budgets no machine can meet, refused before any work starts (docs/planning.md, "Budgets").

=======================  ==========================================================================
``--sims``               at most :data:`MAX_SIMS` = 10^7 simulations per executed step, and the search
                         tree of one step must fit in memory: about ``sims x (1 KiB + 16 x (state_dim
                         + obs_dim))`` bytes (each simulation adds a node or a belief particle, with a
                         state and an observation; measured: 1.1-1.2 KiB per simulation on light-dark).
                         At the ~2 x 10^4 simulations per second of light-dark, 10^7 is already ~8
                         minutes of search per executed step (hours per episode); more is beyond any run
``--particles``          the particle filter must fit in memory: about ``particles x (6 x state_dim +
                         obs_dim + 8) x 8`` bytes (the particles, their moved copies, the proposal and
                         its union, the observations and weights of one update), and as many again for
                         each kept belief when an episode keeps them (light-dark keeps its 30 for the
                         picture of the episode)
``--episodes``           at most :data:`MAX_EPISODES` = 10^6 per budget: each is a job config held in
                         memory before the first one starts and one row of the results store (or one
                         part file of a collection); 10^6 light-dark episodes are already days of planning
=======================  ==========================================================================

Memory is compared with what this machine has available (``selflearn.core.limits.check_memory``: at most
80 % of ``MemAvailable`` / the cgroup limit); each refusal is one UserError saying the limit and why.
"""

from __future__ import annotations

from typing import Any

from selflearn.core.errors import UserError
from selflearn.core.limits import check_memory, format_bytes

MAX_SIMS = 10_000_000
MAX_EPISODES = 1_000_000
TREE_NODE_BYTES = 1024  # per simulation, besides its state and observation (measured on light-dark: ~1.1 KiB in all)
#: an estimate below this is not compared with the machine's memory (reading it costs more than the check
#: is worth once per episode: any machine that runs the planner has 64 MiB to spare)
SMALL_BYTES = 64 * 2**20


def check_sims(sims: int, what: str = "--sims") -> int:
    """``sims`` (a whole number >= 1, checked by the caller) at most MAX_SIMS simulations per step."""
    if sims > MAX_SIMS:
        raise UserError(f"{what} {sims} is more than the limit of {MAX_SIMS} simulations per executed step: "
                        f"10^7 simulations are already minutes of search and gigabytes of search tree per step "
                        f"(docs/planning.md, 'Budgets'); give at most {MAX_SIMS}, or a time budget "
                        f"(--param time_budget=SECONDS)")
    return sims


def check_episodes(episodes: int, what: str = "--episodes") -> int:
    """``episodes`` (a whole number >= 1, checked by the caller) at most MAX_EPISODES."""
    if episodes > MAX_EPISODES:
        raise UserError(f"{what} {episodes} is more than the limit of {MAX_EPISODES} episodes: each episode is a "
                        f"job held in memory before the first starts and one stored row, and {MAX_EPISODES} "
                        f"episodes are already days of planning; give at most {MAX_EPISODES} (split a larger "
                        f"study into runs with --seed)")
    return episodes


def tree_bytes(sims: int, state_dim: int, obs_dim: int) -> int:
    """Bytes of one executed step's search tree of ``sims`` simulations (an estimate, module docstring)."""
    return int(sims) * (TREE_NODE_BYTES + 16 * (int(state_dim) + int(obs_dim)))


def filter_bytes(particles: int, state_dim: int, obs_dim: int, kept_beliefs: int = 0) -> int:
    """Bytes of the particle filter of ``particles`` particles (one update's arrays, and each kept belief)."""
    n, sdim = int(particles), int(state_dim)
    return n * 8 * (6 * sdim + int(obs_dim) + 8) + int(kept_beliefs) * n * 8 * (sdim + 1)


def _check(need: int, what: str, fix: str, available: int | None) -> None:
    if available is None and need < SMALL_BYTES:
        return
    check_memory(need, what, fix, available)


def check_sims_memory(sims: int | None, state_dim: int, obs_dim: int, what: str = "--sims",
                      available: int | None = None) -> None:
    """The search tree of ``sims`` simulations per step must fit in memory (None: a time budget only)."""
    if sims is None:
        return
    _check(tree_bytes(sims, state_dim, obs_dim),
           f"{what} {sims}: the search tree of one step (about {format_bytes(tree_bytes(1, state_dim, obs_dim))} "
           f"per simulation for state_dim {state_dim}, obs_dim {obs_dim})",
           "give fewer simulations per step", available)


def check_particles_memory(particles: int, state_dim: int, obs_dim: int, what: str = "--particles",
                           kept_beliefs: int = 0, available: int | None = None) -> None:
    """The particle filter of ``particles`` particles must fit in memory."""
    per = filter_bytes(1, state_dim, obs_dim, kept_beliefs)
    kept = f" + {kept_beliefs} kept beliefs x (state_dim + 1)" if kept_beliefs else ""
    _check(filter_bytes(particles, state_dim, obs_dim, kept_beliefs),
           f"{what} {particles}: the particle filter (about {format_bytes(per)} per particle: "
           f"((6 x state_dim + obs_dim + 8){kept}) x 8 bytes, state_dim {state_dim}, obs_dim {obs_dim})",
           "give fewer particles", available)


def check_budgets(model: Any, sims: Any = (), particles: int | None = None, kept_beliefs: int = 0,
                  available: int | None = None) -> None:
    """Every memory budget of a run on ``model``'s problems: each of ``sims`` (one or several budgets)
    and ``particles``; one UserError naming the first that cannot fit."""
    sdim, odim = int(model.state_dim), int(model.obs_dim)
    budgets = [sims] if sims is None or isinstance(sims, int) else list(sims)
    for n in budgets:
        check_sims_memory(n, sdim, odim, available=available)
    if particles is not None:
        check_particles_memory(particles, sdim, odim, kept_beliefs=kept_beliefs, available=available)


__all__ = ["MAX_EPISODES", "MAX_SIMS", "check_budgets", "check_episodes", "check_particles_memory", "check_sims",
           "check_sims_memory", "filter_bytes", "tree_bytes"]
