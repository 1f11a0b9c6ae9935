"""The planning evaluator (PGP slides 17-22): paired-seed episodes per planner and simulation budget.

Domains and planners come from the registries of :mod:`selflearn.plan.registry`; this layer tells them
to discover the modules of ``selflearn.envs`` (domains) and ``selflearn.pgp`` (the learned guides), so
a new domain or guide file there is found without editing a list, in this process and in every worker
process (a worker unpickles a job function of this module, which runs the two ``discover`` calls).
``module:Name`` references name a user's domain class or guide factory from outside the package.

* ``domain_params`` -> the POMCPOW parameters of a run: the domain's own settings under the given ones.
* ``plan_configs`` -> one job config per (simulation budget, episode seed), keyed in the results store
  by domain, planner, POMCPOW parameters, the hash of what the model is (``model_hash``: a learned
  guide's settings and weights, never its path or the run that trained it, so a model retrained to other
  weights is a new model and the same training again is the same one) and seed. ``evaluate`` runs them
  through ``run_grid`` (kind ``plan_episode``; a sweep resumes where it stopped), first adopting the
  episodes a store holds under the model's files hash (``adopt_earlier_keys``); ``summarise`` turns
  stored episodes into one row per budget with standard errors.
* ``plan_episode_job`` (one evaluation episode -> its metrics, and what the domain's picture of it needs
  when the domain draws from stored rows) and ``collect_job`` (one episode with every simulated history
  recorded -> a :class:`~selflearn.plan.history.HistoryBatch`) are executor jobs.
* ``plot_sweep`` (success rate and steps against simulations) and ``plot_trajectory`` (one episode, drawn
  by its domain's ``plot_episode``, the plain path and belief particles for a domain without one);
  ``trajectory_episode`` gives the episode to draw, from its stored row when the row holds the picture.

Episode seeds are ``seed + i`` for i < episodes, the same for every planner and budget (paired).

Bad input is refused, never stored. ``plan_configs`` checks a run before any episode starts (in the
driver, before a store is opened): the budgets (``selflearn.plan.budget``: at most 10^6 episodes, 10^7
simulations per step, a search tree and a particle filter that fit in memory), and the first episode's
problem against the model protocol (``check_run``: ``sample_problem``'s model and start state and one
probe call of each generative member, ``selflearn.plan.contract``) and its planner (the factory must
return a guide). A UserError an episode job raises later (a domain that breaks the protocol only at
some step: a NaN reward, an observation of the wrong shape) is bad input as well: the job hands it back
as a :class:`JobRefused` error, and the evaluator's executor stops the run with that one line instead of
storing a failed row (``refusal``), so the store holds no row of it and a fixed domain runs the episode
afresh. Only an episode that *fails* (the domain's or guide's own exception) is stored as failed.
"""

from __future__ import annotations

import hashlib
import math
from contextlib import contextmanager
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.runs.store import ResultsStore, config_key
from selflearn.core.figures import new_figure, save_figure
from selflearn.core.limits import check_number, check_seed, check_whole
from selflearn.plan import get_domain
from selflearn.plan.budget import check_budgets, check_episodes
from selflearn.plan.contract import check_guide
from selflearn.plan.episode import EpisodeResult, checked_problem, run_episode
from selflearn.plan.history import HistoryBatch
from selflearn.plan.pomcpow import POMCPOWParams
from selflearn.plan.registry import DOMAINS, PLANNERS
from selflearn.plan.world import load_world_class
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
#: model hash -> the hash of the same model's files (``files_hash``), where the two differ: the key under
#: which ``adopt_earlier_keys`` also looks for its stored episodes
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
    every file under ``model_dir``; the relative names are hashed with the contents. A planner without a
    ``model_identity`` keys its results by this; for one with both, it is the model's earlier key
    (``adopt_earlier_keys``)."""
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
    return check_guide(check_planner(config["planner"], model_dir).obj(domain, params, model_dir), config["planner"])


class JobRefused(UserError):
    """A UserError inside an episode job (bad input: a domain that breaks the model protocol, a planner
    factory that returns no guide), handed back by the job so that the run stops instead of storing it."""


REFUSED = JobRefused.__name__ + ": "  # how an executor's error string of a refused job begins


@contextmanager
def _refusing():
    """Inside a job: a UserError comes out as a JobRefused with the same one line."""
    try:
        yield
    except JobRefused:
        raise
    except UserError as exc:
        raise JobRefused(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None


def refusal(error: str | None) -> JobRefused | None:
    """The JobRefused of a job's error string (``JobOutcome.error``), or None when the job failed otherwise."""
    if error is None or not error.startswith(REFUSED):
        return None
    return JobRefused(error[len(REFUSED):].splitlines()[0])


