"""Part A's evaluation grid (paper section 5.3): presets, the cell function, and the one-call main job.

A *cell* is one JSON config; ``cell(config)`` runs its protocol and returns a JSON-able result:

* ``protocol="bitflip"``: the bit-flip curriculum (``protocols.bitflip_curriculum``): n = 1, 2, ...; five
  attempts of up to 50 episodes (200 flips each) per n, greedy test after every episode, go on while at
  least one attempt of that n succeeds. Result: ``largest_n``, ``success_rate``, ``attempts``,
  ``successes``, ``train_seconds``, ``capped``, ``per_n``, ``env_steps``.
* ``protocol="pendulum"``: the pendulum protocol (``protocols.pendulum_protocol``): 250 episodes of 300
  steps, a greedy test of 20 episodes after every 10th. Result: ``eval_episodes``, ``eval_mean``,
  ``eval_std``, ``train_seconds``, ``env_steps``.
* ``protocol="ou-study"``: one OU / OUA noise trace (``ou_study.ou_cell``).

The grid is every *valid* combination of method x memory (hindsight memories over each base) x
exploration x reward x batch size x seed, for both envs; validity is decided by building the run
(``selflearn.rl.build``), so what the trainer refuses the grid leaves out. On the pendulum that leaves
out HER (our pendulum has no goal-conditioned observation); HERGD, which discovers its goal from the
rewards, stays in.

Presets:

* ``paper``: the paper's full grid and protocols (batch sizes 16, 32, 64, 128; 5 attempts x 50 episodes x
  200 flips up to n = 30; pendulum 250 x 300 with 20 test episodes every 10th): 360 bit-flip and 240
  pendulum cells per seed, plus the four OU / OUA traces.
* ``quick``: 54 cells that cover every cell of the lookup table (about 4 minutes on 2 idle cores):
  DQN, DDQN (EG) and DDPG (EGC, OU) x EXPR, PPROP, HER(EXPR), HERGD(PPROP) x both rewards at batch 64
  on bit-flip (curriculum of 3 attempts x 25 episodes x 100 flips up to n = 12), plus DDQN + PPROP at
  batch 16, 32 and 128; DDQN and DDPG x EXPR, PPROP on the pendulum (40 episodes of 200 steps, 5 test
  episodes every 5th); the four OU / OUA traces.

The cell config holds everything that changes the numbers (the preset name does not: a quick cell and a
paper cell with the same settings would be the same row), so ``config_key`` identifies it in the store.
"""

from __future__ import annotations

import itertools
import math
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from selflearn.core.errors import UserError, unknown
from selflearn.rl.explore import EXPLORATIONS
from selflearn.rl.memory import MEMORIES
from selflearn.rl.methods import METHODS

KIND = "partA"
DEFAULT_STORE = Path("results") / "partA.sqlite"
REWARDS = ("non-shaped", "shaped")  # the paper's two reward settings (every env alias of its grid takes both)
BATCH_SIZES = (16, 32, 64, 128)


def shipped(registry: Any, **where: Any) -> tuple[str, ...]:
    """The components selflearn itself registers (in registration order): the paper's grid covers these;
    a user's own ``module:Name`` components are run by name, not swept."""
    return tuple(e.name for e in registry.entries(**where) if getattr(e.obj, "__module__", "").startswith("selflearn."))


@dataclass(frozen=True)
class Preset:
    """What a grid covers and how long each protocol runs. ``memories`` are (memory, base) pairs."""

    name: str
    methods: tuple[str, ...]
    memories: tuple[tuple[str, str | None], ...]
    batch_sizes: tuple[int, ...]
    rewards: tuple[str, ...] = REWARDS
    explorations: tuple[str, ...] = ()  # the explorations of the grid (the presets below name theirs)
    pendulum_methods: tuple[str, ...] | None = None  # None: same as methods
    pendulum_memories: tuple[tuple[str, str | None], ...] | None = None
    pendulum_batch_sizes: tuple[int, ...] | None = None
    # bit-flip curriculum (paper: 5 attempts, 50 episodes of 200 flips)
    attempts: int = 5
    episodes: int = 50
    flips: int = 200
    max_n: int = 30
    # pendulum (paper: 250 episodes of 300 steps, 20 test episodes after every 10th)
    pendulum_episodes: int = 250
    pendulum_steps: int = 300
    test_every: int = 10
    test_episodes: int = 20
    ou_steps: int = 3000
    # an extra batch-size study on bit-flip: these (method, memory, base, exploration) also at these sizes
    batch_study: tuple[tuple[str, str, str | None, str], ...] = ()
    batch_study_sizes: tuple[int, ...] = ()
    run: dict[str, Any] = field(default_factory=dict)  # RunConfig overrides common to every cell


