"""What both object-fetching domains share: ``FetchDomain``, its registration and settings (docs/fetching.md).

A fetching domain differs from the other only in its name and its shape prior (``shapes(n_objects)``):
:mod:`.known` and :mod:`.unknown` each subclass ``FetchDomain`` under ``@fetch_domain(name,
description)``, which registers it in the planning domains with the registry info both share. This
module also chooses the world an episode executes in (``world_factory``: MuJoCo by default, the analytic
model itself, or a world of the user's named ``module:Class``, such as a real robot's perception and
controller) and hands its factory to the model.

A world of the user's implements :mod:`selflearn.plan.world`'s protocol; ``PluggedWorld`` holds it to the
fetch layouts (docs/fetching.md, "A world of your own (a real robot)"): its observation must be
``2 * image**2 + 1`` floats (one ContractError line naming the world otherwise), a failure it reports is
one of ``FAILURE_KINDS``, and what it does not know is recorded as such: a state it does not report is
NaN except the held object (-1 when the grasp flag says the hand is empty), the status and the failure
kind, which come from its reports; a reward it does not report is the task's reward of the reported
outcome (+100 success, -100 failure, -1 otherwise).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.envs.fetch.camera import IMAGE, MAX_DEPTH
from selflearn.envs.fetch.draw import plot_episode
from selflearn.envs.fetch.guide import FetchGuide
from selflearn.envs.fetch.guide import rules as guide_rules
from selflearn.envs.fetch.model import FetchModel
from selflearn.envs.fetch.mujoco_world import MujocoWorld
from selflearn.envs.fetch.scene import (FAILURE, FAILURE_NAMES, FAIL_NONE, HORIZON, RUNNING, R_FAILURE, R_STEP,
                                        R_SUCCESS, SUCCESS, global_fields)
from selflearn.envs.fetch.start_scenes import sample_scenes
from selflearn.plan.contract import ContractError, shown
from selflearn.plan.registry import DOMAINS
from selflearn.plan.world import (WorldStep, as_world_step, check_world_step, load_world_class, open_world, sets_state,
                                  unknown_state, world_class_problem, world_name, world_state)

#: POMCPOW settings of the reference on object fetching (PGP slides 2, 17, 20-22; docs/fetching.md)
#: plus ``terminal_outcomes``: a terminal transition is its own outcome in the tree (POMCPOW.jl draws a
#: state from an observation child instead, which after the widening stops counts an infeasible action's
#: failures as rarely as the first few draws did); chosen on validation seeds 10000-10049 (docs/fetching.md)
POMCPOW_DEFAULTS = {"c": 100.0, "k_a": 2.5, "alpha_a": 0.15, "k_o": 2.5, "alpha_o": 0.15, "sims": 100,
                    "terminal_outcomes": True}
#: the time target of the whole PGP pipeline on a fetch domain (collect, train, evaluate) on 2 CPU cores
PIPELINE_MINUTES = 90
#: where executed episodes run (the first is the default): the world factory the model receives
WORLD_FACTORIES: dict[str, Callable[[FetchModel, np.ndarray], Any] | None] = {"mujoco": MujocoWorld, "analytic": None}
WORLDS = tuple(WORLD_FACTORIES)
#: the failure kinds a world of the user's may report (``WorldStep.failure``) -> the state's failure code
#: ('other': a failure the world cannot tell apart; it counts as a failure of no listed kind)
FAILURE_KINDS = {name: code for code, name in enumerate(FAILURE_NAMES) if code != FAIL_NONE} | {"other": FAIL_NONE}


def world_factory(world: Any) -> Callable[[FetchModel, np.ndarray], Any] | None:
    """The world factory the model receives for ``world``: a built-in name (``WORLDS``), a ``module:Class``
    reference to a world of the user's, or such a class itself (in Python); one UserError line otherwise."""
    if isinstance(world, str) and world in WORLD_FACTORIES:
        return WORLD_FACTORIES[world]
    if isinstance(world, type):
        problem = world_class_problem(world)
        if problem:
            raise UserError(f"world {world_name(world)} is not a world: {problem} (docs/fetching.md, "
                            f"'A world of your own (a real robot)')")
        return functools.partial(PluggedWorld, world_name(world), world)
    if isinstance(world, str) and ":" in world:
        return functools.partial(PluggedWorld, world, load_world_class(world, "world"))
    raise UserError(f"unknown fetch world {world!r}; choose one of: {', '.join(WORLDS)}, or a world of your own "
                    f"named module:Class")


