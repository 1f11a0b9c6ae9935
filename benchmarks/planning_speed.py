"""Planning speed: our POMCPOW against pomdp_py's POUCT on the same light-dark room (issue 5).

    python benchmarks/planning_speed.py [--sims 100,1000] [--repeats 20] [--seed 0]

Both planners plan the first step of the same light-dark problems from the same 100-particle belief,
at depth 30 (the horizon), discount 1, UCB constant 10, with the same number of simulations, in this
process on one core. pomdp_py (1.3.5) runs its Cython POUCT (no progressive widening) over the same
light-dark written against pomdp_py's API with a fixed set of 16 actions (8 directions x lengths 1, 2),
random rollouts over those actions; the goal is an absorbing zero-reward state (pomdp_py has no terminal
states, so its rollouts always run to the depth limit). Ours is selflearn's POMCPOW with the reference
parameters (c = 10, k_a = alpha_a = 0.5, k_o = 2, alpha_o = 0.5) and uniform continuous actions.
Prints the median simulations per second of each and the ratio ours / pomdp_py (target >= 3).
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
import time

import numpy as np
import pomdp_py

from selflearn.envs.lightdark import GOAL_RADIUS, LightDarkDomain, noise_var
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
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sims", default="100,1000")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    random.seed(args.seed)
    domain = LightDarkDomain()
    print("| sims per step | ours POMCPOW sims/s | pomdp_py POUCT sims/s | ours / pomdp_py |\n|---|---|---|---|")
    for sims in [int(s) for s in args.sims.split(",")]:
        ours, theirs = [], []
        for rep in range(args.repeats):
            rng = np.random.default_rng([args.seed, sims, rep])
            model, s0 = domain.sample_problem(rng)
            particles = model.initial_belief(100, rng)
            o0 = model.initial_observation(s0, rng)
            # ours
            executed = ExecutedHistory(goal=model.goal, action_dim=2, obs_dim=2, observations=[o0])
            planner = POMCPOW(POMCPOWParams(sims=sims))
            t0 = time.perf_counter()
            res = planner.plan(model, ParticleBelief.uniform(particles), executed, rng)
            ours.append(res.sims / (time.perf_counter() - t0))
            # pomdp_py
            agent = pomdp_py_agent(tuple(model.goal), particles)
            pouct = pomdp_py.POUCT(max_depth=30, planning_time=-1.0, num_sims=sims, discount_factor=1.0,
                                   exploration_const=10.0, rollout_policy=agent.policy_model, show_progress=False)
            t0 = time.perf_counter()
            pouct.plan(agent)
            theirs.append(pouct.last_num_sims / (time.perf_counter() - t0))
        a, b = statistics.median(ours), statistics.median(theirs)
        print(f"| {sims} | {a:,.0f} | {b:,.0f} | {a / b:.1f} |")
    print(f"\nmedian over {args.repeats} first-step plans per row, depth 30, 100 particles, one core")


if __name__ == "__main__":
    main()
