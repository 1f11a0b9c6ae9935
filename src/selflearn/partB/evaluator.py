"""The planning evaluator (PGP slides 17-22): paired-seed episodes per planner and simulation budget.

Domains and planners come from the registries of :mod:`selflearn.plan.registry`; this layer tells them
to discover the modules of ``selflearn.envs`` (domains) and ``selflearn.pgp`` (the learned guides), so
a new domain or guide file there is found without editing a list, in this process and in every worker
process (a worker unpickles a job function of this module, which runs the two ``discover`` calls).
``module:Name`` references name a user's domain class or guide factory from outside the package.

* ``plan_configs`` -> one job config per (simulation budget, episode seed), keyed in the results store
  by domain, planner, POMCPOW parameters, the hash of what the model is (``model_hash``: a learned
  guide's settings and weights, never its path or the run that trained it, so a model retrained to other
  weights is a new model and the same training again is the same one) and seed. ``evaluate`` runs them
  through ``run_grid`` (kind ``plan_episode``; a sweep resumes where it stopped), first adopting the
  episodes a store holds under the model's earlier key (the hash of its files, the key before
  ``model_identity``); ``summarise`` turns stored episodes into one row per budget with standard errors.
* ``plan_episode_job`` (one evaluation episode -> its metrics) and ``collect_job`` (one episode with
  every simulated history recorded -> a :class:`~selflearn.plan.history.HistoryBatch`) are executor jobs.
* ``plot_sweep`` (success rate and steps against simulations) and ``plot_trajectory`` (the true path and
  belief particles; on light-dark with the light band and the goal disk).

Episode seeds are ``seed + i`` for i < episodes, the same for every planner and budget (paired).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.runs.store import ResultsStore, config_key
from selflearn.core.figures import new_figure, save_figure
from selflearn.core.limits import check_seed
from selflearn.plan import get_domain
from selflearn.plan.episode import EpisodeResult, run_episode
from selflearn.plan.history import HistoryBatch
from selflearn.plan.pomcpow import POMCPOWParams
from selflearn.plan.registry import DOMAINS, PLANNERS
from selflearn.core.registry import Entry

DOMAINS.discover("selflearn.envs")
PLANNERS.discover("selflearn.pgp")

KIND = "plan_episode"
DEFAULT_STORE = Path("results") / "partB.sqlite"
SWEEP_SIMS = (1, 10, 20, 40, 60, 80, 100, 1000)
DEFAULT_PARTICLES = 100

#: model hash -> model folder, for the models this (driver) process has seen in ``plan_configs``; the
#: store keys hold the hash, and ``evaluate`` hands the folder to the workers beside the config
_MODEL_DIRS: dict[str, str] = {}
#: model hash -> the same model's earlier key (the hash of its files), where the two differ
_EARLIER_HASHES: dict[str, str] = {}


# ---- planners and models ----------------------------------------------------------------------------
def check_planner(name: str, model_dir: str | Path | None, validate: bool = False) -> Entry:
    """The planner's registry entry; an unknown name, a learned planner without --model, or
    (``validate``) a model that does not load is one UserError."""
    entry = PLANNERS.get(name)
    if entry.info.get("needs_model", False):
        if not model_dir:
            raise UserError(f"planner {name!r} is learned and needs --model DIR (a folder made by 'selflearn pgp train')")
        if not Path(model_dir).exists():
            raise UserError(f"--model {str(model_dir)!r} does not exist; train one with 'selflearn pgp train'")
        if validate and entry.info.get("validate") is not None:
            entry.info["validate"](name, str(model_dir))
    return entry


def model_hash(entry: Entry, model_dir: str | Path) -> str:
    """SHA-256 (16 hex digits) of what the model is: the planner's ``model_identity`` bytes if it has one,
    else the hash of its files (``files_hash``)."""
    identity = entry.info.get("model_identity")
    if identity is not None:
        return hashlib.sha256(identity(entry.name, str(model_dir))).hexdigest()[:16]
    return files_hash(entry, model_dir)


def files_hash(entry: Entry, model_dir: str | Path) -> str:
    """SHA-256 (16 hex digits) of the files of the planner's ``model_files`` if it names them, else of
    every file under ``model_dir``; the relative names are hashed with the contents. (A learned guide's
    stored results were keyed by this before it had a ``model_identity``.)"""
    base = Path(model_dir)
    pick = entry.info.get("model_files")
    files = [Path(f) for f in pick(entry.name, str(model_dir))] if pick is not None else (
        sorted(p for p in base.rglob("*") if p.is_file()) if base.is_dir() else [base])
    h = hashlib.sha256()
    for f in sorted(files):
        name = f.relative_to(base) if base.is_dir() and f.is_relative_to(base) else Path(f.name)
        h.update(str(name).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def make_guide(config: dict[str, Any], domain: Any, params: POMCPOWParams) -> Any:
    """The guide of a job config (its planner's factory, with the model folder when it has one)."""
    model_dir = config.get("model_dir")
    if config.get("model") is not None and model_dir is None:
        model_dir = _MODEL_DIRS.get(config["model"])
        if model_dir is None:
            raise UserError(f"no model folder known for model {config['model']!r}; build the configs with plan_configs")
    return check_planner(config["planner"], model_dir).obj(domain, params, model_dir)


def parse_params(pairs: Sequence[str] | dict[str, Any] | None, sims: int | None = None) -> POMCPOWParams:
    """``['c=10', 'k_o=2']`` (or a dict) plus ``sims`` -> validated POMCPOWParams (bad input: UserError)."""
    d: dict[str, Any] = {}
    if isinstance(pairs, dict):
        d.update(pairs)
    else:
        for p in pairs or ():
            if "=" not in p:
                raise UserError(f"malformed parameter {p!r}; write NAME=VALUE, e.g. c=10")
            k, v = p.split("=", 1)
            d[k.strip()] = v
    if sims is not None:
        d["sims"] = sims
    return POMCPOWParams.from_dict(d)


def with_domain_defaults(domain: str, params: dict[str, Any] | None) -> dict[str, Any]:
    """``params`` over the domain's own POMCPOW settings (``domain_defaults``): what the pipeline's
    collection and evaluation run, as ``selflearn plan`` does (the user's keys win)."""
    return {**(DOMAINS.get(domain).info.get("pomcpow_defaults") or {}), **(params or {})}


def domain_defaults(domain: str) -> list[str]:
    """The domain's own POMCPOW settings (registry info ``pomcpow_defaults``) as NAME=VALUE pairs, to be
    given before the user's ``--param`` pairs (which override them); [] for a domain without any."""
    defaults = DOMAINS.get(domain).info.get("pomcpow_defaults") or {}
    return [f"{k}={v}" for k, v in defaults.items()]


def world_options(domain: str, world: str | None) -> dict[str, Any]:
    """The problem options that make ``domain``'s executed episodes run in ``world``: {} for its default
    (the first of the registry info ``worlds``; a domain without that info runs only in its
    ``analytic`` model), ``{"world": world}`` otherwise. Another world is one UserError naming the
    domains that offer it."""
    worlds = tuple(DOMAINS.get(domain).info.get("worlds") or ("analytic",))
    if world is None or world == worlds[0]:
        return {}
    if world not in worlds:
        offer = [n for n in DOMAINS.names() if world in (DOMAINS.get(n).info.get("worlds") or ("analytic",))]
        if not offer:
            raise UserError(f"--world {world}: unknown world; domain {domain!r} executes its episodes in "
                            f"{' or '.join(worlds)}")
        raise UserError(f"--world {world}: domain {domain!r} executes its episodes in {' or '.join(worlds)} only; "
                        f"--world {world} applies to {', '.join(offer)}")
    return {"world": world}


def check_counts(**counts: int) -> None:
    """Each named count (``episodes=3``) must be an integer >= 1: one UserError naming the flag."""
    for name, n in counts.items():
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise UserError(f"--{name.replace('_', '-')} must be >= 1, got {n!r}")


def check_fraction(name: str, value: float) -> float:
    """A share in (0, 1], e.g. --keep-failures; anything else (NaN included) is one UserError."""
    if not (isinstance(value, (int, float)) and 0.0 < value <= 1.0):
        raise UserError(f"--{name} must be in (0, 1], got {value!r}")
    return float(value)


# ---- jobs -------------------------------------------------------------------------------------------
def plan_configs(domain: str, planner: str, sims: Sequence[int], episodes: int, seed: int = 0,
                 params: POMCPOWParams | None = None, model_dir: str | Path | None = None,
                 n_particles: int = DEFAULT_PARTICLES, world: str | None = None) -> list[dict[str, Any]]:
    """One job per (budget, episode): keyed by domain, planner, params (sims included), model hash, seed,
    and the executed world when it is not the domain's default (``world_options``)."""
    DOMAINS.get(domain)
    problem = world_options(domain, world)
    entry = check_planner(planner, model_dir, validate=True)
    if model_dir is not None and entry.info.get("check_domain") is not None:
        entry.info["check_domain"](planner, str(model_dir), domain)   # a model of another domain: one UserError
    check_counts(episodes=episodes, particles=n_particles)
    check_seed(seed, "--seed", count=episodes)
    model = None
    if model_dir is not None and not entry.info.get("needs_model", False):
        raise UserError(f"planner {planner!r} takes no --model; only a learned planner does "
                        f"({', '.join(PLANNERS.names(needs_model=True))})")
    if entry.info.get("needs_model", False):
        model = model_hash(entry, model_dir)
        _MODEL_DIRS[model] = str(model_dir)
        if entry.info.get("model_identity") is not None and entry.info.get("model_files") is not None:
            earlier = files_hash(entry, model_dir)
            if earlier != model:
                _EARLIER_HASHES[model] = earlier
    base = (params or POMCPOWParams()).to_dict()
    out = []
    for n in sims:
        p = POMCPOWParams.from_dict({**base, "sims": n}).to_dict()
        for i in range(episodes):
            out.append({"domain": domain, "planner": planner, "params": p, "model": model,
                        "n_particles": int(n_particles), "seed": int(seed) + i}
                       | ({"problem_options": problem} if problem else {}))
    return out


def _episode_from_config(config: dict[str, Any], record: bool = False, keep_beliefs: bool = False) -> EpisodeResult:
    domain = get_domain(config["domain"])
    params = POMCPOWParams.from_dict(config["params"])
    return run_episode(domain, int(config["seed"]), params, make_guide(config, domain, params),
                       int(config.get("n_particles", DEFAULT_PARTICLES)), record=record, keep_beliefs=keep_beliefs,
                       problem_options=config.get("problem_options"))


def plan_episode_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: one evaluation episode -> its metrics (and the true path, for plots)."""
    return _episode_from_config(config).metrics()


def collect_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: one episode (default: unguided POMCPOW) recording every simulated history.

    ``config``: ``domain``, ``seed``, optional ``planner`` (default pomcpow), ``params``, ``model``
    (a hash from ``plan_configs``) or ``model_dir``, ``n_particles``, ``keep_failures`` (the share of
    failure histories kept, seeded by the episode; success histories and the executed episode always
    stay). Returns ``{"metrics": ..., "histories": HistoryBatch}``: the executed episode first, then
    the kept simulated histories.
    """
    config = {"planner": "pomcpow", "params": POMCPOWParams().to_dict(), "model": None,
              "n_particles": DEFAULT_PARTICLES, "keep_failures": 1.0, **config}
    keep_failures = check_fraction("keep-failures", config["keep_failures"])
    ep = _episode_from_config(config, record=True)
    histories = HistoryBatch.concat([ep.executed_batch(), ep.simulated])
    if keep_failures < 1.0:
        rng = np.random.default_rng(int(config["seed"]))
        histories = histories.select(histories.executed | histories.success
                                     | (rng.random(len(histories)) < keep_failures))
    metrics = {k: v for k, v in ep.metrics().items() if k != "path"}
    return {"metrics": metrics, "histories": histories}


class _WithModelDirs:
    """An executor that adds each config's model folder (``model_dir``) to the job it runs and hands
    back outcomes with the config as the store keys it (the model's hash, no path)."""

    def __init__(self, executor: Any):
        self.executor = executor

    def __getattr__(self, name: str) -> Any:  # workers, max_in_flight, ... of the wrapped executor
        return getattr(self.executor, name)

    def map_unordered(self, fn: Any, configs: Iterable[dict[str, Any]]) -> Iterator[Any]:
        jobs = [dict(c, model_dir=_MODEL_DIRS.get(c["model"])) if c.get("model") else c for c in configs]
        for outcome in self.executor.map_unordered(fn, jobs):
            yield replace(outcome, config={k: v for k, v in outcome.config.items() if k != "model_dir"})


def adopt_earlier_keys(store: ResultsStore, configs: Sequence[dict[str, Any]]) -> int:
    """Store under its config's key every episode of ``configs`` that the store holds only under its
    model's earlier key (the hash of the model's files, before the learned guides keyed their results by
    ``model_identity``), so that a store made before that change is resumed, not computed again. The
    earlier rows stay as they are. Returns how many episodes were adopted."""
    todo = [c for c in configs if c.get("model") in _EARLIER_HASHES]
    if not todo:
        return 0
    finished = store.finished_keys(KIND)
    earlier = {r["key"]: r for r in store.rows(KIND)} if finished else {}
    adopted = 0
    for c in todo:
        if config_key(c) in finished:
            continue
        row = earlier.get(config_key(dict(c, model=_EARLIER_HASHES[c["model"]])))
        if row is not None:
            store.put(KIND, c, row["result"], seconds=row["seconds"])
            finished.add(config_key(c))
            adopted += 1
    return adopted


def evaluate(store: ResultsStore, configs: Sequence[dict[str, Any]], executor: Any, show_progress: bool | None = None,
             description: str = "planning episodes"):
    """Run the episode configs (skipping those already stored, under their key or their model's earlier
    one: ``adopt_earlier_keys``) -> GridSummary."""
    from selflearn.runs.grid import run_grid

    adopt_earlier_keys(store, configs)
    return run_grid(store, KIND, configs, plan_episode_job, _WithModelDirs(executor), description=description,
                    show_progress=show_progress)


# ---- summaries --------------------------------------------------------------------------------------
def _mean_se(x: Sequence[float]) -> tuple[float, float]:
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return float("nan"), float("nan")
    se = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else 0.0
    return float(x.mean()), se


def summarise_results(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Episode metrics -> success rate, steps of successes, return, timing; each with its standard error."""
    n = len(results)
    succ = np.array([r["success"] for r in results], dtype=float)
    steps, steps_se = _mean_se([r["steps"] for r in results if r["success"]])
    ret, ret_se = _mean_se([r["return"] for r in results])
    pss, pss_se = _mean_se([r["plan_seconds_per_step"] for r in results])
    total_secs = sum(r["plan_seconds_per_step"] * r["steps"] for r in results)
    sps_each = [r["sims_per_second"] for r in results]
    p = float(succ.mean()) if n else float("nan")
    return {"episodes": n, "success_rate": p, "success_se": math.sqrt(p * (1 - p) / n) if n else float("nan"),
            "mean_steps": steps, "steps_se": steps_se, "mean_return": ret, "return_se": ret_se,
            "plan_seconds_per_step": pss, "plan_seconds_se": pss_se,
            "sims_per_second": sum(r["sims_total"] for r in results) / total_secs if total_secs > 0 else 0.0,
            "sims_per_second_se": _mean_se(sps_each)[1]}


def summarise(store: ResultsStore, configs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per (planner, simulation budget) over the stored episodes of ``configs``."""
    by_key = {r["key"]: r["result"] for r in store.rows(KIND)}
    groups: dict[tuple[str, int | None], list[dict[str, Any]]] = {}
    for c in configs:
        res = by_key.get(config_key(c))
        if res is not None:
            groups.setdefault((c["planner"], c["params"]["sims"]), []).append(res)
    rows = []
    for (planner, sims), results in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0)):
        rows.append({"planner": planner, "sims": sims, **summarise_results(results)})
    return rows


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """A Markdown table of summary rows."""
    head = "| planner | sims | episodes | success % (±se) | steps of successes (±se) | return (±se) | s / step | sims / s |"
    lines = [head, "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['planner']} | {r['sims']} | {r['episodes']} | {100 * r['success_rate']:.0f} ± {100 * r['success_se']:.0f} "
                     f"| {r['mean_steps']:.1f} ± {r['steps_se']:.1f} | {r['mean_return']:.1f} ± {r['return_se']:.1f} "
                     f"| {r['plan_seconds_per_step']:.4f} | {r['sims_per_second']:.0f} |")
    return "\n".join(lines)


