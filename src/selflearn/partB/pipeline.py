"""The PGP experiment end to end (PGP slides 11-22): collect search-tree data, train PGP, SF-PGP and IGP,
evaluate all four planners against the number of simulations, run the data-size study, write the report.

``run_pipeline(PipelineConfig(out=...))`` does it all with the defaults below and writes, under ``out``:

    data/histories.npz                 the histories (one ``plan.history.HistoryBatch``), with their metadata
    models/seed-K/{pgp,sf-pgp,igp}/    each training seed K's checkpoints (safetensors + config.json) and curves
    models/seed-K/size<N>/{pgp,igp}/   the data-size study's models trained on the first N episodes
    models/seed-K/policy-phase-on|off/ the other policy phase's candidates (only with ``--choose policy-phase``)
    results.sqlite                     every evaluation and validation episode (kind ``plan_episode``; resumes)
    run.json                           the run's record: configuration, command, data summary, every model's
                                       training summary, the evaluation's configs, the choices
    timings.json, guided_cost.json     the phases' wall times, the guided-simulation cost measurement
    report.md, *.png, summary.json     the report (``regenerate``, from the files above)

A run folder made before training seeds existed (``models/{pgp,sf-pgp,igp}``) keeps those models as the
models of the training seed they were trained with (``model_roots``), so its models and episodes are reused.

**Training seeds** (``train_seeds``, default 0, 1, 2): every learned method is trained once per seed on the
same data, and each model is evaluated on the same paired evaluation seeds; the store keys each episode by
the model's hash (``evaluator.model_hash``), so the seeds' episodes never collide. The verdicts pool the
training seeds by paired intervals over the evaluation seeds (``verdicts.pool``).

**Selection apart from evaluation**: early stopping and the weights kept are decided on held-out training
episodes (``pgp.train``). A setting the pipeline chooses between (``choose``: ``policy-phase``, whether each
learned method trains its VAE alone after model selection; ``c``, the exploration constant of
``c_planners``, by default the preference-guided PGP and SF-PGP) is decided on validation episodes
(``validation_episodes`` seeds from ``validation_seed`` = 10000, at ``validation_sims``), never on the
evaluation seeds, and recorded with its figures (``choose_step``). Nothing is chosen by default (the policy
phase is the domain's, c the planner's own on the domain): the choices cost a second training of every model
(policy phase) and validation episodes per candidate.

Each step skips what is already on disk (pass ``fresh=True`` to redo); a model retrained to other weights
is a new model to the store (results are keyed by the hash of the model's settings and weights,
``evaluator.model_hash``). The steps read top to bottom: ``run_pipeline`` calls ``collect_step``,
``train_step``, ``choose_step``, ``evaluate_step``, ``measure_guided_cost``, ``write_record`` and
``regenerate`` in turn; the job configs and the jobs come from :mod:`selflearn.partB.evaluator`,
which imports nothing of this module or of the report, and the value checks from
:mod:`selflearn.core.limits`.

Defaults: 100 planning episodes of data at 100 simulations per step, data-size study on the first 10 and all
100 episodes (a study size above ``episodes``, e.g. ``data_sizes=(10, 100, 1000)``, collects the episodes
it needs as well, extending a shorter histories file by the next seeds; the main models train on the
first ``episodes``), three training seeds, evaluation at {1, 10, 20, 40, 60, 80, 100} simulations with
100 paired-seed episodes per point (seeds 0..99; the collection uses seeds from 100000 so that no
evaluation episode is in the training data). ``docs/results/pgp`` has the measured time.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.core.fileio import DATASET, atomic_write_text, check_output, check_output_dir, claim_output
from selflearn.core.limits import MAX_SEED, check_number, check_seed, check_whole
from selflearn.core.progress import progress as progress_bar
from selflearn.partB import evaluator as planning
from selflearn.partB import report as pgp_report
from selflearn.partB.report import LEARNED
from selflearn.partB.verdicts import MIN_COMPARED_SIMS
from selflearn.plan import DOMAINS, budget, get_domain
from selflearn.plan.history import HistoryBatch
from selflearn.runs.executor import make_executor
from selflearn.runs.store import ResultsStore

EVAL_SIMS = (1, 10, 20, 40, 60, 80, 100)
#: the planners of the paper's comparison
PLANNERS = ("pomcpow", "igp", "sf-pgp", "pgp")
COLLECT_SEED = 100_000
#: the settings of single planners over their domain's own: c = 5 for PGP and SF-PGP on the fetching
#: domains (``evaluator.PLANNER_PARAMS``, which ``selflearn plan`` uses too)
PLANNER_PARAMS = planning.PLANNER_PARAMS


planner_params = planning.planner_params

Log = Callable[[str], None]


# ---- data collection --------------------------------------------------------------------------------
#: the folder ``collect`` keeps beside its output (``OUT.parts``), for ``core.fileio.check_output``'s ``beside``
PARTS = {".parts": "the finished episodes of an interrupted collection"}


def collect(out_path: str | Path, episodes: int, sims: int = 100, seed: int = COLLECT_SEED, workers: int = 1,
            domain: str = "lightdark", params: dict[str, Any] | None = None,
            n_particles: int = planning.DEFAULT_PARTICLES, keep_failures: float = 1.0,
            ray_address: str | None = None, progress: bool = True, overwrite: bool = True,
            what: str = "dataset file", world: str | None = None) -> HistoryBatch:
    """Run ``episodes`` unguided POMCPOW episodes (seeds ``seed + i``) on the executor and save their
    histories (executed and simulated) as one file. Results come back in any order and are joined in
    seed order, so the file does not depend on the number of workers. The executed actions run in
    ``world`` (``evaluator.world_options``: the domain's default, ``analytic``, or a user's
    ``module:Class``), which the dataset's meta records (``problem_options``) where it is not the default.

    Every finished episode is kept at once in ``OUT.parts/`` (one file per seed, beside the output): an
    interrupted collection loses nothing, and the same call again collects only the missing seeds, then
    writes the same file an uninterrupted one would have, byte for byte, and removes the folder. The file
    records no wall-clock time (``core.fileio.write_npz``); the collection's seconds, every attempt's
    added up, are in the returned batch's ``meta["collect_seconds"]`` only.

    The output follows the rule of every selflearn output (``core.fileio.claim_output``): it is held alone
    while the episodes run (a second collection into it is refused, naming this one's pid), an existing
    file is replaced only with ``overwrite`` (``selflearn pgp collect`` never does), and ``OUT.parts``
    must be a folder or absent."""
    for flag, n in (("--episodes", episodes), ("--sims", sims), ("--particles", n_particles), ("--workers", workers)):
        check_whole(n, flag)
    problem = planning.world_options(domain, world)
    planning.check_collection(domain, episodes, sims, seed, n_particles, params, problem)  # budgets, protocol
    check_seed(seed, "--seed", count=episodes)
    planning.check_keep_failures(keep_failures)
    fix = "; choose another path or remove it"
    check_output(out_path, what, DATASET, want="file", overwrite=overwrite, fix=fix, beside=PARTS)
    p = planning.domain_params(domain, params, sims)
    model, _ = get_domain(domain).sample_problem(np.random.default_rng(0))
    settings = dict(domain=domain, planner="pomcpow", params=p.to_dict(), n_particles=n_particles,
                    keep_failures=keep_failures) | ({"problem_options": problem} if problem else {})
    with claim_output(out_path, what, DATASET, want="file", overwrite=overwrite, fix=fix, beside=PARTS):
        parts = CollectionParts(Path(out_path), settings)
        image = tuple(getattr(model, "observation_image", ()) or ())
        batches, successes, before = parts.finished(range(seed, seed + episodes))
        configs = [dict(settings, seed=seed + i, model=None) for i in range(episodes) if seed + i not in batches]
        start = time.perf_counter()
        with progress_bar("collect", total=episodes, enabled=progress) as bar:
            bar.advance(len(batches), info=f"success {successes}/{len(batches)} (kept from an interrupted run)"
                        if batches else None)
            for outcome in make_executor(workers, ray_address).map_unordered(planning.collect_job, configs):
                if outcome.error is not None:
                    refused = planning.refusal(outcome.error)  # bad input (a domain that breaks the protocol)
                    if refused is not None:
                        raise refused
                    raise RuntimeError(f"collection episode seed {outcome.config['seed']} failed: {outcome.error}")
                success = bool(outcome.result["metrics"]["success"])
                kept = outcome.result["histories"]
                if image:                        # image observations: held compact from arrival (plan/history.py)
                    kept = kept.compact(image)
                batches[outcome.config["seed"]] = kept
                parts.keep(outcome.config["seed"], kept, success,
                           before + time.perf_counter() - start)
                successes += success
                bar.advance(1, info=f"success {successes}/{len(batches)}")
        meta = dict(settings, first_seed=seed, episodes=episodes, horizon=int(model.horizon),
                    obs_image=list(getattr(model, "observation_image", ()) or ()),
                    action_low=np.asarray(model.action_low, float).tolist(),
                    action_high=np.asarray(model.action_high, float).tolist(),
                    executed_success_rate=successes / episodes)
        histories = HistoryBatch.concat([batches[s] for s in sorted(batches)], meta=meta)
        histories.save(out_path)
        parts.remove()
    histories.meta["collect_seconds"] = before + time.perf_counter() - start   # not in the file: see above
    return histories


def save_histories(histories: HistoryBatch, path: str | Path) -> Path:
    """Save a dataset without the in-memory ``collect_seconds`` (a file records no wall-clock time)."""
    return histories.with_meta({k: v for k, v in histories.meta.items() if k != "collect_seconds"}).save(path)


class CollectionParts:
    """The finished episodes of a collection into ``out``, one ``SEED.npz`` each in ``out.parts/`` with the
    collection's settings in ``settings.json``: what an interrupted collection keeps and a rerun reuses."""

    def __init__(self, out: Path, settings: dict[str, Any]):
        self.dir = out.with_name(out.name + ".parts")
        self.settings = json.loads(json.dumps(settings))          # as JSON reads it back
        self._clock = self.dir / "seconds.json"

    def finished(self, seeds: range) -> tuple[dict[int, HistoryBatch], int, float]:
        """(seed -> histories, successes among them, wall seconds of earlier attempts) of the kept episodes
        of these seeds; a folder kept by a collection with other settings is refused."""
        if not self.dir.is_dir():
            return {}, 0, 0.0
        try:
            kept = json.loads((self.dir / "settings.json").read_text())
        except (OSError, ValueError):
            kept = None
        if kept != self.settings:
            raise UserError(f"{str(self.dir)!r} holds episodes of a collection with other settings (or is not a "
                            f"collection's); rerun with those settings, or delete the folder to start again")
        batches, successes = {}, 0
        for s in seeds:
            path = self.dir / f"{s}.npz"
            if path.is_file():
                batches[s] = HistoryBatch.load(path)
                successes += bool(batches[s].meta.get("success"))
        try:
            before = float(json.loads(self._clock.read_text())["seconds"])
        except (OSError, ValueError, KeyError, TypeError):
            before = 0.0
        return batches, successes, before

    def keep(self, seed: int, histories: HistoryBatch, success: bool, seconds: float) -> None:
        if not self.dir.is_dir():
            self.dir.mkdir(parents=True)
            atomic_write_text(self.dir / "settings.json", json.dumps(self.settings, sort_keys=True) + "\n")
        histories.with_meta({"success": success}).save(self.dir / f"{seed}.npz")
        atomic_write_text(self._clock, json.dumps({"seconds": seconds}) + "\n")

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def policy_actions(domain: str = "lightdark"):
    """What the domain's learned policy proposes, from one look at its model: ``(sampler, proposes)``.

    * ``sampler(n, rng) -> (n, act_dim)``: the uniform distribution over those actions (for the
      Q-weighted VAE): ``sample_policy_actions`` where the model defines it (the fetching domains: PLACE
      only), else every action (``sample_actions`` / ``sample_action``);
    * ``proposes(actions (..., act_dim)) -> bool mask``: the actions of that kind, so that the VAE learns
      only at those decision points; None where the policy proposes every action (light-dark)."""
    model, _ = get_domain(domain).sample_problem(np.random.default_rng(0))
    batched = getattr(model, "sample_policy_actions", None) or getattr(model, "sample_actions", None)

    def sampler(n: int, rng: np.random.Generator) -> np.ndarray:
        if batched is not None:
            return np.asarray(batched(n, rng), np.float32)
        return np.asarray([model.sample_action(rng) for _ in range(n)], np.float32).reshape(n, model.action_dim)

    return sampler, getattr(model, "policy_proposes", None)


def train_config(method: str, train_overrides: dict[str, Any] | None = None, reference: bool = False, seed: int = 0,
                 domain: str = "lightdark"):
    """The validated ``TrainConfig`` of one method (``reference``: the reference code's sizes); the policy
    phase is the domain's choice (``policy_phase`` in its registration) unless the overrides set it."""
    from selflearn.pgp.train import TrainConfig

    over = dict(train_overrides or {})
    over.setdefault("seed", seed)
    over.setdefault("policy_phase", bool(DOMAINS.get(domain).info.get("policy_phase", False)))
    check_seed(over["seed"], "--seed")
    return TrainConfig.reference(method, **over) if reference else TrainConfig(method=method, **over)


def train(ds: HistoryBatch, method: str, out_dir: str | Path, train_overrides: dict[str, Any] | None = None,
          reference: bool = False, seed: int = 0, progress: bool = True, dataset_path: str | None = None):
    """Train one method on ``ds`` into ``out_dir`` (``reference``: the reference code's sizes)."""
    from selflearn.pgp.train import train_model

    domain = ds.meta.get("domain", "lightdark")
    cfg = train_config(method, train_overrides, reference, seed, domain)
    sampler, proposes = policy_actions(domain)
    return train_model(ds, cfg, sampler, policy_filter=proposes, out_dir=out_dir,
                       progress=progress, action_low=ds.meta.get("action_low"),
                       action_high=ds.meta.get("action_high"), dataset_path=dataset_path)


def train_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: train one method on the first ``episodes`` episodes of a histories file."""
    ds = HistoryBatch.load(config["data"])
    if config["episodes"] < ds.n_episodes:
        ds = ds.subset_episodes(config["episodes"])
    res = train(ds, config["method"], config["out"], config.get("train"), config.get("reference", False),
                config.get("seed", 0), progress=False, dataset_path=config["data"])
    return dict(dir=config["out"], method=config["method"], episodes=config["episodes"], best_step=res.best_step,
                heldout=res.heldout, seconds=res.seconds, steps_cap=res.checkpoint.train["steps"],
                value_pairs=res.checkpoint.train.get("value_pairs", "all"), steps_run=res.steps_run, stopped_early=res.stopped_early, **res.policy)


def _train_parallel(configs: list[dict[str, Any]], workers: int, ray_address: str | None,
                    progress: bool) -> Iterator[dict[str, Any]]:
    """Train several models at once on the executor (one torch thread each), with progress over models."""
    if not configs:
        return
    executor = make_executor(min(workers, len(configs)), ray_address)
    with progress_bar("train models", total=len(configs), enabled=progress) as bar:
        for outcome in executor.map_unordered(train_job, configs):
            if outcome.error is not None:
                raise RuntimeError(f"training {outcome.config['method']} on {outcome.config['episodes']} episodes "
                                   f"failed: {outcome.error}")
            bar.advance(1, info=f"done: {outcome.config['method']}@{outcome.config['episodes']}")
            yield outcome.result


# ---- the whole pipeline -----------------------------------------------------------------------------
#: the ``--quick`` pipeline's time target on two cores, in minutes, on every domain
QUICK_MINUTES = 10.0
#: the training seeds of every learned method (``--train-seeds``): each method is trained once per seed on
#: the same data and every model is evaluated on the same paired seeds; the verdicts pool them
TRAIN_SEEDS = (0, 1, 2)
#: the validation episodes' first seed (``--validation-seed``): far from the evaluation's 0.. and the
#: collection's 100000..; a setting the pipeline chooses is chosen on these seeds only
VALIDATION_SEED = 10_000
#: the settings the pipeline can choose on validation seeds (``--choose``), in the order it chooses them
CHOICES = ("policy-phase", "c")
#: the planners whose exploration constant ``--choose c`` chooses (the preference-guided ones, SPEC B.10)
C_PLANNERS = ("sf-pgp", "pgp")
#: the preference-guided planners' exploration constant in SPEC B.10 and the reference, always a candidate
REFERENCE_C = 5.0


@dataclass
class PipelineConfig:
    out: str = "results/pgp"
    domain: str = "lightdark"
    episodes: int = 100  # planning episodes of data of the main models (data sizes may go beyond it)
    collect_sims: int = 100
    keep_failures: float = 1.0
    data_sizes: tuple[int, ...] = (10, 100)
    eval_sims: tuple[int, ...] = EVAL_SIMS
    eval_episodes: int = 100
    eval_seed: int = 0
    planners: tuple[str, ...] = PLANNERS
    study_sims: tuple[int, ...] = (40,)
    study_methods: tuple[str, ...] = ("pgp", "igp")
    trajectory_sims: int = 100
    trajectory_seeds: tuple[int, ...] = (0,)
    params: dict[str, Any] = field(default_factory=dict)  # POMCPOW parameters (besides sims) for every run
    train: dict[str, Any] = field(default_factory=dict)  # TrainConfig overrides for every method
    reference: bool = False
    #: the training seeds of every learned method (each trained once per seed, the verdicts pool them)
    train_seeds: tuple[int, ...] = TRAIN_SEEDS
    #: what the pipeline chooses on validation seeds (a subset of ``CHOICES``); () chooses nothing
    choose: tuple[str, ...] = ()
    validation_seed: int = VALIDATION_SEED
    validation_episodes: int = 50
    validation_sims: tuple[int, ...] = (10, 100)
    #: the candidates of ``--choose c``; (): REFERENCE_C, the domain's c and each planner's own
    c_values: tuple[float, ...] = ()
    c_planners: tuple[str, ...] = C_PLANNERS
    workers: int = 2
    ray_address: str | None = None
    fresh: bool = False
    progress: bool = True
    #: the pipeline's time target on two cores, in minutes; None: the domain's (light-dark 60, fetching 90)
    minutes_target: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def quick(cls, out: str = "results/pgp-quick", **over: Any) -> "PipelineConfig":
        """A few-minute run for the README: 10 episodes of data, short training with one training seed (the
        demo's time; ``--train-seeds`` gives more), 20 episodes at 3 budgets."""
        base = dict(out=out, episodes=10, data_sizes=(10,), eval_sims=(10, 40, 100), eval_episodes=20, study_sims=(),
                    train=dict(steps=300, eval_every=50), minutes_target=QUICK_MINUTES, train_seeds=(0,))
        base.update(over)
        return cls(**base)

    @classmethod
    def from_record(cls, record: dict[str, Any], out: str | Path) -> "PipelineConfig":
        """The configuration a run recorded (``run.json``, without its output folder), under ``out``."""
        names = {f.name: f for f in cls.__dataclass_fields__.values()}
        kw = {k: (tuple(v) if isinstance(v, list) and k not in ("params", "train") else v)
              for k, v in record.items() if k in names}
        return cls(**{**kw, "out": str(out), "ray_address": None, "fresh": False, "progress": False})

    @property
    def data_episodes(self) -> int:
        """Planning episodes the histories file must hold: the main models' and the largest study size."""
        return max(self.episodes, *self.data_sizes) if self.data_sizes else self.episodes

    @property
    def default_phase(self) -> bool:
        """Whether training runs the policy phase unless it is chosen: the user's, else the domain's."""
        return bool(self.train.get("policy_phase", DOMAINS.get(self.domain).info.get("policy_phase", False)))

    def episode_configs(self, planner: str, sims: Sequence[int], models: Path,
                        episodes: int | None = None, seed: int | None = None,
                        over: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        """The evaluation episodes of ``planner`` at ``sims`` (``evaluator.plan_configs``): paired seeds from
        ``seed`` (default ``eval_seed``; ``eval_episodes`` of them unless ``episodes``), the domain's POMCPOW
        settings with the planner's own on that domain (``planner_params``: c = 5 for PGP and SF-PGP on the
        fetching domains) under ``params`` under ``over`` (a chosen setting), a learned planner's model from
        ``models`` (a folder of model folders or the model's own folder)."""
        return planning.plan_configs(self.domain, planner, sims, self.eval_episodes if episodes is None else episodes,
                                     self.eval_seed if seed is None else seed,
                                     planner_params(self.domain, planner, {**self.params, **(over or {})}),
                                     models if planner in LEARNED else None)

    def c_candidates(self, planner: str) -> tuple[float, ...]:
        """The exploration constants ``--choose c`` tries for ``planner``: ``c_values``, else the reference's
        5, the domain's c and the planner's own on the domain."""
        if self.c_values:
            return tuple(float(c) for c in self.c_values)
        own = float(planner_params(self.domain, planner, self.params).c)
        return tuple(sorted({REFERENCE_C, float(planning.domain_params(self.domain).c), own}))

    def check(self) -> None:
        """Every setting that can be wrong, refused before any work starts."""
        get_domain(self.domain)  # an unknown domain: one UserError naming the registered ones
        counts = {"--episodes": self.episodes, "--sims": self.collect_sims, "--eval-episodes": self.eval_episodes,
                  "--workers": self.workers} | ({"--steps": self.train["steps"]} if "steps" in self.train else {})
        for flag, n in counts.items():
            check_whole(n, flag)
        planning.check_keep_failures(self.keep_failures)
        if self.eval_episodes > MAX_SEED - self.eval_seed + 1:   # pgp run has no --seed: name the count
            raise UserError(f"--eval-episodes {self.eval_episodes} needs that many paired seeds from {self.eval_seed}, "
                            f"more than the seed range 0..{MAX_SEED} holds; give fewer episodes")
        check_seed(self.eval_seed, "the evaluation's first seed", count=self.eval_episodes)
        # budgets beyond any machine, refused before the collection rather than at the evaluation
        budget.check_episodes(self.episodes, "--episodes")
        for n in self.data_sizes:
            budget.check_episodes(n, "--data-sizes")
        budget.check_episodes(self.eval_episodes, "--eval-episodes")
        for flag, sims in (("the collection's sims", [self.collect_sims]), ("--sims", self.eval_sims),
                           ("--study-sims", self.study_sims), ("the trajectories' sims", [self.trajectory_sims]),
                           ("--validation-sims", self.validation_sims if self.choose else ())):
            for n in sims:
                check_whole(n, flag)
                budget.check_sims(n, flag)
        for n in self.data_sizes:
            if n < 1:
                raise UserError(f"--data-sizes {n} must be >= 1 (planning episodes of data)")
        for p in (*self.planners, *self.study_methods):
            entry = planning.PLANNERS.get(p)  # unknown: one UserError with the choices
            if entry.info.get("needs_model") and p not in LEARNED:
                raise UserError(f"planner {p!r} needs a model this pipeline cannot train; choose from: "
                                f"{', '.join(PLANNERS)}")
        check_train_seeds(self.train_seeds)
        self._check_choices()
        for m in LEARNED:  # the training settings, here rather than in a worker after the collection
            for s in self.train_seeds:
                train_config(m, self.train, self.reference, s, self.domain)
        check_output_dir(self.out, "--out")

    def _check_choices(self) -> None:
        """``choose`` and the validation seeds: known choices, none the user already fixed, and validation
        seeds apart from the evaluation's and the collection's."""
        unknown = [c for c in self.choose if c not in CHOICES]
        if unknown:
            raise UserError(f"--choose {','.join(unknown)}: unknown; choose from {', '.join(CHOICES)} (comma-separated)")
        if len(set(self.choose)) != len(self.choose):
            raise UserError(f"--choose {','.join(self.choose)} names a setting twice; give each once")
        if "policy-phase" in self.choose and "policy_phase" in self.train:
            raise UserError("--choose policy-phase chooses the policy phase on validation seeds, and "
                            "--policy-phase/--no-policy-phase fixes it; give one of the two")
        if "c" in self.choose and "c" in self.params:
            raise UserError("--choose c chooses the exploration constant on validation seeds, and --param c=... "
                            "fixes it; give one of the two")
        for c in self.c_values:
            check_number(c, "--c-values", low=0.0, low_open=True)
        for p in self.c_planners:
            if p not in PLANNERS:
                raise UserError(f"c_planners {p!r}: not a planner of this pipeline; choose from {', '.join(PLANNERS)}")
        if not self.choose:
            return
        check_whole(self.validation_episodes, "--validation-episodes")
        budget.check_episodes(self.validation_episodes, "--validation-episodes")
        check_seed(self.validation_seed, "--validation-seed", count=self.validation_episodes)
        first, last = self.validation_seed, self.validation_seed + self.validation_episodes - 1
        for name, lo, n in (("the evaluation's", self.eval_seed, self.eval_episodes),
                            ("the collection's", COLLECT_SEED, self.data_episodes)):
            if first <= lo + n - 1 and lo <= last:
                raise UserError(f"--validation-seed {first} with --validation-episodes {self.validation_episodes} "
                                f"(seeds {first}..{last}) overlaps {name} seeds {lo}..{lo + n - 1}; choose validation "
                                f"seeds apart from them (default {VALIDATION_SEED})")


def parse_train_seeds(text: str) -> tuple[int, ...]:
    """``--train-seeds 0,1,2`` -> (0, 1, 2), in the order given; malformed, empty or repeated: one UserError."""
    parts = [p.strip() for p in str(text).split(",")]
    if not any(parts):
        raise UserError(f"--train-seeds {text!r}: give one or more training seeds, e.g. 0,1,2")
    try:
        seeds = tuple(int(p) for p in parts)
    except ValueError:
        raise UserError(f"--train-seeds {text!r}: expected whole numbers separated by commas, e.g. 0,1,2") from None
    return check_train_seeds(seeds)


def check_train_seeds(seeds: Sequence[int]) -> tuple[int, ...]:
    """Training seeds: at least one, each a valid seed, none repeated (a repeat would train the same model)."""
    seeds = tuple(seeds)
    if not seeds:
        raise UserError("--train-seeds: give one or more training seeds, e.g. 0,1,2")
    for s in seeds:
        check_seed(s, "--train-seeds")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise UserError(f"--train-seeds {','.join(map(str, seeds))} repeats {', '.join(map(str, repeated))}; "
                        f"give each training seed once")
    return seeds


def parse_choices(text: str) -> tuple[str, ...]:
    """``--choose policy-phase,c`` -> ('policy-phase', 'c'), in ``CHOICES`` order; '' -> () (choose nothing)."""
    given = tuple(p.strip() for p in str(text).split(",") if p.strip())
    unknown = [c for c in given if c not in CHOICES]
    if unknown:
        raise UserError(f"--choose {text!r}: unknown {', '.join(unknown)}; choose from {', '.join(CHOICES)} "
                        f"(comma-separated)")
    return tuple(c for c in CHOICES if c in given)


def collect_step(cfg: PipelineConfig, data_path: Path, log: Log, seconds_before: float = 0.0) -> HistoryBatch:
    """1. The data: reuse the file when it holds enough episodes, extend it by the next seeds when it
    holds fewer (the same collection settings), else collect it. The batch's ``meta["collect_seconds"]``
    is the collection time when this call collected (``seconds_before``, the time of the file's earlier
    part, added when it extended one), absent when it reused the file (which records no time)."""
    need = cfg.data_episodes
    if data_path.exists() and not cfg.fresh:
        ds = HistoryBatch.load(data_path)
        if ds.n_episodes >= need:
            log(f"data: reusing {data_path} ({ds.summary()}, {ds.memory()})")
            return ds
        have = ds.n_episodes
        first = int(ds.meta.get("first_seed", COLLECT_SEED))
        log(f"data: {data_path} holds {have} episodes; collecting {need - have} more (seeds from {first + have})")
        more = collect(data_path.with_name(f"more-{have}-{need}.npz"), need - have, cfg.collect_sims, first + have,
                       cfg.workers, cfg.domain, cfg.params, keep_failures=cfg.keep_failures, ray_address=cfg.ray_address,
                       progress=cfg.progress)
        full = HistoryBatch.concat([ds, more])
        full.meta.update(episodes=need, collect_seconds=float(ds.meta.get("collect_seconds", seconds_before))
                         + float(more.meta["collect_seconds"]),
                         executed_success_rate=float(full.success[full.executed].mean()))
        save_histories(full, data_path)
        data_path.with_name(f"more-{have}-{need}.npz").unlink()
        log(f"data: {full.summary()}, {full.memory()}")
        return full
    log(f"data: collecting {need} unguided POMCPOW episodes at {cfg.collect_sims} simulations per step")
    ds = collect(data_path, need, cfg.collect_sims, COLLECT_SEED, cfg.workers, cfg.domain, cfg.params,
                 keep_failures=cfg.keep_failures, ray_address=cfg.ray_address, progress=cfg.progress)
    log(f"data: {ds.summary()}, {ds.memory()}")
    return ds




# ---- model folders: one root per training seed ------------------------------------------------------
def model_roots(models: Path, seeds: Sequence[int]) -> dict[int, Path]:
    """The folder of each training seed's models: ``models/seed-K`` (holding ``pgp``, ``sf-pgp``, ``igp`` and
    ``size<N>/...``), except that a run folder made before training seeds existed (its models directly in
    ``models/<method>``) keeps them as the models of the seed they were trained with, so that its models and
    stored episodes are reused."""
    legacy = legacy_seed(models)
    return {s: models if s == legacy and not (models / f"seed-{s}").exists() else models / f"seed-{s}" for s in seeds}


def legacy_seed(models: Path) -> int | None:
    """The training seed of the single-seed models directly under ``models`` (``models/pgp`` ...), None when
    there are none."""
    from selflearn.pgp.checkpoint import CONFIG, is_complete

    for m in LEARNED:
        if is_complete(models / m):
            try:
                return int(json.loads((models / m / CONFIG).read_text()).get("train", {}).get("seed", 0))
            except (OSError, ValueError, TypeError, AttributeError):
                return 0
    return None


def phase_root(root: Path, phase: bool, default: bool) -> Path:
    """Where the models trained with (``phase``) or without the policy phase lie under one seed's ``root``:
    ``root`` itself for the default setting, ``root/policy-phase-on|off`` for the other (the candidate that
    ``--choose policy-phase`` trains beside it)."""
    return root if phase == default else root / f"policy-phase-{'on' if phase else 'off'}"


@dataclass(frozen=True)
class ModelJob:
    """One model the pipeline trains: ``method`` on the first ``episodes`` episodes with training ``seed``,
    with or without the policy ``phase``, into ``dir``."""

    method: str
    episodes: int
    dir: Path
    seed: int
    phase: bool


def model_jobs(cfg: PipelineConfig, roots: dict[int, Path], phases: dict[str, Sequence[bool]] | None = None,
               main: bool = True, study: bool = True) -> list[ModelJob]:
    """The models of every training seed: the main models (``main``: every learned planner and study method
    on ``episodes``) and the data-size study's (``study``: the study's methods on each other size), each in
    every policy phase of ``phases`` (default: the configured one)."""
    phases = phases or {}
    default = cfg.default_phase
    jobs = []
    for seed, root in roots.items():
        for m in (LEARNED if main else ()):
            if m in cfg.planners or m in cfg.study_methods:
                for ph in phases.get(m, (default,)):
                    jobs.append(ModelJob(m, cfg.episodes, phase_root(root, ph, default) / m, seed, ph))
        for n in (cfg.data_sizes if study else ()):
            if n != cfg.episodes:
                for m in cfg.study_methods:
                    for ph in phases.get(m, (default,)):
                        jobs.append(ModelJob(m, n, phase_root(root, ph, default) / f"size{n}" / m, seed, ph))
    return jobs


def train_step(cfg: PipelineConfig, models: Path, data_path: Path, log: Log,
               jobs: Sequence[ModelJob] | None = None) -> dict[str, Any]:
    """2. Training: the models of ``jobs`` (default: every learned planner on the full data and the study's
    methods on each smaller size, with the first training seed, into ``models``); a model already on disk is
    reused. Returns ``{model folder: info}``."""
    from selflearn.pgp.checkpoint import WEIGHTS, is_complete

    if jobs is None:
        jobs = model_jobs(cfg, {cfg.train_seeds[0]: models})
    train_info: dict[str, Any] = {}
    todo = []
    for job in jobs:
        if not cfg.fresh and is_complete(job.dir):
            log(f"train: reusing {job.dir}")
            train_info[str(job.dir)] = model_summary(job.dir)
            continue
        if not cfg.fresh and (job.dir / WEIGHTS).exists():
            log(f"train: {job.dir} holds an unfinished save (stopped while it was written); training it again")
        todo.append(dict(data=str(data_path), episodes=job.episodes, method=job.method, out=str(job.dir),
                         train={**cfg.train, "policy_phase": job.phase}, reference=cfg.reference, seed=job.seed))
    for info in _train_parallel(todo, cfg.workers, cfg.ray_address, cfg.progress):
        train_info[info["dir"]] = info
        stop = "early stopping fired" if info["stopped_early"] else "reached the cap"
        log(f"train: {info['dir']} ({info['method']}@{info['episodes']}) in {info['seconds']:.0f} s, best step "
            f"{info['best_step']} of {info['steps_run']} run (cap {info['steps_cap']}, {stop}), held-out accuracy "
            + ", ".join(f"{k} {v:.3f}" for k, v in info["heldout"].items() if k.startswith("acc"))
            + (f"; policy phase best step {info['policy_best_step']} of {info['policy_steps_run']}"
               if "policy_best_step" in info else ""))
    return train_info


def model_summary(mdir: Path) -> dict[str, Any]:
    """What a trained model's ``config.json`` records of its training (the small file the report reads):
    method, data episodes, training seed, policy phase, the pairs its weights were selected on, and the
    training's ``extra`` table (best step, held-out accuracies, steps run, early stopping, seconds)."""
    config = json.loads((Path(mdir) / "config.json").read_text())
    train = config.get("train", {})
    episodes = (config.get("dataset", {}).get("summary") or {}).get("episodes")
    return dict(method=config.get("method"), episodes=episodes, seed=int(train.get("seed", 0)),
                policy_phase=bool(train.get("policy_phase", False)), value_pairs=train.get("value_pairs", "all"),
                **config.get("extra", {}))


# ---- choices on validation seeds --------------------------------------------------------------------
def validation_configs(cfg: PipelineConfig, planner: str, model: Path | None,
                       over: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """The validation episodes of one candidate: ``validation_episodes`` paired seeds from
    ``validation_seed`` (never an evaluation seed: ``PipelineConfig.check``) at ``validation_sims``."""
    return cfg.episode_configs(planner, cfg.validation_sims, model, cfg.validation_episodes, cfg.validation_seed, over)


def _score(store: ResultsStore, configs_by_seed: dict[int, list[dict]]) -> dict[str, Any]:
    """A candidate's validation figures: success rate per training seed and their mean (every training
    seed's model on the same validation seeds and budgets)."""
    per = {}
    for s, configs in configs_by_seed.items():
        rows = planning.stored_results(store, configs)
        per[str(s)] = float(np.mean([float(rows[k]["success"]) for k in map(_key, configs)]))
    return dict(success=float(np.mean(list(per.values()))), per_seed=per)


def _key(config: dict[str, Any]) -> str:
    from selflearn.runs.store import config_key

    return config_key(config)


def _pick(scores: list[tuple[Any, dict[str, Any]]], default: Any) -> Any:
    """The candidate of the highest mean validation success; a tie keeps ``default`` (then the first)."""
    best = max(s["success"] for _, s in scores)
    tied = [c for c, s in scores if s["success"] == best]
    return default if default in tied else tied[0]


def choose_step(cfg: PipelineConfig, roots: dict[int, Path], store: ResultsStore, log: Log,
                ran: list[int] | None = None) -> dict[str, Any]:
    """The settings of ``cfg.choose``, each decided on validation episodes only (seeds from
    ``validation_seed``; the evaluation seeds are never read): first the policy phase of each learned
    planner (both candidates' models of every training seed at the planner's own c), then the exploration
    constant c of each of ``c_planners`` (every candidate of ``c_candidates`` with the chosen models). The
    candidate with the highest mean validation success over the training seeds, validation seeds and
    ``validation_sims`` wins; a tie keeps the setting used without the choice. Returns the choices with
    every candidate's figures (the report prints them); {} when nothing is chosen. Appends to ``ran`` how
    many validation episodes each evaluation computed."""
    ran = [] if ran is None else ran
    default = cfg.default_phase
    phase = {m: default for m in LEARNED}
    c: dict[str, float] = {}
    if not cfg.choose:
        return {}
    executor = make_executor(cfg.workers, cfg.ray_address)
    record: dict[str, Any] = dict(seeds=[cfg.validation_seed, cfg.validation_seed + cfg.validation_episodes - 1],
                                  sims=list(cfg.validation_sims), episodes=cfg.validation_episodes,
                                  train_seeds=list(cfg.train_seeds), candidates={})
    learned = [m for m in LEARNED if m in cfg.planners]
    if "policy-phase" in cfg.choose:
        cands = {(m, ph): {s: validation_configs(cfg, m, phase_root(root, ph, default) / m) for s, root in roots.items()}
                 for m in learned for ph in (default, not default)}
        summary = planning.evaluate(store, [x for by in cands.values() for cs in by.values() for x in cs], executor,
                                    show_progress=cfg.progress, description="validation: policy phase")
        ran.append(summary.ran)
        log(f"validation (policy phase): {summary}")
        for m in learned:
            scores = [(ph, _score(store, cands[(m, ph)])) for ph in (default, not default)]
            phase[m] = _pick(scores, default)
            record["candidates"][f"{m} policy phase"] = [dict(value="on" if ph else "off", **sc) for ph, sc in scores]
            log(f"validation: {m} policy phase {'on' if phase[m] else 'off'} ("
                + ", ".join(f"{'on' if ph else 'off'} {100 * sc['success']:.1f} %" for ph, sc in scores) + ")")
        record["policy_phase"] = {m: phase[m] for m in learned}
    if "c" in cfg.choose:
        cp = [p for p in cfg.c_planners if p in cfg.planners]
        cands = {}
        for p in cp:
            for value in cfg.c_candidates(p):
                cands[(p, value)] = {s: validation_configs(cfg, p, phase_root(root, phase[p], default) / p
                                                           if p in LEARNED else None, {"c": value})
                                     for s, root in (roots.items() if p in LEARNED else [(None, None)])}
        summary = planning.evaluate(store, [x for by in cands.values() for cs in by.values() for x in cs], executor,
                                    show_progress=cfg.progress, description="validation: c")
        ran.append(summary.ran)
        log(f"validation (c): {summary}")
        for p in cp:
            own = float(planner_params(cfg.domain, p, cfg.params).c)
            scores = [(value, _score(store, cands[(p, value)])) for value in cfg.c_candidates(p)]
            c[p] = float(_pick(scores, own))
            record["candidates"][f"{p} c"] = [dict(value=value, **sc) for value, sc in scores]
            log(f"validation: {p} c = {c[p]:g} (" + ", ".join(f"c={v:g} {100 * sc['success']:.1f} %" for v, sc in scores)
                + ")")
        record["c"] = c
    return record


def chosen_phase(cfg: PipelineConfig, choices: dict[str, Any], method: str) -> bool:
    """The policy phase the evaluated models of ``method`` were trained with: the chosen one, else the default."""
    return bool((choices.get("policy_phase") or {}).get(method, cfg.default_phase))


def chosen_over(choices: dict[str, Any], planner: str) -> dict[str, Any]:
    """The POMCPOW settings chosen for ``planner`` ({} when none was chosen)."""
    c = (choices.get("c") or {}).get(planner)
    return {} if c is None else {"c": float(c)}


# ---- the evaluation: one group of configs per planner and training seed ------------------------------
#: one group of evaluation configs: (training seed of the model, None for an unlearned planner; the model
#: folder, None likewise; the configs)
Group = tuple[int | None, Path | None, list[dict[str, Any]]]


def evaluated_model(cfg: PipelineConfig, root: Path, method: str, choices: dict[str, Any], n: int | None = None) -> Path:
    """The folder of the model of ``method`` the evaluation reads under one seed's ``root``: on ``n``
    episodes of data (default: the main models'), with the chosen (else the configured) policy phase."""
    base = phase_root(root, chosen_phase(cfg, choices, method), cfg.default_phase)
    return base / method if n is None or n == cfg.episodes else base / f"size{n}" / method


def evaluation_groups(cfg: PipelineConfig, roots: dict[int, Path], choices: dict[str, Any]
                      ) -> tuple[list[Group], dict[int, list[Group]]]:
    """The sweep's groups (every planner at every budget; a learned planner once per training seed) and the
    data-size study's (per size, the study's methods once per training seed), with the chosen settings."""
    def groups(planners: Sequence[str], sims: Sequence[int], n: int | None) -> list[Group]:
        out: list[Group] = []
        for p in planners:
            if p in LEARNED:
                for s, root in roots.items():
                    mdir = evaluated_model(cfg, root, p, choices, n)
                    out.append((s, mdir, cfg.episode_configs(p, sims, mdir, over=chosen_over(choices, p))))
            else:
                out.append((None, None, cfg.episode_configs(p, sims, None, over=chosen_over(choices, p))))
        return out

    sweep = groups(cfg.planners, cfg.eval_sims, None)
    study = {n: groups(cfg.study_methods, cfg.study_sims, n) for n in cfg.data_sizes} if cfg.study_sims else {}
    return sweep, study


def flat(groups: Sequence[Group]) -> list[dict[str, Any]]:
    return [c for _, _, cs in groups for c in cs]


def evaluate_step(cfg: PipelineConfig, store: ResultsStore, sweep: Sequence[Group], study: dict[int, Sequence[Group]],
                  log: Log, ran: list[int] | None = None) -> None:
    """3. The sweep (every planner at every budget, every training seed's models) and the data-size study
    (the study's methods on the models of each data size); appends to ``ran`` how many episodes each run
    computed (0 when the store had them all)."""
    ran = [] if ran is None else ran
    executor = make_executor(cfg.workers, cfg.ray_address)
    summary = planning.evaluate(store, flat(sweep), executor, show_progress=cfg.progress, description="evaluate")
    ran.append(summary.ran)
    log(f"evaluate: {summary}")
    if study:
        summary = planning.evaluate(store, [c for gs in study.values() for c in flat(gs)], executor,
                                    show_progress=cfg.progress, description="data-size study")
        ran.append(summary.ran)
        log(f"data-size study: {summary}")


# ---- the run's record: what the report is regenerated from ------------------------------------------
#: the run's small record under ``out`` (configuration, command, the evaluated models' hashes, the data's
#: summary, the choices): with ``results.sqlite``, the models' ``config.json`` files, ``timings.json`` and
#: ``guided_cost.json`` it is all ``selflearn pgp report`` reads
RUN_FILE = "run.json"


def _rel(path: Path | None, out: Path) -> str | None:
    return None if path is None else Path(path).relative_to(out).as_posix()


def _group_record(groups: Sequence[Group], out: Path) -> list[dict[str, Any]]:
    """Groups as templates (one config without its seed, the seed range), so that the record stays small."""
    rec = []
    for seed, mdir, configs in groups:
        templates: dict[str, tuple[dict[str, Any], list[int]]] = {}
        for c in configs:
            t = {k: v for k, v in c.items() if k != "seed"}
            templates.setdefault(json.dumps(t, sort_keys=True), (t, []))[1].append(int(c["seed"]))
        for t, seeds in templates.values():
            if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
                raise RuntimeError(f"evaluation seeds are not a range: {seeds[:5]}...")  # plan_configs makes ranges
            rec.append(dict(train_seed=seed, model_dir=_rel(mdir, out), first_seed=seeds[0], episodes=len(seeds),
                            config=t))
    return rec


def groups_from_record(rec: Sequence[dict[str, Any]], out: Path) -> list[Group]:
    """The groups a record holds (``_group_record``), each config as the run built it; a model folder that
    is on disk is made known to this process (``evaluator._MODEL_DIRS``), so that its episodes can be planned
    again where a figure needs it."""
    groups: list[Group] = []
    for r in rec:
        mdir = None if r["model_dir"] is None else out / r["model_dir"]
        configs = [dict(r["config"], seed=r["first_seed"] + i) for i in range(r["episodes"])]
        model = r["config"].get("model")
        if model and mdir is not None and mdir.exists():
            planning._MODEL_DIRS.setdefault(model, str(mdir))
        if groups and groups[-1][0] == r["train_seed"] and groups[-1][1] == mdir:
            groups[-1][2].extend(configs)
        else:
            groups.append((r["train_seed"], mdir, configs))
    return groups


def data_record(ds: HistoryBatch, cfg: PipelineConfig) -> dict[str, Any]:
    """What the report says of the data (the histories file is large and not committed)."""
    return dict(n_episodes=int(ds.n_episodes), summary=ds.summary(), first_seed=ds.meta.get("first_seed"),
                params=ds.meta.get("params", {}),
                executed_success=float(ds.success[ds.executed].mean()) if ds.n_episodes else float("nan"))


def machine_record() -> dict[str, Any]:
    import os
    import platform

    return dict(machine=platform.machine(), cpus=os.cpu_count(), python=platform.python_version(),
                generated=time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime()))


def write_record(out: Path, cfg: PipelineConfig, command: str, ds: HistoryBatch, models: Sequence[ModelJob],
                 sweep: Sequence[Group], study: dict[int, Sequence[Group]], choices: dict[str, Any]) -> dict[str, Any]:
    """``run.json``: what ``regenerate`` needs besides the store, ``timings.json`` and
    ``guided_cost.json``: the configuration, the command, the machine and time of the run, the data's summary,
    every trained model's training summary (``model_summary``), the evaluation's configs (as templates with
    their seed ranges, ``_group_record``) and the choices made on validation seeds. Paths are relative to
    ``out``; the output folder and the Ray address (this machine's) are left out."""
    config = {k: v for k, v in cfg.to_dict().items() if k not in ("out", "ray_address", "fresh", "progress")}
    record = dict(format="selflearn.pgp.run/1", config=config, command=command, host=machine_record(),
                  data=data_record(ds, cfg),
                  models=[dict(dir=_rel(j.dir, out), summary=model_summary(j.dir)) for j in models],
                  sweep=_group_record(sweep, out),
                  study={str(n): _group_record(gs, out) for n, gs in study.items()}, choices=choices)
    atomic_write_text(out / RUN_FILE, json.dumps(record, indent=1, default=str) + "\n")
    return record


TIMINGS_FILE = "timings.json"
#: the guided-simulation cost measurement (``measure_guided_cost``), kept under ``out`` like the store
COST_FILE = "guided_cost.json"
#: episodes per planner and budget of the cost measurement (seeds eval_seed.., interleaved)
COST_EPISODES = 10


def measure_guided_cost(cfg: PipelineConfig, models: Path | dict[str, Path], log: Log, episodes: int = COST_EPISODES,
                        choices: dict[str, Any] | None = None) -> dict[str, Any]:
    """The cost of a guided simulation against an unguided one, measured like for like: in this one
    process (no worker beside it), on the same seeds, the planners taking turns episode by episode (so
    a change in the machine's load falls on all of them alike), as CPU seconds (``time.process_time``,
    which a busy machine inflates far less than wall time) per simulation of the whole episode (the
    search plus the belief update and the environment step every planner shares). The sweep's figure is
    wall time per simulation, measured by parallel workers at different moments; it is kept beside this.
    ``models``: a folder of model folders, or each learned planner's model folder (the pipeline passes the
    first training seed's evaluated models); ``choices``: the settings chosen on validation seeds."""
    budgets = [s for s in cfg.eval_sims if s >= MIN_COMPARED_SIMS]
    planners = ["pomcpow"] + [p for p in cfg.planners if p in LEARNED]
    start = time.perf_counter()
    if not budgets or len(planners) < 2:  # no budget the comparisons read, or no guide to compare
        return dict(episodes=episodes, seeds=[cfg.eval_seed, cfg.eval_seed + episodes - 1], budgets=budgets, rows=[],
                    seconds=0.0)
    model_of = models if isinstance(models, dict) else {p: models for p in planners}
    configs = {(p, s): cfg.episode_configs(p, [s], model_of.get(p), episodes, over=chosen_over(choices or {}, p))
               for p in planners for s in budgets}
    for p in planners:  # warm-up: load each checkpoint once, outside the measurement
        planning.plan_episode_job(configs[(p, budgets[0])][0])
    totals = {k: [0.0, 0, 0.0] for k in configs}  # cpu seconds, simulations, wall planning seconds
    for s in budgets:
        for i in range(episodes):
            for p in planners:
                t = time.process_time()
                m = planning.plan_episode_job(configs[(p, s)][i])
                totals[(p, s)][0] += time.process_time() - t
                totals[(p, s)][1] += int(m["sims_total"])
                totals[(p, s)][2] += m["plan_seconds_per_step"] * m["steps"]
    rows = []
    for (p, s), (cpu, sims, wall) in totals.items():
        base_cpu, base_sims, _ = totals[("pomcpow", s)]
        per = cpu / max(sims, 1)
        rows.append(dict(planner=p, sims=s, episodes=episodes, cpu_seconds=cpu, sims_total=sims, plan_wall_seconds=wall,
                         cpu_us_per_sim=1e6 * per, ratio=per / (base_cpu / max(base_sims, 1))))
    result = dict(episodes=episodes, seeds=[cfg.eval_seed, cfg.eval_seed + episodes - 1], budgets=budgets, rows=rows,
                  seconds=time.perf_counter() - start)
    worst = max((r for r in rows if r["planner"] != "pomcpow"), key=lambda r: r["ratio"], default=None)
    if worst is not None:
        log(f"guided cost: worst {worst['ratio']:.2f}x ({worst['planner']} at {worst['sims']} simulations), "
            f"measured in {result['seconds']:.0f} s")
    return result


def _phase_time(stored: dict[str, float], phase: str, elapsed: float, did_work: bool) -> float:
    """A phase's wall time across resumed runs: what earlier runs spent on it plus this run's time when
    this run did some of its work (a phase that only reused what was on disk keeps the stored time)."""
    return stored.get(phase, 0.0) + elapsed if did_work else stored.get(phase, elapsed)


def run_pipeline(cfg: PipelineConfig, log: Log = print, command: str | None = None) -> dict[str, Any]:
    """Collect, train every learned method once per training seed, choose what ``cfg.choose`` names on
    validation seeds, evaluate, study data sizes, report. Returns the summary dict.

    Phase times are kept in ``timings.json`` under ``out``, so that a resumed run (or one that only
    regenerates the report) reports the time each phase took when it ran, not the seconds of reuse; the
    collection time is the one the histories file recorded. The report is written by
    ``regenerate`` from what this run left on disk (``run.json``, the store, the models' config
    files), as ``selflearn pgp report`` writes it later."""
    import sys

    import torch

    torch.set_num_threads(1)
    cfg.check()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data_path, models = out / "data" / "histories.npz", out / "models"
    stored = json.loads((out / TIMINGS_FILE).read_text()) if (out / TIMINGS_FILE).exists() and not cfg.fresh else {}
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    earlier = float(stored.get("collect", 0.0)) if data_path.exists() and not cfg.fresh else 0.0
    ds = collect_step(cfg, data_path, log, seconds_before=earlier)
    # the collection's wall time (both parts of an extended one) is kept here: the file records none
    timings["collect"] = float(ds.meta.get("collect_seconds", stored.get("collect", time.perf_counter() - t0)))
    roots = model_roots(models, cfg.train_seeds)
    choosing_phase = "policy-phase" in cfg.choose
    default = cfg.default_phase
    jobs = model_jobs(cfg, roots, {m: (default, not default) for m in LEARNED} if choosing_phase else None,
                      study=not choosing_phase)
    t0 = time.perf_counter()
    n_models = sum(1 for _ in models.glob("**/model.safetensors")) if models.exists() else 0
    train_info = train_step(cfg, models, data_path, log, jobs)
    train_seconds = time.perf_counter() - t0
    with ResultsStore(out / "results.sqlite") as store:
        t0, ran_validation = time.perf_counter(), []
        choices = choose_step(cfg, roots, store, log, ran_validation)
        validate_seconds = time.perf_counter() - t0
        if choosing_phase:  # the study's models with the chosen policy phase
            t0 = time.perf_counter()
            study_jobs = model_jobs(cfg, roots, {m: (chosen_phase(cfg, choices, m),) for m in LEARNED}, main=False)
            train_info.update(train_step(cfg, models, data_path, log, study_jobs))
            jobs = jobs + study_jobs
            train_seconds += time.perf_counter() - t0
        trained = sum(1 for _ in models.glob("**/model.safetensors")) > n_models or (cfg.fresh and bool(train_info))
        timings["train"] = _phase_time(stored, "train", train_seconds, trained)
        if cfg.choose:
            timings["validate"] = _phase_time(stored, "validate", validate_seconds, any(ran_validation))
        atomic_write_text(out / TIMINGS_FILE, json.dumps({**stored, **timings}, indent=1))
        t0, ran = time.perf_counter(), []
        sweep, study = evaluation_groups(cfg, roots, choices)
        evaluate_step(cfg, store, sweep, study, log, ran)
        timings["evaluate"] = _phase_time(stored, "evaluate", time.perf_counter() - t0, any(ran))
        timings["pipeline"] = timings["collect"] + timings["train"] + timings.get("validate", 0.0) + timings["evaluate"]
        atomic_write_text(out / TIMINGS_FILE, json.dumps({**stored, **timings}, indent=1))
        cost_path = out / COST_FILE
        if cost_path.exists() and not cfg.fresh and not any(ran):
            cost = json.loads(cost_path.read_text())
        else:  # measured after the evaluation, alone on the machine's share this run has
            first = roots[cfg.train_seeds[0]]
            cost = measure_guided_cost(cfg, {m: evaluated_model(cfg, first, m, choices) for m in LEARNED}, log,
                                       choices=choices)
            atomic_write_text(cost_path, json.dumps(cost, indent=1))
        cmd = command or " ".join([Path(sys.argv[0]).name] + sys.argv[1:])
        write_record(out, cfg, cmd, ds, jobs, sweep, study, choices)
        t0 = time.perf_counter()
        result = regenerate(out, log=log, store=store, replan=True)
    result["timings"] = {**result["timings"], "report": time.perf_counter() - t0}
    return result


def regenerate(out: str | Path, log=print, store: Any = None, replan: bool = False) -> dict[str, Any]:
    """Write ``report.md``, ``summary.json`` and the figures of the run in ``out`` from what is on disk: its
    record (``run.json``, ``pipeline.write_record``), its results store, ``timings.json`` and
    ``guided_cost.json``; nothing is trained or evaluated. The page is byte for byte the run's own (the
    run writes it through this function). Figures are drawn again from the store; a trajectory whose stored
    row lacks its picture (fetching) is planned again only with ``replan``, else the figure on disk is kept;
    a training curve is copied from its model folder where that is on disk, else the copy on disk is kept.
    A folder without ``run.json`` or ``results.sqlite`` is one UserError naming what is missing."""
    from selflearn.core.errors import UserError
    from selflearn.runs.store import ResultsStore

    out = Path(out)
    missing = [n for n in (RUN_FILE, "results.sqlite") if not (out / n).is_file()]
    if missing:
        raise UserError(f"--out {str(out)!r} holds no {' and no '.join(missing)}: not the folder of a `selflearn pgp "
                        f"run` (a run made before its record existed is reported by running it again, which reuses "
                        f"every model and episode)")
    try:
        record = json.loads((out / RUN_FILE).read_text())
        cfg = PipelineConfig.from_record(record["config"], out)
        sweep = groups_from_record(record["sweep"], out)
        study = {int(n): groups_from_record(r, out) for n, r in record["study"].items()}
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{str(out / RUN_FILE)!r} is not a run record of `selflearn pgp run` ({exc}); run the "
                        f"pipeline again to write it") from None
    timings = json.loads((out / TIMINGS_FILE).read_text()) if (out / TIMINGS_FILE).exists() else {}
    cost = json.loads((out / COST_FILE).read_text()) if (out / COST_FILE).exists() else None
    train_info = {m["dir"]: dict(m["summary"]) for m in record["models"]}
    args = dict(log=log, command=record.get("command", ""), cost=cost, host=record.get("host"),
                choices=record.get("choices"), replan=replan)
    if store is not None:
        return pgp_report.write_report(out, cfg, store, sweep, study, train_info, record["data"], timings, **args)
    with ResultsStore(out / "results.sqlite") as opened:
        return pgp_report.write_report(out, cfg, opened, sweep, study, train_info, record["data"], timings, **args)
