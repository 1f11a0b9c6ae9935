"""The fetching domains' action samplers and the executed-action rule (docs/fetching.md, issue 27).

PICK from a particle of the node's belief (any present object's top face, the hidden target included),
PLACE retried until feasible in the particle, goal placements at the goal centre, and ``best_action``
dropping the root children that failed at once in every simulation (light-dark unchanged).
"""

from __future__ import annotations

import numpy as np
import pytest

from selflearn.envs.fetch import guide as G
from selflearn.envs.fetch.geometry import point_on_top, world_parts
from selflearn.envs.fetch.known import FetchKnownDomain
from selflearn.envs.fetch.scene import (FAIL_INFEASIBLE, GOAL_C, GOAL_HALF, PICK, PLACE, RUNNING, global_fields,
                                        in_goal, objects)
from selflearn.envs.fetch.transition import transition
from selflearn.envs.fetch.unknown import FetchUnknownDomain
from selflearn.plan import pomcpow
from selflearn.plan.belief import ParticleBelief
from selflearn.plan.episode import run_episode
from selflearn.plan.model import ExecutedHistory
from selflearn.plan.pomcpow import ActionNode, ObsNode, POMCPOWParams, SearchTree, best_action


def _problem(seed=0, domain=FetchKnownDomain):
    return domain().sample_problem(np.random.default_rng(seed), world="analytic")


def _holding(s, k=0):
    """s with object k in the hand (what a PICK of k that knocks nothing leaves)."""
    h = s.copy()
    global_fields(h)[0] = k
    return h


class RecordingBelief:
    """A root belief that remembers the particle it handed out last."""

    def __init__(self, particles):
        self.b = ParticleBelief.uniform(particles)
        self.last = None
        self.draws = []                    # every draw since the caller last emptied it

    def sample_many(self, k, rng):
        self.last = self.b.sample_many(k, rng)
        self.draws.append(self.last)
        return self.last


def _root(model, o, belief):
    tree = SearchTree(model, ExecutedHistory(goal=model.goal, action_dim=4, obs_dim=model.obs_dim, observations=[o]),
                      model.horizon, False)
    tree.belief = belief
    return tree.root


def _on_top(s, a):
    """(n,) which objects of s hold the point of PICK a on their top face."""
    return point_on_top(world_parts(objects(s)[None]), a[1:2][None], a[2:3][None])[0]


@pytest.mark.parametrize("domain", [FetchKnownDomain, FetchUnknownDomain])
def test_root_pick_lies_on_a_top_face_of_the_drawn_particle_hidden_target_included(domain):
    model, s = _problem(1, domain)
    rng = np.random.default_rng(0)
    o = model.initial_observation(s, rng)
    seg = o[model.image ** 2:2 * model.image ** 2]
    assert not (seg == 1).any()                                    # the target is hidden
    particles = model.initial_belief(30, rng)
    belief = RecordingBelief(particles)
    root = _root(model, o, belief)
    guide = G.FetchGuide()
    picked = []
    for _ in range(60):
        belief.draws.clear()
        a = guide.propose_action(root, rng)
        p = belief.draws[0][0]                                     # the particle drawn first (then support)
        assert a[0] == PICK
        hit = _on_top(p, a)
        assert hit.sum() == 1                                      # on exactly one top face, none above it
        picked.append(int(np.flatnonzero(hit)[0]))
        sp, _ = transition(p[None], a[None])
        assert global_fields(sp[0])[2] != FAIL_INFEASIBLE and global_fields(sp[0])[0] == picked[-1]  # (may knock)
    assert 0 in picked and len(set(picked)) == model.n_objects       # the hidden target among them


def test_pick_below_the_root_draws_from_the_node_belief():
    model, s = _problem(2)
    rng = np.random.default_rng(1)
    o = model.initial_observation(s, rng)
    root = _root(model, o, None)
    node = ObsNode(root.tree, ActionNode(root, np.array([PICK, 0.0, 0.0, 0.0])), o, 1, 5)
    node.states.append(s), node.rewards.append(-1.0), node.cum.append(1.0)
    for _ in range(20):
        a = G.FetchGuide().propose_action(node, rng)
        assert a[0] == PICK and _on_top(s, a).sum() == 1


def test_pick_avoids_a_point_covered_from_above():
    model, s = _problem(3)
    s = s.copy()
    O = objects(s)
    O[1, 0:3] = O[0, 0:3]                  # an occluder (20 cm tall) standing over the target (12 cm)
    assert G.covered(s, 0, float(O[0, 0]), float(O[0, 1]))
    assert not G.covered(s, 1, float(O[0, 0]), float(O[0, 1]))


