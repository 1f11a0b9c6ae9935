"""Planning speed, like for like: POMCPOW's generic path against pomdp_py's POUCT on the same light-dark.

    python benchmarks/planning_speed.py [--sims 100,1000] [--repeats 20] [--seed 0] [--profile]

Every planner plans the first step of the same light-dark problems (same goal, same 100-particle
belief) at depth 30 (the horizon), discount 1, UCB constant c = 10, with the same number of
simulations, in this one process on one core, interleaved problem by problem. Printed: the cost of one
rollout step of each domain called directly; the median simulations per second over the repeats and
the ratios (medians of the per-problem CPU-time ratios), one line per planner; an untimed
count of model steps per simulation; the **planner core** of the three planners on the same domain code
(ours, pomdp_py, the pure-Python peer): CPU time per simulation minus the time spent in the domain's own
methods, measured by recording every domain call of an untimed plan of each problem and making the
same calls again in a timed loop (pomdp_py's share counts, against it being the planner's, the hash and
equality of its State/Observation/Action objects that its tree's dictionaries call); with ``--profile``, a cProfile of the headline's plans (the share
of their time inside the model's methods, and the functions with the most own time).

Why the domain is written twice, the same way. A sample-based planner's generic path spends most of
its time in the model it is given: for each simulation about 30 calls of ``step`` and of
``sample_action`` (the rollout), against a few microseconds of tree work (``--profile``). pomdp_py's side of this
benchmark is light-dark written against its API (``LDTransition``, ``LDObservationModel``, ``LDReward``,
``LDPolicy`` below): plain Python floats, ``math`` and the ``random`` module. Ours used to be the
library's ``LightDark``, whose ``step`` works on numpy scalars and draws from a numpy ``Generator``
(``rng.standard_normal(2)``, and ``rng.integers`` for the action): a dearer domain (printed: nearly
twice pomdp_py's cost per step), so the old ratio (1.0x) compared domains as much as planners. The
headline now gives our planner ``PlainLightDark``: the same arithmetic as the LD* classes in plain
Python, the same draws per rollout step (one ``choice`` of 16 actions, two ``gauss``) from a
``random.Random`` seeded from the planning generator, called through our model protocol (``step``
returns ``(s', o, r, terminal)`` with states and observations as 1-D numpy arrays). A faster domain on
our side would not count, so the domain's cost per step is printed beside the table: on the
protocol's arrays ours is a little dearer than pomdp_py's objects, and what speed-up remains comes
from the planners, not from the domain.

Lines, one per planner:

1. **headline**, ``selflearn POMCPOW, generic path``: ``selflearn.plan.pomcpow.POMCPOW`` (reference
   parameters c = 10, k_a = alpha_a = 0.5, k_o = 2, alpha_o = 0.5) on ``PlainLightDark``: pomdp_py's
   16 actions (8 directions x lengths 1 and 2) drawn uniformly for widening and for rollouts, and no
   ``rollout`` method, so every rollout step is one ``model.step`` call (sampling an observation),
   exactly the work pomdp_py's rollouts do.
2. ``pomdp_py POUCT`` (1.3.5, Cython): the LD* classes, the same 16 actions, random rollouts over
   them (``random.choice``), observations sampled at every step.
3. ``pure-Python POMCPOW`` (``benchmarks/peers/pomcpow_pure.py``): the paper's algorithm written
   plainly (no caching, no vectorising) on the same ``PlainLightDark`` model, making the same model
   calls: the like-for-like anchor of the planner's own engineering.
4. ``generic path, PlainTupleLightDark``: the same domain with Python tuples instead of numpy arrays
   (outside the protocol's letter): what the array containers cost; its domain is cheaper per step
   than pomdp_py's, so it is not the headline.
5. ``generic path, NumpyLightDark`` and ``pure-Python POMCPOW, NumpyLightDark``: the previous
   round's domain (``LightDark.step``, numpy scalars and draws) with the 16 actions: both POMCPOWs on
   a domain about twice as dear as pomdp_py's.
6. ``selflearn POMCPOW, vectorised light-dark rollout``: the library's default light-dark
   (continuous uniform actions; the rollout is one numpy pass over time that samples no
   observations). Not like for like: it measures the domain's fast rollout as much as the planner.

Remaining differences of 1 against 2: POMCPOW widens actions (k_a N^alpha_a, so at most a few of the
16 at a node) and observations (k_o N^alpha_o children, then a simulation goes deeper), POUCT expands
all 16 actions at a node and makes a new node for every (continuous) observation, so its tree is one
level deep plus rollouts; POMCPOW also weighs each belief particle by ``obs_lik`` (one call per tree
step), POUCT needs no likelihood; our model protocol is one call ``step`` = G(s, a) per step, pomdp_py's
is three (``T.sample``, ``O.sample``, ``R.sample``) plus the policy's; pomdp_py's states and
observations are its hashable State/Observation objects (its tree keys them in dictionaries), ours
numpy arrays; our rollouts stop at the goal, pomdp_py's run to the depth limit (its goal is an
absorbing zero-reward state; the accounting shows both make about 30 model steps per simulation);
the tree's own draws (belief particle, child, ties) come from a numpy Generator (ours) and Python's
``random`` (pomdp_py).
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
import time

import sys
from pathlib import Path

import numpy as np
import pomdp_py

from selflearn.envs.lightdark import GOAL_RADIUS, LightDark, LightDarkDomain, noise_var
from selflearn.plan.belief import ParticleBelief
from selflearn.plan.model import ExecutedHistory
from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams


# ---- light-dark against pomdp_py's API ------------------------------------------------------------
class LDState(pomdp_py.State):
    __slots__ = ("x", "y", "done")

    def __init__(self, x: float, y: float, done: bool = False):
        self.x, self.y, self.done = x, y, done

    def __hash__(self):
        return hash((self.x, self.y, self.done))

    def __eq__(self, other):
        return isinstance(other, LDState) and (self.x, self.y, self.done) == (other.x, other.y, other.done)


class LDAction(pomdp_py.Action):
    def __init__(self, dx: float, dy: float):
        self.dx, self.dy = dx, dy

    def __hash__(self):
        return hash((self.dx, self.dy))

    def __eq__(self, other):
        return isinstance(other, LDAction) and (self.dx, self.dy) == (other.dx, other.dy)


class LDObservation(pomdp_py.Observation):
    def __init__(self, x: float, y: float):
        self.x, self.y = x, y

    def __hash__(self):
        return hash((self.x, self.y))

    def __eq__(self, other):
        return isinstance(other, LDObservation) and (self.x, self.y) == (other.x, other.y)


ACTIONS = [LDAction(r * math.cos(k * math.pi / 4), r * math.sin(k * math.pi / 4)) for k in range(8) for r in (1.0, 2.0)]
ACTION_ARRAY = np.array([(a.dx, a.dy) for a in ACTIONS])
ACTION_ROWS = list(ACTION_ARRAY)  # the 16 actions as 1-D arrays, built once (pomdp_py's are built once too)
ACTION_TUPLES = [(a.dx, a.dy) for a in ACTIONS]
R2 = GOAL_RADIUS ** 2


class PlainLightDark(LightDark):
    """Light-dark for the generic path, written like the pomdp_py side's LD* classes: the same domain cost.

    ``step`` does the arithmetic of ``LDTransition.sample`` + ``LDObservationModel.sample`` +
    ``LDReward.sample`` in plain Python floats (``math``), with the same draws per step as pomdp_py's
    rollout step: 2 ``gauss`` for the observation here, 1 ``choice`` of the 16 actions in
    ``sample_action``, from a ``random.Random`` seeded from the planning generator (pomdp_py: the
    module-level ``random``). ``obs_lik`` is ``LDObservationModel.probability``. ``rollout`` is None, so
    every rollout step is one ``model.step`` call. States, observations and actions are 1-D numpy arrays,
    as the model protocol asks (``selflearn.plan.model``): building the two arrays costs a little more
    than pomdp_py's two ``LDState``/``LDObservation`` objects (``PlainTupleLightDark`` shows how much).
    """

    rollout = None

    def __init__(self, goal, seed: int):
        super().__init__(goal)
        self.random = random.Random(seed)
        self._gauss, self._choice = self.random.gauss, self.random.choice

    def step(self, s, a, rng):
        sx, sy = s.tolist()
        ax, ay = a.tolist()
        x, y = sx + ax, sy + ay                                                    # LDTransition
        done = (x - self.gx) ** 2 + (y - self.gy) ** 2 <= R2
        std = math.sqrt(noise_var(x))                                              # LDObservationModel
        o = np.array((x + self._gauss(0, std), y + self._gauss(0, std)))
        return np.array((x, y)), o, (100.0 if done else -1.0), done               # LDReward

    def sample_action(self, rng, hint: bool = False):
        return self._choice(ACTION_ROWS)

    def obs_lik(self, o, s, a, sp):
        x, y = sp.tolist()
        ox, oy = o.tolist()
        var = noise_var(x)
        return math.exp(-0.5 * ((ox - x) ** 2 + (oy - y) ** 2) / var) / (2 * math.pi * var)

    def is_success(self, s):
        x, y = s.tolist()
        return (x - self.gx) ** 2 + (y - self.gy) ** 2 <= R2

    is_terminal = is_success


class PlainTupleLightDark(PlainLightDark):
    """``PlainLightDark`` with states, observations and actions as Python tuples instead of numpy arrays.

    Outside the model protocol's letter (it says arrays; the planner itself only hands states back to
    the model), shown to price the array containers: no array is built or read per step.
    """

    def step(self, s, a, rng):
        x, y = float(s[0]) + float(a[0]), float(s[1]) + float(a[1])   # tree actions are arrays (the planner's)
        done = (x - self.gx) ** 2 + (y - self.gy) ** 2 <= R2
        std = math.sqrt(noise_var(x))
        return (x, y), (x + self._gauss(0, std), y + self._gauss(0, std)), (100.0 if done else -1.0), done

    def sample_action(self, rng, hint: bool = False):
        return self._choice(ACTION_TUPLES)

    def obs_lik(self, o, s, a, sp):
        x, y = sp
        var = noise_var(x)
        return math.exp(-0.5 * ((o[0] - x) ** 2 + (o[1] - y) ** 2) / var) / (2 * math.pi * var)

    def is_success(self, s):
        return (s[0] - self.gx) ** 2 + (s[1] - self.gy) ** 2 <= R2

    is_terminal = is_success


class NumpyLightDark(LightDark):
    """The library's ``LightDark`` (numpy scalar ops, numpy ``Generator`` draws in every ``step``) with
    pomdp_py's 16 actions and no fast rollout: the generic path on a dearer domain than pomdp_py's.

    ``sample_action`` draws one of the 16 uniformly (``rng.integers``); every rollout step is one
    ``model.step`` call (``rng.standard_normal(2)`` for the observation).
    """

    rollout = None

    def sample_action(self, rng: np.random.Generator, hint: bool = False) -> np.ndarray:
        return ACTION_ARRAY[int(rng.integers(len(ACTION_ARRAY)))]


class LDTransition(pomdp_py.TransitionModel):
    def __init__(self, goal):
        self.gx, self.gy = goal

    def sample(self, state, action):
        if state.done:
            return state
        x, y = state.x + action.dx, state.y + action.dy
        return LDState(x, y, (x - self.gx) ** 2 + (y - self.gy) ** 2 <= GOAL_RADIUS ** 2)


class LDObservationModel(pomdp_py.ObservationModel):
    def sample(self, next_state, action):
        std = math.sqrt(noise_var(next_state.x))
        return LDObservation(next_state.x + random.gauss(0, std), next_state.y + random.gauss(0, std))

    def probability(self, observation, next_state, action):
        var = noise_var(next_state.x)
        d2 = (observation.x - next_state.x) ** 2 + (observation.y - next_state.y) ** 2
        return math.exp(-0.5 * d2 / var) / (2 * math.pi * var)


class LDReward(pomdp_py.RewardModel):
    def sample(self, state, action, next_state):
        if state.done:
            return 0.0
        return 100.0 if next_state.done else -1.0


class LDPolicy(pomdp_py.RolloutPolicy):
    def sample(self, state):
        return random.choice(ACTIONS)

    def get_all_actions(self, state=None, history=None):
        return ACTIONS

    def rollout(self, state, history=None):
        return random.choice(ACTIONS)


LD_CLASSES = (LDPolicy, LDTransition, LDObservationModel, LDReward)


def pomdp_py_agent(goal, particles, classes=LD_CLASSES):
    policy, transition, observation, reward = classes
    belief = pomdp_py.Particles([LDState(float(x), float(y)) for x, y in particles])
    return pomdp_py.Agent(belief, policy(), transition(goal), observation(), reward())


# ---- measurement ----------------------------------------------------------------------------------
PLANNERS = ("generic", "pomdp_py", "pure", "generic_tuple", "generic_numpy", "pure_numpy", "vectorised")
LABELS = {"generic": "**selflearn POMCPOW, generic path**, `PlainLightDark` "
                      "(the LD* classes' arithmetic and draws, 16 actions)",
          "pomdp_py": "pomdp_py POUCT (Cython), LD* classes, 16 actions, random rollouts",
          "pure": "pure-Python POMCPOW (paper, plain), `PlainLightDark`",
          "generic_tuple": "selflearn POMCPOW, generic path, `PlainTupleLightDark` (tuples, not arrays)",
          "generic_numpy": "selflearn POMCPOW, generic path, `NumpyLightDark` (numpy scalars and draws: dearer domain)",
          "pure_numpy": "pure-Python POMCPOW, `NumpyLightDark`",
          "vectorised": "selflearn POMCPOW, vectorised light-dark rollout (continuous actions; not like for like)"}
CORE_PLANNERS = ("generic", "pomdp_py", "pure")  # the three on the same domain code
RATIOS = (("**headline: generic / pomdp_py** (same domain code)", "generic", "pomdp_py"),
          ("generic / pure-Python POMCPOW (same model: the planner's own engineering)", "generic", "pure"),
          ("pure-Python POMCPOW / pomdp_py (same domain code)", "pure", "pomdp_py"),
          ("generic, tuples / pomdp_py", "generic_tuple", "pomdp_py"),
          ("generic, numpy domain / pomdp_py (dearer domain on our side)", "generic_numpy", "pomdp_py"),
          ("generic / pure-Python POMCPOW, both on the numpy domain", "generic_numpy", "pure_numpy"),
          ("vectorised / pomdp_py (not like for like)", "vectorised", "pomdp_py"))


def plain_seed(rng: np.random.Generator) -> int:
    """The seed of a plain domain's ``random.Random``, drawn from the planning generator."""
    return int(rng.integers(2 ** 63))


