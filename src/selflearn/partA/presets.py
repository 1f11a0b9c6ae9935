"""Part A's grid presets (paper section 5.3): what each grid covers, its cells' configs and their order.

A *cell* is one JSON config (``cell_config``): protocol, method, memory (and the base of a hindsight
memory), exploration, reward, batch size, seed, the protocol's budget and ``run`` (``RunConfig``
overrides). It holds everything that changes the numbers, and nothing else (not the preset's name: a
quick cell and a paper cell with the same settings are the same row), so ``config_key`` identifies it in
the store. ``selflearn.partA.cells`` runs them.

A ``Preset`` covers either the cross product of name lists (methods x memories x explorations, with
pendulum overrides and a bit-flip batch-size study) or an explicit tuple of ``Combo``; either way only the
*valid* combinations make cells: validity is decided by building the run (``selflearn.rl.build``), so
what the trainer refuses the grid leaves out (on the pendulum that is HER, which needs a goal-conditioned
observation; HERGD, which discovers its goal from the rewards, stays in). Each combination takes its
rewards and batch sizes, every seed.

Presets (``PRESETS``):

* ``quick``: 54 cells that cover every cell of the lookup table (about 15 minutes on 2 idle cores; measured 2026-12-25):
  DQN, DDQN (EG) and DDPG (EGC, OU) x EXPR, PPROP, HER(EXPR), HERGD(PPROP) x both rewards at batch 64
  on bit-flip (curriculum of 3 attempts x 25 episodes x 100 flips up to n = 12), plus DDQN + PPROP at
  batch 16, 32 and 128; DDQN and DDPG x EXPR, PPROP on the pendulum (70 episodes of 300 steps, 5 test
  episodes every 10th); the four OU / OUA traces.
* ``paper``: the paper's full cross product and protocols (batch sizes 16, 32, 64, 128; 5 attempts x 50
  episodes x 200 flips up to n = 30; pendulum 250 x 300 with 20 test episodes every 10th): 360 bit-flip
  and 240 pendulum cells per seed, plus the four OU / OUA traces.
* ``paper-faithful``: exactly the combinations the ICAART paper reports, nothing else, with the paper's
  protocols:

  - bit-flip (section 5.3.1): DQN and DDQN with EG, DDPG with EGC only (the paper's bit-flip DDPG used
    EGC, 5.1.1), each x EXPR, PPROP, HER(EXPR), HERGD(PPROP) x non-shaped and shaped rewards, at batch
    sizes 16, 32, 64 and 128 (every combination gets the same four sizes);
  - pendulum (section 5.3.3): DQN and DDQN with EG, DDPG with EGC, OU and OUA, x EXPR, PPROP (both
    rewards) and HERGD(PPROP) (non-shaped only: the paper discarded HER/HERGD with shaped rewards), batch 64;
  - the four OU / OUA noise traces (section 5.3.2);
  - the training-time study (``timing_configs``): the paper's time claims (PPROP costs more than EXPR,
    DDPG more than DDQN) cannot be judged on lockstep cells, whose wall time is shared by a group, so
    every method x {EXPR, PPROP} on both envs trains *alone* with the single-agent trainer for a fixed
    budget (bit-flip n = 8 shaped and the paper pendulum shaped, ``TIMING_STEPS`` env steps, batch 64,
    the paper's exploration), one seed's cells one after another in one job, and stores its ms per
    env step; ``TIMING_SEEDS`` = 8 seeds whatever ``--seeds`` is, so that a paired verdict is possible.
* ``paper-extra``: what the paper introduces but does not report (PRANK; HER/HERGD over every base;
  DDPG with OU/OUA on bit-flip), in its own preset, never in the paper table.

The two paper-faithful presets train their cells in *lockstep groups* (``engine="lockstep"``, which their
cell configs say too; ``selflearn.rl.lockstep.group``): the cells that share method, memory, batch size
and protocol train together (``group_of``): on bit-flip every curriculum round n trains the attempts of
every (seed) cell still going as one group, split by reward; on the pendulum the (reward, exploration,
seed) cells train as one group. ``groups`` orders the groups so that a partly run grid fills the lookup
table first; every other preset's cells run one by one, in the order ``grid_configs`` gives (seed first,
then the batch sizes nearest 64, then round-robin over the table's cells).

* ``paper-power`` (issue 29): ``paper-faithful`` plus pendulum HER(EXPR), non-shaped, on the goal-conditioned
  pendulum (``pendulum-goal``), as the paper's Figure 8 reports it, and the training-time study at 16 seeds,
  all on the selection seeds 0-2; then (``partA.grid.confirmation_configs``, chosen from the store) every
  lookup candidate at its chosen setting on seeds 3 .. --seeds - 1 (``--seeds 13``: 10 confirmation seeds),
  bit-flip up to ``CONFIRM_MAX_N``. ``selflearn evaluate --grid paper-power --seeds 13 --estimate`` prints
  what is left and its hours.

Which setting of a (method, memory) enters the lookup table: the best of its measured ones on the selection
seeds (``selflearn.partA.lookup``); ``lookup_selection`` (batch ``LOOKUP_BATCH`` and the paper's exploration,
``PAPER_EXPLORE``) is the paper's setting, preferred on a tie, and orders the lockstep groups.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from selflearn.core.errors import UserError, unknown
from selflearn.envs.bitflip import REWARDS  # the paper's two reward settings, which both of its envs take
from selflearn.partA import protocols
from selflearn.partA.ou_study import OU_STEPS, ou_configs
from selflearn.rl.explore import EXPLORATIONS
from selflearn.rl.memory import MEMORIES
from selflearn.rl.methods import METHODS

KIND = "partA"  # the rows of every Part A grid in a results store
BATCH_SIZES = (16, 32, 64, 128)  # the paper's batch sizes
LOOKUP_BATCH = 64  # the batch size of the cells that decide the lookup table
PAPER_EXPLORE = {"dqn": "eg", "ddqn": "eg", "ddpg": "egc"}  # the paper's exploration per method
LOCKSTEP = "lockstep"  # the engine of presets whose cells train in lockstep groups
TIMING_STEPS = 4000
TIMING_BITS = 8
TIMING_SEEDS = 8  # whatever --seeds says: with 3 seeds no paired verdict is possible (sign-flip p >= 0.25)
SELECTION_SEEDS = 3  # seeds 0-2 choose each lookup candidate's setting and each cell's winner; the others confirm


def is_selection_seed(seed: int) -> bool:
    """Seeds ``0 .. SELECTION_SEEDS - 1`` choose (settings, winners); every other seed confirms."""
    return int(seed) < SELECTION_SEEDS


CONFIRM_SEEDS = 13  # paper-power: every lookup candidate at 13 seeds, 3 selection + 10 confirmation
CONFIRM_MAX_N = 60  # paper-power: the bit-flip curriculum's end (a compute bound) on the confirmation seeds
POWER_TIMING_SEEDS = 16  # paper-power: the training-time study at 16 seeds (0-7 are paper-faithful's)
MAX_GROUP = 20  # paper-power: a confirmation lockstep group holds at most this many cells
ENVS = ("bitflip", "pendulum")


def shipped(registry: Any, **where: Any) -> tuple[str, ...]:
    """The components selflearn itself registers (in registration order): the paper's grid covers these;
    a user's own ``module:Name`` components are run by name, not swept."""
    return tuple(e.name for e in registry.entries(**where) if getattr(e.obj, "__module__", "").startswith("selflearn."))