class PluggedWorld:
    """A world of the user's (``module:Class``, e.g. a real robot) held to the fetch layouts (module docstring).

    Built per episode by the model's ``world(s)``; ``observe`` and ``execute`` check what the user's world
    returns and fill what it does not know, so the episode runner gets ``WorldStep``s with a reward and a
    state (NaN where unknown) whose held, status and failure fields say what the world reported."""

    def __init__(self, ref: str, cls: type, model: FetchModel, s: np.ndarray):
        self.world_ref = ref
        self.model = model
        self.inner = open_world(cls, model, s)
        self.sets_state = sets_state(self.inner)
        self._state = np.asarray(s, dtype=float).copy()

    def _member(self, call: str) -> str:
        return f"world {self.world_ref}: {call}"

    def observation(self, o: Any, call: str) -> np.ndarray:
        """``o`` as the fetch observation (depth, segmentation, grasp flag); one ContractError line otherwise."""
        image, n = self.model.image, self.model.n_objects
        r = image * image
        layout = (f"a {self.model.name} observation is 2 * image**2 + 1 = {2 * r + 1} floats (image = {image}): "
                  f"depth ({r}, metres along each ray, {MAX_DEPTH} where nothing is hit), segmentation ({r}: 0 the "
                  f"static scene, k + 1 object k), grasp flag (0 or 1)")
        head = self._member(call)
        try:
            a = np.asarray(o, dtype=float)
        except (TypeError, ValueError):
            raise ContractError(f"{head} returned {shown(o)}, not an array of numbers; {layout}") from None
        if o is None or a.shape != (2 * r + 1,):
            got = "None" if o is None else f"{a.size} floats (shape {a.shape})"
            raise ContractError(f"{head} returned {got}; {layout}")
        depth, seg, grasp = a[:r], a[r:2 * r], a[2 * r]
        if not np.isfinite(a).all():
            raise ContractError(f"{head} returned an observation with {int((~np.isfinite(a)).sum())} entries that are "
                                f"not finite; {layout} (write {MAX_DEPTH} for a pixel without a depth)")
        if (depth < 0).any():
            raise ContractError(f"{head} returned negative depths at {int((depth < 0).sum())} pixels; {layout}")
        if (seg != np.round(seg)).any() or (seg < 0).any() or (seg > n).any():
            raise ContractError(f"{head} returned segmentation values that are not whole numbers 0 .. {n} "
                                f"({n} objects); {layout}")
        if grasp not in (0.0, 1.0):
            raise ContractError(f"{head} returned the grasp flag {grasp!r}; {layout}")
        return a

    def observe(self, rng: np.random.Generator | None) -> np.ndarray:
        o = self.observation(self.inner.observe(rng), "observe(rng)")
        if not self.sets_state:          # the start state is the world's own: what it knows of it
            s = world_state(self.inner, self.model, self._member("state()"))
            self._state = self._filled(unknown_state(self.model) if s is None else s, o, RUNNING, FAIL_NONE)
        return o

    def state(self) -> np.ndarray:
        """The state the episode records now (NaN where the world does not know it)."""
        return self._state.copy()

    def _filled(self, s: np.ndarray, o: np.ndarray, status: float, failure: float) -> np.ndarray:
        """``s`` with its unknown (NaN) held, status and failure fields filled from the reports."""
        s = np.array(s, dtype=float)
        G = global_fields(s)
        if np.isnan(G[0]) and o[-1] < 0.5:
            G[0] = -1.0                  # the hand is empty; which object it holds otherwise stays unknown
        for i, v in ((1, status), (2, failure)):
            if np.isnan(G[i]) and v is not None:
                G[i] = v
        return s

    def execute(self, a: np.ndarray, rng: np.random.Generator | None = None) -> WorldStep:
        member = self._member("execute(a, rng)")
        raw = as_world_step(self.inner.execute(a, rng), member)
        o = self.observation(raw.observation, "execute(a, rng)")
        step = check_world_step(self.model, WorldStep(o, raw.reward, raw.done, raw.success, raw.failure, raw.state),
                                member, reward_required=False)
        if step.failure is not None and step.failure not in FAILURE_KINDS:
            raise ContractError(f"{member} returned the failure {step.failure!r}; a fetch failure is one of "
                                f"{', '.join(repr(k) for k in FAILURE_KINDS)}")
        s = step.state if step.state is not None else world_state(self.inner, self.model, self._member("state()"))
        if step.success:
            status, failure = SUCCESS, FAIL_NONE
        elif step.failure is not None:
            status, failure = FAILURE, FAILURE_KINDS[step.failure]
        elif step.done:
            status, failure = None, None     # the state must say how it ended
        else:
            status, failure = RUNNING, FAIL_NONE
        s = self._filled(unknown_state(self.model) if s is None else s, o, status, failure)
        end = global_fields(s)[1]
        if np.isnan(end):
            kinds = ", ".join(repr(k) for k in FAILURE_KINDS)
            raise ContractError(f"{member} said the episode ended (done) but not how, and reports no state that "
                                f"does; return success=True, or failure= one of {kinds}")
        done = bool(step.done or end != RUNNING)
        success = bool(done and end == SUCCESS)
        reward = step.reward if step.reward is not None else (
            R_SUCCESS if success else R_FAILURE if done else R_STEP)
        self._state = s
        return WorldStep(o, reward, done, success, step.failure, s)