def plan_once(which: str, model: LightDark, particles: np.ndarray, o0: np.ndarray, sims: int,
              rng: np.random.Generator) -> tuple[float, float]:
    """(simulations per wall second, per CPU second of this process) of one first-step plan."""
    m = _model(which, model, rng)
    c0, w0 = time.process_time(), time.perf_counter()
    n = _plan(which, m, particles, o0, sims, rng)
    return n / (time.perf_counter() - w0), n / max(time.process_time() - c0, 1e-9)


def _model(which: str, model: LightDark, rng: np.random.Generator):
    if which in ("generic", "pure"):
        return PlainLightDark(model.goal, plain_seed(rng))
    if which == "generic_tuple":
        return PlainTupleLightDark(model.goal, plain_seed(rng))
    if which in ("generic_numpy", "pure_numpy"):
        return NumpyLightDark(model.goal)
    if which == "pomdp_py":
        return model.goal
    return model


def _plan(which: str, m, particles: np.ndarray, o0: np.ndarray, sims: int, rng: np.random.Generator,
          classes=LD_CLASSES) -> int:
    """Plan once on model ``m`` (pomdp_py: the goal, and its LD* classes); the number of simulations run."""
    from peers.pomcpow_pure import PurePOMCPOW

    if which.startswith("generic") or which == "vectorised":
        executed = ExecutedHistory(goal=m.goal, action_dim=2, obs_dim=2, observations=[o0])
        return POMCPOW(POMCPOWParams(sims=sims)).plan(m, ParticleBelief.uniform(particles), executed, rng).sims
    if which.startswith("pure"):
        PurePOMCPOW(c=10.0, k_a=0.5, alpha_a=0.5, k_o=2.0, alpha_o=0.5).plan(m, list(particles), m.horizon, sims, rng)
        return sims
    agent = pomdp_py_agent(tuple(m), particles, classes)  # built outside the timed part would not change much
    pouct = pomdp_py.POUCT(max_depth=30, planning_time=-1.0, num_sims=sims, discount_factor=1.0,
                           exploration_const=10.0, rollout_policy=agent.policy_model, show_progress=False)
    pouct.plan(agent)
    return pouct.last_num_sims


