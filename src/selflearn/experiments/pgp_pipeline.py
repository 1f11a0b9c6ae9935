"""The PGP experiment end to end (SPEC B.3-B.9): collect search-tree data, train PGP, SF-PGP and IGP,
evaluate all four planners against the number of simulations, run the data-size study, write the report.

``run_pipeline(PipelineConfig(out=...))`` does it all with the defaults below and writes, under ``out``:

    data/histories.npz                 the histories (one ``plan.history.HistoryBatch``), with their metadata
    models/{pgp,sf-pgp,igp}/           checkpoints (safetensors + config.json) and training curves (PNG)
    models/size<N>/{pgp,igp}/          the data-size study's models trained on the first N episodes
    results.sqlite                     every evaluation episode (kind ``plan_episode``; a rerun resumes)
    report.md, *.png, summary.json     the report (``experiments.pgp_report``)

Each step skips what is already on disk (pass ``fresh=True`` to redo); a model retrained into the same
folder is a new model to the store (results are keyed by the hash of its files). Defaults are sized to
finish within an hour on two CPU cores (``docs/results/pgp`` has the measured time): 100 planning
episodes of data at 100 simulations per step, data-size study on the first 10 and all 100 episodes
(1000 needs ``episodes=1000``, preferably with ``keep_failures`` < 1 to bound the file), evaluation at
{1, 10, 20, 40, 60, 80, 100} simulations with 100 paired-seed episodes per point (seeds 0..99; the
collection uses seeds from 100000 so that no evaluation episode is in the training data).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.errors import UserError
from selflearn.experiments import pgp_report, planning
from selflearn.experiments.pgp_report import LEARNED
from selflearn.experiments.executor import make_executor
from selflearn.experiments.store import ResultsStore
from selflearn.fileio import atomic_write_text, check_output_dir, check_output_file
from selflearn.limits import check_seed
from selflearn.plan import get_domain
from selflearn.plan.history import HistoryBatch
from selflearn.plan.pomcpow import POMCPOWParams
from selflearn.progress import progress as progress_bar

EVAL_SIMS = (1, 10, 20, 40, 60, 80, 100)
#: the planners of the paper's comparison
PLANNERS = ("pomcpow", "igp", "sf-pgp", "pgp")
COLLECT_SEED = 100_000

Log = Callable[[str], None]


# ---- data collection --------------------------------------------------------------------------------
def collect(out_path: str | Path, episodes: int, sims: int = 100, seed: int = COLLECT_SEED, workers: int = 1,
            domain: str = "lightdark", params: dict[str, Any] | None = None,
            n_particles: int = planning.DEFAULT_PARTICLES, keep_failures: float = 1.0,
            ray_address: str | None = None, progress: bool = True) -> HistoryBatch:
    """Run ``episodes`` unguided POMCPOW episodes (seeds ``seed + i``) on the executor and save their
    histories (executed and simulated) as one file. Results come back in any order and are joined in
    seed order, so the file does not depend on the number of workers."""
    planning.check_counts(episodes=episodes, sims=sims, particles=n_particles, workers=workers)
    check_seed(seed, "--seed", count=episodes)
    planning.check_fraction("keep-failures", keep_failures)
    check_output_file(out_path, "dataset file")
    p = POMCPOWParams.from_dict({**(params or {}), "sims": sims})
    model, _ = get_domain(domain).sample_problem(np.random.default_rng(0))
    configs = [dict(domain=domain, seed=seed + i, planner="pomcpow", params=p.to_dict(), model=None,
                    n_particles=n_particles, keep_failures=keep_failures) for i in range(episodes)]
    batches: dict[int, HistoryBatch] = {}
    successes, start = 0, time.perf_counter()
    with progress_bar("collect", total=episodes, enabled=progress) as bar:
        for outcome in make_executor(workers, ray_address).map_unordered(planning.collect_job, configs):
            if outcome.error is not None:
                raise RuntimeError(f"collection episode seed {outcome.config['seed']} failed: {outcome.error}")
            batches[outcome.config["seed"]] = outcome.result["histories"]
            successes += bool(outcome.result["metrics"]["success"])
            bar.advance(1, info=f"success {successes}/{len(batches)}")
    meta = dict(domain=domain, planner="pomcpow", params=p.to_dict(), n_particles=n_particles, first_seed=seed,
                episodes=episodes, keep_failures=keep_failures, horizon=int(model.horizon),
                obs_image=list(getattr(model, "observation_image", ()) or ()),
                action_low=np.asarray(model.action_low, float).tolist(),
                action_high=np.asarray(model.action_high, float).tolist(),
                collect_seconds=time.perf_counter() - start, executed_success_rate=successes / episodes)
    histories = HistoryBatch.concat([batches[s] for s in sorted(batches)], meta=meta)
    histories.save(out_path)
    return histories


def uniform_action_sampler(domain: str = "lightdark"):
    """``sampler(n, rng) -> (n, act_dim)``: the domain's uniform action distribution (for the Q-weighted VAE)."""
    model, _ = get_domain(domain).sample_problem(np.random.default_rng(0))
    batched = getattr(model, "sample_actions", None)

    def sampler(n: int, rng: np.random.Generator) -> np.ndarray:
        if batched is not None:
            return np.asarray(batched(n, rng), np.float32)
        return np.asarray([model.sample_action(rng) for _ in range(n)], np.float32).reshape(n, model.action_dim)

    return sampler


