"""``selflearn auto``: pick, tune and train the right combination for an environment nobody configured.

The ICAART 2020 paper's purpose (its introduction): "one software that can adapt to an application where
the interfaces to the environment are unknown at design time". Four steps:

1. **Characterise** the env (``characterise.py``): action space, state space, reward kind, goal input.
2. **Look up** its cell of the lookup table (paper Table 1): ``measured`` (computed from the grid's results
   store by ``partA.lookup``'s rule and shipped as package data, the default) or ``paper`` (the paper's own
   table). The cell's ranking gives the recommended (method, memory, exploration, batch size), its score
   and the runner-up.
3. **Adapt** the paper's defaults to the env (``adapt.py``): the discount from the episode limit, the
   reward scale from the probe's rewards, observation scaling of off-scale dimensions, the exploration
   schedule from the winner's run; each printed with its evidence, each can be left out (``--no-adapt``).
4. **Race** (``--race K --budget STEPS``): the cell's top K combinations, each with H hyperparameter sets
   (gamma, tau, learning rate, network width) (with ``--wide`` and K >= 2, the top combination once more at
   a wide network, ``WIDE_PARAMS``), on >= 2 seeds, by synchronous successive halving: every
   arm trains r0 env steps, is judged by its greedy evaluation (success rate where the env reports one,
   else mean return; mean over seeds), the better half goes on to twice the steps (continuing its
   checkpoints), and so on until one arm is left. The winner's best seed then **continues from its race
   checkpoint** to the end of the budget and is saved: its race steps are not thrown away. Arms (and the
   winner's seeds) whose greedy scores are equal are ranked by their mean training return over the rung
   (``rank_key``), then by the table's order: on a sparse reward a short rung's greedy tests often all
   score the floor (Acrobot-v1's -500 at 2,500 steps), and an arm whose exploration reached the payoff
   in training is the one that has shown something.

How the budget is spent (``plan_race``): the race gets ``RACE_FRACTION`` = 30% of the budget (at the
smallest budgets, where one set per combination needs more, up to ``MAX_RACE_FRACTION`` = 50%), and H
is the largest (at most 4) whose rung-0 runs still get ``MIN_RUNG_STEPS`` = 1000 steps and two
episodes. The saved agent's own run is its last rung plus the rest of the budget: with ``--budget 50000
--race 3`` on a 500-step env, 3 arms x 2 seeds x 2500 steps (15000 race steps), then the winner's seed on
from 2500 to 37500 steps (75% of the budget on the saved agent; the race of before, with half the budget
and 6 arms of 1388 steps, left it 27792 steps, 56%). At 100000 steps there is room for H = 2 (6 arms,
rungs [6, 3] from 1666 steps, 73% on the winner). A rung of a few thousand steps is a noisy judge; fewer, longer rungs and a long continued winner were chosen over many short arms. Which share is
best is a measurement still to make: ``run_auto(race_fraction=...)`` takes another share, and
``benchmarks/auto.py``'s ablation side ``adapted`` (the same adaptations, no race) measures what the race
adds.

The wide-network arm (``wide``, ``--wide``; off by default): rung 0's first wave also runs the top
combination at ``WIDE_PARAMS`` (256 units per layer, auto's own lr and batch), where it fits (4 arms of 1250
steps, the best 2 on to 2500, at ``--budget 50000 --race 3`` on a 500-step env). Why it was tried: on
Acrobot-v1 at the winner's 37,500 steps DDQN+EXPR with the RL Zoo's network ([256, 256], lr 6.3e-4, batch
128) scored -82.6 against -106.8 for auto's [64, 64] (3 validation seeds, every one ahead). Why it is off:
raced on 6 validation seeds of the suite it never won: its 1250- and 2500-step rungs end at the -500 floor
for every arm, so they cannot see what the width gives at 37,500 steps, and the extra arm halves every
rung (docs/benchmarks.md, "The wide-network arm").

Proposals that learn (``propose``): the first set of each combination is the adapted defaults (the
adapted discount, tau 0.005, lr 0.001, width 64); rung 0 runs in H waves, and the sets of wave w > 0 are
proposed by Optuna's TPE (multivariate; the library RL Zoo tunes with) **told the rung-0 scores of every
earlier wave**, one per combination. Its study is rebuilt in memory from the stored scores for each wave,
with a sampler seeded by (seed, wave), so the proposals are a function of the store: a resumed race
proposes exactly what the interrupted one did (and each wave's sets are stored, kind ``auto-plan``,
before they run). Later rungs add no arms (an arm entering at rung i would need r0 * 2^i steps of its
own; Hyperband's extra brackets do not fit these budgets). Optuna's own SuccessiveHalvingPruner is
asynchronous (a trial is judged against those that reported before it, so its verdict depends on
finishing order); a race that must resume to the same verdict judges every arm of a rung together.

Lockstep training (``rl.lockstep``) is not used: a lockstep group's agents may differ only in its
``FREE_FIELDS`` (seed, exploration settings, budget), not in gamma, tau, lr or width, so only the two
seeds of one arm could share a group, and a group neither starts from nor saves per-agent checkpoints,
which the rungs' continuation needs. Measured, it would pay little: a group of 2 on CartPole-v1 gives
1.22-1.25x the aggregate steps per second of 2 sequential runs (``benchmarks/lockstep.py --combos
"DDQN+EXPR CartPole-v1,DDQN+PPROP CartPole-v1" --ks 1,2,4``; 1.8-1.9x at 4), and the race is about a
quarter of ``auto``'s training time at ``--budget 50000 --race 3`` (the winner's own run is the rest, one
agent), so grouping each arm's seeds would save about 5 % of it (docs/benchmarks.md, "Lockstep in the race").

Resuming: each run of a rung is one job of the existing executor (local processes or Ray), stored in the
results store when it finishes (kind ``auto-run``, keyed by its config) with its checkpoint in the output
folder; the race's plan (each wave's arms) is stored too (kind ``auto-plan``). Rerunning the same command
(after Ctrl-C, which keeps every finished run) skips every finished job and continues from the
checkpoints; the race's id is a key of everything that decides it (env, budget, race, seeds, seed, the
ranking, the adaptations), so a changed setting starts a new race in the same folder.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import NonFiniteError, UserError
from selflearn.partA.auto.characterise import Characterisation, characterise

TABLES = ("measured", "paper")
#: how the race ranks arms and the winner's seeds (``rank_key``): 1, by greedy score then the table's order;
#: 2, equal greedy scores by the rung's training return first. Benchmarks key auto's results by it.
CHOICE_RULES = 2
MAX_SETS_PER_COMBINATION = 4
MIN_SEEDS = 2
RACE_FRACTION = 0.3           # share of the budget the race may spend; the rest continues the winner
MAX_RACE_FRACTION = 0.5       # ... at the smallest budgets, where one set per combination needs more
MIN_RUNG_STEPS = 1000         # a rung-0 run gets at least this many env steps (and two episodes)
RACE_EVAL_EPISODES = 10
FINAL_TEST_EPISODES = 20
FINAL_TESTS = 20              # greedy tests during the winner's training; the best tested policy is kept
DATA_FILE = "lookup_table.json"  # package data: selflearn/data/lookup_table.json
OUR_ENVS = ("bitflip", "pendulum")   # selflearn's own envs, which take --reward (and bit-flip --n-bits)
SEARCH_SPACE = {"gamma": (0.9, 0.999), "tau": (1e-3, 2e-2), "lr": (1e-4, 3e-3), "width": (64, 128, 256)}


# ----------------------------------------------------------------------------------------------------------
# the lookup table as rankings
@dataclass
class Candidate:
    """One entry of a cell's ranking: a combination with its best measured setting."""

    method: str              # dqn | ddqn | ddpg
    memory: str              # expr | prank | pprop | her | hergd
    base: str                # base memory of her/hergd (= memory for the base memories)
    explore: str             # eg | egc | ou | oua
    batch_size: int
    score: str = ""          # the grid's evidence, as text
    seeds: int = 0
    note: str = ""

    @property
    def label(self) -> str:
        mem = f"{self.memory.upper()}({self.base.upper()})" if self.memory in ("her", "hergd") else self.memory.upper()
        return f"{self.method.upper()}+{mem}+{self.explore.upper()}/b{self.batch_size}"

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "memory": self.memory, "base": self.base, "explore": self.explore,
                "batch_size": self.batch_size, "label": self.label, "score": self.score, "seeds": self.seeds,
                "note": self.note}


