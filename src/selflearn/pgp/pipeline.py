"""The PGP pipeline end to end (SPEC B.3-B.9): collect search-tree data, train PGP, SF-PGP and IGP,
evaluate all four planners against the number of simulations, run the data-size study, write the report.

``run_pipeline(PipelineConfig(out=...))`` does it all with the defaults below and writes, under ``out``:

    data/histories.npz                 the dataset (``pgp.dataset``), with its metadata
    models/{pgp,sf-pgp,igp}/           checkpoints (safetensors + config.json) and training curves (PNG)
    models/size<N>/{pgp,igp}/          the data-size study's models trained on the first N episodes
    results.sqlite                     every evaluation episode (kind ``plan_episode``; a rerun resumes)
    report.md, *.png, summary.json     the report (``pgp.report``)

Each step skips what is already on disk (pass ``fresh=True`` to redo). Defaults are sized to finish
within an hour on two CPU cores (``docs/results/pgp`` has the measured time): 100 planning episodes of
data at 100 simulations per step, data-size study on the first 10 and all 100 episodes (1000 needs
``episodes=1000``, preferably with ``keep_failures`` < 1 to bound the file), evaluation at
{1, 10, 20, 40, 60, 80, 100} simulations with 100 paired-seed episodes per point (seeds 0..99; the
collection uses seeds from 100000 so that no evaluation episode is in the training data).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.errors import UserError
from selflearn.pgp.dataset import DatasetBuilder, HistoryDataset, collect_episode_job

EVAL_SIMS = (1, 10, 20, 40, 60, 80, 100)
PLANNERS = ("pomcpow", "igp", "sf-pgp", "pgp")
LEARNED = ("pgp", "sf-pgp", "igp")
COLLECT_SEED = 100_000


# ---- data collection --------------------------------------------------------------------------------
def collect(out_path: str | Path, episodes: int, sims: int = 100, seed: int = COLLECT_SEED, workers: int = 1,
            domain: str = "lightdark", params: dict[str, Any] | None = None, n_particles: int = 100,
            keep_failures: float = 1.0, ray_address: str | None = None, progress: bool = True) -> HistoryDataset:
    """Run ``episodes`` unguided POMCPOW episodes (seeds ``seed + i``) on the executor and save the dataset.

    Results come back in any order and are added in seed order, so the file does not depend on the
    number of workers.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from selflearn.experiments.executor import make_executor
    from selflearn.plan import get_domain
    from selflearn.plan.pomcpow import POMCPOWParams

    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    if not 0.0 < keep_failures <= 1.0:
        raise UserError(f"--keep-failures must be in (0, 1], got {keep_failures}")
    p = POMCPOWParams.from_dict({**(params or {}), "sims": sims})
    dom = get_domain(domain)
    model, _ = dom.sample_problem(np.random.default_rng(0))
    configs = [dict(domain=domain, seed=seed + i, planner="pomcpow", params=p.to_dict(), model=None,
                    n_particles=n_particles, keep_failures=keep_failures) for i in range(episodes)]
    executor = make_executor(workers, ray_address)
    blocks: dict[int, dict] = {}
    successes, start = 0, time.perf_counter()
    with Progress(TextColumn("[bold]collect"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("success {task.fields[succ]}"), TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                  disable=not progress) as bar:
        task = bar.add_task("collect", total=episodes, succ="-")
        for outcome in executor.map_unordered(collect_episode_job, configs):
            if outcome.error is not None:
                raise RuntimeError(f"collection episode seed {outcome.config['seed']} failed: {outcome.error}")
            blocks[outcome.config["seed"]] = outcome.result["block"]
            successes += bool(outcome.result["metrics"]["success"])
            bar.update(task, advance=1, succ=f"{successes}/{len(blocks)}")
    meta = dict(domain=domain, planner="pomcpow", params=p.to_dict(), n_particles=n_particles, first_seed=seed,
                episodes=episodes, keep_failures=keep_failures, horizon=int(model.horizon),
                action_low=np.asarray(model.action_low, float).tolist(), action_high=np.asarray(model.action_high, float).tolist(),
                collect_seconds=time.perf_counter() - start, executed_success_rate=successes / episodes)
    builder = DatasetBuilder(model.action_dim, model.obs_dim, len(np.atleast_1d(model.goal)), meta)
    for s in sorted(blocks):
        builder.add_episode_block(**blocks[s])
    ds = builder.build()
    ds.save(out_path)
    return ds


def uniform_action_sampler(domain: str = "lightdark"):
    """``sampler(n, rng) -> (n, act_dim)``: the domain's uniform action distribution (for the Q-weighted VAE)."""
    from selflearn.plan import get_domain

    model, _ = get_domain(domain).sample_problem(np.random.default_rng(0))
    batched = getattr(model, "sample_actions", None)

    def sampler(n: int, rng: np.random.Generator) -> np.ndarray:
        if batched is not None:
            return np.asarray(batched(n, rng), np.float32)
        return np.asarray([model.sample_action(rng) for _ in range(n)], np.float32).reshape(n, model.action_dim)

    return sampler


def train(ds: HistoryDataset, method: str, out_dir: str | Path, train_overrides: dict[str, Any] | None = None,
          reference: bool = False, seed: int = 0, progress: bool = True, dataset_path: str | None = None):
    """Train one method on ``ds`` into ``out_dir`` (``reference``: the reference code's sizes)."""
    from selflearn.pgp.train import TrainConfig, train_model

    over = dict(train_overrides or {})
    over.setdefault("seed", seed)
    cfg = TrainConfig.reference(method, **over) if reference else TrainConfig(method=method, **over)
    domain = ds.meta.get("domain", "lightdark")
    return train_model(ds, cfg, uniform_action_sampler(domain), out_dir=out_dir, progress=progress,
                       action_low=ds.meta.get("action_low"), action_high=ds.meta.get("action_high"),
                       dataset_path=dataset_path)


def model_fingerprint(model_dir: str | Path) -> str:
    """Hash of a checkpoint's files: part of each evaluation config, so a retrained model is re-evaluated."""
    h = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        h.update((Path(model_dir) / name).read_bytes())
    return h.hexdigest()[:16]


# ---- evaluation -------------------------------------------------------------------------------------
def eval_configs(planner: str, sims: Sequence[int], episodes: int, seed: int, model_dir: str | Path | None,
                 domain: str = "lightdark", params: dict[str, Any] | None = None, n_particles: int = 100) -> list[dict]:
    from selflearn.experiments import planning
    from selflearn.pgp.registry import register

    register()
    p = planning.parse_params(params or {})
    mdir = None
    if planner in LEARNED:
        from selflearn.pgp.checkpoint import resolve_model_dir

        mdir = str(resolve_model_dir(model_dir, planner))
    configs = planning.plan_configs(domain, planner, sims, episodes, seed, p, mdir, n_particles)
    if mdir is not None:
        fp = model_fingerprint(mdir)
        for c in configs:
            c["model_sha"] = fp
    return configs


def run_evaluation(store, configs: list[dict], workers: int = 1, ray_address: str | None = None,
                   description: str = "planning episodes", progress: bool | None = None):
    from selflearn.experiments import planning
    from selflearn.experiments.executor import make_executor
    from selflearn.experiments.grid import run_grid
    from selflearn.pgp.registry import plan_episode_job

    return run_grid(store, planning.KIND, configs, plan_episode_job, make_executor(workers, ray_address),
                    description=description, show_progress=progress)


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


def run_pipeline(cfg: PipelineConfig, log=print, command: str | None = None) -> dict[str, Any]:
    """Collect, train all three, evaluate, study data sizes, report. Returns the summary dict."""
    import torch

    from selflearn.experiments.store import ResultsStore
    from selflearn.pgp import report

    torch.set_num_threads(1)
    for n in cfg.data_sizes:
        if n > cfg.episodes or n < 1:
            raise UserError(f"data size {n} must be between 1 and --episodes {cfg.episodes}")
    for p in cfg.planners:
        if p not in PLANNERS:
            raise UserError(f"unknown planner {p!r}; choose from: {', '.join(PLANNERS)}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    # 1. data
    data_path = out / "data" / "histories.npz"
    t0 = time.perf_counter()
    if data_path.exists() and not cfg.fresh:
        ds = HistoryDataset.load(data_path)
        if ds.n_episodes < cfg.episodes:
            raise UserError(f"{data_path} holds {ds.n_episodes} episodes, fewer than --episodes {cfg.episodes}; "
                            "rerun with --fresh")
        log(f"data: reusing {data_path} ({ds.summary()})")
    else:
        log(f"data: collecting {cfg.episodes} unguided POMCPOW episodes at {cfg.collect_sims} simulations per step")
        ds = collect(data_path, cfg.episodes, cfg.collect_sims, COLLECT_SEED, cfg.workers, cfg.domain, cfg.params,
                     keep_failures=cfg.keep_failures, ray_address=cfg.ray_address, progress=cfg.progress)
        log(f"data: {ds.summary()}")
    timings["collect"] = time.perf_counter() - t0

    # 2. training: all three on the full data, the study's methods on each smaller size
    t0 = time.perf_counter()
    models = out / "models"
    jobs = [(m, cfg.episodes, models / m) for m in LEARNED if m in cfg.planners or m in cfg.study_methods]
    for n in cfg.data_sizes:
        if n != cfg.episodes:
            jobs += [(m, n, models / f"size{n}" / m) for m in cfg.study_methods]
    train_info: dict[str, Any] = {}
    todo = []
    for method, n, mdir in jobs:
        key = f"{method}@{n}"
        if (mdir / "model.safetensors").exists() and not cfg.fresh:
            log(f"train: reusing {mdir}")
            info = json.loads((mdir / "config.json").read_text())
            train_info[key] = dict(dir=str(mdir), method=method, episodes=n)
            train_info[key].update(info.get("extra", {}))
            continue
        todo.append(dict(data=str(data_path), episodes=n, method=method, out=str(mdir), train=cfg.train,
                         reference=cfg.reference, seed=cfg.seed))
    for info in _train_parallel(todo, cfg.workers, cfg.ray_address, cfg.progress):
        key = f"{info['method']}@{info['episodes']}"
        train_info[key] = info
        log(f"train: {key} in {info['seconds']:.0f} s, best step {info['best_step']}, held-out accuracy "
            + ", ".join(f"{k} {v:.3f}" for k, v in info["heldout"].items() if k.startswith("acc")))
    timings["train"] = time.perf_counter() - t0

    # 3. evaluation sweep and data-size study
    t0 = time.perf_counter()
    store = ResultsStore(out / "results.sqlite")
    sweep: list[dict] = []
    for planner in cfg.planners:
        sweep += eval_configs(planner, cfg.eval_sims, cfg.eval_episodes, cfg.eval_seed,
                              models if planner in LEARNED else None, cfg.domain, cfg.params)
    summary = run_evaluation(store, sweep, cfg.workers, cfg.ray_address, "evaluate", cfg.progress)
    log(f"evaluate: {summary}")
    study: dict[int, list[dict]] = {}
    if cfg.study_sims:
        for n in cfg.data_sizes:
            root = models if n == cfg.episodes else models / f"size{n}"
            study[n] = []
            for m in cfg.study_methods:
                study[n] += eval_configs(m, cfg.study_sims, cfg.eval_episodes, cfg.eval_seed, root, cfg.domain, cfg.params)
        all_study = [c for cs in study.values() for c in cs]
        summary = run_evaluation(store, all_study, cfg.workers, cfg.ray_address, "data-size study", cfg.progress)
        log(f"data-size study: {summary}")
    timings["evaluate"] = time.perf_counter() - t0
    timings["pipeline"] = time.perf_counter() - t_all

    # 4. report
    t0 = time.perf_counter()
    result = report.write_report(out, cfg, store, sweep, study, train_info, ds, timings, log=log, command=command)
    timings["report"] = time.perf_counter() - t0
    store.close()
    return result


def train_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: train one method on the first ``episodes`` episodes of a dataset file."""
    ds = HistoryDataset.load(config["data"])
    if config["episodes"] < ds.n_episodes:
        ds = ds.subset_episodes(config["episodes"])
    res = train(ds, config["method"], config["out"], config.get("train"), config.get("reference", False),
                config.get("seed", 0), progress=False, dataset_path=config["data"])
    _add_extra(Path(config["out"]), seconds=res.seconds)
    return dict(dir=config["out"], method=config["method"], episodes=config["episodes"], best_step=res.best_step,
                heldout=res.heldout, seconds=res.seconds)


def _train_parallel(configs: list[dict[str, Any]], workers: int, ray_address: str | None, progress: bool):
    """Train several models at once on the executor (one torch thread each), with a progress bar over models."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from selflearn.experiments.executor import make_executor

    if not configs:
        return
    executor = make_executor(min(workers, len(configs)), ray_address)
    with Progress(TextColumn("[bold]train models"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                  TimeElapsedColumn(), disable=not progress) as bar:
        task = bar.add_task("train", total=len(configs), last="")
        for outcome in executor.map_unordered(train_job, configs):
            if outcome.error is not None:
                raise RuntimeError(f"training {outcome.config['method']} on {outcome.config['episodes']} episodes failed: "
                                   f"{outcome.error}")
            bar.update(task, advance=1, last=f"done: {outcome.config['method']}@{outcome.config['episodes']}")
            yield outcome.result


def _add_extra(mdir: Path, **values: Any) -> None:
    path = Path(mdir) / "config.json"
    cfg = json.loads(path.read_text())
    cfg.setdefault("extra", {}).update(values)
    path.write_text(json.dumps(cfg, indent=2, default=str))