# ---- plots ------------------------------------------------------------------------------------------
def plot_sweep(rows: Sequence[dict[str, Any]], path: str | Path, title: str = "light-dark") -> Path:
    """Success rate (%) and mean steps of successful episodes against simulations per step, per planner."""
    fig, (ax1, ax2) = new_figure(1, 2, size=(10, 4))
    for planner in sorted({r["planner"] for r in rows}):
        rs = sorted((r for r in rows if r["planner"] == planner), key=lambda r: r["sims"])
        x = [r["sims"] for r in rs]
        ax1.errorbar(x, [100 * r["success_rate"] for r in rs], yerr=[100 * r["success_se"] for r in rs],
                     marker="o", capsize=3, label=planner)
        ax2.errorbar(x, [r["mean_steps"] for r in rs], yerr=[r["steps_se"] for r in rs], marker="o", capsize=3, label=planner)
    for ax, ylabel in ((ax1, "success rate (%)"), (ax2, "mean steps of successful episodes")):
        ax.set_xscale("log")
        ax.set_xlabel("simulations per step")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
    ax1.set_ylim(0, 100)
    fig.suptitle(title)
    return save_figure(fig, path)


def _draw_lightdark(ax: Any, episode: EpisodeResult) -> None:
    """The light band (brighter where the noise is small) and the goal disk of light-dark."""
    from matplotlib.patches import Circle

    from selflearn.envs.lightdark import GOAL_RADIUS, noise_var

    xs, ys = np.linspace(-3, 6, 300), np.linspace(-3, 7, 2)
    light = -np.log(noise_var(xs))[None, :].repeat(2, axis=0)
    ax.imshow(light, extent=(xs[0], xs[-1], ys[0], ys[-1]), origin="lower", aspect="auto", cmap="gray", alpha=0.6)
    ax.add_patch(Circle(tuple(episode.goal), GOAL_RADIUS, color="tab:green", alpha=0.5, label="goal"))
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_xlabel("x (light at x = 4)")
    ax.set_ylabel("y")


