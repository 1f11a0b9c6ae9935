"""The planning evaluator (SPEC B.9, issue 5): paired-seed episodes per planner and simulation budget.

* ``PLANNERS``: planner name -> :class:`PlannerSpec`, whose factory ``(domain, params, model_dir) -> guide``
  builds the guide POMCPOW uses (``pomcpow`` = the random guide). A learned planner is registered with
  ``needs_model=True`` and a factory given as ``"module:function"`` (imported in the worker on first use,
  so this module and ``selflearn.plan`` never import torch). Modules listed in ``PLANNER_PLUGINS``
  (``selflearn.pgp.registry``) are asked to ``register()`` when a name is not known yet.
* ``plan_configs`` -> one job config per (simulation budget, episode seed); ``plan_episode_job`` runs one
  episode (a job for the executor); ``evaluate`` runs the configs through ``run_grid`` into the results
  store (kind ``plan_episode``; a sweep resumes where it stopped); ``summarise`` turns stored episodes into
  one row per budget: success rate, mean steps of successful episodes, mean return, planning seconds per
  step, simulations per second, each with its standard error.
* ``collect_job``: one unguided episode with every simulated history recorded (the learning data of
  SPEC B.3), returned as numpy arrays; a job for the executor.
* ``plot_sweep`` (success rate and steps against simulations) and ``plot_trajectory`` (light band, goal
  disk, true path, belief particles at a few steps).

Episode seeds are ``seed + i`` for i < episodes, the same for every planner and budget (paired).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.errors import UserError, unknown
from selflearn.experiments.store import ResultsStore, config_key
from selflearn.plan import get_domain
from selflearn.plan.episode import EpisodeResult, run_episode
from selflearn.plan.guide import RandomGuide
from selflearn.plan.pomcpow import POMCPOWParams

KIND = "plan_episode"
DEFAULT_STORE = Path("results") / "partB.sqlite"
SWEEP_SIMS = (1, 10, 20, 40, 60, 80, 100, 1000)


@dataclass(frozen=True)
class PlannerSpec:
    """``factory(domain, params, model_dir) -> guide``, or a ``"module:function"`` string naming one."""

    factory: Callable[[Any, POMCPOWParams, str | None], Any] | str
    needs_model: bool = False
    description: str = ""
    #: ``validate(name, model_dir)`` (or a ``"module:function"`` string): raises UserError for a missing,
    #: corrupt or mismatched model, so the driver refuses it before any episode starts
    validator: Callable[[str, str], None] | str | None = None

    def validate(self, name: str, model_dir: str) -> None:
        validator = self.validator
        if validator is None:
            return
        if isinstance(validator, str):
            module, attr = validator.split(":")
            validator = getattr(import_module(module), attr)
        validator(name, model_dir)

    def make(self, domain: Any, params: POMCPOWParams, model_dir: str | None) -> Any:
        factory = self.factory
        if isinstance(factory, str):
            module, attr = factory.split(":")
            factory = getattr(import_module(module), attr)
        return factory(domain, params, model_dir)


def _random_guide(domain: Any, params: POMCPOWParams, model_dir: str | None) -> RandomGuide:
    return RandomGuide(first_step_hint=params.first_step_hint)


PLANNERS: dict[str, PlannerSpec] = {
    "pomcpow": PlannerSpec(_random_guide, description="unguided POMCPOW: uniform actions, random rollouts"),
}


#: modules with a ``register()`` that adds planners (imported only when a name is not known yet, so that
#: spawned or Ray worker processes find the learned planners too; registering imports no torch)
PLANNER_PLUGINS: list[str] = ["selflearn.pgp.registry"]


def _load_plugins() -> None:
    for name in PLANNER_PLUGINS:
        try:
            module = import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # the plugin is not installed: nothing to register
                continue
            raise
        module.register()


def register_planner(name: str, factory: Callable[..., Any] | str, needs_model: bool = False,
                     description: str = "", validator: Callable[[str, str], None] | str | None = None) -> None:
    PLANNERS[name] = PlannerSpec(factory, needs_model, description, validator)


def check_planner(name: str, model_dir: str | Path | None, validate: bool = False) -> PlannerSpec:
    """The planner's spec; an unknown name, a learned planner without --model, or (``validate``) a model
    that does not load is one UserError."""
    if name not in PLANNERS:
        _load_plugins()
    if name not in PLANNERS:
        raise unknown("planner", name, PLANNERS)
    spec = PLANNERS[name]
    if spec.needs_model and not model_dir:
        raise UserError(f"planner {name!r} is learned and needs --model DIR (a directory made by 'selflearn pgp train')")
    if spec.needs_model and not Path(model_dir).exists():
        raise UserError(f"--model {str(model_dir)!r} does not exist; train one with 'selflearn pgp train'")
    if validate and spec.needs_model:
        spec.validate(name, str(model_dir))
    return spec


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


# ---- jobs -------------------------------------------------------------------------------------------
def plan_configs(domain: str, planner: str, sims: Sequence[int], episodes: int, seed: int = 0,
                 params: POMCPOWParams | None = None, model_dir: str | None = None,
                 n_particles: int = 100) -> list[dict[str, Any]]:
    """One job per (budget, episode): keyed by domain, planner, params (sims included), model, seed."""
    get_domain(domain)
    check_planner(planner, model_dir, validate=True)
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    base = (params or POMCPOWParams()).to_dict()
    out = []
    for n in sims:
        p = POMCPOWParams.from_dict({**base, "sims": n}).to_dict()
        for i in range(episodes):
            out.append({"domain": domain, "planner": planner, "params": p, "model": None if model_dir is None else str(model_dir),
                        "n_particles": int(n_particles), "seed": int(seed) + i})
    return out


def _episode_from_config(config: dict[str, Any], record: bool = False, keep_beliefs: bool = False) -> EpisodeResult:
    domain = get_domain(config["domain"])
    params = POMCPOWParams.from_dict(config["params"])
    guide = check_planner(config["planner"], config.get("model")).make(domain, params, config.get("model"))
    return run_episode(domain, int(config["seed"]), params, guide, int(config.get("n_particles", 100)),
                       record=record, keep_beliefs=keep_beliefs)


def plan_episode_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: one evaluation episode -> its metrics (and the true path, for plots)."""
    return _episode_from_config(config).metrics()