def parse_memory_label(label: str) -> tuple[str, str]:
    """``HERGD(PPROP)`` -> (hergd, pprop); ``EXPR`` -> (expr, expr)."""
    label = label.strip().lower()
    if "(" in label:
        memory, base = label.rstrip(")").split("(", 1)
        return memory, base
    return label, label


def _package_data() -> Path | None:
    from importlib import resources

    try:
        ref = resources.files("selflearn") / "data" / DATA_FILE
        return Path(str(ref)) if ref.is_file() else None
    except (ModuleNotFoundError, FileNotFoundError):
        return None


def measured_source() -> tuple[str, Callable[[], dict[tuple[str, str, str], list[Candidate]]]] | None:
    """Where the measured table comes from, the one place to switch it: the package data file
    (``selflearn report --grid paper-faithful --package-data`` writes it from the committed grid's store);
    None when it is missing or in another format (``load_table`` then falls back to the paper's table)."""
    data = _package_data()
    if data is None:
        return None
    try:  # the format ``partA.lookup.write_lookup_json`` writes
        raw = json.loads(data.read_text())
        table = {tuple(cell.split("/")): [Candidate(**{k: v for k, v in c.items() if k != "label"}) for c in ranked]
                 for cell, ranked in raw["cells"].items()}
    except (ValueError, KeyError, TypeError, AttributeError):
        return None
    return f"selflearn/data/{DATA_FILE}", lambda: table


def paper_rankings() -> dict[tuple[str, str, str], list[Candidate]]:
    """The paper's Table 1 as one-entry rankings (its exploration: EG for DQN/DDQN; for DDPG EGC on
    discrete states, the paper's bit-flip choice, OU on continuous ones; batch 64)."""
    from selflearn.partA.lookup import PAPER_TABLE

    out = {}
    for (a, s, r), (method, memory_label) in PAPER_TABLE.items():
        memory, base = parse_memory_label(memory_label)
        explore = "eg" if method != "DDPG" else ("egc" if s == "discrete" else "ou")
        out[(a, s, r)] = [Candidate(method.lower(), memory, base, explore, 64, score="paper Table 1")]
    return out


def load_table(table: str = "measured") -> tuple[str, dict[tuple[str, str, str], list[Candidate]], str]:
    """(table used, rankings, where from). ``measured`` falls back to ``paper`` (saying so) when no measured
    table is available."""
    if table not in TABLES:
        raise UserError(f"unknown table {table!r}; choose one of: {', '.join(TABLES)}")
    if table == "measured":
        found = measured_source()
        if found is not None:
            return "measured", found[1](), found[0]
        return "paper", paper_rankings(), "the paper's Table 1 (no measured table in this install)"
    return "paper", paper_rankings(), "the paper's Table 1"


# ----------------------------------------------------------------------------------------------------------
# the env and the decision
def base_config(env: str, reward: str | None = None, n_bits: int | None = None) -> dict[str, Any]:
    """RunConfig keys that name the env (``reward`` and ``n_bits`` apply to bitflip / pendulum only)."""
    data: dict[str, Any] = {"env": env}
    if reward is not None:
        if env not in OUR_ENVS:
            raise UserError(f"--reward applies to bitflip and pendulum only, not to env {env!r}")
        data["reward"] = reward
    if n_bits is not None:
        if env != "bitflip":
            raise UserError(f"--n-bits applies to bitflip only, not to env {env!r}")
        data["n_bits"] = n_bits
    return data


def make_probe_env(env_keys: dict[str, Any], seed: int = 0):
    """The env as ``train`` builds it (no action conversion), and its episode limit: an env that is not
    one of selflearn's own is held to the Gymnasium protocol by the same ``CheckedEnv`` as in ``train``
    (every probe reset and step), so ``auto`` refuses what ``train`` refuses before it recommends anything."""
    from selflearn.rl.build import episode_limit, make_base_env
    from selflearn.rl.config import RunConfig

    config = RunConfig(**env_keys, seed=seed)
    env = make_base_env(config, role="probe")
    return env, episode_limit(env)


def adapted_gamma(episode_limit: int | None) -> float:
    """Discount set against the episode length T (``adapt.discount``): 1/(1 - gamma) = T / 5, in [0.9, 0.995]."""
    from selflearn.partA.auto.adapt import discount

    return float(discount(Characterisation("discrete", "continuous", "shaped", False, 1, episode_limit)).value)


def fit_candidate(c: Candidate, ch: Characterisation, env_name: str) -> Candidate | None:
    """The candidate as it can run on this env (memories mapped as the goal input allows), or None."""
    memory, base, note = c.memory, c.base, ""
    if ch.goal_conditioned:
        if memory != "her":
            memory, note = "her", f"{c.memory.upper()} -> HER({base.upper()}): the env gives the goal (goal dict)"
    elif memory == "her" and env_name != "bitflip":  # selflearn's bit-flip builds its goal dict for HER itself
        memory, note = "hergd", f"HER({base.upper()}) -> HERGD({base.upper()}): the env does not give the goal"
    if c.method in ("dqn", "ddqn") and ch.action_space == "continuous" and ch.action_dim != 1:
        return None
    return Candidate(c.method, memory, base, c.explore, c.batch_size, c.score, c.seeds, note)