def _counting(cls, names, counts):
    """A subclass of ``cls`` whose methods ``names`` count their calls in ``counts`` (draws nothing)."""
    def wrap(name):
        def method(self, *a, **kw):
            counts[name] = counts.get(name, 0) + 1
            return getattr(cls, name)(self, *a, **kw)
        return method
    return type("Counting" + cls.__name__, (cls,), {n: wrap(n) for n in names})


def steps_per_simulation(which: str, model: LightDark, particles: np.ndarray, o0: np.ndarray, sims: int,
                         seed) -> float:
    """Model steps (tree + rollout) per simulation of one plan, untimed: ``step`` calls (ours; the plan
    is the timed one exactly, counting draws nothing) or ``T.sample`` calls (pomdp_py; its draws come
    from the module-level ``random``, so the plan is one like the timed one)."""
    counts: dict[str, int] = {}
    if which == "pomdp_py":
        classes = (LDPolicy, _counting(LDTransition, ("sample",), counts), LDObservationModel, LDReward)
        n = _plan(which, model.goal, particles, o0, sims, None, classes)
        return counts.get("sample", 0) / n
    rng = np.random.default_rng(seed)
    m = _model(which, model, rng)
    m.__class__ = _counting(type(m), ("step",), counts)
    n = _plan(which, m, particles, o0, sims, rng)
    return counts.get("step", 0) / n