def test_place_is_feasible_in_the_particle_when_one_of_ten_is():
    found = infeasible_first = none = 0
    for seed in range(40):
        model, s = _problem(seed, FetchUnknownDomain if seed % 2 else FetchKnownDomain)
        h = _holding(s, seed % model.n_objects)
        A = G.place_candidates(np.random.default_rng(seed), G.PLACE_TRIES)
        SP, _ = transition(np.repeat(h[None], len(A), 0), A)
        ok = global_fields(SP)[:, 2] != FAIL_INFEASIBLE
        assert np.array_equal(G.place_feasible(h, A), ok)         # the cheaper test is transition's rule
        a = G.sample_feasible_place(h, np.random.default_rng(seed))
        if ok.any():
            assert np.array_equal(a, A[np.flatnonzero(ok)[0]])
            sp, _ = transition(h[None], a[None])
            assert global_fields(sp[0])[2] != FAIL_INFEASIBLE
            found += 1
            infeasible_first += not ok[0]
        else:
            assert np.array_equal(a, A[-1])
            none += 1
    assert found >= 30 and infeasible_first >= 1


def test_place_feasibility_matches_transition_on_many_states():
    rng = np.random.default_rng(5)
    for seed in range(12):
        model, s = _problem(seed, FetchUnknownDomain)
        h = _holding(s, int(rng.integers(model.n_objects)))
        A = G.place_candidates(rng, 200, goal_uniform=True)
        A[:100, 1] = rng.uniform(0.4, 0.8, 100)                   # crowd the objects and the back plate
        A[:100, 2] = rng.uniform(-0.2, 0.2, 100)
        SP, _ = transition(np.repeat(h[None], len(A), 0), A)
        assert np.array_equal(G.place_feasible(h, A), global_fields(SP)[:, 2] != FAIL_INFEASIBLE)


def test_root_place_is_feasible_in_the_drawn_particle():
    model, s = _problem(4)
    rng = np.random.default_rng(2)
    h = _holding(s, 1)
    o = model.initial_observation(h, rng)
    belief = RecordingBelief(np.stack([_holding(p, 1) for p in [s] * 3]))
    root = _root(model, o, belief)
    for _ in range(20):
        a = G.FetchGuide().propose_action(root, rng)
        assert a[0] == PLACE
        sp, _ = transition(belief.last[0][None], a[None])
        assert global_fields(sp[0])[2] != FAIL_INFEASIBLE


def test_goal_placements_are_at_the_goal_centre_by_default():
    A = G.place_candidates(np.random.default_rng(0), 4000)
    goal = in_goal(A[:, 1], A[:, 2])
    assert 0.17 < goal.mean() < 0.23
    assert np.all(A[goal, 1] == GOAL_C[0]) and np.all(A[goal, 2] == GOAL_C[1])
    assert np.all(A[:, 0] == PLACE) and np.abs(A[:, 3]).max() <= np.pi
    U = G.place_candidates(np.random.default_rng(0), 4000, goal_uniform=True)
    ug = in_goal(U[:, 1], U[:, 2])
    assert np.unique(U[ug, 1]).size > 100 and np.abs(U[ug, 1] - GOAL_C[0]).max() <= GOAL_HALF
    model, _ = _problem(0)
    P = model.sample_policy_actions(500, np.random.default_rng(1))
    pg = in_goal(P[:, 1], P[:, 2])
    assert pg.any() and np.all(P[pg, 1] == GOAL_C[0])


def test_rollout_policy_uses_the_samplers():
    model, s = _problem(6)
    rng = np.random.default_rng(3)
    picks = [G.policy_action(s, rng) for _ in range(40)]
    assert all(a[0] == PICK and _on_top(s, a).sum() == 1 for a in picks)
    assert any(_on_top(s, a)[0] for a in picks)                    # the (hidden) target too
    h = _holding(s, 2)
    for _ in range(20):
        a = G.policy_action(h, rng)
        assert a[0] == PLACE
        ok = G.place_feasible(h, G.place_candidates(np.random.default_rng(0), 50)).any()
        assert not ok or G.place_feasible(h, a[None])[0]


# ---- the executed action ----------------------------------------------------------------------------
def _tree_with(children, model, s):
    """A root with action children given as (action, q, next states): each next state one simulation."""
    root = _root(model, model.initial_observation(s, np.random.default_rng(0)), None)
    for a, q, nexts in children:
        ha = ActionNode(root, np.asarray(a, dtype=float))
        child = ObsNode(root.tree, ha, np.zeros(model.obs_dim), 1, 7)
        for sp in nexts:
            child.states.append(sp), child.rewards.append(0.0), child.cum.append(float(len(child.cum) + 1))
        ha.children.append(child), ha.generated.append(child)
        ha.n, ha.q = len(nexts), q
        ha.failures = sum(bool(model.is_terminal(sp) and not model.is_success(sp)) for sp in nexts)
        root.children.append(ha)
        root.total_n += ha.n
    return root


