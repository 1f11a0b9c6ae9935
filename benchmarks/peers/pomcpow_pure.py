"""A straightforward pure-Python POMCPOW: the algorithm as printed in the paper, nothing cached or vectorised.

Sunberg and Kochenderfer, "Online algorithms for POMDPs with continuous state, action, and observation
spaces", ICAPS 2018, Algorithm 1 (POMCPOW) with Algorithm 2 (action progressive widening)::

    SIMULATE(s, h, d):
        if d = 0 (or s terminal): return 0
        a <- ACTIONPROGWIDEN(h)
        s', o, r <- G(s, a)
        if |C(ha)| <= k_o N(ha)^alpha_o:  M(hao) <- M(hao) + 1          (o is new: a new child)
        else:                             o <- pick from C(ha) with probability M(hao) / sum_o M(hao)
        append s' to B(hao), append Z(o | s, a, s') to W(hao)
        if o is new:  total <- r + gamma ROLLOUT(s', hao, d - 1)          (r alone if s' is terminal)
        else:         s' <- pick from B(hao) with probability W(hao)_i / sum W(hao);  r <- R(s, a, s')
                      total <- r + gamma SIMULATE(s', hao, d - 1)
        N(h) += 1;  N(ha) += 1;  Q(ha) += (total - Q(ha)) / N(ha)
        return total

    ACTIONPROGWIDEN(h):
        if |C(h)| <= k_a N(h)^alpha_a:  a <- NEXTACTION(h);  C(h) += a
        return argmax_{a in C(h)} Q(ha) + c sqrt(log N(h) / N(ha))            (N(ha) = 0 first)

Written the plain way on purpose: one Python object per node, lists of children and of belief
particles, the UCB score and log N(h) recomputed for every child at every visit, weighted picks by a
linear scan over running sums, the rollout a loop over ``model.step`` that stops when a step ends the
episode (its ``terminal`` flag, as the library's rollout does). It is the like-for-like anchor of
``benchmarks/planning_speed.py``: the same model calls as selflearn's POMCPOW on its generic path, so
the difference in speed is the planner's own engineering. The reward of a resampled s' is the one
stored with it (light-dark's reward depends on s' only, so this is R(s, a, s')).
"""

from __future__ import annotations

import math


class ActionNode:
    def __init__(self, action):
        self.action = action
        self.n = 0
        self.q = 0.0
        self.children = []  # ObservationNode objects


class ObservationNode:
    def __init__(self, o):
        self.o = o
        self.m = 0               # M(hao): how often this observation was generated
        self.n = 0               # N(h)
        self.children = []       # ActionNode objects
        self.states = []         # B(hao)
        self.rewards = []
        self.weights = []        # W(hao)


def weighted_pick(items, weights, rng):
    """One item with probability proportional to its weight (uniform when every weight is 0)."""
    total = 0.0
    for w in weights:
        total += w
    if total <= 0.0:
        return items[int(rng.integers(len(items)))]
    u = rng.random() * total
    acc = 0.0
    for item, w in zip(items, weights):
        acc += w
        if u < acc:
            return item
    return items[-1]


class PurePOMCPOW:
    """``PurePOMCPOW(c, k_a, alpha_a, k_o, alpha_o).plan(model, particles, depth, sims, rng) -> action``."""

    def __init__(self, c=10.0, k_a=0.5, alpha_a=0.5, k_o=2.0, alpha_o=0.5):
        self.c, self.k_a, self.alpha_a, self.k_o, self.alpha_o = c, k_a, alpha_a, k_o, alpha_o

    def plan(self, model, particles, depth, sims, rng):
        self.model, self.rng, self.gamma = model, rng, model.discount
        root = ObservationNode(None)
        for _ in range(sims):
            s = particles[int(rng.integers(len(particles)))]   # s ~ b (uniform particle weights)
            self.simulate(s, root, depth)
        best = None
        for ha in root.children:
            if best is None or ha.q > best.q:
                best = ha
        return best.action

    def action_prog_widen(self, h):
        if len(h.children) <= self.k_a * h.n ** self.alpha_a:
            h.children.append(ActionNode(self.model.sample_action(self.rng)))
        best, best_score = None, -math.inf
        for ha in h.children:
            if ha.n == 0:
                score = math.inf
            else:
                score = ha.q + self.c * math.sqrt(math.log(h.n) / ha.n)
            if score > best_score:
                best, best_score = ha, score
        return best

    def rollout(self, s, d):
        total, discount = 0.0, 1.0
        for _ in range(d):
            s, _o, r, done = self.model.step(s, self.model.sample_action(self.rng), self.rng)
            total += discount * r
            discount *= self.gamma
            if done:
                break
        return total

    def simulate(self, s, h, d):
        model = self.model
        if d == 0 or model.is_terminal(s):
            return 0.0
        ha = self.action_prog_widen(h)
        a = ha.action
        sp, o, r, done = model.step(s, a, self.rng)
        if len(ha.children) <= self.k_o * ha.n ** self.alpha_o:
            hao = ObservationNode(o)
            ha.children.append(hao)
            new = True
        else:
            hao = weighted_pick(ha.children, [child.m for child in ha.children], self.rng)
            new = False
        hao.m += 1
        hao.states.append(sp)
        hao.rewards.append(r)
        hao.weights.append(model.obs_lik(hao.o, s, a, sp))
        if new:
            total = r if done else r + self.gamma * self.rollout(sp, d - 1)
        else:
            i = weighted_pick(list(range(len(hao.states))), hao.weights, self.rng)
            sp, r = hao.states[i], hao.rewards[i]
            total = r + self.gamma * self.simulate(sp, hao, d - 1)
        h.n += 1
        ha.n += 1
        ha.q += (total - ha.q) / ha.n
        return total