@dataclass(frozen=True)
class Combo:
    """One combination of a grid with the rewards and batch sizes it runs at."""

    protocol: str
    method: str
    memory: str
    base: str | None
    exploration: str
    rewards: tuple[str, ...]
    batch_sizes: tuple[int, ...]
    env: str | None = None  # the env alias trained on, when it is not the protocol's own (``pendulum-goal`` for HER)


@dataclass(frozen=True)
class Preset:
    """What a grid covers and how long each protocol runs (module docstring). It covers ``combos`` when
    given, else the cross product of the name lists (``memories`` are (memory, base) pairs)."""

    name: str
    methods: tuple[str, ...] = ()
    memories: tuple[tuple[str, str | None], ...] = ()
    batch_sizes: tuple[int, ...] = ()
    rewards: tuple[str, ...] = REWARDS
    explorations: tuple[str, ...] = ()
    pendulum_methods: tuple[str, ...] | None = None  # None: same as methods
    pendulum_memories: tuple[tuple[str, str | None], ...] | None = None
    pendulum_batch_sizes: tuple[int, ...] | None = None
    # an extra batch-size study on bit-flip: these (method, memory, base, exploration) also at these sizes
    batch_study: tuple[tuple[str, str, str | None, str], ...] = ()
    batch_study_sizes: tuple[int, ...] = ()
    combos: tuple[Combo, ...] = ()
    engine: str | None = None  # LOCKSTEP: the cells train in lockstep groups (and their configs say so)
    ou_study: bool = True  # the four OU / OUA noise traces
    timing: bool = False  # the training-time study (``timing_configs``)
    timing_seeds: int = 8  # its seeds, whatever --seeds is (TIMING_SEEDS)
    # select, then confirm (``paper-power``): --seeds is then the lookup candidates' seeds in all; the grid's
    # cells run on the selection seeds 0 .. SELECTION_SEEDS - 1, and ``confirmation_configs`` adds each lookup
    # candidate at the setting chosen there on the other seeds (bit-flip curricula up to ``confirm_max_n``)
    confirm: bool = False
    confirm_max_n: int | None = None
    # bit-flip curriculum (paper: 5 attempts, 50 episodes of 200 flips, n up to 30)
    attempts: int = protocols.ATTEMPTS
    episodes: int = protocols.EPISODES
    flips: int = protocols.FLIPS
    max_n: int = protocols.MAX_N
    # pendulum (paper: 250 episodes of 300 steps, 20 test episodes after every 10th)
    pendulum_episodes: int = protocols.PENDULUM_EPISODES
    pendulum_steps: int = protocols.PENDULUM_STEPS
    test_every: int = protocols.TEST_EVERY
    test_episodes: int = protocols.TEST_EPISODES
    ou_steps: int = OU_STEPS
    run: dict[str, Any] = field(default_factory=dict)  # RunConfig overrides common to every cell

    def combinations(self) -> tuple[Combo, ...]:
        """Every combination the preset names (valid or not), bit-flip first."""
        if self.combos:
            return self.combos
        out = []
        for env in ENVS:
            pend = env == "pendulum"
            methods = self.pendulum_methods if pend and self.pendulum_methods is not None else self.methods
            memories = self.pendulum_memories if pend and self.pendulum_memories is not None else self.memories
            batches = self.pendulum_batch_sizes if pend and self.pendulum_batch_sizes is not None else self.batch_sizes
            for method, (memory, base), exploration in itertools.product(methods, memories, self.explorations):
                out.append(Combo(env, method, memory, base, exploration, self.rewards, tuple(batches)))
            study = tuple(b for b in self.batch_study_sizes if b not in batches)
            if env == "bitflip" and study:
                out += [Combo(env, m, mem, b, e, self.rewards, study) for m, mem, b, e in self.batch_study]
        return tuple(out)