def check_run(domain: str, planner: str, model_dir: str | Path | None, params: POMCPOWParams,
              sims: Sequence[int | None], seed: int, n_particles: int, problem_options: dict[str, Any] | None = None,
              keeps_beliefs: bool | None = None) -> None:
    """Refuse a run before any episode starts: the first episode's problem (seed ``seed``) against the
    model protocol, the memory its budgets need (each of ``sims`` per step, ``n_particles``, the kept
    beliefs of a domain that draws them), and what the planner's factory returns (a guide). UserError
    (a ContractError for the protocol) naming the first that is wrong. An exception the user's code
    raises itself is not bad input but a failing episode: it is left to the episode jobs, which store it
    as a failed row with its traceback, as without this check."""
    dom = get_domain(domain)
    try:
        model, _ = checked_problem(dom, seed, problem_options)
    except UserError:
        raise
    except Exception:  # noqa: BLE001 - the domain's own error: its episodes fail as they did, stored with it
        return
    if keeps_beliefs is None:  # as plan_episode_job: a domain that draws episodes from their rows keeps them
        keeps_beliefs = getattr(dom, "drawing_record", None) is not None
    check_budgets(model, list(sims), n_particles, kept_beliefs=int(model.horizon) + 1 if keeps_beliefs else 0)
    try:
        guide = check_planner(planner, model_dir).obj(dom, params, None if model_dir is None else str(model_dir))
    except UserError:
        raise
    except Exception:  # noqa: BLE001 - the factory's own error: the episodes fail with it, as before
        return
    check_guide(guide, planner)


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
    """``params`` over the domain's own POMCPOW settings (registry info ``pomcpow_defaults``; the given
    keys win): the settings a run sets, as a dict of those keys only."""
    return {**(DOMAINS.get(domain).info.get("pomcpow_defaults") or {}), **(params or {})}


def domain_params(domain: str, params: dict[str, Any] | None = None, sims: int | None = None) -> POMCPOWParams:
    """The validated POMCPOW parameters of a run on ``domain``: ``params`` over the domain's own settings
    (``with_domain_defaults``), ``sims`` when given; what the PGP pipeline's collection and evaluation
    plan with, as ``selflearn plan`` does."""
    return parse_params(with_domain_defaults(domain, params), sims)


#: POMCPOW settings of single planners over their domain's own (``pomcpow_defaults``), per domain: on the
#: object-fetching domains PGP and SF-PGP search with c = 5, the reference's exploration constant for
#: preference guidance (SPEC B.10: c = 100 with value guidance, 5 with preference guidance; issue 28 item
#: 3), while unguided POMCPOW and IGP (a value regressed on 0/1 outcomes) keep the domain's c = 100. The
#: user's ``--param`` pairs win over both. Light-dark has none: every planner searches with its c = 10.
PLANNER_PARAMS: dict[str, dict[str, dict[str, Any]]] = {
    domain: {"pgp": {"c": 5.0}, "sf-pgp": {"c": 5.0}} for domain in ("fetch-known", "fetch-unknown")}


def planner_params(domain: str, planner: str, params: dict[str, Any] | None = None) -> POMCPOWParams:
    """The POMCPOW parameters ``planner`` evaluates with on ``domain``: the domain's own settings, then the
    planner's on that domain (``PLANNER_PARAMS``), then the user's ``params``."""
    own = PLANNER_PARAMS.get(domain, {}).get(planner, {})
    return domain_params(domain, {**own, **(params or {})})


def domain_defaults(domain: str, planner: str | None = None) -> list[str]:
    """The domain's own POMCPOW settings (registry info ``pomcpow_defaults``), then ``planner``'s on that
    domain (``PLANNER_PARAMS``), as NAME=VALUE pairs, to be given before the user's ``--param`` pairs
    (which override them); [] for a domain and planner without any."""
    defaults = {**(DOMAINS.get(domain).info.get("pomcpow_defaults") or {}),
                **PLANNER_PARAMS.get(domain, {}).get(planner, {})}
    return [f"{k}={v}" for k, v in defaults.items()]