def test_best_action_drops_a_certain_failure_scoring_minus_100_over_minus_101():
    model, s = _problem(0)
    O = objects(s)
    bad = np.array([PICK, 0.2, 0.4, 0.0])                          # on no object: infeasible
    good = np.array([PICK, O[1, 0], O[1, 1], 0.0])
    fail, _ = transition(np.repeat(s[None], 3, 0), np.repeat(bad[None], 3, 0))
    ok, _ = transition(np.repeat(s[None], 3, 0), np.repeat(good[None], 3, 0))
    assert (global_fields(fail)[:, 2] == FAIL_INFEASIBLE).all() and (global_fields(ok)[:, 1] == RUNNING).all()
    # the infeasible child first and with the higher Q: before the rule it was executed
    root = _tree_with([(bad, -100.0, list(fail)), (good, -101.0, list(ok))], model, s)
    assert max(root.children, key=lambda ha: ha.q) is root.children[0]
    assert pomcpow.always_failed(root.children[0], model) and not pomcpow.always_failed(root.children[1], model)
    assert np.array_equal(best_action(root), good)
    # a child that failed only sometimes keeps its Q and competes
    root = _tree_with([(bad, -100.0, list(fail)), (good, -60.0, [fail[0], ok[1]]), (good + 0.01, -101.0, list(ok))],
                      model, s)
    assert np.array_equal(best_action(root), good)
    # every child failed at once in every simulation: the highest Q, first of equals
    root = _tree_with([(bad, -100.0, list(fail)), (bad + 0.01, -100.0, list(fail[:1]))], model, s)
    assert np.array_equal(best_action(root), bad)


def test_best_action_keeps_an_immediate_success():
    model, s = _problem(0)
    h = _holding(s, 0)
    win = np.array([PLACE, GOAL_C[0], GOAL_C[1], 0.0])
    won, R = transition(h[None], win[None])
    assert global_fields(won[0])[1] != RUNNING and model.is_success(won[0]) and R[0] == 100.0
    root = _tree_with([(win, 100.0, [won[0]] * 2), (np.array([PLACE, 0.5, 0.3, 0.0]), -1.0, [h])], model, s)
    assert np.array_equal(best_action(root), win)


def _old_best_action(root, values=None):
    visited = [ha for ha in root.children if ha.n > 0] or root.children
    return max(visited, key=lambda ha: ha.q).a.copy()


# ---- belief_check: the failure share over the whole root belief --------------------------------------
def _two_picks(seed=0):
    """A scene s, a copy where object 1 moved 30 cm along the shelf (its old pick point then lies on no
    object), and PICKs at the centres of objects 1 and 2 of s."""
    model, s = _problem(seed)
    moved = s.copy()
    objects(moved)[1, 1] += 0.3
    O = objects(s)
    a1, a2 = np.array([PICK, O[1, 0], O[1, 1], 0.0]), np.array([PICK, O[2, 0], O[2, 1], 0.0])
    return model, s, moved, a1, a2


def test_belief_check_prefers_the_child_feasible_in_the_whole_belief():
    model, s, moved, a1, a2 = _two_picks()
    R, failed = model.outcomes(np.stack([s, moved]), a1)
    assert list(failed) == [False, True] and R[1] == -100.0
    assert not model.outcomes(np.stack([s, moved]), a2)[1].any()
    belief = ParticleBelief.uniform(np.stack([s] * 4 + [moved] * 6))   # a1 fails in 60 % of the belief
    root = _tree_with([(a1, 50.0, [s, s]), (a2, 20.0, [s, s])], model, s)   # a1's two draws: both feasible
    root.tree.belief = belief
    assert np.array_equal(best_action(root), a1)                       # the plain rule: the highest Q
    values = pomcpow.checked_values(root, model, belief, np.random.default_rng(0))
    c1, c2 = root.children
    assert values[id(c1)] == pytest.approx(0.4 * 50.0 + 0.6 * -100.0)     # (1 - p) Q+ + p r_f
    assert values[id(c2)] == pytest.approx(20.0)                           # never fails: Q
    assert np.array_equal(best_action(root, values), a2)


def test_belief_check_takes_the_tree_failures_out_of_q_and_reads_the_particle_weights():
    model, s, moved, a1, a2 = _two_picks()
    # 4 simulations through a1: 1 failed at once (return -100), 3 returned 60 on average: Q = 20
    root = _tree_with([(a1, 20.0, [s, s, s, s])], model, s)
    c1 = root.children[0]
    c1.failures, c1.fail_return = 1, -100.0
    weighted = ParticleBelief(np.stack([s, moved]), np.array([0.9, 0.1]))   # a1 fails in 10 % by weight
    values = pomcpow.checked_values(root, model, weighted, np.random.default_rng(0))
    assert values[id(c1)] == pytest.approx(0.9 * 60.0 + 0.1 * -100.0)
    # a model without outcomes(): the same values through step_batch (observations rendered and unused)
    class NoOutcomes:
        def __init__(self, m):
            self.m = m

        def __getattr__(self, name):
            if name == "outcomes":
                raise AttributeError(name)
            return getattr(self.m, name)

    again = pomcpow.checked_values(root, NoOutcomes(model), weighted, np.random.default_rng(0))
    assert again[id(c1)] == pytest.approx(values[id(c1)])
    # a child that failed in every simulation gets no checked value (best_action drops it or keeps its Q)
    c1.failures = c1.n
    assert pomcpow.checked_values(root, model, weighted, np.random.default_rng(0)) == {}