_BASES = shipped(MEMORIES, role="base")
ALL_MEMORIES = tuple((m, None) for m in _BASES) + tuple((h, b) for h in shipped(MEMORIES, role="transform") for b in _BASES)
BOTH = ("non-shaped", "shaped")


def _paper_combos() -> tuple[Combo, ...]:
    out = []
    for method in ("dqn", "ddqn", "ddpg"):
        for memory, base in (("expr", None), ("pprop", None), ("her", "expr"), ("hergd", "pprop")):
            out.append(Combo("bitflip", method, memory, base, PAPER_EXPLORE[method], BOTH, BATCH_SIZES))
    for method, explorations in (("dqn", ("eg",)), ("ddqn", ("eg",)), ("ddpg", ("egc", "ou", "oua"))):
        for exploration in explorations:
            for memory, base, rewards in (("expr", None, BOTH), ("pprop", None, BOTH), ("hergd", "pprop", ("non-shaped",))):
                out.append(Combo("pendulum", method, memory, base, exploration, rewards, (LOOKUP_BATCH,)))
    return tuple(out)


def _pendulum_her_combos() -> tuple[Combo, ...]:
    """Pendulum with HER(EXPR), non-shaped, as the paper's Figure 8 reports it: on the goal-conditioned
    pendulum (``pendulum-goal``: upright is the goal), every method with its measured explorations."""
    return tuple(Combo("pendulum", method, "her", "expr", e, ("non-shaped",), (LOOKUP_BATCH,), env="pendulum-goal")
                 for method, explorations in (("dqn", ("eg",)), ("ddqn", ("eg",)), ("ddpg", ("egc", "ou", "oua")))
                 for e in explorations)


def _extra_combos() -> tuple[Combo, ...]:
    out = []
    for method in ("dqn", "ddqn", "ddpg"):
        e = PAPER_EXPLORE[method]
        out.append(Combo("bitflip", method, "prank", None, e, BOTH, (LOOKUP_BATCH,)))
        for memory, base in (("her", "pprop"), ("her", "prank"), ("hergd", "expr"), ("hergd", "prank")):
            out.append(Combo("bitflip", method, memory, base, e, BOTH, (LOOKUP_BATCH,)))
        out.append(Combo("pendulum", method, "prank", None, e, BOTH, (LOOKUP_BATCH,)))
    for exploration in ("ou", "oua"):
        for memory, base in (("expr", None), ("pprop", None), ("her", "expr"), ("hergd", "pprop")):
            out.append(Combo("bitflip", "ddpg", memory, base, exploration, BOTH, (LOOKUP_BATCH,)))
    return tuple(out)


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
PAPER = Preset(name="paper", methods=shipped(METHODS), memories=ALL_MEMORIES, batch_sizes=BATCH_SIZES,
               explorations=shipped(EXPLORATIONS))
