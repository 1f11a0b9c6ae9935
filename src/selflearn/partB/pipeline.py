"""The PGP experiment end to end (PGP slides 11-22): collect search-tree data, train PGP, SF-PGP and IGP,
evaluate all four planners against the number of simulations, run the data-size study, write the report.

``run_pipeline(PipelineConfig(out=...))`` does it all with the defaults below and writes, under ``out``:

    data/histories.npz                 the histories (one ``plan.history.HistoryBatch``), with their metadata
    models/{pgp,sf-pgp,igp}/           checkpoints (safetensors + config.json) and training curves (PNG)
    models/size<N>/{pgp,igp}/          the data-size study's models trained on the first N episodes
    results.sqlite                     every evaluation episode (kind ``plan_episode``; a rerun resumes)
    report.md, *.png, summary.json     the report (``partB.report``)

Each step skips what is already on disk (pass ``fresh=True`` to redo); a model retrained to other weights
is a new model to the store (results are keyed by the hash of the model's settings and weights,
``evaluator.model_hash``). The steps read top to bottom: ``run_pipeline`` calls ``collect_step``,
``train_step``, ``evaluate_step``, ``measure_guided_cost`` and ``report.write_report`` in turn; the job
configs and the jobs come from :mod:`selflearn.partB.evaluator`, which imports nothing of this module or
of the report, and the value checks from :mod:`selflearn.core.limits`.

Defaults are sized to finish within an hour on two CPU cores (``docs/results/pgp`` has the measured
time): 100 planning episodes of data at 100 simulations per step, data-size study on the first 10 and all
100 episodes (a study size above ``episodes``, e.g. ``data_sizes=(10, 100, 1000)``, collects the episodes
it needs as well, extending a shorter histories file by the next seeds; the main models train on the
first ``episodes``), evaluation at {1, 10, 20, 40, 60, 80, 100} simulations with 100 paired-seed
episodes per point (seeds 0..99; the collection uses seeds from 100000 so that no evaluation episode is
in the training data).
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
from selflearn.core.limits import MAX_SEED, check_seed, check_whole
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


def planner_params(domain: str, planner: str, params: dict[str, Any] | None = None) -> planning.POMCPOWParams:
    """The POMCPOW parameters ``planner`` evaluates with on ``domain``: the domain's own settings, then the
    planner's on that domain (``PLANNER_PARAMS``), then the user's ``params``."""
    own = PLANNER_PARAMS.get(domain, {}).get(planner, {})
    return planning.domain_params(domain, {**own, **(params or {})})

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
    seed: int = 0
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
        """A few-minute run for the README: 10 episodes of data, short training, 20 episodes at 3 budgets."""
        base = dict(out=out, episodes=10, data_sizes=(10,), eval_sims=(10, 40, 100), eval_episodes=20, study_sims=(),
                    train=dict(steps=300, eval_every=50), minutes_target=QUICK_MINUTES)
        base.update(over)
        return cls(**base)

    @property
    def data_episodes(self) -> int:
        """Planning episodes the histories file must hold: the main models' and the largest study size."""
        return max(self.episodes, *self.data_sizes) if self.data_sizes else self.episodes

    def episode_configs(self, planner: str, sims: Sequence[int], models: Path,
                        episodes: int | None = None) -> list[dict[str, Any]]:
        """The evaluation episodes of ``planner`` at ``sims`` (``evaluator.plan_configs``): paired seeds from
        ``eval_seed`` (``eval_episodes`` of them unless ``episodes``), the domain's POMCPOW settings with the
        planner's own on that domain (``planner_params``: c = 5 for PGP and SF-PGP on the fetching domains)
        under ``params``, a learned planner's model from the folder of model folders ``models``."""
        return planning.plan_configs(self.domain, planner, sims, self.eval_episodes if episodes is None else episodes,
                                     self.eval_seed, planner_params(self.domain, planner, self.params),
                                     models if planner in LEARNED else None)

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
                           ("--study-sims", self.study_sims), ("the trajectories' sims", [self.trajectory_sims])):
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
        for m in LEARNED:  # the training settings, here rather than in a worker after the collection
            train_config(m, self.train, self.reference, self.seed, self.domain)
        check_output_dir(self.out, "--out")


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


def train_step(cfg: PipelineConfig, models: Path, data_path: Path, log: Log) -> dict[str, Any]:
    """2. Training: every learned planner on the full data, the study's methods on each smaller size;
    a model already on disk is reused. Returns ``{"method@episodes": info}``."""
    from selflearn.pgp.checkpoint import WEIGHTS, is_complete

    jobs = [(m, cfg.episodes, models / m) for m in LEARNED if m in cfg.planners or m in cfg.study_methods]
    for n in cfg.data_sizes:
        if n != cfg.episodes:
            jobs += [(m, n, models / f"size{n}" / m) for m in cfg.study_methods]
    train_info: dict[str, Any] = {}
    todo = []
    for method, n, mdir in jobs:
        if not cfg.fresh and is_complete(mdir):
            log(f"train: reusing {mdir}")
            extra = json.loads((mdir / "config.json").read_text()).get("extra", {})
            train_info[f"{method}@{n}"] = dict(dir=str(mdir), method=method, episodes=n, **extra)
            continue
        if not cfg.fresh and (mdir / WEIGHTS).exists():
            log(f"train: {mdir} holds an unfinished save (stopped while it was written); training it again")
        todo.append(dict(data=str(data_path), episodes=n, method=method, out=str(mdir), train=cfg.train,
                         reference=cfg.reference, seed=cfg.seed))
    for info in _train_parallel(todo, cfg.workers, cfg.ray_address, cfg.progress):
        key = f"{info['method']}@{info['episodes']}"
        train_info[key] = info
        stop = "early stopping fired" if info["stopped_early"] else "reached the cap"
        log(f"train: {key} in {info['seconds']:.0f} s, best step {info['best_step']} of {info['steps_run']} run "
            f"(cap {info['steps_cap']}, {stop}), held-out accuracy "
            + ", ".join(f"{k} {v:.3f}" for k, v in info["heldout"].items() if k.startswith("acc"))
            + (f"; policy phase best step {info['policy_best_step']} of {info['policy_steps_run']}"
               if "policy_best_step" in info else ""))
    return train_info