def world_options(domain: str, world: str | None) -> dict[str, Any]:
    """The problem options that make ``domain``'s executed episodes run in ``world``: {} for its default
    (the first of the registry info ``worlds``; a domain without that info runs only in its
    ``analytic`` model), ``{"world": world}`` otherwise, so the store keys an episode by the world's name
    (a ``module:Class`` world of the user's, on a domain whose registry info has ``own_worlds``, by that
    reference; the class is loaded and checked here, ``selflearn.plan.world``). Another world is one
    UserError naming the domains that offer it."""
    info = DOMAINS.get(domain).info
    worlds = tuple(info.get("worlds") or ("analytic",))
    if world is None or world == worlds[0]:
        return {}
    if ":" in world:
        if not info.get("own_worlds"):
            offer = [n for n in DOMAINS.names() if DOMAINS.get(n).info.get("own_worlds")]
            raise UserError(f"--world {world}: domain {domain!r} executes its episodes in {' or '.join(worlds)} only; "
                            f"a world of your own (module:Class) applies to {', '.join(offer)}")
        load_world_class(world)
        return {"world": world}
    if world not in worlds:
        offer = [n for n in DOMAINS.names() if world in (DOMAINS.get(n).info.get("worlds") or ("analytic",))]
        if not offer:
            own = ", or a world of your own named module:Class" if info.get("own_worlds") else ""
            raise UserError(f"--world {world}: unknown world; domain {domain!r} executes its episodes in "
                            f"{' or '.join(worlds)}{own}")
        raise UserError(f"--world {world}: domain {domain!r} executes its episodes in {' or '.join(worlds)} only; "
                        f"--world {world} applies to {', '.join(offer)}")
    return {"world": world}


def check_keep_failures(value: object) -> float:
    """The share of failure histories a collection keeps, in (0, 1] (``--keep-failures``)."""
    return check_number(value, "--keep-failures", low=0.0, high=1.0, low_open=True)


# ---- jobs -------------------------------------------------------------------------------------------
def plan_configs(domain: str, planner: str, sims: Sequence[int], episodes: int, seed: int = 0,
                 params: POMCPOWParams | None = None, model_dir: str | Path | None = None,
                 n_particles: int = DEFAULT_PARTICLES, world: str | None = None) -> list[dict[str, Any]]:
    """One job per (budget, episode): keyed by domain, planner, params (sims included), model hash, seed,
    the executed world when it is not the domain's default (``world_options``) and the domain's rules
    where it has them (fetching's sampler settings, ``Domain.rules``)."""
    DOMAINS.get(domain)
    rules_of = getattr(get_domain(domain), "rules", None)
    rules = rules_of() if rules_of is not None else {}
    problem = world_options(domain, world)
    entry = check_planner(planner, model_dir, validate=True)
    if model_dir is not None and entry.info.get("check_domain") is not None:
        entry.info["check_domain"](planner, str(model_dir), domain)   # a model of another domain: one UserError
    check_episodes(check_whole(episodes, "--episodes"))
    check_whole(n_particles, "--particles")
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
    budgets = [POMCPOWParams.from_dict({**base, "sims": n}) for n in sims]   # each budget at most MAX_SIMS
    if budgets:
        check_run(domain, planner, model_dir, budgets[0], [b.sims for b in budgets], seed, n_particles, problem)
    out = []
    for b in budgets:
        p = b.to_dict()
        for i in range(episodes):
            out.append({"domain": domain, "planner": planner, "params": p, "model": model,
                        "n_particles": int(n_particles), "seed": int(seed) + i}
                       | ({"problem_options": problem} if problem else {}) | ({"rules": rules} if rules else {}))
    return out


def check_collection(domain: str, episodes: int, sims: int, seed: int, n_particles: int = DEFAULT_PARTICLES,
                     params: dict[str, Any] | None = None,
                     problem_options: dict[str, Any] | None = None) -> POMCPOWParams:
    """Refuse a collection (``selflearn pgp collect``: unguided POMCPOW, every history recorded) before it
    starts: its budgets (at most 10^6 episodes, 10^7 simulations per step, a search tree and a particle
    filter that fit in memory) and the first episode's problem against the model protocol (``check_run``).
    Returns the collection's POMCPOW parameters."""
    check_episodes(check_whole(episodes, "--episodes"))
    check_whole(n_particles, "--particles")
    check_seed(seed, "--seed", count=episodes)
    p = domain_params(domain, params, check_whole(sims, "--sims"))
    check_run(domain, "pomcpow", None, p, [p.sims], seed, n_particles, problem_options, keeps_beliefs=False)
    return p


def _episode_from_config(config: dict[str, Any], record: bool = False, keep_beliefs: bool = False,
                         domain: Any = None) -> EpisodeResult:
    domain = get_domain(config["domain"]) if domain is None else domain
    params = POMCPOWParams.from_dict(config["params"])
    return run_episode(domain, int(config["seed"]), params, make_guide(config, domain, params),
                       int(config.get("n_particles", DEFAULT_PARTICLES)), record=record, keep_beliefs=keep_beliefs,
                       problem_options=config.get("problem_options"))