PAPER_FAITHFUL = Preset(name="paper-faithful", combos=_paper_combos(), engine=LOCKSTEP, timing=True)
PAPER_EXTRA = Preset(name="paper-extra", combos=_extra_combos(), engine=LOCKSTEP, ou_study=False)
PAPER_POWER = Preset(name="paper-power", combos=_paper_combos() + _pendulum_her_combos(), engine=LOCKSTEP, timing=True,
                     timing_seeds=POWER_TIMING_SEEDS, confirm=True, confirm_max_n=CONFIRM_MAX_N)

PRESETS = {p.name: p for p in (QUICK, PAPER, PAPER_FAITHFUL, PAPER_EXTRA, PAPER_POWER)}


def preset(name: str | Preset) -> Preset:
    """A preset by name (or the preset itself)."""
    if isinstance(name, Preset):
        return name
    if name not in PRESETS:
        raise unknown("grid", name, PRESETS)
    return PRESETS[name]


def _valid(env: str, method: str, memory: str, base: str | None, exploration: str, alias: str | None = None) -> bool:
    """Ask the run builder: a combination is valid when its config validates and its env can be made."""
    from selflearn.rl.build import build
    from selflearn.rl.config import RunConfig

    try:
        config = RunConfig(env=alias or env, method=method, memory=memory, memory_base=base or "expr", explore=exploration,
                           n_bits=2, capacity=16, hidden=(4,))
        parts = build(config)
    except UserError:
        return False
    parts.env.close()
    parts.eval_env.close()
    return True


def cell_config(p: Preset, combo: Combo, reward: str, batch: int, seed: int) -> dict[str, Any]:
    """One cell's JSON config (module docstring)."""
    run = dict(p.run, **({"env": combo.env} if combo.env else {}))
    c: dict[str, Any] = dict(protocol=combo.protocol, method=combo.method, memory=combo.memory, base=combo.base,
                             exploration=combo.exploration, reward=reward, batch_size=batch, seed=seed,
                             run=dict(sorted(run.items())))
    if p.engine is not None:
        c["engine"] = p.engine
    if combo.protocol == "bitflip":
        c.update(attempts=p.attempts, episodes=p.episodes, flips=p.flips, max_n=p.max_n)
    else:
        c.update(episodes=p.pendulum_episodes, steps=p.pendulum_steps, test_every=p.test_every,
                 test_episodes=p.test_episodes)
    return c


def grid_configs(name: str | Preset = "quick", seeds: int = 1) -> list[dict[str, Any]]:
    """Every cell of a preset: its training cells, then the OU traces and the training-time study. A
    lockstep preset lists its cells combination by combination (``groups`` orders its jobs); any other
    is ordered so that a partly run grid already fills the lookup table: seed first, then the batch sizes
    nearest 64 first, then round-robin over the table's cells."""
    p = preset(name)
    if seeds < 1:
        raise UserError(f"--seeds must be >= 1, got {seeds}")
    if p.confirm:  # --seeds counts the lookup candidates' seeds; the grid itself runs on the selection seeds
        if seeds <= SELECTION_SEEDS:
            raise UserError(f"grid {p.name} needs --seeds > {SELECTION_SEEDS}: seeds 0-{SELECTION_SEEDS - 1} select, "
                            f"the others confirm (--seeds {CONFIRM_SEEDS}: 10 confirmation seeds)")
        seeds = SELECTION_SEEDS
    valid: dict[tuple, bool] = {}

    def ok(combo: Combo) -> bool:
        key = (combo.protocol, combo.method, combo.memory, combo.base, combo.exploration, combo.env)
        if key not in valid:
            valid[key] = _valid(*key)
        return valid[key]

    combos = [c for c in p.combinations() if ok(c)]
    if p.engine == LOCKSTEP:
        cells = [cell_config(p, combo, reward, batch, seed)
                 for combo in combos for batch in combo.batch_sizes for reward in combo.rewards for seed in range(seeds)]
    else:
        rewards = list(dict.fromkeys(r for c in combos for r in c.rewards))
        order = sorted({b for c in combos for b in c.batch_sizes}, key=lambda b: (abs(math.log2(b / 64)), b))
        cells = []
        for seed, batch in itertools.product(range(seeds), order):
            block = [cell_config(p, c, reward, batch, seed) for env in ENVS for reward in rewards
                     for c in combos if c.protocol == env and batch in c.batch_sizes and reward in c.rewards]
            cells.extend(_round_robin(block))
    if p.ou_study:
        cells.extend(ou_configs(steps=p.ou_steps))
    if p.timing:
        cells.extend(timing_configs(p.timing_seeds))
    return cells