@dataclass
class Decision:
    characterisation: Characterisation
    table: str
    source: str
    ranking: list[Candidate]
    skipped: list[str] = field(default_factory=list)

    @property
    def recommended(self) -> Candidate:
        return self.ranking[0]

    @property
    def runner_up(self) -> Candidate | None:
        return self.ranking[1] if len(self.ranking) > 1 else None

    def to_dict(self) -> dict[str, Any]:
        return {"cell": list(self.characterisation.cell), "table": self.table, "source": self.source,
                "recommended": self.recommended.to_dict(),
                "runner_up": None if self.runner_up is None else self.runner_up.to_dict(),
                "ranking": [c.to_dict() for c in self.ranking], "skipped": self.skipped}


def decide(ch: Characterisation, table: str = "measured", env_name: str = "") -> Decision:
    """Look the env's cell up in the table and fit its ranking to the env."""
    used, rankings, source = load_table(table)
    ranked = list(rankings.get(ch.cell, []))
    if used == "paper" or not ranked:
        # the paper gives one entry per cell; the rest of the measured ranking (if any) backs it up
        paper = paper_rankings()[ch.cell]
        if used != "paper":
            source = f"{source}; cell not measured, the paper's Table 1"
            used = "paper"
        ranked = paper + [c for c in ranked if (c.method, c.memory, c.base) != (paper[0].method, paper[0].memory,
                                                                                 paper[0].base)]
    fitted, skipped, seen = [], [], set()
    for c in ranked:
        f = fit_candidate(c, ch, env_name)
        if f is None:
            skipped.append(f"{c.label}: {c.method} needs a Discrete or 1-D Box action space")
            continue
        if (f.method, f.memory, f.base) in seen:
            skipped.append(f"{c.label}: same as a better-ranked entry on this env")
            continue
        seen.add((f.method, f.memory, f.base))
        fitted.append(f)
    if not fitted:
        raise UserError(f"no combination of cell {'/'.join(ch.cell)} runs on this env ({'; '.join(skipped)})")
    return Decision(ch, used, source, fitted, skipped)


def decide_env(env_keys: dict[str, Any], table: str = "measured", seed: int = 0) -> Decision:
    """Characterise the env named by ``env_keys`` (see ``base_config``) and decide."""
    from selflearn.core.limits import check_seed

    check_seed(seed)
    env, limit = make_probe_env(env_keys, seed)
    try:
        ch = characterise(env, seed=seed, episode_limit=limit)
    finally:
        env.close()
    return decide(ch, table, env_keys["env"])


# ----------------------------------------------------------------------------------------------------------
# the race plan
@dataclass
class RacePlan:
    combinations: int
    sets: int                 # hyperparameter sets per combination = proposal waves of rung 0
    seeds: int
    r0: int                   # env steps of a rung-0 run; rung i trains to r0 * 2^i
    rungs: list[int]          # arms trained in each rung (halved after each)
    race_steps: int           # env steps the race spends
    budget: int
    wide: int = 0             # arms of the top combination at ``WIDE_PARAMS`` in rung 0's first wave (0 or 1)

    @property
    def arms(self) -> int:
        return self.combinations * self.sets + self.wide

    @property
    def final_steps(self) -> int:
        return self.budget - self.race_steps

    @property
    def last_rung_steps(self) -> int:
        """Env steps of the winner's race run (0 without a race): where its final training starts."""
        return self.r0 * 2 ** (len(self.rungs) - 1) if self.rungs else 0

    @property
    def winner_steps(self) -> int:
        """Env steps of the saved agent's own run: its race rungs, continued by the final training."""
        return self.last_rung_steps + self.final_steps