def plan_episode_job(config: dict[str, Any]) -> dict[str, Any]:
    """Executor job: one evaluation episode -> its metrics with the true path, and, for a domain that
    draws its episodes from their stored rows (``drawing_record``: light-dark), what its picture needs
    beyond them (the beliefs it shows), so that a report draws the episode without planning it again."""
    with _refusing():
        domain = get_domain(config["domain"])
        record = getattr(domain, "drawing_record", None)
        episode = _episode_from_config(config, keep_beliefs=record is not None, domain=domain)
        return episode.metrics() | (record(episode) if record is not None else {})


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
    with _refusing():
        keep_failures = check_keep_failures(config["keep_failures"])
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
        """The outcomes; a refused job (``refusal``: bad input, e.g. a domain that breaks the model protocol)
        stops the run with its one line, before the grid stores anything of it."""
        jobs = [dict(c, model_dir=_MODEL_DIRS.get(c["model"])) if c.get("model") else c for c in configs]
        outcomes = self.executor.map_unordered(fn, jobs)
        try:
            for outcome in outcomes:
                refused = refusal(outcome.error)
                if refused is not None:
                    raise refused
                yield replace(outcome, config={k: v for k, v in outcome.config.items() if k != "model_dir"})
        finally:
            close = getattr(outcomes, "close", None)
            if close is not None:
                close()  # the other workers stop now (their jobs stay unstored, as after Ctrl-C)


def adopt_earlier_keys(store: ResultsStore, configs: Sequence[dict[str, Any]]) -> int:
    """Store under its config's key every episode of ``configs`` that the store holds only under its
    model's earlier key (the hash of the model's files, ``files_hash``, for a planner that also has a
    ``model_identity``), so that a store keyed by the files is resumed, not computed again. The earlier
    rows stay as they are. Returns how many episodes were adopted."""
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
             description: str = "planning episodes", deadline: float | None = None):
    """Run the episode configs (skipping those already stored, under their key or their model's earlier
    one: ``adopt_earlier_keys``) -> GridSummary. ``deadline`` (a ``time.time()`` instant): start no episode
    that, by the mean stored seconds of the same planner and budget on other seeds, would end after it."""
    from selflearn.runs.grid import run_grid, seconds_of_similar_jobs

    adopt_earlier_keys(store, configs)
    expected = seconds_of_similar_jobs(store, KIND)   # the deadline's estimates, and the progress line's ETA
    return run_grid(store, KIND, configs, plan_episode_job, _WithModelDirs(executor), description=description,
                    show_progress=show_progress, deadline=deadline, expected_seconds=expected)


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


def stored_results(store: ResultsStore, configs: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Config key -> stored result, for the episodes of ``configs`` the store holds."""
    keys = {config_key(c) for c in configs}
    return {r["key"]: r["result"] for r in store.rows(KIND) if r["key"] in keys}


def summarise(store: ResultsStore, configs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per (planner, simulation budget) over the stored episodes of ``configs``."""
    by_key = stored_results(store, configs)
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


@dataclass
class StoredEpisode:
    """An evaluation episode as its stored row holds it, with the fields a domain's drawing reads:
    ``states`` (the stored ``path``), ``goal``, ``success``, ``steps`` and ``beliefs`` (step -> particles
    of the beliefs its picture shows)."""

    seed: int
    goal: np.ndarray
    states: np.ndarray
    success: bool
    steps: int
    beliefs: dict[int, np.ndarray]


def trajectory_episode(config: dict[str, Any], stored: dict[str, dict[str, Any]] | None = None
                       ) -> EpisodeResult | StoredEpisode:
    """The episode of a job config to draw: read from ``stored`` (config key -> stored result, as
    ``stored_results`` gives) when its row holds what the domain's picture needs (a ``beliefs`` field,
    written by ``plan_episode_job`` for a domain with a ``drawing_record``); else the episode run again with
    its beliefs kept (the same seed and config give the same episode): no stored row, a row without a
    ``beliefs`` field, or a domain whose picture needs more than a row holds (the fetching domains' camera
    images)."""
    row = (stored or {}).get(config_key(config))
    if row is not None and "beliefs" in row:
        return StoredEpisode(int(config["seed"]), np.asarray(row["goal"], dtype=float),
                             np.asarray(row["path"], dtype=float), bool(row["success"]), int(row["steps"]),
                             {int(t): np.asarray(p, dtype=float) for t, p in row["beliefs"].items()})
    return _episode_from_config(config, keep_beliefs=True)


def plot_trajectory(episode: EpisodeResult | StoredEpisode, path: str | Path, title: str | None = None,
                    domain: str = "lightdark") -> Path:
    """One episode's picture, drawn by its domain's ``plot_episode(episode, path, title)`` (light-dark: the
    path and beliefs on the room's map; fetching: the camera and the scene at every step); for a domain
    without one, the plain picture of the true path and belief particles (light-dark's without the room)."""
    own = getattr(get_domain(domain), "plot_episode", None)
    if own is not None:
        return own(episode, path, title)
    from selflearn.envs.lightdark import plot_episode

    return plot_episode(episode, path, title, room=False)
