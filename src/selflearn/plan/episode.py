"""Run one planning episode: sample a problem, filter the belief, plan every step, execute, record.

``run_episode(domain, seed, params, guide)`` is the loop every evaluation and data collection uses:

    model, s_0 = domain.sample_problem(rng_problem);  o_0 ~ Z(. | s_0);  b_0 = filter.initial(o_0)
    for t in 0 .. horizon-1:
        a_t = POMCPOW(params, guide).plan(model, b_t, executed prefix)      (planning rng)
        s_{t+1}, o_{t+1}, r_t = model.step(s_t, a_t)                         (environment rng)
        b_{t+1} = filter.update(b_t, a_t, o_{t+1});  stop when s_{t+1} is in the goal

Seeds: ``SeedSequence(seed).spawn(3)`` gives the problem, environment and planning streams, so episodes
with the same seed are *paired* across planners and budgets (same start, goal and observation noise
sequence) and the same seed, config and guide give the same episode.

The domain's values are checked where they enter the episode (:mod:`selflearn.plan.contract`): once per
problem what ``sample_problem`` returned, the model's attributes, the start state and one probe call of
each generative member (with a fourth stream of its own, ``probe_rng``, so the episode is the same with
or without it); then every executed step's action and transition and the filter's arrays. Nothing is
checked inside POMCPOW's simulations. A value that breaks the protocol is one
:class:`~selflearn.plan.contract.ContractError` naming the domain, the seed, the step and the member.

A model with a world (``model.world(s)``, :mod:`selflearn.plan.world`: MuJoCo, or a world of the user's
such as a real robot) executes the actions there instead of in ``model.step``: the first observation is
``world.observe``'s, each step ``world.execute``'s. Where the world does not know the state (it says
``sets_state = False``, or reports no state and has no ``state()``), the recorded state is NaN where
unknown and ``success`` is what the world reported (see :mod:`selflearn.plan.world`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.core.limits import check_seed, check_whole
from selflearn.plan.belief import BootstrapFilter, ParticleBelief
from selflearn.plan.budget import check_particles_memory
from selflearn.plan.contract import (ContractError, check_action, check_model, check_observation, check_problem,
                                     check_transition, probe_model)
from selflearn.plan.guide import random_guide
from selflearn.plan.history import HistoryBatch, executed_episode
from selflearn.plan.model import ExecutedHistory
from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams
from selflearn.plan.world import check_world_step, sets_state, unknown_state, world_state


@dataclass
class EpisodeResult:
    seed: int
    goal: np.ndarray
    states: np.ndarray        # (T+1, sdim) true states s_0 .. s_T (NaN where an executing world did not know them)
    actions: np.ndarray       # (T, adim)
    observations: np.ndarray  # (T+1, odim) o_0 .. o_T
    rewards: np.ndarray       # (T,)
    success: bool
    plan_seconds: list[float]
    sims: list[int]
    recoveries: int = 0
    beliefs: list[ParticleBelief] | None = None  # b_0 .. b_T when kept
    simulated: HistoryBatch | None = None        # every simulated history when recorded
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.actions)

    @property
    def total_return(self) -> float:
        return float(self.rewards.sum())

    def metrics(self) -> dict[str, Any]:
        """Scalars for the results store: success, steps, return, planning seconds and sims per second."""
        secs = float(sum(self.plan_seconds))
        sims = int(sum(self.sims))
        return {"success": bool(self.success), "steps": self.steps, "return": self.total_return,
                "plan_seconds_per_step": secs / max(self.steps, 1), "sims_per_second": sims / secs if secs > 0 else 0.0,
                "sims_total": sims, "recoveries": self.recoveries,
                "path": np.round(self.states, 4).tolist(), "goal": self.goal.tolist()}

    def executed_batch(self) -> HistoryBatch:
        """The executed episode as a one-row HistoryBatch (``executed`` set, prefix = length)."""
        return executed_episode(self.actions, self.observations, self.rewards, self.success, self.goal, self.seed)


def episode_rngs(seed: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """(problem, environment, planning) generators of an episode seed."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(3))  # type: ignore[return-value]