def test_belief_check_is_a_validated_parameter_kept_out_of_old_keys():
    from selflearn.core.errors import UserError

    with pytest.raises(UserError, match="needs terminal_outcomes=true"):
        POMCPOWParams(belief_check=True)
    with pytest.raises(UserError, match="belief_check must be True or False"):
        POMCPOWParams(belief_check=1, terminal_outcomes=True)
    p = POMCPOWParams.from_dict({"belief_check": "on", "terminal_outcomes": "true"})
    assert p.belief_check and p.to_dict()["belief_check"] is True
    assert "belief_check" not in POMCPOWParams().to_dict()


@pytest.mark.parametrize("domain", ["fetch-known", "fetch-unknown"])
def test_a_fetch_episode_plans_with_belief_check(domain):
    from selflearn.partB.evaluator import domain_params

    from selflearn.envs.fetch.scene import R_FAILURE

    params = domain_params(domain, {"belief_check": True}, 30)
    res = run_episode(domain, 3, params, problem_options={"world": "analytic"}, keep_trees=True)
    assert len(res.actions) >= 1 and np.isfinite(res.rewards).all()
    children = [ha for tree in res.extra["trees"] for ha in tree.root.children]
    assert sum(ha.failures for ha in children) > 0                  # some simulations failed at once
    for ha in children:                                             # each backed up its own reward
        assert ha.fail_return == pytest.approx(R_FAILURE * ha.failures)


@pytest.mark.parametrize("seed", [0, 3])
def test_light_dark_episodes_act_as_with_the_plain_highest_q(seed, monkeypatch):
    new = run_episode("lightdark", seed, POMCPOWParams(sims=40))
    monkeypatch.setattr(pomcpow, "best_action", _old_best_action)
    old = run_episode("lightdark", seed, POMCPOWParams(sims=40))
    assert np.array_equal(new.actions, old.actions) and np.array_equal(new.rewards, old.rewards)


@pytest.mark.parametrize("domain", [FetchKnownDomain, FetchUnknownDomain])
def test_pick_points_keep_the_margin_inside_every_edge(domain):
    """Each PICK point lies on the object's top face shrunk by PICK_MARGIN (in the part's own frame), and
    points spread over that shrunk face (not all at the centre)."""
    rng = np.random.default_rng(7)
    for seed in range(6):
        model, s = _problem(seed, domain)
        P = world_parts(objects(s))
        for k in G.present_objects(s):
            local = []
            for _ in range(40):
                x, y = G._top_point(P, int(k), rng)
                inside = []
                for j in range(2):
                    if not P["valid"][k, j]:
                        continue
                    dx, dy = x - P["cx"][k, j], y - P["cy"][k, j]
                    c, sn = P["c"][k, j], P["s"][k, j]
                    lx, ly = c * dx + sn * dy, -sn * dx + c * dy
                    hx, hy = P["hx"][k, j], P["hy"][k, j]
                    if P["cyl"][k, j]:
                        inside.append(np.hypot(lx, ly) <= max(hx - G.PICK_MARGIN, 0.0) + 1e-9)
                    else:
                        inside.append(abs(lx) <= max(hx - G.PICK_MARGIN, 0.0) + 1e-9
                                      and abs(ly) <= max(hy - G.PICK_MARGIN, 0.0) + 1e-9)
                        local.append((lx, ly))
                assert any(inside), (seed, k, x, y)
            if len(local) > 10:
                assert np.ptp(np.asarray(local), axis=0).max() > 0.01    # spread, not the centre only


class Gamble:
    """One state s ~ U(0, 1) and one action, a gamble: a success (+100) when s > 0.9, else an immediate
    failure (-100); every outcome ends the episode. Its true Q is -80."""

    state_dim = action_dim = obs_dim = 1
    discount, horizon = 1.0, 1

    def step(self, s, a, rng):
        won = s[0] > 0.9
        return s.copy(), np.array([1.0 if won else 2.0]) + 0.01 * rng.standard_normal(1), (100.0 if won else -100.0), True

    def obs_lik(self, o, s, a, sp):
        """The observation says whether the gamble won (as the fetch grasp flag says whether a PICK held)."""
        return 1.0 if (abs(o[0] - 1.0) < 0.5) == (sp[0] > 0.9) else 1e-12

    def is_success(self, s):
        return False

    def is_terminal(self, s):
        return False


class OneAction:
    def propose_action(self, node, rng):
        return np.array([1.0])

    def value(self, node, state, rng):
        return 0.0


