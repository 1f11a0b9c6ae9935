"""Planning speed, like for like: POMCPOW's generic path against pomdp_py's POUCT on the same light-dark.

    python benchmarks/planning_speed.py [--sims 100,1000] [--repeats 20] [--seed 0]

Every planner plans the first step of the same light-dark problems (same goal, same 100-particle
belief) at depth 30 (the horizon), discount 1, UCB constant c = 10, with the same number of
simulations, in this one process on one core, interleaved problem by problem. Printed, median
simulations per second over the repeats and the ratios, one line per planner:

1. **headline**, ``selflearn POMCPOW, generic path``: ``selflearn.plan.pomcpow.POMCPOW`` (reference
   parameters c = 10, k_a = alpha_a = 0.5, k_o = 2, alpha_o = 0.5) on ``DiscreteLightDark``: light-dark
   with pomdp_py's 16 actions (8 directions x lengths 1 and 2), drawn uniformly for widening and for
   rollouts, and no ``rollout`` method, so every rollout step is one ``model.step`` call (sampling an
   observation), exactly the work pomdp_py's rollouts do.
2. ``pomdp_py POUCT`` (1.3.5, Cython): the same light-dark written against pomdp_py's API, the same 16
   actions, random rollouts over them (``random.choice``), observations sampled at every step.
3. ``pure-Python POMCPOW`` (``benchmarks/peers/pomcpow_pure.py``): the paper's algorithm written
   plainly (no caching, no vectorising), on the same ``DiscreteLightDark`` model: the like-for-like
   anchor of the planner's own engineering.
4. second, labelled line, ``selflearn POMCPOW, vectorised light-dark rollout``: the library's default
   light-dark (continuous uniform actions; the rollout is one numpy pass over time that samples no
   observations). Not like for like: it measures the domain's fast rollout as much as the planner.

Remaining differences of 1 against 2: POMCPOW widens actions (k_a N^alpha_a, so at most a few of the
16 at a node) and observations (k_o N^alpha_o children, then a simulation goes deeper), POUCT expands
all 16 actions at a node and makes a new node for every (continuous) observation, so its tree is one
level deep plus rollouts; our rollouts stop at the goal, pomdp_py's run to the depth limit (its goal is
an absorbing zero-reward state); random numbers come from numpy Generators (ours) and Python's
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


class DiscreteLightDark(LightDark):
    """Light-dark with pomdp_py's 16 actions and no fast rollout: POMCPOW's generic path.

    ``sample_action`` draws one of the 16 uniformly (for action widening and for rollouts); ``rollout``
    is None, so ``selflearn.plan.guide.random_rollout`` loops over ``step`` (one sampled observation
    per step).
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


def pomdp_py_agent(goal, particles):
    belief = pomdp_py.Particles([LDState(float(x), float(y)) for x, y in particles])
    return pomdp_py.Agent(belief, LDPolicy(), LDTransition(goal), LDObservationModel(), LDReward())


# ---- measurement ----------------------------------------------------------------------------------
PLANNERS = ("generic", "pomdp_py", "pure", "vectorised")
LABELS = {"generic": "selflearn POMCPOW, generic path (16 actions, rollouts through model.step)",
          "pomdp_py": "pomdp_py POUCT (Cython), 16 actions, random rollouts",
          "pure": "pure-Python POMCPOW (paper, plain), 16 actions, rollouts through model.step",
          "vectorised": "selflearn POMCPOW, vectorised light-dark rollout (continuous actions; not like for like)"}


def plan_once(which: str, model: LightDark, particles: np.ndarray, o0: np.ndarray, sims: int,
              rng: np.random.Generator) -> tuple[float, float]:
    """(simulations per wall second, per CPU second of this process) of one first-step plan."""
    c0, w0 = time.process_time(), time.perf_counter()
    n = _plan(which, model, particles, o0, sims, rng)
    return n / (time.perf_counter() - w0), n / max(time.process_time() - c0, 1e-9)


def _plan(which: str, model: LightDark, particles: np.ndarray, o0: np.ndarray, sims: int,
          rng: np.random.Generator) -> int:
    """Plan once; the number of simulations run."""
    from peers.pomcpow_pure import PurePOMCPOW

    if which in ("generic", "vectorised"):
        m = model if which == "vectorised" else DiscreteLightDark(model.goal)
        executed = ExecutedHistory(goal=m.goal, action_dim=2, obs_dim=2, observations=[o0])
        return POMCPOW(POMCPOWParams(sims=sims)).plan(m, ParticleBelief.uniform(particles), executed, rng).sims
    if which == "pure":
        m = DiscreteLightDark(model.goal)
        PurePOMCPOW(c=10.0, k_a=0.5, alpha_a=0.5, k_o=2.0, alpha_o=0.5).plan(m, list(particles), m.horizon, sims, rng)
        return sims
    agent = pomdp_py_agent(tuple(model.goal), particles)  # built outside the timed part would not change much
    pouct = pomdp_py.POUCT(max_depth=30, planning_time=-1.0, num_sims=sims, discount_factor=1.0,
                           exploration_const=10.0, rollout_policy=agent.policy_model, show_progress=False)
    pouct.plan(agent)
    return pouct.last_num_sims


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sims", default="100,1000")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/peers
    random.seed(args.seed)
    domain = LightDarkDomain()
    print("settings: first-step plans of the same problems, 100-particle belief, depth 30, discount 1, c = 10, "
          "POMCPOW k_a = alpha_a = 0.5, k_o = 2, alpha_o = 0.5; one core; planners interleaved per problem\n")
    print("| sims per step | planner | sims / wall s (median) | sims / CPU s (median) | generic / this (CPU) |\n"
          "|---|---|---|---|---|")
    for sims in [int(s) for s in args.sims.split(",")]:
        speed: dict[str, list[float]] = {w: [] for w in PLANNERS}
        cpu: dict[str, list[float]] = {w: [] for w in PLANNERS}
        for rep in range(args.repeats):
            rng = np.random.default_rng([args.seed, sims, rep])
            model, s0 = domain.sample_problem(rng)
            particles = model.initial_belief(100, rng)
            o0 = model.initial_observation(s0, rng)
            for which in PLANNERS:
                w, c = plan_once(which, model, particles, o0, sims, np.random.default_rng([args.seed, sims, rep, 1]))
                speed[which].append(w)
                cpu[which].append(c)
        med = {w: statistics.median(v) for w, v in speed.items()}
        mcpu = {w: statistics.median(v) for w, v in cpu.items()}
        for w in PLANNERS:
            print(f"| {sims} | {LABELS[w]} | {med[w]:,.0f} | {mcpu[w]:,.0f} | {mcpu['generic'] / mcpu[w]:.2f} |")
        for name, a, b in (("**headline: generic / pomdp_py**", "generic", "pomdp_py"),
                           ("vectorised / pomdp_py", "vectorised", "pomdp_py"),
                           ("pure-Python POMCPOW / pomdp_py", "pure", "pomdp_py"),
                           ("generic / pure-Python POMCPOW", "generic", "pure")):
            per = [x / y for x, y in zip(cpu[a], cpu[b])]
            print(f"| {sims} | {name}: median of the {args.repeats} per-problem CPU ratios (range "
                  f"{min(per):.2f}-{max(per):.2f}); wall medians {med[a] / med[b]:.2f} | | | **{statistics.median(per):.2f}** |",
                  flush=True)
    print(f"\nmedian over {args.repeats} first-step plans per budget; same problems and beliefs for every planner")


if __name__ == "__main__":
    main()