def collect_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: one episode (default: unguided POMCPOW) recording every simulated history.

    ``config``: ``domain``, ``seed``, optional ``planner`` (default pomcpow), ``params``, ``model``,
    ``n_particles``. Returns ``{"metrics", "simulated": {field: array}, "executed": {field: array}}``,
    both in :class:`selflearn.plan.history.HistoryBatch` form.
    """
    config = {"planner": "pomcpow", "params": POMCPOWParams().to_dict(), "model": None, "n_particles": 100, **config}
    ep = _episode_from_config(config, record=True)
    as_dict = lambda b: {k: getattr(b, k) for k in b.__dataclass_fields__}  # noqa: E731
    return {"metrics": ep.metrics(), "simulated": as_dict(ep.simulated), "executed": as_dict(ep.executed_batch())}


def evaluate(store: ResultsStore, configs: Sequence[dict[str, Any]], executor: Any, show_progress: bool | None = None):
    """Run the episode configs (skipping those already stored) -> GridSummary."""
    from selflearn.experiments.grid import run_grid

    return run_grid(store, KIND, configs, plan_episode_job, executor, description="planning episodes",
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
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
    return _save_figure(fig, path)


def plot_trajectory(episode: EpisodeResult, path: str | Path, belief_steps: int = 4, title: str | None = None) -> Path:
    """Light-dark map: light band (noise std), goal disk, true path, belief particles at a few steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from selflearn.envs.lightdark import GOAL_RADIUS, noise_var

    fig, ax = plt.subplots(figsize=(7, 5))
    xs = np.linspace(-3, 6, 300)
    ys = np.linspace(-3, 7, 2)
    light = -np.log(noise_var(xs))[None, :].repeat(2, axis=0)  # bright where the noise is small
    ax.imshow(light, extent=(xs[0], xs[-1], ys[0], ys[-1]), origin="lower", aspect="auto", cmap="gray", alpha=0.6)
    ax.add_patch(Circle(tuple(episode.goal), GOAL_RADIUS, color="tab:green", alpha=0.5, label="goal"))
    if episode.beliefs:
        idx = np.unique(np.linspace(0, len(episode.beliefs) - 1, belief_steps).round().astype(int))
        cmap = plt.get_cmap("autumn")
        for j, t in enumerate(idx):
            P = episode.beliefs[t].particles
            ax.scatter(P[:, 0], P[:, 1], s=4, color=cmap(j / max(len(idx) - 1, 1)), alpha=0.6, label=f"belief t={t}")
    S = episode.states
    ax.plot(S[:, 0], S[:, 1], "-o", color="tab:blue", ms=3, label="true path")
    ax.plot(S[0, 0], S[0, 1], "s", color="tab:blue", ms=7)
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_xlabel("x (light at x = 4)")
    ax.set_ylabel("y")
    outcome = f"success in {episode.steps} steps" if episode.success else f"failure after {episode.steps} steps"
    ax.set_title(title or f"seed {episode.seed}: {outcome}")
    ax.legend(loc="upper left", fontsize=7)
    return _save_figure(fig, path)


def trajectory_episode(config: dict[str, Any]) -> EpisodeResult:
    """Rerun a stored episode config with its beliefs kept (same seed, same episode) for plotting."""
    return _episode_from_config(config, keep_beliefs=True)


def _save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out, write as PNG (creating the folder) and close a figure; returns its path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