@pytest.mark.parametrize("terminal_outcomes", [False, True])
def test_terminal_outcomes_count_every_terminal_transition(terminal_outcomes):
    """With terminal_outcomes each of the 1600 simulations backs up its own outcome, so Q estimates the true
    -80 (standard error 1.5); POMCPOW.jl's draw of a state from an existing observation child, weighted by
    that child's observation, instead repeats the outcomes of the few children made while the widening
    allowed it (a Polya urn: here two), so Q is -100 whenever both were failures, near 0 when one won."""
    errors = []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        belief = ParticleBelief.uniform(rng.random((1600, 1)))
        params = POMCPOWParams(c=1.0, k_a=0.0, alpha_a=0.0, k_o=1.0, alpha_o=0.1, sims=1600,
                               terminal_outcomes=terminal_outcomes)
        res = pomcpow.POMCPOW(params, OneAction()).plan(
            Gamble(), belief, ExecutedHistory(goal=np.zeros(1), action_dim=1, obs_dim=1, observations=[np.zeros(1)]),
            rng, keep_tree=True)
        (gamble,) = res.tree.root.children
        assert gamble.n == 1600
        errors.append(abs(gamble.q - (-80.0)))
    if terminal_outcomes:
        assert max(errors) < 6.0
    else:
        assert sum(e >= 19.9 for e in errors) >= 9


def test_terminal_outcomes_is_off_by_default_and_out_of_the_keys_when_off():
    assert POMCPOWParams().terminal_outcomes is False
    assert "terminal_outcomes" not in POMCPOWParams().to_dict()
    assert POMCPOWParams(terminal_outcomes=True).to_dict()["terminal_outcomes"] is True
    assert POMCPOWParams.from_dict({"terminal_outcomes": "on"}).terminal_outcomes is True
    from selflearn.core.errors import UserError
    with pytest.raises(UserError, match="terminal_outcomes must be True or False"):
        POMCPOWParams(terminal_outcomes=1)
    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    assert POMCPOW_DEFAULTS["terminal_outcomes"] is True


class SureFailure:
    """Action 1 fails at once (-100, terminal); action 0 costs -1 and leads to a state where every action
    fails (and the guide values it -100): Q -101. A certain failure must not be executed over it."""

    state_dim = action_dim = obs_dim = 1
    discount, horizon = 1.0, 3

    def step(self, s, a, rng):
        if a[0] > 0.5 or s[0] > 0.0:                  # the gamble, or any action after the safe one
            return s + 1.0, np.array([1.0]), -100.0, True
        return s + 0.25, np.array([0.0]), -1.0, False

    def obs_lik(self, o, s, a, sp):
        return 1.0

    def is_success(self, s):
        return False

    def is_terminal(self, s):
        return bool(s[0] > 0.5)


class BothActions(OneAction):
    def __init__(self):
        self.k = 0

    def propose_action(self, node, rng):
        self.k += 1
        return np.array([1.0 if self.k % 2 else 0.0])

    def value(self, node, state, rng):
        return -100.0


@pytest.mark.parametrize("terminal_outcomes", [False, True])
def test_a_certain_failure_is_dropped_with_or_without_terminal_outcomes(terminal_outcomes):
    rng = np.random.default_rng(0)
    params = POMCPOWParams(c=100.0, k_a=1.0, alpha_a=0.0, k_o=1.0, alpha_o=0.0, sims=30, max_depth=2,
                           terminal_outcomes=terminal_outcomes)
    res = pomcpow.POMCPOW(params, BothActions()).plan(
        SureFailure(), ParticleBelief.uniform(np.zeros((10, 1))),
        ExecutedHistory(goal=np.zeros(1), action_dim=1, obs_dim=1, observations=[np.zeros(1)]), rng, keep_tree=True)
    sure, safe = sorted(res.tree.root.children, key=lambda ha: -ha.a[0])
    assert sure.q == -100.0 and safe.q == -101.0 and sure.failures == sure.n > 0 and safe.failures == 0
    assert res.action[0] == 0.0


def test_run_episode_without_a_guide_uses_the_domains_random_guide():
    """run_episode(guide=None) on a fetch domain plans as the `pomcpow` planner does (FetchGuide), not with
    the model's state-free sampler."""
    params = POMCPOWParams(sims=5)
    plain = run_episode("fetch-known", 2, params, n_particles=20, problem_options={"world": "analytic"})
    guided = run_episode("fetch-known", 2, params, guide=FetchKnownDomain().random_guide(params), n_particles=20,
                         problem_options={"world": "analytic"})
    assert np.array_equal(plain.actions, guided.actions) and plain.success == guided.success