#: the domain's own methods each planner calls (ours: the model protocol; pomdp_py: the LD* models and,
#: conservatively, the hash and equality of the domain's State/Observation/Action objects, which its
#: tree's dictionaries call): time spent in them is the domain's, the rest of a plan is the planner core
OUR_DOMAIN_METHODS = ("step", "sample_action", "obs_lik", "is_success", "is_terminal")
POMDP_PY_DOMAIN_METHODS = ((LDPolicy, ("rollout", "sample", "get_all_actions")), (LDTransition, ("sample",)),
                           (LDObservationModel, ("sample", "probability")), (LDReward, ("sample",)),
                           (LDState, ("__hash__", "__eq__")), (LDObservation, ("__hash__", "__eq__")),
                           (LDAction, ("__hash__", "__eq__")))


def _null(*_a, **_kw):
    return None


def _replay_cpu_s(calls) -> float:
    """CPU seconds of making the recorded domain calls again, in a loop, minus the loop's own cost (the
    same loop calling a function that does nothing)."""
    c = time.process_time()
    for f, obj, a, kw in calls:
        f(obj, *a, **kw)
    spent = time.process_time() - c
    c = time.process_time()
    for _f, obj, a, kw in calls:
        _null(obj, *a, **kw)
    return max(spent - (time.process_time() - c), 0.0)