def probe_rng(seed: int) -> np.random.Generator:
    """The generator of an episode's protocol probe (``contract.probe_model``): the fourth child of the
    episode seed, so the problem, environment and planning streams never see it."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(3,)))


def domain_label(domain: Any) -> str:
    """How messages name a domain: its ``name`` and its class as ``module:Class``."""
    cls = type(domain)
    ref = f"{cls.__module__}:{cls.__qualname__}"
    name = getattr(domain, "name", None)
    return f"{name!r} ({ref})" if isinstance(name, str) and name else ref


def _sample_checked(domain: Any, seed: int, rng_problem: np.random.Generator,
                    problem_options: Mapping[str, Any]) -> tuple[Any, np.ndarray]:
    """(model, start state) of ``sample_problem``, checked once per problem: the pair, the model's
    attributes, the start state, and one probe call of each generative member (its own stream)."""
    model, s = check_problem(domain.sample_problem(rng_problem, **problem_options))
    s = check_model(model, s)
    probe_model(model, s, probe_rng(seed))
    return model, s


def checked_problem(domain: Any, seed: int, problem_options: Mapping[str, Any] | None = None) -> tuple[Any, np.ndarray]:
    """The problem of episode ``seed`` on ``domain`` (an instance), checked against the model protocol as
    ``run_episode`` checks it before planning; a ContractError names the domain, the seed and the member.
    The evaluator calls it in the driver, so that a broken domain is refused before any episode starts."""
    try:
        return _sample_checked(domain, seed, episode_rngs(seed)[0], problem_options or {})
    except ContractError as exc:
        raise ContractError(f"domain {domain_label(domain)}, episode seed {seed}: {exc}") from None


def _checked_arguments(domain, seed, params, guide, n_particles, problem_options, filter_options):
    """run_episode's arguments, checked once before the episode (bad input: one UserError each).

    A domain may be given by name (``get_domain``), parameters as a dict (``POMCPOWParams.from_dict``)."""
    if isinstance(domain, str):
        from selflearn.plan import get_domain
        domain = get_domain(domain)
    if isinstance(domain, type):
        raise UserError(f"run_episode needs a domain instance, got the class {domain.__name__}; "
                        f"pass {domain.__name__}() (or a domain name, e.g. 'lightdark')")
    if not callable(getattr(domain, "sample_problem", None)):
        raise UserError(f"run_episode's domain must have sample_problem(rng) -> (model, start state) "
                        f"(a Domain instance, or a registered name such as 'lightdark'), got {domain!r}")
    if isinstance(seed, np.integer):
        seed = int(seed)
    seed = check_seed(seed, "run_episode's seed")
    if params is None:
        params = POMCPOWParams()
    elif isinstance(params, Mapping):
        params = POMCPOWParams.from_dict(params)
    elif not isinstance(params, POMCPOWParams):
        raise UserError(f"run_episode's params must be a POMCPOWParams (or a dict such as {{'sims': 100}}), "
                        f"got {type(params).__name__} {params!r}")
    if isinstance(guide, type):
        raise UserError(f"run_episode's guide must be a guide object, got the class {guide.__qualname__}; "
                        f"pass an instance ({guide.__qualname__}(...)), or None for unguided POMCPOW")
    if guide is not None:
        missing = [m for m in ("propose_action", "value") if not callable(getattr(guide, m, None))]
        begin = getattr(guide, "begin_step", None)
        if begin is not None and not callable(begin):
            missing.append("begin_step (optional, but then callable)")
        if missing:
            hint = (f"; a planner name is not a guide: build one with PLANNERS.get({guide!r}).obj(domain, params, "
                    f"model_dir)" if isinstance(guide, str) else "")
            raise UserError(f"run_episode's guide must be an object with propose_action(node, rng) and "
                            f"value(node, state, rng) (or None for unguided POMCPOW); {guide!r} has no "
                            f"{', '.join(missing)}{hint}")
    check_whole(n_particles, "run_episode's n_particles", hint=" (default 100)")
    for what, options in (("problem_options", problem_options), ("filter_options", filter_options)):
        if options is not None and not isinstance(options, Mapping):
            raise UserError(f"run_episode's {what} must be a dict of keyword arguments or None, got {options!r}")
    return domain, seed, params, int(n_particles)


def run_episode(domain, seed: int, params: POMCPOWParams | None = None, guide=None, n_particles: int = 100,
                record: bool = False, keep_beliefs: bool = False, problem_options: dict[str, Any] | None = None,
                filter_options: dict[str, Any] | None = None, keep_trees: bool = False) -> EpisodeResult:
    """One seeded episode on ``domain`` with POMCPOW(``params``, ``guide``; default: unguided, with the
    domain's own random guide where it offers one, as the ``pomcpow`` planner).

    ``record``: every simulated history in ``result.simulated``; ``keep_beliefs``: b_0 .. b_T in
    ``result.beliefs``; ``keep_trees``: each step's search tree in ``result.extra["trees"]``.
    ``domain`` may be a registered name and ``params`` a dict; bad arguments are one UserError each.
    """
    domain, seed, params, n_particles = _checked_arguments(domain, seed, params, guide, n_particles,
                                                           problem_options, filter_options)
    try:
        return _run(domain, seed, params, guide, n_particles, record, keep_beliefs, problem_options or {},
                    filter_options or {}, keep_trees)
    except ContractError as exc:
        raise ContractError(f"domain {domain_label(domain)}, episode seed {seed}: {exc}") from None


def _world_step(model, world, out, member: str) -> tuple[np.ndarray, np.ndarray, float, bool, bool]:
    """(s', o, r, terminal, success) of what ``world.execute`` returned (``selflearn.plan.world``): s' is
    the reported state, else ``world.state()``, else unknown (NaN); success is the world's report, else the
    model's ``is_success`` of a fully known terminal state, else False."""
    step = check_world_step(model, out, member)                    # once per executed step
    s = step.state if step.state is not None else world_state(world, model)
    s = unknown_state(model) if s is None else s
    if step.success is not None:
        return s, step.observation, step.reward, step.done, bool(step.success and step.done)
    known = bool(np.isfinite(s).all())
    return s, step.observation, step.reward, step.done, bool(step.done and known and model.is_success(s))


def _run(domain, seed, params, guide, n_particles, record, keep_beliefs, problem_options, filter_options,
         keep_trees) -> EpisodeResult:
    """run_episode's loop on checked arguments (a ContractError comes out naming the step, if any)."""
    rng_problem, rng_env, rng_plan = episode_rngs(seed)
    model, s = _sample_checked(domain, seed, rng_problem, problem_options)
    check_particles_memory(n_particles, model.state_dim, model.obs_dim, "n_particles (--particles)",
                           kept_beliefs=model.horizon + 1 if keep_beliefs else 0)
    if guide is None:                 # unguided POMCPOW as the "pomcpow" planner is: the domain's own random
        guide = random_guide(domain, params, None)   # guide where it has one (object fetching), else uniform
    planner = POMCPOW(params, guide)
    pf = BootstrapFilter(model, n_particles, **filter_options)
    world = model.world(s) if hasattr(model, "world") else None   # a world that executes, if the model has one
    o = model.initial_observation(s, rng_env) if world is None else world.observe(rng_env)
    o = check_observation(model, o, "initial_observation" if world is None else "world.observe")
    if world is not None and not sets_state(world):                # a real robot: its own scene, not s
        s = world_state(world, model)
        s = unknown_state(model) if s is None else s
    belief = pf.initial(o, rng_plan)
    executed = ExecutedHistory(goal=np.asarray(model.goal, dtype=float), action_dim=model.action_dim,
                               obs_dim=model.obs_dim, observations=[o])
    states, beliefs = [np.asarray(s, dtype=float)], ([belief] if keep_beliefs else None)
    plan_seconds, sims, simulated, trees = [], [], [], []
    success = False
    member = "step" if world is None else "world.execute"
    for t in range(model.horizon):
        try:
            t0 = time.perf_counter()
            res = planner.plan(model, belief, executed, rng_plan, record=record, keep_tree=keep_trees)
            plan_seconds.append(time.perf_counter() - t0)
            if keep_trees:
                trees.append(res.tree)
            sims.append(res.sims)
            if record:
                simulated.append(res.simulations)
            a = check_action(model, res.action)
            if world is None:
                out = model.step(s, a, rng_env)                    # execute on the true state
                s, o, r, done = check_transition(model, out, member)   # once per executed step
                success = bool(done and model.is_success(s))
            else:                                                  # execute in the model's world (e.g. MuJoCo)
                s, o, r, done, success = _world_step(model, world, world.execute(a, rng_env), member)
            executed.actions.append(a)
            executed.observations.append(o)
            executed.rewards.append(r)
            states.append(s)
            if done:
                break
            belief = pf.update(belief, a, o, rng_plan)
        except ContractError as exc:
            raise ContractError(f"step {t + 1}: {exc}") from None
        if keep_beliefs:
            beliefs.append(belief)
    A, O, R = executed.arrays()
    sim_batch = None
    if record:
        sim_batch = HistoryBatch.concat(simulated).with_episode(seed)
    return EpisodeResult(int(seed), executed.goal.copy(), np.asarray(states), A, O, R, success, plan_seconds, sims,
                         belief.recoveries, beliefs, sim_batch, {"trees": trees} if keep_trees else {})