def test_pick_support_keeps_points_on_the_object_in_the_other_particles_too(monkeypatch):
    """``PICK_SUPPORT`` (used where ``PICK_BELIEF_SHARE`` is off): a PICK point drawn on object k of one
    particle is kept only where k's top face holds it uncovered in the further particles too; with it 0,
    the guide draws as the reference."""
    model, s = _problem(0, FetchUnknownDomain)
    O = objects(s)
    other = s.copy()
    objects(other)[1, 0] += 0.03                            # object 1 three centimetres further back there
    rng = np.random.default_rng(0)
    both = 0
    for _ in range(40):
        a = G.sample_pick(s, rng, choices=np.array([1]), support=[other])
        on_s, on_other = _on_top(s, a)[1], _on_top(other, a)[1]
        assert on_s
        both += bool(on_other)
    assert both >= 36, "retried until the point is on object 1 in the other particle too"
    # no point can lie on object 1 in every support particle (in one it moved 30 cm away): the point on it
    # in the most of them is kept, not the last one tried
    far = s.copy()
    objects(far)[1, 1] += 0.3
    both = 0
    for _ in range(40):
        a = G.sample_pick(s, rng, choices=np.array([1]), support=[far, other])
        assert _on_top(s, a)[1] and not _on_top(far, a)[1]
        both += bool(_on_top(other, a)[1])
    assert both >= 36, "the point that lies on object 1 in the most support particles"
    assert not G._on_uncovered_top(other, 1, float(O[1, 0]) - 0.2, float(O[1, 1]))
    # no support: the same draws as without the argument (the reference's rule)
    a = G.sample_pick(s, np.random.default_rng(5), support=())
    b = G.sample_pick(s, np.random.default_rng(5))
    assert np.array_equal(a, b) and G.PICK_SUPPORT == 3
    monkeypatch.setattr(G, "PICK_BELIEF_SHARE", None)
    o = model.initial_observation(s, np.random.default_rng(1))
    belief = RecordingBelief(np.stack([s, other]))
    root = _root(model, o, belief)
    for support in (2, 0):                                 # the guide draws 1 + PICK_SUPPORT particles
        monkeypatch.setattr(G, "PICK_SUPPORT", support)
        calls = []
        guide = G.FetchGuide()
        real = guide.particle
        monkeypatch.setattr(guide, "particle", lambda node, rng: calls.append(1) or real(node, rng))
        guide.propose_action(root, np.random.default_rng(2))
        assert len(calls) == 1 + support


def test_pick_front_keeps_points_just_behind_the_front_the_camera_sees(monkeypatch):
    """``PICK_FRONT`` = D: PICK points moved to at most D behind the object's front along the camera's line
    of sight (the part the image fixes); 0 (off) or a D beyond every object draws exactly as without it."""
    model, s = _problem(0, FetchUnknownDomain)
    P = world_parts(objects(s))
    O = objects(s)
    x, y = float(O[1, 0]), float(O[1, 1])
    ux, uy = x - G.EYE[0], y - G.EYE[1]
    u = np.array([ux, uy]) / np.hypot(ux, uy)
    # walk from the centre towards the camera to the front, then test points just behind it and far behind it
    t = 0.0
    while point_on_top({k: v[1:2] for k, v in P.items()}, np.array([x - (t + 1e-3) * u[0]]),
                       np.array([y - (t + 1e-3) * u[1]]))[0]:
        t += 1e-3
    fx, fy = x - t * u[0], y - t * u[1]                     # the front point on the line through the centre
    assert G.near_front(P, 1, fx + 0.01 * u[0], fy + 0.01 * u[1], 0.02)
    assert not G.near_front(P, 1, fx + 0.03 * u[0], fy + 0.03 * u[1], 0.02)
    monkeypatch.setattr(G, "PICK_FRONT", 0.03)
    rng = np.random.default_rng(0)
    near = 0
    for _ in range(40):
        a = G.sample_pick(s, rng, choices=np.array([1]))
        assert _on_top(s, a)[1]
        near += G.near_front(P, 1, float(a[1]), float(a[2]), 0.03)
    assert near == 40, "each point moved to within 3 cm of the front"
    draws = {}
    for front in (0.0, 5.0):                                 # off, and a depth no point is behind: the same
        monkeypatch.setattr(G, "PICK_FRONT", front)
        draws[front] = [G.sample_pick(s, np.random.default_rng(3), support=[s]) for _ in range(5)]
    assert all(np.array_equal(a, b) for a, b in zip(draws[0.0], draws[5.0]))


def test_the_sampler_rules_are_part_of_every_fetch_episode_key(monkeypatch):
    """A store made under other sampler settings is run again, not resumed: ``guide.rules()`` is in each
    fetch episode's config (and so in its key); light-dark's configs carry no rules."""
    from selflearn.partB.evaluator import plan_configs
    from selflearn.runs.store import config_key

    c = plan_configs("fetch-known", "pomcpow", [10], 1)[0]
    assert c["rules"] == G.rules() and c["rules"]["pick_support"] == G.PICK_SUPPORT
    monkeypatch.setattr(G, "PICK_SUPPORT", G.PICK_SUPPORT + 1)
    c2 = plan_configs("fetch-known", "pomcpow", [10], 1)[0]
    assert c2["rules"]["pick_support"] == c["rules"]["pick_support"] + 1 and config_key(c2) != config_key(c)
    assert "rules" not in plan_configs("lightdark", "pomcpow", [10], 1)[0]