def _rungs(arms: int) -> list[int]:
    sizes = []
    while arms > 1:
        sizes.append(arms)
        arms = max(1, arms // 2)
    return sizes


def _race_cost(arms: int, seeds: int, r0: int) -> int:
    """Env steps of the rungs: rung 0 trains every arm r0 steps, rung i > 0 its survivors r0 * 2^(i-1) more."""
    sizes = _rungs(arms)
    return seeds * r0 * sum(n if i == 0 else n * 2 ** (i - 1) for i, n in enumerate(sizes))


def plan_race(budget: int, combinations: int, seeds: int = MIN_SEEDS, episode_limit: int | None = None,
              max_sets: int = MAX_SETS_PER_COMBINATION, race_fraction: float = RACE_FRACTION,
              wide: bool = False) -> RacePlan:
    """The largest number of hyperparameter sets per combination whose rung-0 runs still get
    ``MIN_RUNG_STEPS`` (and two episodes) within ``race_fraction`` of the budget; UserError when even one
    set per combination does not fit. ``wide``: a race of two or more combinations also runs the top one at
    ``WIDE_PARAMS`` (one more arm in rung 0's first wave) where that still fits the budget (a single
    combination gets no wide arm: its sets are what it races)."""
    if seeds < MIN_SEEDS:
        raise UserError(f"a race needs at least {MIN_SEEDS} seeds per arm, got --seeds {seeds}")
    if combinations < 1:
        raise UserError(f"--race must be >= 1, got {combinations}")
    if not 0.0 < race_fraction < 1.0:
        raise UserError(f"the race's share of the budget must be in (0, 1), got {race_fraction}")
    r_min = max(MIN_RUNG_STEPS, 2 * (episode_limit or 0))
    for extra in ((1, 0) if wide and combinations >= 2 else (0,)):
        for sets in range(max_sets, 0, -1):
            arms = combinations * sets + extra
            unit = _race_cost(arms, seeds, 1)
            if unit == 0:  # one arm: nothing to race, the whole budget trains it
                return RacePlan(combinations, sets, seeds, 0, [], 0, budget)
            r0 = int(budget * race_fraction // unit)
            if r0 >= r_min:
                return RacePlan(combinations, sets, seeds, r0, _rungs(arms), _race_cost(arms, seeds, r0), budget, extra)
        smallest = _race_cost(combinations + extra, seeds, r_min)   # one set per combination, rung-0 runs of r_min steps
        if smallest <= MAX_RACE_FRACTION * budget:   # a small budget: the race takes more than race_fraction, not more than half
            return RacePlan(combinations, 1, seeds, r_min, _rungs(combinations + extra), smallest, budget, extra)
    need = math.ceil(smallest / max(race_fraction, MAX_RACE_FRACTION))
    raise UserError(f"budget {budget} steps is too small for a race of {combinations} combinations x {seeds} seeds "
                    f"(each run needs at least {r_min} steps): give --budget {need} or more, or a smaller --race")


def plan_text(plan: RacePlan) -> str:
    """The plan in one line: arms, rungs, the race's steps and the winner's share."""
    if not plan.rungs:
        return f"one arm, no race: it trains all {plan.budget} steps"
    waves = (f"; rung 0 in {plan.sets} waves (the adapted defaults, then {plan.sets - 1} x {plan.combinations} "
             f"TPE proposals, each wave told the rung-0 scores before it)" if plan.sets > 1 else "")
    wide = f" + the top one at width {WIDE_PARAMS['width']}" if plan.wide else ""
    return (f"{plan.combinations} combinations x {plan.sets} hyperparameter sets{wide} = {plan.arms} arms, {plan.seeds} seeds; "
            f"rungs {plan.rungs} from {plan.r0} steps (doubling){waves}; {plan.race_steps} race steps "
            f"({100 * plan.race_steps / plan.budget:.0f}% of the budget); the winner's best seed continues from its "
            f"{plan.last_rung_steps}-step checkpoint to {plan.winner_steps} steps "
            f"({100 * plan.winner_steps / plan.budget:.0f}% of the budget on the saved agent's own run)")


def _distributions(labels: list[str]) -> dict[str, Any]:
    import optuna

    d = optuna.distributions
    return {"combination": d.CategoricalDistribution(labels),
            "gamma": d.FloatDistribution(*SEARCH_SPACE["gamma"]),
            "tau": d.FloatDistribution(*SEARCH_SPACE["tau"], log=True),
            "lr": d.FloatDistribution(*SEARCH_SPACE["lr"], log=True),
            "width": d.CategoricalDistribution(list(SEARCH_SPACE["width"]))}


def trial_params(trial: Any, gamma0: float | None = None) -> dict[str, Any]:
    lo, hi = SEARCH_SPACE["gamma"]
    return {"gamma": trial.suggest_float("gamma", lo, hi),
            "tau": trial.suggest_float("tau", *SEARCH_SPACE["tau"], log=True),
            "lr": trial.suggest_float("lr", *SEARCH_SPACE["lr"], log=True),
            "width": trial.suggest_categorical("width", list(SEARCH_SPACE["width"]))}


def propose(history: list[tuple[str, dict[str, Any], float]], labels: list[str], seed: int, wave: int) -> list[dict[str, Any]]:
    """One hyperparameter set per combination of ``labels``, proposed by Optuna's TPE told ``history``
    ((combination, params, rung-0 score) of every arm judged so far). Deterministic: an in-memory study
    rebuilt from ``history`` and a sampler seeded by (seed, wave) each time, so a resumed race proposes
    what the interrupted one did (or would have)."""
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    dists = _distributions(labels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # multivariate TPE is marked experimental
        sampler = optuna.samplers.TPESampler(seed=(int(seed) + 7919 * int(wave)) % 2**32, n_startup_trials=1,
                                             multivariate=True)
        study = optuna.create_study(direction="maximize", sampler=sampler)
        for label, params, value in history:
            study.add_trial(optuna.trial.create_trial(params={"combination": label, **params}, distributions=dists,
                                                      value=float(value)))
        out = []
        for label in labels:
            study.enqueue_trial({"combination": label})
            trial = study.ask()
            trial.suggest_categorical("combination", labels)
            p = trial_params(trial)
            out.append({k: (int(v) if k == "width" else float(v)) for k, v in p.items()})
    return out


def arm_run_config(env_keys: dict[str, Any], c: Candidate, params: dict[str, Any], seed: int, steps: int,
                   run_keys: dict[str, Any]) -> dict[str, Any]:
    """The RunConfig keys of one arm's run. Only ``steps`` changes from rung to rung (so a run resumes);
    ``env_keys`` and ``run_keys`` are the adaptations' (``adapt.Adapted``)."""
    width = int(params["width"])
    return {**env_keys, "method": c.method, "memory": c.memory, "memory_base": c.base, "explore": c.explore,
            "batch_size": c.batch_size, "gamma": float(params["gamma"]), "tau": float(params["tau"]),
            "lr": float(params["lr"]), "hidden": [width, width], "steps": int(steps), "episodes": None,
            **run_keys, "eval_episodes": RACE_EVAL_EPISODES, "seed": int(seed)}


def score_of(result: dict[str, Any]) -> float:
    """Greedy success rate where the env reports one, else the greedy mean return."""
    return float(result["success_rate"]) if result.get("success_rate") is not None else float(result["mean_return"])


def training_return(result: dict[str, Any], since_steps: int) -> float | None:
    """The mean return of a run's training episodes that ended after ``since_steps`` env steps (a rung's own
    episodes, when the run continues an earlier rung's checkpoint), leaving out the last one where it ends at
    the run's last step (the budget cut it short); None when none is left."""
    returns = [r for s, r in result.get("curve", []) if s > since_steps]
    if returns and result["curve"][-1][0] >= result["env_steps"]:
        returns = returns[:-1]
    return float(np.mean(returns)) if returns else None


def rank_key(score: float, train_return: float | None, index: int,
             rules: int = CHOICE_RULES) -> tuple[float, float, int]:
    """Sort key of an arm in a rung (or of a seed of the winner), best first: its greedy score; among equal
    scores its training return over the rung, the only evidence left when every greedy test scored the
    same (on Acrobot-v1 at 2,500 steps most arms' greedy tests all end at -500, while an arm whose
    exploration reached the goal in training shows it there); then the lower index. ``rules`` 1 (the
    earlier rules, kept to measure against): the training return is not looked at."""
    if rules < 2 or train_return is None:
        train_return = -math.inf
    return (-score, -train_return, index)


def race_job(job: dict[str, Any]) -> dict[str, Any]:
    """Executor job: train (or continue) one run to ``job["run"]["steps"]`` and checkpoint it.

    The winner's final training (``job["keep_best"]`` = K) also tests the greedy policy about K times on
    the way (``RACE_EVAL_EPISODES`` episodes each, on their own seeds; acting only, so training is
    unchanged), keeps the best of those policies and the last one, and returns the better of the two
    by those tests (the last one's is its end-of-run test), saved in ``checkpoint``; then its own
    ``job["test_episodes"]``-episode greedy test on a fresh seed."""
    import torch

    from selflearn.rl.config import RunConfig
    from selflearn.rl.trainer import Trainer

    torch.set_num_threads(1)
    config = RunConfig.from_dict(job["run"])
    trainer = Trainer(config)
    checkpoint = Path(job["checkpoint"])
    start = Path(job.get("start_from") or checkpoint)
    if (start / "state.json").is_file():
        trainer.load(start)
    best = {"score": -math.inf, "env_steps": None}
    best_dir = checkpoint.parent / f"{checkpoint.name}-best"
    callback = None
    if job.get("keep_best"):
        interval = max(1, (int(job["run"]["steps"]) - trainer.env_steps) // int(job["keep_best"]))
        last_test = [trainer.env_steps]

        def callback(event: dict[str, Any]) -> None:
            t = event["trainer"]
            if t.env_steps - last_test[0] < interval:
                return
            last_test[0] = t.env_steps
            score = score_of(t.evaluate(episodes=RACE_EVAL_EPISODES, tag=t.episode))
            if score > best["score"]:
                best.update(score=score, env_steps=t.env_steps)
                t.save(best_dir)

    result = trainer.run(save_dir=checkpoint, callback=callback)
    last_score = score_of(result)  # the last policy's end-of-run greedy test
    kept = "last"
    if best["env_steps"] is not None and best["score"] > score_of(result):
        kept = f"best greedy test during training, at {best['env_steps']} env steps"
        trainer = Trainer(config)
        trainer.load(best_dir)
        trainer.save(checkpoint)  # the kept agent is what the folder holds
    if job.get("test_episodes"):  # the final agent's own greedy test, longer than the race's
        test = trainer.evaluate(episodes=int(job["test_episodes"]), tag=-2)
        result = {**result, **{k: test[k] for k in ("mean_return", "std_return", "success_rate")}}
    scale = float(job["run"].get("reward_scale", 1.0))   # training returns back in the env's units
    curve = [(m["env_steps"], m["return"] / scale) for m in result["metrics"]]
    return {"mean_return": result["mean_return"], "std_return": result["std_return"],
            "success_rate": result["success_rate"], "env_steps": result["env_steps"], "episodes": result["episodes"],
            "seconds": result["seconds"], "score": score_of(result), "curve": curve, "kept": kept,
            "kept_env_steps": best["env_steps"] if kept != "last" else result["env_steps"],
            "last_policy_score": last_score, "best_tested_score": None if best["env_steps"] is None else best["score"]}


@dataclass
class Arm:
    index: int
    candidate: Candidate
    params: dict[str, Any]
    source: str               # "adapted defaults" | "TPE wave w, told n scores"
    wave: int = 0
    scores: dict[int, float] = field(default_factory=dict)      # rung -> mean score over seeds
    seed_scores: dict[int, list[float]] = field(default_factory=dict)
    train_returns: dict[int, float | None] = field(default_factory=dict)   # rung -> mean over seeds (tie-break)
    seed_train_returns: dict[int, list[float | None]] = field(default_factory=dict)
    status: str = "racing"    # racing | dropped at rung i | winner

    def key(self, rung: int, rules: int = CHOICE_RULES) -> tuple[float, float, int]:
        """``rank_key`` of this arm in ``rung``."""
        return rank_key(self.scores[rung], self.train_returns.get(rung), self.index, rules)

    def to_dict(self) -> dict[str, Any]:
        return {"arm": self.index, "combination": self.candidate.label, "params": self.params, "wave": self.wave,
                "source": self.source, "scores": {str(k): v for k, v in self.scores.items()},
                "seed_scores": {str(k): v for k, v in self.seed_scores.items()},
                "train_returns": {str(k): v for k, v in self.train_returns.items()}, "status": self.status}


def _arm_name(arm: Arm, seed: int) -> str:
    return f"arm{arm.index:02d}-s{seed}"


DEFAULT_PARAMS = {"tau": 0.005, "lr": 1e-3, "width": 64}   # with the adapted discount: the first arm of each combination
#: the one more arm of rung 0's first wave with ``plan_race(wide=True)``: the top combination at a wide network
WIDE_PARAMS = {"tau": 0.005, "lr": 1e-3, "width": 256}


def _wave_arms(store: Any, race_id: str, wave: int, combos: list[Candidate], gamma0: float, seed: int,
               history: list[tuple[str, dict[str, Any], float]], wide: int = 0) -> list[Arm]:
    """The arms of one wave of rung 0: wave 0 the adapted defaults of every combination (and, with ``wide``,
    the top combination at ``WIDE_PARAMS``), wave w > 0 one TPE proposal per combination told ``history``.
    Stored (kind ``auto-plan``) once made, reloaded on resume."""
    key = {"race": race_id, "wave": wave}
    stored = [r for r in store.rows("auto-plan") if r["config"] == key]
    if stored:
        return [Arm(a["index"], Candidate(**{k: v for k, v in a["candidate"].items() if k != "label"}), a["params"],
                    a["source"], wave) for a in stored[0]["result"]["arms"]]
    if wave == 0:
        arms = [Arm(j, c, {"gamma": gamma0, **DEFAULT_PARAMS}, "adapted defaults", 0) for j, c in enumerate(combos)]
        arms += [Arm(len(combos) + j, combos[0], {"gamma": gamma0, **WIDE_PARAMS}, "wide network", 0)
                 for j in range(wide)]
    else:
        sets = propose(history, [c.label for c in combos], seed, wave)
        source = f"TPE wave {wave}, told {len(history)} scores"
        arms = [Arm(wide + wave * len(combos) + j, c, p, source, wave) for j, (c, p) in enumerate(zip(combos, sets))]
    store.put("auto-plan", key, {"arms": [{"index": a.index, "candidate": a.candidate.to_dict(), "params": a.params,
                                           "source": a.source} for a in arms]})
    return arms


def check_race_request(budget: int, race: int, seeds: int, workers: int, out: str | Path, seed: int = 0,
                       save: str | Path | None = None) -> Path:
    """The race's settings that do not depend on the env, checked before the env is probed (UserError
    with the fix); returns the checked output folder. ``plan_race`` checks the budget against the env."""
    from selflearn.core.fileio import AUTO_RUN, PART_A, check_output
    from selflearn.core.limits import check_budget, check_seed

    check_seed(seed, "--seed", count=seeds)   # the arms' runs take seeds seed .. seed + seeds - 1

    if isinstance(budget, (int, np.integer)) and not isinstance(budget, bool) and budget < 1:
        raise UserError(f"--budget must be a positive number of env steps, got {budget}")
    check_budget(budget, "--budget")   # a whole number of env steps, and none beyond any machine
    if race < 1:
        raise UserError(f"--race must be >= 1, got {race}")
    if seeds < MIN_SEEDS:
        raise UserError(f"a race needs at least {MIN_SEEDS} seeds per arm, got --seeds {seeds}")
    if workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    out = check_output(out, "auto output folder", AUTO_RUN, own=lambda: (Path(out) / "auto.sqlite").is_file())
    if save is not None:   # the winner is copied there at the end: fail now, not then
        check_output(save, "--save folder", PART_A, own=lambda: _holds_the_winner(save, out), fix=_NOT_THE_WINNER)
    return out


#: what follows "--save folder 'd' already holds a checkpoint at episode N" for ``auto --save``
_NOT_THE_WINNER = (" of another run, which the race's winner would replace; give another --save folder (or delete this "
                   "one to start again)")


def _holds_the_winner(save: str | Path, out: str | Path) -> bool:
    """Whether ``save`` is ``out/final`` or holds a copy of its checkpoint (an earlier run of the same race
    copied its winner there): the race's own output, which a rerun rewrites with the same agent."""
    from selflearn.rl.checkpoint import checkpoint_id

    final = Path(out) / "final"
    if Path(save).resolve() == final.resolve():
        return True
    cid = checkpoint_id(save)
    return cid is not None and cid == checkpoint_id(final)


def _save_claim(save: str | Path | None, out: Path) -> Any:
    """``--save`` held alone for the whole race (a second ``auto --save`` into it is refused, naming this
    one's pid), by the rule of every output (``core.fileio.claim_output``)."""
    from contextlib import nullcontext

    from selflearn.core.fileio import PART_A, claim_output

    if save is None:
        return nullcontext()
    return claim_output(save, "--save folder", PART_A, own=lambda: _holds_the_winner(save, out), fix=_NOT_THE_WINNER)


def run_auto(env_keys: dict[str, Any], out: str | Path, budget: int | None = None, race: int = 3,
             seeds: int = MIN_SEEDS, table: str = "measured", workers: int = 1, ray_address: str | None = None,
             save: str | Path | None = None, seed: int = 0, log: Callable[[str], Any] = print,
             decision: Decision | None = None, disabled: tuple[str, ...] = (),
             race_fraction: float = RACE_FRACTION, choice_rules: int = CHOICE_RULES, wide: bool = False) -> dict[str, Any]:
    """Characterise, decide and (with ``budget``) race and train; returns the JSON-able summary.
    ``decision``: ``decide_env``'s for these env keys, table and seed, when the caller has it already;
    ``disabled``: adaptations (``adapt.ADAPTATIONS``) left at the paper's defaults; ``choice_rules``:
    ``rank_key``'s (1, the earlier rules, to measure the current ones against); ``wide``: ``plan_race``'s
    (True adds the wide-network arm, measured and off by default: module docstring)."""
    from selflearn.partA.auto.adapt import adapt

    if budget is not None:
        out = check_race_request(budget, race, seeds, workers, out, seed, save)
    decision = decision or decide_env(env_keys, table, seed=seed)
    ch = decision.characterisation
    summary: dict[str, Any] = {"env": env_keys, "characterisation": ch.to_dict(), "decision": decision.to_dict()}
    if budget is None:
        summary["adaptations"] = adapt(ch, env_keys, None, tuple(disabled)).to_dict()
        return summary
    from selflearn.core.fileio import replace_folder
    from selflearn.runs.executor import make_executor
    from selflearn.runs.grid import run_grid
    from selflearn.runs.store import ResultsStore, config_key

    k = min(race, len(decision.ranking))
    plan = plan_race(budget, k, seeds, ch.episode_limit, race_fraction=race_fraction, wide=wide)
    adapted = adapt(ch, env_keys, plan.winner_steps, tuple(disabled))
    summary["adaptations"] = adapted.to_dict()
    run_env, run_keys, gamma0 = adapted.env_keys, adapted.run_keys, adapted.gamma
    for line in adapted.lines():
        log(f"adaptation {line}")
    with _save_claim(save, out):   # held alone until the winner is copied there
        out.mkdir(parents=True, exist_ok=True)
        store_path = out / "auto.sqlite"
        race_id = "auto-" + config_key({"env": env_keys, "budget": budget, "race": k, "seeds": seeds, "seed": seed,
                                        "ranking": [c.label for c in decision.ranking[:k]], "version": 2,
                                        "race_fraction": race_fraction, "adapted": adapted.to_dict(),
                                        **({"wide": WIDE_PARAMS} if plan.wide else {})})[:16]
        summary["plan"] = {"combinations": k, "sets_per_combination": plan.sets, "arms": plan.arms, "seeds": plan.seeds,
                           "rung0_steps": plan.r0, "rungs": plan.rungs, "race_steps": plan.race_steps,
                           "final_steps": plan.final_steps, "winner_steps": plan.winner_steps,
                           "race_fraction": race_fraction, "adapted_gamma": gamma0, "race_id": race_id,
                           "choice_rules": choice_rules, "wide_arms": plan.wide}
        log(f"race: {plan_text(plan)}")
        executor = make_executor(workers, ray_address)
        seed_list = [seed + i for i in range(plan.seeds)]
        combos = decision.ranking[:k]
        arms: list[Arm] = []
        started, spent = time.perf_counter(), 0
        try:
            with ResultsStore(store_path) as store:

                def run_rung(batch: list[Arm], rung: int, what: str) -> None:
                    """Train ``batch`` to rung ``rung``'s steps on every seed (finished runs are skipped) and
                    score each arm by the mean of its seeds' greedy tests."""
                    nonlocal spent
                    steps = plan.r0 * 2 ** rung
                    jobs = {(a.index, s): {"race": race_id, "run": arm_run_config(run_env, a.candidate, a.params, s, steps,
                                                                                  run_keys),
                                           "checkpoint": str(out / "runs" / race_id / _arm_name(a, s))} for a in batch for s in seed_list}
                    run_grid(store, "auto-run", list(jobs.values()), race_job, executor, description=f"auto {what}")
                    results = {r["key"]: r for r in store.rows("auto-run")}
                    failed = []
                    for a in batch:
                        rows = [results.get(config_key(jobs[(a.index, s)])) for s in seed_list]
                        if any(r is None for r in rows):
                            failed.append(a)
                            continue
                        a.seed_scores[rung] = [r["result"]["score"] for r in rows]
                        a.scores[rung] = float(np.mean(a.seed_scores[rung]))
                        since = steps // 2 if rung > 0 else 0     # the rung's own episodes
                        a.seed_train_returns[rung] = [training_return(r["result"], since) for r in rows]
                        known = [t for t in a.seed_train_returns[rung] if t is not None]
                        a.train_returns[rung] = float(np.mean(known)) if known else None
                    if failed:
                        raise UserError(f"{len(failed)} run(s) of rung {rung} failed (see the store {store_path}); "
                                        f"rerun the same command to retry them")
                    spent += len(batch) * len(seed_list) * (steps if rung == 0 else steps // 2)
                    best = min(batch, key=lambda a: a.key(rung, choice_rules))
                    log(f"{what} done: {len(batch)} arms x {len(seed_list)} seeds to {steps} steps; best arm {best.index} "
                        f"{best.candidate.label} ({_params_text(best.params)}) score {best.scores[rung]:.3f}; race "
                        f"{spent}/{plan.race_steps} steps, {time.perf_counter() - started:.0f}s")

                history: list[tuple[str, dict[str, Any], float]] = []
                for wave in range(plan.sets):
                    batch = _wave_arms(store, race_id, wave, combos, gamma0, seed, history, plan.wide)
                    arms += batch
                    if plan.rungs:
                        run_rung(batch, 0, "rung 0" + (f" wave {wave} ({batch[0].source})" if plan.sets > 1 else ""))
                        history += [(a.candidate.label, a.params, a.scores[0]) for a in batch]
                alive = list(arms)
                for rung in range(len(plan.rungs)):
                    if rung > 0:
                        run_rung(alive, rung, f"rung {rung}")
                    keep = max(1, len(alive) // 2)
                    ranked = sorted(alive, key=lambda a: a.key(rung, choice_rules))
                    for a in ranked[keep:]:
                        a.status = f"dropped at rung {rung}"
                    alive = ranked[:keep]
                    log(f"rung {rung}: kept {', '.join(f'arm {a.index} ({a.scores[rung]:.3f})' for a in alive)}; dropped "
                        f"{', '.join(f'arm {a.index} ({a.scores[rung]:.3f})' for a in ranked[keep:]) or 'none'}")
                winner = alive[0]
                winner.status = "winner"
                last = len(plan.rungs) - 1
                if last >= 0:
                    best_seed = seed_list[min(range(len(seed_list)), key=lambda i: rank_key(
                        winner.seed_scores[last][i], winner.seed_train_returns[last][i], i, choice_rules))]
                    start_steps = plan.last_rung_steps
                else:
                    best_seed, start_steps = seed_list[0], 0
                final_steps = start_steps + plan.final_steps
                final_job = {"race": race_id, "final": True,
                             "run": arm_run_config(run_env, winner.candidate, winner.params, best_seed, final_steps,
                                                   run_keys),
                             "test_episodes": FINAL_TEST_EPISODES, "keep_best": FINAL_TESTS,
                             "checkpoint": str(out / "final"),
                             "start_from": str(out / "runs" / race_id / _arm_name(winner, best_seed)) if last >= 0 else None}
                diverged = _diverged(store, final_job)   # an earlier run's final training diverged: not again
                if diverged is not None:
                    final_job = _kept_as_raced(final_job, diverged, winner, start_steps, log)
                else:
                    log(f"winner: arm {winner.index} {winner.candidate.label} {_params_text(winner.params)}; its seed "
                        f"{best_seed} continues from {start_steps} to {final_steps} steps")
                run_grid(store, "auto-final", [final_job], race_job, executor, description="auto winner")
                row = next((r for r in store.rows("auto-final") if r["key"] == config_key(final_job)), None)
                if row is None:
                    _winner_failed(store, final_job, winner, start_steps, store_path)
                final = row["result"]
                if diverged is not None:
                    final = {**final, "kept": f"the race's checkpoint at {start_steps} env steps (the final training "
                                              f"diverged: {diverged})"}
        except KeyboardInterrupt:
            log(f"interrupted: every finished run is kept in {store_path}; the same command resumes from them")
            raise
        finally:
            executor.close()
        if save is not None:   # the winner copied whole: no file of what the folder held before stays
            save = Path(save)
            if save.resolve() != (out / "final").resolve():
                replace_folder(out / "final", save)
    summary["race"] = [a.to_dict() for a in arms]
    summary["winner"] = {**winner.to_dict(), "seed": best_seed, "run": final_job["run"],
                         "why": _why(winner, arms, plan, choice_rules)}
    summary["final"] = {k: v for k, v in final.items() if k != "curve"}
    summary["final"]["total_env_steps"] = plan.race_steps + plan.final_steps
    summary["saved"] = str(save) if save is not None else str(out / "final")
    for line in race_table(summary):
        log(line)
    write_auto_report(out, summary, arms, store_path, final)
    summary["report"] = str(out / "report.md")
    return summary


def _why(winner: Arm, arms: list[Arm], plan: RacePlan, rules: int = CHOICE_RULES) -> str:
    """Why the winner won, in one sentence: its score in the last rung against the runner-up's."""
    if not plan.rungs:
        return "the only arm (the budget leaves no room for a race): trained on the whole budget"
    last = len(plan.rungs) - 1
    rivals = sorted((a for a in arms if last in a.scores and a is not winner), key=lambda a: a.key(last, rules))
    seeds = ", ".join(f"{s:.3f}" for s in winner.seed_scores[last])
    text = (f"best mean greedy score in rung {last} ({plan.r0 * 2 ** last} steps): {winner.scores[last]:.3f} "
            f"(seeds {seeds})")
    if rivals:
        r = rivals[0]
        text += f" against arm {r.index} {r.candidate.label}'s {r.scores[last]:.3f}"
        if r.scores[last] == winner.scores[last]:
            w_train, r_train = winner.train_returns.get(last), r.train_returns.get(last)
            if rules >= 2 and w_train is not None and (r_train is None or w_train > r_train):
                text += (f"; tied on the greedy tests, so ranked by the rung's mean training return: {w_train:.3f} "
                         f"against {'none' if r_train is None else f'{r_train:.3f}'}")
            elif rules < 2:
                text += "; tied on the greedy tests, so ranked by the table's order (choice rules 1)"
            else:
                text += "; tied on the greedy tests and on the training return too, so ranked by the table's order"
    return text


def race_table(summary: dict[str, Any]) -> list[str]:
    """What the race tried and why it chose the winner: one row per arm, then the winner's line."""
    plan, race = summary["plan"], summary["race"]
    n = len(plan["rungs"])
    head = (f"{'arm':>3}  {'combination':<26} {'from':<26} {'gamma':>6} {'tau':>7} {'lr':>8} {'width':>5}  "
            + "  ".join(f"{'rung ' + str(i):>8}" for i in range(n)) + "  status")
    out = ["what the race tried:", head]
    for a in race:
        p = a["params"]
        cells = "  ".join(f"{a['scores'][str(i)]:>8.3f}" if str(i) in a["scores"] else f"{'':>8}" for i in range(n))
        out.append(f"{a['arm']:>3}  {a['combination']:<26} {a['source'][:26]:<26} {p['gamma']:>6.4f} {p['tau']:>7.4f} "
                   f"{p['lr']:>8.2e} {p['width']:>5}  {cells}  {a['status']}")
    w, f = summary["winner"], summary["final"]
    out.append(f"why arm {w['arm']} won: {w['why']}; its seed {w['seed']} trained on to {f['env_steps']} env steps, "
               f"greedy test {f['mean_return']:.3f} +- {f['std_return']:.3f}"
               + ("" if f.get("success_rate") is None else f", success rate {100 * f['success_rate']:.0f}%"))
    return out


def _failure(store: Any, job: dict[str, Any]) -> str | None:
    """The first line of the stored error of ``job`` (a failed row), None when it has none."""
    from selflearn.runs.store import config_key

    key = config_key(job)
    row = next((r for r in store.rows("auto-final", status="failed") if r["key"] == key), None)
    return None if row is None or not row.get("error") else str(row["error"]).splitlines()[0]


def _diverged(store: Any, final_job: dict[str, Any]) -> str | None:
    """Why the winner's final training diverged in an earlier run (its stored NonFiniteError), else None."""
    error = _failure(store, final_job)
    prefix = "NonFiniteError: "
    return error[len(prefix):] if error is not None and error.startswith(prefix) else None


def _kept_as_raced(final_job: dict[str, Any], why: str, winner: Arm, start_steps: int,
                   log: Callable[[str], Any]) -> dict[str, Any]:
    """The winner's final job once its final training diverged: the same seeds would diverge the same way,
    so the rerun keeps the winner as the race left it (its checkpoint, tested and saved as the result)."""
    if final_job["start_from"] is None:   # one arm: no race, so no checkpoint of it before the final training
        raise NonFiniteError(f"training the winner {winner.candidate.label} diverged in an earlier run ({why}); the "
                             f"same seeds would diverge again and there was no race to keep a checkpoint from: give "
                             f"another --seed or --budget, or a fresh --out")
    log(f"winner: arm {winner.index} {winner.candidate.label}: its final training diverged in an earlier run "
        f"({why}); keeping it as the race left it, at {start_steps} env steps")
    run = {**final_job["run"], "steps": int(start_steps)}   # nothing more to train: saved and tested as it is
    return {"race": final_job["race"], "final": True, "after_divergence": True, "run": run,
            "test_episodes": final_job["test_episodes"], "checkpoint": final_job["checkpoint"],
            "start_from": final_job["start_from"]}


def _winner_failed(store: Any, job: dict[str, Any], winner: Arm, start_steps: int, store_path: Path) -> None:
    """The winner's final job stored no result: say why, in one line. A diverged training is exit 3 and
    says what the rerun does (keeps the winner as the race left it); anything else can be retried."""
    why = _failure(store, job) or "no result was stored"
    if why.startswith("NonFiniteError: ") and not job.get("after_divergence"):
        keep = (f"rerun the same command to save the winner as the race left it ({start_steps} env steps)"
                if job["start_from"] is not None else "give another --seed or --budget")
        raise NonFiniteError(f"training the winner {winner.candidate.label} stopped: "
                             f"{why.removeprefix('NonFiniteError: ')}; {keep}")
    raise UserError(f"training the winner {winner.candidate.label} failed ({why}; see the store {store_path}); "
                    f"rerun the same command to retry")


def _params_text(p: dict[str, Any]) -> str:
    return f"gamma {p['gamma']:.4g}, tau {p['tau']:.3g}, lr {p['lr']:.3g}, width {p['width']}"


# ----------------------------------------------------------------------------------------------------------
# report
def write_auto_report(out: Path, summary: dict[str, Any], arms: list[Arm], store_path: Path,
                      final: dict[str, Any]) -> Path:
    from selflearn.runs.store import ResultsStore
    from selflearn.core.figures import new_figure, save_figure
    from selflearn.core.fileio import atomic_write_text

    with ResultsStore(store_path) as store:
        rows = [r for r in store.rows("auto-run") if r["config"].get("race") == summary["plan"]["race_id"]]
    fig, ax = new_figure(1, 1, size=(9, 5))
    for a in arms:
        best: dict[int, list[tuple[int, float]]] = {}
        for r in rows:
            name = Path(r["config"]["checkpoint"]).name
            if name.startswith(f"arm{a.index:02d}-"):
                s = int(name.split("-s")[-1])
                if len(r["result"]["curve"]) > len(best.get(s, [])):
                    best[s] = r["result"]["curve"]
        for j, (s, curve) in enumerate(sorted(best.items())):
            x = np.array([c[0] for c in curve])
            y = np.array([c[1] for c in curve])
            w = max(1, len(y) // 20)
            smooth = np.convolve(y, np.ones(w) / w, mode="valid")
            ax.plot(x[w - 1:], smooth, lw=1.0, color=f"C{a.index % 10}", alpha=0.9 if j == 0 else 0.5,
                    label=f"arm {a.index}: {a.candidate.label} ({a.status})" if j == 0 else None)
    if final.get("curve"):
        x = np.array([c[0] for c in final["curve"]])
        y = np.array([c[1] for c in final["curve"]])
        w = max(1, len(y) // 20)
        ax.plot(x[w - 1:], np.convolve(y, np.ones(w) / w, mode="valid"), lw=2.0, color="black", label="winner, final training")
    ax.set_xlabel("env steps")
    ax.set_ylabel("training episode return (moving mean)")
    ax.set_title(f"auto on {summary['env']['env']}: learning curves of every candidate (one line per seed)")
    ax.legend(fontsize=7)
    save_figure(fig, out / "learning_curves.png")
    ch, d, plan = summary["characterisation"], summary["decision"], summary["plan"]
    lines = [f"# selflearn auto on {summary['env']['env']}", "", "## The environment", ""]
    lines += [f"- {e}" for e in ch["evidence"]]
    lines += ["", f"Cell: **{' / '.join(ch['cell'])}** (action space / state space / reward).", "",
              "## The adaptations", ""]
    lines += [f"- **{a['name']}**: {a['evidence']}" for a in summary["adaptations"]["items"]]
    lines += ["", f"Env of every run: `{json.dumps(summary['adaptations']['env_keys'])}`.", "",
              "## The decision", "", f"Table: {d['table']} ({d['source']}).", "",
              "| rank | combination | grid evidence | note |", "|---|---|---|---|"]
    lines += [f"| {i + 1} | {c['label']} | {c['score']} | {c['note']} |" for i, c in enumerate(d["ranking"])]
    lines += ["", "## The race", "",
              f"{plan['combinations']} combinations x {plan['sets_per_combination']} hyperparameter sets = {plan['arms']} arms, "
              f"{plan['seeds']} seeds each; successive halving over rungs {plan['rungs']} from {plan['rung0_steps']} steps "
              f"(doubling); rung 0 in {plan['sets_per_combination']} wave(s), each after the first proposed by TPE told "
              f"the rung-0 scores before it; judged by greedy evaluation ({RACE_EVAL_EPISODES} episodes: success rate if "
              f"the env reports it, else mean return; equal scores ranked by the rung's mean training return). "
              f"Race: {plan['race_steps']} env steps; the winner's best seed "
              f"continues from its race checkpoint to {plan['winner_steps']} steps.", "",
              "| arm | combination | from | gamma | tau | lr | width | " +
              " | ".join(f"rung {i} score (training return)" for i in range(len(plan["rungs"]))) + " | status |",
              "|" + "---|" * (8 + len(plan["rungs"]))]
    for a in arms:
        p = a.params
        cells = [(f"{a.scores[i]:.3f}" + ("" if a.train_returns.get(i) is None else f" ({a.train_returns[i]:.1f})"))
                 if i in a.scores else "" for i in range(len(plan["rungs"]))]
        lines.append(f"| {a.index} | {a.candidate.label} | {a.source} | {p['gamma']:.4f} | {p['tau']:.4f} | {p['lr']:.2e} | "
                     f"{p['width']} | " + " | ".join(cells) + f" | {a.status} |")
    lines += ["", f"Why the winner: {summary['winner']['why']}."]
    lines += ["", "## The result", "",
              f"Winner: {summary['winner']['combination']} ({_params_text(summary['winner']['params'])}), seed "
              f"{summary['winner']['seed']}, trained to {final['env_steps']} env steps (kept: {final.get('kept', 'last')}); greedy test over {FINAL_TEST_EPISODES} episodes: "
              f"mean return {final['mean_return']:.2f} ± {final['std_return']:.2f}"
              + (f", success rate {100 * final['success_rate']:.0f}%" if final.get("success_rate") is not None else "")
              + f". Saved to `{summary['saved']}`.", "", "![learning curves](learning_curves.png)", ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


__all__ = ["Candidate", "Decision", "RacePlan", "TABLES", "adapted_gamma", "check_race_request", "decide", "decide_env",
           "load_table", "plan_race", "race_job", "run_auto"]