_BASES = shipped(MEMORIES, role="base")
ALL_MEMORIES = tuple((m, None) for m in _BASES) + tuple((h, b) for h in shipped(MEMORIES, role="transform") for b in _BASES)

PAPER = Preset(name="paper", methods=shipped(METHODS), memories=ALL_MEMORIES, batch_sizes=BATCH_SIZES,
               explorations=shipped(EXPLORATIONS))

QUICK = Preset(
    name="quick",
    methods=shipped(METHODS),
    memories=(("expr", None), ("pprop", None), ("her", "expr"), ("hergd", "pprop")),
    batch_sizes=(64,),
    explorations=("eg", "egc", "ou"),
    pendulum_methods=("ddqn", "ddpg"),
    pendulum_memories=(("expr", None), ("pprop", None)),
    batch_study=(("ddqn", "pprop", None, "eg"),), batch_study_sizes=(16, 32, 128),
    attempts=3, episodes=25, flips=100, max_n=12,
    pendulum_episodes=70, pendulum_steps=300, test_every=10, test_episodes=5,  # 21k steps: DDPG swings up
    run=dict(learning_starts=100),
)

PRESETS = {"quick": QUICK, "paper": PAPER}


def _valid(env: str, method: str, memory: str, base: str | None, exploration: str) -> bool:
    """Ask the run builder: a combination is valid when its config validates and its env can be made."""
    from selflearn.rl.build import build
    from selflearn.rl.config import RunConfig

    try:
        config = RunConfig(env=env, method=method, memory=memory, memory_base=base or "expr", explore=exploration,
                           n_bits=2, capacity=16, hidden=(4,))
        parts = build(config)
    except UserError:
        return False
    parts.env.close()
    parts.eval_env.close()
    return True


def grid_configs(preset: str | Preset = "quick", seeds: int = 1, protocols: tuple[str, ...] = ("bitflip", "pendulum", "ou-study")
                 ) -> list[dict[str, Any]]:
    """Every cell of a preset, ordered so that a partly run grid already fills the lookup table: seed
    first, then the batch sizes nearest 64 first, then round-robin over the table's cells."""
    p = PRESETS[preset] if isinstance(preset, str) else preset
    if seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {seeds}")
    all_batches = set(p.batch_sizes) | set(p.batch_study_sizes)
    order = sorted(all_batches, key=lambda b: (abs(math.log2(b / 64)), b))  # 64, 32, 128, 16
    cells: list[dict[str, Any]] = []
    valid_cache: dict[tuple, bool] = {}
    for seed, batch in itertools.product(range(seeds), order):
        block: list[dict[str, Any]] = []
        for env in ("bitflip", "pendulum"):
            if env not in protocols:
                continue
            methods = p.methods if env == "bitflip" or p.pendulum_methods is None else p.pendulum_methods
            memories = p.memories if env == "bitflip" or p.pendulum_memories is None else p.pendulum_memories
            batches = p.batch_sizes if env == "bitflip" or p.pendulum_batch_sizes is None else p.pendulum_batch_sizes
            combos = itertools.product(methods, memories, p.explorations) if batch in batches else ()
            if env == "bitflip" and batch in p.batch_study_sizes and batch not in batches:
                combos = ((m, (mem, b), e) for m, mem, b, e in p.batch_study)
            for reward, (method, (memory, base), exploration) in itertools.product(p.rewards, list(combos)):
                key = (env, method, memory, base, exploration)
                if key not in valid_cache:
                    valid_cache[key] = _valid(*key)
                if not valid_cache[key]:
                    continue
                block.append(_cell_config(p, env, method, memory, base, exploration, reward, batch, seed))
        cells.extend(_round_robin(block))
    if "ou-study" in protocols:
        from selflearn.partA.ou_study import ou_configs

        cells.extend(ou_configs(steps=p.ou_steps))
    return cells