@pytest.mark.parametrize("domain", ["fetch-known", "fetch-unknown"])
def test_the_committed_sweep_stores_hold_every_episode_under_todays_rules(domain):
    """docs/results/<domain>/unguided.sqlite resumes as finished under the shipped sampler rules: every
    episode of the page's sweep command (9 budgets x 100 seeds) is in the store under its key, so a change
    of a default sampler setting without filling the sweep again fails here instead of silently leaving
    pages made under other rules."""
    import sqlite3
    from pathlib import Path

    from selflearn.partB.evaluator import domain_params, plan_configs
    from selflearn.runs.store import config_key

    store = Path(__file__).resolve().parents[1] / "docs" / "results" / domain / "unguided.sqlite"
    con = sqlite3.connect(f"file:{store}?mode=ro", uri=True)
    try:
        keys = {k for k, in con.execute("select key from runs where status = 'ok'")}
    finally:
        con.close()
    sims = [1, 10, 20, 40, 60, 80, 100, 200, 400]
    configs = [c for n in sims for c in plan_configs(domain, "pomcpow", [n], 100, params=domain_params(domain, {}, n))]
    missing = [c["seed"] for c in configs if config_key(c) not in keys]
    assert len(configs) == 900 and not missing, f"{len(missing)} of 900 episodes not in {store.name}"


@pytest.mark.parametrize("domain", [FetchKnownDomain, FetchUnknownDomain])
def test_the_chord_along_the_line_of_sight_matches_a_fine_walk(domain):
    """``_chord``'s slabs and quadratics (boxes, cylinders, the L's two parts joined) against walking the
    line of sight in 0.2 mm steps with ``point_on_top``."""
    walk = np.arange(0.0, 0.4, 0.0002)
    rng = np.random.default_rng(4)
    worst = 0.0
    for seed in range(60):
        _, s = _problem(seed, domain)
        P = world_parts(objects(s))
        for k in range(len(objects(s))):
            x, y = G._top_point(P, k, rng)
            f, b, ux, uy = G._chord(P, k, x, y)
            Pk = {key: v[k:k + 1] for key, v in P.items()}
            ends = []
            for sign in (-1, 1):
                on = point_on_top(Pk, (x + sign * walk * ux)[:, None], (y + sign * walk * uy)[:, None])[:, 0]
                ends.append(walk[np.flatnonzero(~on)[0]])
            worst = max(worst, abs(f - ends[0]), abs(b - ends[1]))
    assert worst <= 2e-4


def _box_and_l(seed=0):
    """A fetch-unknown state whose object 1 is a box, and the same state with object 1 an L-shape of the
    same height at the same pose (its arms cover part of the box's face only)."""
    from selflearn.envs.fetch.scene import FAM, P1, P2, P4

    _, s = _problem(seed, FetchUnknownDomain)
    box, ell = s.copy(), s.copy()
    objects(box)[1, FAM], objects(box)[1, P1], objects(box)[1, P2], objects(box)[1, P4] = 0, 0.05, 0.06, 0.0
    objects(ell)[1, FAM], objects(ell)[1, P1], objects(ell)[1, P2], objects(ell)[1, P4] = 2, 0.10, 0.12, 0.03
    return box, ell


def _box_and_l_root():
    """(box, ell, root): ``_box_and_l``'s two states and a search root whose belief is 90 % box, 10 % L."""
    box, ell = _box_and_l()
    model, _ = _problem(0, FetchUnknownDomain)
    o = model.initial_observation(box, np.random.default_rng(1))
    return box, ell, _root(model, o, ParticleBelief(np.stack([box] * 9 + [ell]), np.full(10, 0.1)))


def _picks_on_object_1(guide, root, rng, box, ell, n=60):
    """Of n PICKs the guide proposes at root: how many lie on object 1 of box, and of those on the L too."""
    on_box = on_both = 0
    for _ in range(n):
        a = guide.propose_action(root, rng)
        if _on_top(box, a)[1]:
            on_box += 1
            on_both += bool(_on_top(ell, a)[1])
    return on_box, on_both



def test_family_support_draws_one_particle_of_each_other_family_with_enough_weight():
    box, ell = _box_and_l()
    states = np.stack([box] * 9 + [ell])
    w = np.full(10, 0.1)
    rng = np.random.default_rng(0)
    got = G.family_support(states, w, box, 1, 0.05, rng)
    assert len(got) == 1 and np.array_equal(got[0], ell)            # the L (weight 0.1 >= 0.05), never a box
    assert G.family_support(states, w, box, 1, 0.2, rng) == []      # the L holds too little weight
    assert G.family_support(states, w, ell, 1, 0.05, rng)[0][0] == box[0]   # from the L's side: the box
    assert G.family_support(states, w, box, 2, 0.0, rng) == []      # object 2 has one family in every state