def _round_robin(block: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Interleave (env x reward x method): the first 12 cells of a block measure every method in every cell
    of the lookup table once, the next 12 once more, and so on."""
    by: dict[tuple, list[dict[str, Any]]] = {}
    for c in block:
        by.setdefault((c["protocol"], c["reward"], c["method"]), []).append(c)
    out = []
    for layer in itertools.zip_longest(*by.values()):
        out.extend(c for c in layer if c is not None)
    return out


def grid_keys(name: str | Preset, seeds: int = 1) -> set[str]:
    """The store keys of a preset's cells (to report one grid out of a shared store)."""
    from selflearn.runs.store import config_key

    return {config_key(c) for c in grid_configs(name, seeds)}


def timing_configs(seeds: int = TIMING_SEEDS) -> list[dict[str, Any]]:
    """The training-time study (module docstring): per seed, method x memory x env, single agents."""
    return [dict(protocol="timing", env=env, method=method, memory=memory, base=None,
                 exploration=PAPER_EXPLORE[method], reward="shaped", batch_size=LOOKUP_BATCH, seed=seed,
                 steps=TIMING_STEPS, n_bits=TIMING_BITS if env == "bitflip" else None, engine="single")
            for seed in range(seeds) for env in ENVS for method in ("dqn", "ddqn", "ddpg") for memory in ("expr", "pprop")]


def lookup_selection(c: dict[str, Any]) -> bool:
    """Whether a training cell decides the lookup table: batch 64 and the paper's exploration for its method."""
    return int(c["batch_size"]) == LOOKUP_BATCH and c["exploration"] == PAPER_EXPLORE.get(c["method"])


# ------------------------------------------------------------------------------------------------------
# lockstep groups: the jobs of a lockstep preset
def group_of(c: dict[str, Any]) -> tuple:
    """Cells with the same group train in one lockstep group (module docstring)."""
    if c.get("protocol") == "ou-study":
        return ("ou-study", c.get("name"))
    if c.get("protocol") == "timing":  # one seed's cells in one job: the methods compared see the same load
        return ("timing", c["seed"])
    budget = (c["attempts"], c["episodes"], c["flips"], c["max_n"]) if c["protocol"] == "bitflip" else \
        (c["episodes"], c["steps"], c["test_every"], c["test_episodes"])
    # bit-flip groups are split by reward (shaped curricula run much longer), so non-shaped cells store early
    reward = c["reward"] if c["protocol"] == "bitflip" else None
    return (c["protocol"], c["method"], c["memory"], c["base"], int(c["batch_size"]), budget, reward,
            tuple(sorted((str(k), str(v)) for k, v in (c.get("run") or {}).items())))


def groups(cells: Sequence[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """Cells grouped, the groups ordered so that a partly run grid fills the lookup table first: groups
    holding lookup cells first (bit-flip and pendulum alternating), then the timing study, then the rest
    by batch size nearest 64; the OU traces last."""
    by: dict[tuple, list[dict[str, Any]]] = {}
    for c in cells:
        by.setdefault(group_of(c), []).append(c)

    def rank(members: list[dict[str, Any]]) -> float:
        c = members[0]
        if c.get("protocol") == "ou-study":
            return 3
        if c.get("protocol") == "timing":  # minutes in all: right after the lookup groups
            return 0.5
        lookup = any(lookup_selection(m) for m in members)
        return 0 if lookup else 1 + abs(math.log2(int(c["batch_size"]) / LOOKUP_BATCH))

    ordered = sorted(by.values(), key=rank)
    first = [g for g in ordered if rank(g) == 0]
    bit = [g for g in first if g[0]["protocol"] == "bitflip"]
    pend = [g for g in first if g[0]["protocol"] == "pendulum"]
    mixed = [g for pair in itertools.zip_longest(pend, bit) for g in pair if g is not None]
    return mixed + [g for g in ordered if rank(g) != 0]