def plot_trajectory(episode: EpisodeResult, path: str | Path, belief_steps: int = 4, title: str | None = None,
                    domain: str = "lightdark") -> Path:
    """The true path and belief particles at a few steps: the plane for 2-D states (on light-dark with its
    light band and goal disk), the first coordinate against the step otherwise."""
    own = getattr(get_domain(domain), "plot_episode", None)       # a domain that draws its own episodes
    if own is not None:
        return own(episode, path, title)
    fig, ax = new_figure(size=(7, 5))
    S = episode.states
    planar = S.shape[1] >= 2
    if domain == "lightdark":
        _draw_lightdark(ax, episode)
    if episode.beliefs:
        idx = np.unique(np.linspace(0, len(episode.beliefs) - 1, belief_steps).round().astype(int))
        for j, t in enumerate(idx):
            P = episode.beliefs[t].particles
            colour = _autumn(j / max(len(idx) - 1, 1))
            xy = (P[:, 0], P[:, 1]) if planar else (np.full(len(P), t), P[:, 0])
            ax.scatter(*xy, s=4, color=colour, alpha=0.6, label=f"belief t={t}")
    xy = (S[:, 0], S[:, 1]) if planar else (np.arange(len(S)), S[:, 0])
    ax.plot(*xy, "-o", color="tab:blue", ms=3, label="true path")
    ax.plot(xy[0][0], xy[1][0], "s", color="tab:blue", ms=7)
    if not planar:
        ax.set_xlabel("step")
        ax.set_ylabel("state")
    outcome = f"success in {episode.steps} steps" if episode.success else f"failure after {episode.steps} steps"
    ax.set_title(title or f"seed {episode.seed}: {outcome}")
    ax.legend(loc="upper left", fontsize=7)
    return save_figure(fig, path)


def _autumn(x: float):
    from selflearn.core.figures import pyplot

    return pyplot().get_cmap("autumn")(x)


def trajectory_episode(config: dict[str, Any]) -> EpisodeResult:
    """Rerun a stored episode config with its beliefs kept (same seed, same episode) for plotting."""
    return _episode_from_config(config, keep_beliefs=True)