def domain_share(which: str, model: LightDark, particles: np.ndarray, o0: np.ndarray, sims: int,
                 seed) -> tuple[float, float]:
    """(domain calls, domain CPU us) per simulation of one plan: the plan runs once untimed with every
    call of the domain's methods recorded (function, object, arguments; recording draws nothing, so ours
    is the timed plan exactly, pomdp_py's one like it), then the recorded calls are made again in a loop
    and timed. The planner core of a plan is its CPU time minus this."""
    calls: list = []

    def recording(cls, name):
        orig = cls.__dict__[name]

        def method(self, *a, **kw):
            calls.append((orig, self, a, kw))
            return orig(self, *a, **kw)
        return orig, method

    patched = []
    if which == "pomdp_py":
        for cls, names in POMDP_PY_DOMAIN_METHODS:
            for name in names:
                orig, method = recording(cls, name)
                patched.append((cls, name, orig))
                setattr(cls, name, method)
        try:
            n = _plan(which, model.goal, particles, o0, sims, None)
        finally:
            for cls, name, orig in patched:
                setattr(cls, name, orig)
    else:
        rng = np.random.default_rng(seed)
        m = _model(which, model, rng)
        cls = type(m)
        names = [nm for nm in OUR_DOMAIN_METHODS if any(nm in k.__dict__ for k in cls.__mro__)]
        wrapped = {}
        for nm in names:
            owner = next(k for k in cls.__mro__ if nm in k.__dict__)
            orig = owner.__dict__[nm]

            def method(self, *a, _orig=orig, **kw):
                calls.append((_orig, self, a, kw))
                return _orig(self, *a, **kw)
            wrapped[nm] = method
        m.__class__ = type("Recording" + cls.__name__, (cls,), wrapped)
        n = _plan(which, m, particles, o0, sims, rng)
        m.__class__ = cls                      # the replay calls the original methods on the same object
    return len(calls) / n, _replay_cpu_s(calls) / n * 1e6