class FetchDomain:
    """Samples the problems of one fetching domain; a subclass sets ``shapes(n_objects)``, the sampler of
    object families and sizes (``shapes_fn(rng, m, only=None) -> (m, n, 5)``, or (m, 5) of object
    ``only``), and ``@fetch_domain`` sets its ``name``."""

    name = "fetch"

    @staticmethod
    def shapes(n_objects: int):  # pragma: no cover - every domain overrides it
        raise NotImplementedError

    def sample_problem(self, rng: np.random.Generator, n_occluders: int = 2, horizon: int = HORIZON,
                       image: int = IMAGE, world: str | type = "mujoco", **options) -> tuple[FetchModel, np.ndarray]:
        """(model, start state) of one problem; ``world``: where its episode executes, a name of ``WORLDS``,
        a world of the user's as ``module:Class`` (or, in Python, the class itself)."""
        if options:
            raise UserError(f"unknown {self.name} option(s) {sorted(options)}; valid: n_occluders, horizon, image, world")
        factory = world_factory(world)
        n = 1 + int(n_occluders)
        shapes = self.shapes(n)
        model = FetchModel(n, shapes, self.name, horizon, image, factory)
        return model, sample_scenes(rng, shapes, n, 1)[0]

    def random_guide(self, params=None) -> FetchGuide:
        """Unguided POMCPOW's guide on this domain (PICK on visible top faces, PLACE as the reference)."""
        return FetchGuide()

    def rules(self) -> dict:
        """The action samplers' settings (``guide.rules``): part of each episode's store key."""
        return guide_rules()

    def plot_episode(self, episode, path, title: str | None = None):
        """The scene from the camera and from above at every step of an episode."""
        return plot_episode(episode, path, title)


def fetch_domain(name: str, description: str) -> Callable[[type[FetchDomain]], type[FetchDomain]]:
    """Class decorator: name a ``FetchDomain`` subclass ``name`` and register it as that planning domain
    with the registry info every fetching domain shares: the reference's POMCPOW settings, the worlds
    (and ``own_worlds``: a ``module:Class`` world of the user's is accepted),
    the pipeline's time target, the comparison at the top budget and the policy phase of training."""

    def register(cls: type[FetchDomain]) -> type[FetchDomain]:
        cls.name = name
        return DOMAINS.register(name, description=description, pomcpow_defaults=POMCPOW_DEFAULTS, worlds=WORLDS,
                                own_worlds=True, pipeline_minutes=PIPELINE_MINUTES, compare_at_top=True,
                                policy_phase=True)(cls)

    return register