def test_pick_family_share_keeps_points_on_every_family_the_belief_holds(monkeypatch):
    """With ``PICK_FAMILY_SHARE``, a point on a box that the belief also thinks may be an L lies on the L's
    arms too (not in its notch); with the share above every family's weight the guide draws as without it."""
    box, ell, root = _box_and_l_root()
    monkeypatch.setattr(G, "PICK_BELIEF_SHARE", None)
    monkeypatch.setattr(G, "PICK_SUPPORT", 0)
    monkeypatch.setattr(G, "PICK_FAMILY_SHARE", 0.05)
    guide, rng = G.FetchGuide(), np.random.default_rng(0)
    on_box, on_l = _picks_on_object_1(guide, root, rng, box, ell)
    assert on_box >= 10 and on_l >= 0.9 * on_box, "points on object 1 lie on its L arms too"
    monkeypatch.setattr(G, "PICK_FAMILY_SHARE", None)
    free = [guide.propose_action(root, rng) for _ in range(60)]
    assert sum(bool(_on_top(box, a)[1]) and not _on_top(ell, a)[1] for a in free) >= 3, "without it, the notch too"
    draws = {}
    for share in (None, 2.0):
        monkeypatch.setattr(G, "PICK_FAMILY_SHARE", share)
        draws[share] = [guide.propose_action(root, np.random.default_rng(7)) for _ in range(5)]
    assert all(np.array_equal(a, b) for a, b in zip(draws[None], draws[2.0]))


def test_belief_share_weighs_the_particles_that_hold_the_point_on_the_object():
    """``belief_share``: the weight of the particles in which the point lies on k's uncovered top face, k
    present (a held or fallen k holds nothing), checked against each particle on its own."""
    box, ell = _box_and_l()
    held = _holding(box, 1)
    states = np.stack([box] * 6 + [ell] * 3 + [held])
    w = np.array([0.05] * 6 + [0.2] * 3 + [0.1])
    rng = np.random.default_rng(3)
    shares = set()
    for _ in range(40):
        x, y = G.sample_top_point(objects(box)[1], rng)
        want = sum(wi for o, wi in zip(states, w) if G._on_uncovered_top(o, 1, x, y)) / w.sum()
        got = G.belief_share((states, w), 1, x, y)
        assert got == pytest.approx(want)
        shares.add(round(got, 6))
    assert {0.3, 0.9} <= shares                             # the L's notch (boxes only) and its arms (all but held)


def test_pick_belief_share_keeps_points_on_the_object_in_the_whole_belief(monkeypatch):
    """With ``PICK_BELIEF_SHARE`` = 1 (the fetch default) the guide's PICK points on object 1 lie on it in
    every particle of a belief that is 90 % box and 10 % L (so never in the L's notch); off, the notch is
    offered too."""
    assert G.PICK_BELIEF_SHARE == 1.0 and G.rules()["pick_belief_share"] == 1.0
    box, ell, root = _box_and_l_root()
    guide, rng = G.FetchGuide(), np.random.default_rng(0)
    on_box, on_both = _picks_on_object_1(guide, root, rng, box, ell)
    assert on_box >= 10 and on_both == on_box
    assert G.rules()["pick_belief_share"] == 1.0
    monkeypatch.setattr(G, "PICK_BELIEF_SHARE", None)
    monkeypatch.setattr(G, "PICK_SUPPORT", 0)
    free = [guide.propose_action(root, rng) for _ in range(60)]
    assert sum(bool(_on_top(box, a)[1]) and not _on_top(ell, a)[1] for a in free) >= 3


def test_place_belief_share_keeps_candidates_feasible_in_the_whole_belief(monkeypatch):
    """``PLACE_BELIEF_SHARE`` (off by default): of the 10 PLACE candidates the first feasible in that share
    of the belief's weight, else the one feasible in the largest share; ``place_shares`` checked against
    each particle on its own; the guide passes the node's belief when it is set."""
    assert G.PLACE_BELIEF_SHARE is None and G.rules()["place_belief_share"] is None
    states = np.stack([_holding(_problem(seed)[1], 1) for seed in range(6)])   # six scenes, one object held
    w = np.array([0.3, 0.2, 0.2, 0.1, 0.1, 0.1])
    rng = np.random.default_rng(0)
    A = G.place_candidates(rng, 200)
    want = sum(wi * G.place_feasible(st, A) for st, wi in zip(states, w))
    assert np.allclose(G.place_shares((states, w), A), want)
    assert (want > 0).any() and (want < 1).any()
    monkeypatch.setattr(G, "PLACE_BELIEF_SHARE", 1.0)
    everywhere = 0
    for seed in range(30):
        a = G.sample_feasible_place(states[0], np.random.default_rng(seed), belief=(states, w))
        cand = G.place_candidates(np.random.default_rng(seed), G.PLACE_TRIES)
        share = G.place_shares((states, w), cand)
        i = next(j for j in range(len(cand)) if np.array_equal(cand[j], a))
        if share.max() >= 1 - 1e-12:
            assert share[i] >= 1 - 1e-12 and not (share[:i] >= 1 - 1e-12).any()   # the first one feasible everywhere
            everywhere += 1
        else:
            assert share[i] == share.max() and not (share[:i] == share.max()).any()
    assert everywhere >= 5
    model, s = _problem(4)
    o = model.initial_observation(states[0], np.random.default_rng(1))
    root = _root(model, o, ParticleBelief(states, w))
    guide = G.FetchGuide()
    real = guide.belief_arrays
    calls = []
    monkeypatch.setattr(guide, "belief_arrays", lambda node, rng: calls.append(1) or real(node, rng))
    assert guide.propose_action(root, np.random.default_rng(2))[0] == PLACE and calls