def profile_generic(problems, sims: int, seed: int, top: int = 12) -> None:
    """cProfile of the headline's generic-path plans: the functions with the most own time, and the
    share of the time inside ``PlainLightDark``'s methods (cumulative, so the profiler's own cost per
    call, charged to the caller, inflates the planner's share)."""
    import cProfile
    import io
    import pstats

    prof = cProfile.Profile()
    for i, (model, particles, o0) in enumerate(problems):
        rng = np.random.default_rng([seed, sims, i, 1])
        m = _model("generic", model, rng)
        prof.runcall(_plan, "generic", m, particles, o0, sims, rng)
    stats = pstats.Stats(prof)
    total = max(v[3] for v in stats.stats.values())                  # the outermost call's cumulative time
    inside = sum(v[3] for (file, _, name), v in stats.stats.items()
                 if file.endswith("planning_speed.py") and name in ("step", "sample_action", "obs_lik", "is_success"))
    out = io.StringIO()
    pstats.Stats(prof, stream=out).strip_dirs().sort_stats("tottime").print_stats(top)
    body = out.getvalue()
    print(f"\ncProfile, generic path, {len(problems)} plans of {sims} simulations: {inside / total:.0%} of the time "
          f"inside PlainLightDark's step, sample_action, obs_lik, is_terminal\n"
          + body[body.index("   ncalls"):].rstrip())