def evaluate_step(cfg: PipelineConfig, models: Path, store: ResultsStore, log: Log,
                  ran: list[int] | None = None) -> tuple[list[dict], dict[int, list[dict]]]:
    """3. The sweep (every planner at every budget) and the data-size study (the study's methods on the
    models of each data size). Returns their configs; appends to ``ran`` how many episodes each run
    computed (0 when the store had them all)."""
    ran = [] if ran is None else ran
    executor = make_executor(cfg.workers, cfg.ray_address)
    sweep = [c for planner in cfg.planners for c in cfg.episode_configs(planner, cfg.eval_sims, models)]
    summary = planning.evaluate(store, sweep, executor, show_progress=cfg.progress, description="evaluate")
    ran.append(summary.ran)
    log(f"evaluate: {summary}")
    study: dict[int, list[dict]] = {}
    if cfg.study_sims:
        for n in cfg.data_sizes:
            root = models if n == cfg.episodes else models / f"size{n}"
            study[n] = [c for m in cfg.study_methods for c in cfg.episode_configs(m, cfg.study_sims, root)]
        all_study = [c for cs in study.values() for c in cs]
        summary = planning.evaluate(store, all_study, executor, show_progress=cfg.progress,
                                    description="data-size study")
        ran.append(summary.ran)
        log(f"data-size study: {summary}")
    return sweep, study


TIMINGS_FILE = "timings.json"
#: the guided-simulation cost measurement (``measure_guided_cost``), kept under ``out`` like the store
COST_FILE = "guided_cost.json"
#: episodes per planner and budget of the cost measurement (seeds eval_seed.., interleaved)
COST_EPISODES = 10


def measure_guided_cost(cfg: PipelineConfig, models: Path, log: Log, episodes: int = COST_EPISODES) -> dict[str, Any]:
    """The cost of a guided simulation against an unguided one, measured like for like: in this one
    process (no worker beside it), on the same seeds, the planners taking turns episode by episode (so
    a change in the machine's load falls on all of them alike), as CPU seconds (``time.process_time``,
    which a busy machine inflates far less than wall time) per simulation of the whole episode (the
    search plus the belief update and the environment step every planner shares). The sweep's figure is
    wall time per simulation, measured by parallel workers at different moments; it is kept beside this."""
    budgets = [s for s in cfg.eval_sims if s >= MIN_COMPARED_SIMS]
    planners = ["pomcpow"] + [p for p in cfg.planners if p in LEARNED]
    start = time.perf_counter()
    if not budgets or len(planners) < 2:  # no budget the comparisons read, or no guide to compare
        return dict(episodes=episodes, seeds=[cfg.eval_seed, cfg.eval_seed + episodes - 1], budgets=budgets, rows=[],
                    seconds=0.0)
    configs = {(p, s): cfg.episode_configs(p, [s], models, episodes) for p in planners for s in budgets}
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
    """Collect, train all three, evaluate, study data sizes, report. Returns the summary dict.

    Phase times are kept in ``timings.json`` under ``out``, so that a resumed run (or one that only
    regenerates the report) reports the time each phase took when it ran, not the seconds of reuse; the
    collection time is the one the histories file recorded."""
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
    t0 = time.perf_counter()
    n_models = sum(1 for _ in models.glob("**/model.safetensors")) if models.exists() else 0
    train_info = train_step(cfg, models, data_path, log)
    trained = sum(1 for _ in models.glob("**/model.safetensors")) > n_models or (cfg.fresh and bool(train_info))
    timings["train"], t0 = _phase_time(stored, "train", time.perf_counter() - t0, trained), time.perf_counter()
    atomic_write_text(out / TIMINGS_FILE, json.dumps({**stored, **timings}, indent=1))
    with ResultsStore(out / "results.sqlite") as store:
        ran = []
        sweep, study = evaluate_step(cfg, models, store, log, ran)
        timings["evaluate"] = _phase_time(stored, "evaluate", time.perf_counter() - t0, any(ran))
        timings["pipeline"] = timings["collect"] + timings["train"] + timings["evaluate"]
        atomic_write_text(out / TIMINGS_FILE, json.dumps({**stored, **timings}, indent=1))
        cost_path = out / COST_FILE
        if cost_path.exists() and not cfg.fresh and not any(ran):
            cost = json.loads(cost_path.read_text())
        else:  # measured after the evaluation, alone on the machine's share this run has
            cost = measure_guided_cost(cfg, models, log)
            atomic_write_text(cost_path, json.dumps(cost, indent=1))
        t0 = time.perf_counter()
        result = pgp_report.write_report(out, cfg, store, sweep, study, train_info, ds, timings, log=log,
                                         command=command, cost=cost)
    timings["report"] = time.perf_counter() - t0
    return result