def _round_robin(block: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Interleave (env x reward x method): the first 12 cells of a block measure every method in every cell
    of the lookup table once, the next 12 once more, and so on."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for c in block:
        groups.setdefault((c["protocol"], c["reward"], c["method"]), []).append(c)
    out = []
    for layer in itertools.zip_longest(*groups.values()):
        out.extend(c for c in layer if c is not None)
    return out


def _cell_config(p: Preset, env: str, method: str, memory: str, base: str | None, exploration: str, reward: str,
                 batch: int, seed: int) -> dict[str, Any]:
    c: dict[str, Any] = dict(protocol=env, method=method, memory=memory, base=base, exploration=exploration,
                             reward=reward, batch_size=batch, seed=seed, run=dict(sorted(p.run.items())))
    if env == "bitflip":
        c.update(attempts=p.attempts, episodes=p.episodes, flips=p.flips, max_n=p.max_n)
    else:
        c.update(episodes=p.pendulum_episodes, steps=p.pendulum_steps, test_every=p.test_every,
                 test_episodes=p.test_episodes)
    return c


def run_config(c: dict[str, Any], **extra: Any):
    """The ``RunConfig`` of a training cell (bit-flip: ``n_bits`` comes in ``extra``). Exploration decays
    over the whole training budget of one run, as the paper recommends (section 5.2)."""
    from selflearn.rl.config import RunConfig

    budget = c["episodes"] * (c["flips"] if c["protocol"] == "bitflip" else c["steps"])
    fields = dict(env=c["protocol"], method=c["method"], memory=c["memory"], memory_base=c["base"] or "expr",
                  explore=c["exploration"], reward=c["reward"], batch_size=c["batch_size"], seed=c["seed"],
                  episodes=c["episodes"], max_episode_steps=c["flips"] if c["protocol"] == "bitflip" else c["steps"],
                  epsilon_decay_steps=budget, oua_decay_steps=budget)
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
    raise unknown("protocol", protocol, ("bitflip", "pendulum", "ou-study"))


def _pendulum_cell(c: dict[str, Any]) -> dict[str, Any]:
    from selflearn.partA.protocols import pendulum_protocol

    return pendulum_protocol(run_config(c), episodes=c["episodes"], test_every=c["test_every"],
                             test_episodes=c["test_episodes"], steps=c["steps"])


def _bitflip_cell(c: dict[str, Any]) -> dict[str, Any]:
    from selflearn.partA.protocols import attempt_seed, bitflip_curriculum

    steps = [0]

    def count_steps(attempt: dict[str, Any]) -> None:
        steps[0] += attempt["env_steps"]

    out = bitflip_curriculum(lambda n, attempt: run_config(c, n_bits=n, seed=attempt_seed(c["seed"], n, attempt)),
                             attempts=c["attempts"], max_n=c["max_n"], on_attempt=count_steps)
    return {**out, "env_steps": steps[0]}


def evaluate(grid: str = "quick", seeds: int = 1, workers: int = 1, ray_address: str | None = None,
             store_path: str | Path = DEFAULT_STORE, show_progress: bool | None = None, limit: int | None = None):
    """Run a preset's grid into the store (skipping finished cells); returns the ``GridSummary``."""
    from selflearn.partA import lockstep_grid as partA_lockstep
    from selflearn.runs.executor import make_executor
    from selflearn.runs.grid import run_grid
    from selflearn.runs.store import ResultsStore

    if grid in partA_lockstep.PRESETS:  # the faithful paper presets train their cells in lockstep groups
        if limit is not None:
            raise UserError(f"--limit is for the quick and paper grids; {grid} runs whole lockstep groups")
        return partA_lockstep.run_grid(grid, seeds, workers, ray_address, store_path)
    if grid not in PRESETS:
        raise unknown("grid", grid, PRESETS)
    configs = grid_configs(grid, seeds)
    if limit is not None:
        if limit < 1:
            raise UserError(f"--limit must be >= 1, got {limit}")
        configs = configs[:limit]
    executor = make_executor(workers, ray_address)
    try:
        with ResultsStore(store_path) as store:
            return run_grid(store, KIND, configs, cell, executor, description=f"part A {grid} grid",
                            show_progress=show_progress)
    finally:
        close = getattr(executor, "close", None)
        if close:
            close()


def run_quick_grid_and_report(out_dir: str | Path, workers: int = 2, store_path: str | Path | None = None,
                              show_progress: bool | None = None) -> Path:
    """The README's main job: run the quick grid (resumable) and write the report; returns report.md."""
    from selflearn.partA.report import write_report

    out = Path(out_dir)
    store_path = Path(store_path) if store_path is not None else out / "partA.sqlite"
    evaluate("quick", seeds=1, workers=workers, store_path=store_path, show_progress=show_progress)
    command = (f"selflearn evaluate --grid quick --workers {workers} --store {shlex.quote(str(store_path))} "
               f"--report {shlex.quote(str(out))}")
    return write_report(store_path, out, command=command, keys=grid_keys("quick"), title="Part A, quick grid")


def grid_keys(preset: str | Preset, seeds: int = 1) -> set[str]:
    """The store keys of a preset's cells (to report one grid out of a shared store)."""
    from selflearn.runs.store import config_key

    return {config_key(c) for c in grid_configs(preset, seeds)}