def domain_step_cost(goal, start, steps: int = 20_000) -> dict[str, float]:
    """CPU microseconds of one random rollout step of each domain, called directly (no planner): ours is
    ``step(s, sample_action(rng), rng)``, pomdp_py's is ``policy.rollout`` + ``T.sample`` + ``O.sample`` +
    ``R.sample``. The walk restarts from ``start`` every 30 steps, as a rollout does."""
    rng = np.random.default_rng(0)
    out = {}
    for name, m in (("plain (arrays)", PlainLightDark(goal, 0)), ("plain (tuples)", PlainTupleLightDark(goal, 0)),
                    ("numpy", NumpyLightDark(goal))):
        s0 = np.asarray(start, dtype=float) if name != "plain (tuples)" else tuple(map(float, start))
        step, sample = m.step, m.sample_action
        c = time.process_time()
        for _ in range(steps // 30):
            s = s0
            for _ in range(30):
                s, _, _, _ = step(s, sample(rng), rng)
        out[name] = (time.process_time() - c) / (steps // 30 * 30) * 1e6
    T, O, R, P = LDTransition(goal), LDObservationModel(), LDReward(), LDPolicy()
    s0 = LDState(float(start[0]), float(start[1]))
    c = time.process_time()
    for _ in range(steps // 30):
        s = s0
        for _ in range(30):
            a = P.rollout(s)
            sp = T.sample(s, a)
            O.sample(sp, a)
            R.sample(s, a, sp)
            s = sp
    out["pomdp_py LD* classes"] = (time.process_time() - c) / (steps // 30 * 30) * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sims", default="100,1000")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", action="store_true", help="also cProfile the generic path (5 plans per budget)")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/peers
    random.seed(args.seed)
    domain = LightDarkDomain()
    print("settings: first-step plans of the same problems, 100-particle belief, depth 30, discount 1, c = 10, "
          "POMCPOW k_a = alpha_a = 0.5, k_o = 2, alpha_o = 0.5; one core; planners interleaved per problem\n")
    cost = domain_step_cost((-1.5, 0.0), (1.0, 4.0))
    print("domain cost of one rollout step, called directly (CPU us): "
          + ", ".join(f"{k} {v:.2f}" for k, v in cost.items()) + "\n")
    steps: dict[tuple[int, str], float] = {}
    core: dict[int, dict[str, tuple[float, float, float]]] = {}
    profiles = []
    print("| sims per step | planner | sims / wall s (median) | sims / CPU s (median) | generic / this (CPU) |\n"
          "|---|---|---|---|---|")
    for sims in [int(s) for s in args.sims.split(",")]:
        speed: dict[str, list[float]] = {w: [] for w in PLANNERS}
        cpu: dict[str, list[float]] = {w: [] for w in PLANNERS}
        problems = []
        for rep in range(args.repeats):
            rng = np.random.default_rng([args.seed, sims, rep])
            model, s0 = domain.sample_problem(rng)
            particles = model.initial_belief(100, rng)
            o0 = model.initial_observation(s0, rng)
            problems.append((model, particles, o0))
            for which in PLANNERS:
                w, c = plan_once(which, model, particles, o0, sims, np.random.default_rng([args.seed, sims, rep, 1]))
                speed[which].append(w)
                cpu[which].append(c)
        shares = {w: [domain_share(w, *problems[i], sims, [args.seed, sims, i, 1])
                      for i in range(args.repeats)] for w in CORE_PLANNERS}
        core[sims] = {w: (1e6 / statistics.median(cpu[w]), statistics.mean(c for c, _ in shares[w]),
                          statistics.median(d for _, d in shares[w])) for w in CORE_PLANNERS}
        for w in PLANNERS:
            steps[(sims, w)] = statistics.mean(steps_per_simulation(w, *problems[i], sims, [args.seed, sims, i, 1])
                                               for i in range(min(5, args.repeats)))
        if args.profile:
            profiles.append((problems[:5], sims))
        med = {w: statistics.median(v) for w, v in speed.items()}
        mcpu = {w: statistics.median(v) for w, v in cpu.items()}
        for w in PLANNERS:
            print(f"| {sims} | {LABELS[w]} | {med[w]:,.0f} | {mcpu[w]:,.0f} | {mcpu['generic'] / mcpu[w]:.2f} |")
        for name, a, b in RATIOS:
            per = [x / y for x, y in zip(cpu[a], cpu[b])]
            print(f"| {sims} | {name}: median of the {args.repeats} per-problem CPU ratios (range "
                  f"{min(per):.2f}-{max(per):.2f}); wall medians {med[a] / med[b]:.2f} | | | **{statistics.median(per):.2f}** |",
                  flush=True)
    print(f"\nmedian over {args.repeats} first-step plans per budget; same problems and beliefs for every planner")
    print("\nmodel steps per simulation (tree + rollout; untimed count over the first 5 problems): "
          + "; ".join(f"{sims} sims: " + ", ".join(f"{w} {steps[(sims, w)]:.1f}" for w in PLANNERS)
                      for sims in sorted({s for s, _ in steps})))
    print("\nplanner core per simulation = CPU us per simulation (median of the timed plans) minus the domain's "
          "share (its calls recorded in an untimed plan of every problem, made again and timed; medians; "
          "pomdp_py's include the hash and equality of its State/Observation/Action objects):\n")
    print("| sims | planner | CPU us / sim | domain calls / sim | domain CPU us / sim | planner core us / sim | "
          "pomdp_py core / this core |\n|---|---|---|---|---|---|---|")
    for sims in sorted(core):
        rows = core[sims]
        for w in CORE_PLANNERS:
            per_sim, calls, dom = rows[w]
            own = per_sim - dom
            ref = rows["pomdp_py"][0] - rows["pomdp_py"][2]
            print(f"| {sims} | {w} | {per_sim:.1f} | {calls:.1f} | {dom:.1f} | {own:.1f} | "
                  f"{'' if w == 'pomdp_py' else f'**{ref / own:.2f}**'} |")
    for problems, sims in profiles:
        profile_generic(problems, sims, args.seed)


if __name__ == "__main__":
    main()