def train_config(method: str, train_overrides: dict[str, Any] | None = None, reference: bool = False, seed: int = 0):
    """The validated ``TrainConfig`` of one method (``reference``: the reference code's sizes)."""
    from selflearn.pgp.train import TrainConfig

    over = dict(train_overrides or {})
    over.setdefault("seed", seed)
    check_seed(over["seed"], "--seed")
    return TrainConfig.reference(method, **over) if reference else TrainConfig(method=method, **over)


def train(ds: HistoryBatch, method: str, out_dir: str | Path, train_overrides: dict[str, Any] | None = None,
          reference: bool = False, seed: int = 0, progress: bool = True, dataset_path: str | None = None):
    """Train one method on ``ds`` into ``out_dir`` (``reference``: the reference code's sizes)."""
    from selflearn.pgp.train import train_model

    cfg = train_config(method, train_overrides, reference, seed)
    return train_model(ds, cfg, uniform_action_sampler(ds.meta.get("domain", "lightdark")), out_dir=out_dir,
                       progress=progress, action_low=ds.meta.get("action_low"),
                       action_high=ds.meta.get("action_high"), dataset_path=dataset_path)


def train_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: train one method on the first ``episodes`` episodes of a histories file."""
    ds = HistoryBatch.load(config["data"])
    if config["episodes"] < ds.n_episodes:
        ds = ds.subset_episodes(config["episodes"])
    res = train(ds, config["method"], config["out"], config.get("train"), config.get("reference", False),
                config.get("seed", 0), progress=False, dataset_path=config["data"])
    _add_extra(Path(config["out"]), seconds=res.seconds)
    return dict(dir=config["out"], method=config["method"], episodes=config["episodes"], best_step=res.best_step,
                heldout=res.heldout, seconds=res.seconds)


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


def _add_extra(mdir: Path, **values: Any) -> None:
    path = Path(mdir) / "config.json"
    cfg = json.loads(path.read_text())
    cfg.setdefault("extra", {}).update(values)
    atomic_write_text(path, json.dumps(cfg, indent=2, default=str))


# ---- evaluation -------------------------------------------------------------------------------------
def eval_configs(planner: str, sims: Sequence[int], episodes: int, seed: int, model_dir: str | Path | None,
                 domain: str = "lightdark", params: dict[str, Any] | None = None,
                 n_particles: int = planning.DEFAULT_PARTICLES) -> list[dict]:
    """The evaluation episodes of one planner (a learned one from ``model_dir``, a model folder or a
    folder of them), keyed by the hash of its model."""
    return planning.plan_configs(domain, planner, sims, episodes, seed, planning.parse_params(params or {}),
                                 None if model_dir is None else str(model_dir), n_particles)


def run_evaluation(store: ResultsStore, configs: list[dict], workers: int = 1, ray_address: str | None = None,
                   description: str = "planning episodes", progress: bool | None = None):
    return planning.evaluate(store, configs, make_executor(workers, ray_address), show_progress=progress,
                             description=description)


# ---- the whole pipeline -----------------------------------------------------------------------------
@dataclass
class PipelineConfig:
    out: str = "results/pgp"
    domain: str = "lightdark"
    episodes: int = 100  # planning episodes of data (the largest data size)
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

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def quick(cls, out: str = "results/pgp-quick", **over: Any) -> "PipelineConfig":
        """A few-minute run for the README: 10 episodes of data, short training, 20 episodes at 3 budgets."""
        base = dict(out=out, episodes=10, data_sizes=(10,), eval_sims=(10, 40, 100), eval_episodes=20, study_sims=(),
                    train=dict(steps=300, eval_every=50))
        base.update(over)
        return cls(**base)

    def check(self) -> None:
        """Every setting that can be wrong, refused before any work starts."""
        planning.check_counts(episodes=self.episodes, sims=self.collect_sims, eval_episodes=self.eval_episodes,
                              workers=self.workers, **{k: v for k, v in self.train.items() if k == "steps"})
        planning.check_fraction("keep-failures", self.keep_failures)
        check_seed(self.eval_seed, "--seed", count=self.eval_episodes)
        for n in self.data_sizes:
            if not 1 <= n <= self.episodes:
                raise UserError(f"--data-sizes {n} must be between 1 and --episodes {self.episodes}")
        for p in (*self.planners, *self.study_methods):
            entry = planning.PLANNERS.get(p)  # unknown: one UserError with the choices
            if entry.info.get("needs_model") and p not in LEARNED:
                raise UserError(f"planner {p!r} needs a model this pipeline cannot train; choose from: "
                                f"{', '.join(PLANNERS)}")
        check_output_dir(self.out, "--out")


def collect_step(cfg: PipelineConfig, data_path: Path, log: Log) -> HistoryBatch:
    """1. The data: reuse the file when it holds enough episodes, else collect it."""
    if data_path.exists() and not cfg.fresh:
        ds = HistoryBatch.load(data_path)
        if ds.n_episodes < cfg.episodes:
            raise UserError(f"{data_path} holds {ds.n_episodes} episodes, fewer than --episodes {cfg.episodes}; "
                            "rerun with --fresh")
        log(f"data: reusing {data_path} ({ds.summary()})")
        return ds
    log(f"data: collecting {cfg.episodes} unguided POMCPOW episodes at {cfg.collect_sims} simulations per step")
    ds = collect(data_path, cfg.episodes, cfg.collect_sims, COLLECT_SEED, cfg.workers, cfg.domain, cfg.params,
                 keep_failures=cfg.keep_failures, ray_address=cfg.ray_address, progress=cfg.progress)
    log(f"data: {ds.summary()}")
    return ds


def train_step(cfg: PipelineConfig, models: Path, data_path: Path, log: Log) -> dict[str, Any]:
    """2. Training: every learned planner on the full data, the study's methods on each smaller size;
    a model already on disk is reused. Returns ``{"method@episodes": info}``."""
    jobs = [(m, cfg.episodes, models / m) for m in LEARNED if m in cfg.planners or m in cfg.study_methods]
    for n in cfg.data_sizes:
        if n != cfg.episodes:
            jobs += [(m, n, models / f"size{n}" / m) for m in cfg.study_methods]
    train_info: dict[str, Any] = {}
    todo = []
    for method, n, mdir in jobs:
        if (mdir / "model.safetensors").exists() and not cfg.fresh:
            log(f"train: reusing {mdir}")
            extra = json.loads((mdir / "config.json").read_text()).get("extra", {})
            train_info[f"{method}@{n}"] = dict(dir=str(mdir), method=method, episodes=n, **extra)
            continue
        todo.append(dict(data=str(data_path), episodes=n, method=method, out=str(mdir), train=cfg.train,
                         reference=cfg.reference, seed=cfg.seed))
    for info in _train_parallel(todo, cfg.workers, cfg.ray_address, cfg.progress):
        key = f"{info['method']}@{info['episodes']}"
        train_info[key] = info
        log(f"train: {key} in {info['seconds']:.0f} s, best step {info['best_step']}, held-out accuracy "
            + ", ".join(f"{k} {v:.3f}" for k, v in info["heldout"].items() if k.startswith("acc")))
    return train_info


def evaluate_step(cfg: PipelineConfig, models: Path, store: ResultsStore,
                  log: Log) -> tuple[list[dict], dict[int, list[dict]]]:
    """3. The sweep (every planner at every budget) and the data-size study (the study's methods on the
    models of each data size). Returns their configs."""
    sweep: list[dict] = []
    for planner in cfg.planners:
        sweep += eval_configs(planner, cfg.eval_sims, cfg.eval_episodes, cfg.eval_seed,
                              models if planner in LEARNED else None, cfg.domain, cfg.params)
    log(f"evaluate: {run_evaluation(store, sweep, cfg.workers, cfg.ray_address, 'evaluate', cfg.progress)}")
    study: dict[int, list[dict]] = {}
    if cfg.study_sims:
        for n in cfg.data_sizes:
            root = models if n == cfg.episodes else models / f"size{n}"
            study[n] = [c for m in cfg.study_methods
                        for c in eval_configs(m, cfg.study_sims, cfg.eval_episodes, cfg.eval_seed, root, cfg.domain,
                                              cfg.params)]
        all_study = [c for cs in study.values() for c in cs]
        log(f"data-size study: {run_evaluation(store, all_study, cfg.workers, cfg.ray_address, 'data-size study', cfg.progress)}")
    return sweep, study


def run_pipeline(cfg: PipelineConfig, log: Log = print, command: str | None = None) -> dict[str, Any]:
    """Collect, train all three, evaluate, study data sizes, report. Returns the summary dict."""
    import torch

    torch.set_num_threads(1)
    cfg.check()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data_path, models = out / "data" / "histories.npz", out / "models"
    timings: dict[str, float] = {}
    t_all = t0 = time.perf_counter()
    ds = collect_step(cfg, data_path, log)
    timings["collect"], t0 = time.perf_counter() - t0, time.perf_counter()
    train_info = train_step(cfg, models, data_path, log)
    timings["train"], t0 = time.perf_counter() - t0, time.perf_counter()
    with ResultsStore(out / "results.sqlite") as store:
        sweep, study = evaluate_step(cfg, models, store, log)
        timings["evaluate"] = time.perf_counter() - t0
        timings["pipeline"] = time.perf_counter() - t_all
        t0 = time.perf_counter()
        result = pgp_report.write_report(out, cfg, store, sweep, study, train_info, ds, timings, log=log,
                                         command=command)
    timings["report"] = time.perf_counter() - t0
    return result
