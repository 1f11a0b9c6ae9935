"""Object fetching (docs/fetching.md): the analytic model's rules, the camera, the likelihood, the beliefs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selflearn.envs.fetch.camera import covers_nearer, render
from selflearn.envs.fetch.geometry import point_on_top, world_parts
from selflearn.envs.fetch.guide import FetchGuide, policy_action
from selflearn.envs.fetch.known import FetchKnownDomain, known_shapes
from selflearn.envs.fetch.likelihood import LIK_FLOOR, log_likelihood, split_observation
from selflearn.envs.fetch.scene import (BOX, CYLINDER, FAILURE, FAIL_FELL, FAIL_INFEASIBLE, FAIL_NONE,
                                        FAIL_NONTARGET_GOAL, FAIL_RASH, FALLEN, FAM, FIELDS_PER_OBJECT, GOAL_C, LSHAPE,
                                        P4, PICK, PLACE, RUNNING, R_FAILURE, R_STEP, R_SUCCESS, SUCCESS, X, Y, YAW,
                                        distinct_rows, global_fields, objects, state_dim)
from selflearn.envs.fetch.start_scenes import pairwise_clear, sample_scenes, target_hidden
from selflearn.envs.fetch.transition import transition
from selflearn.envs.fetch.unknown import FetchUnknownDomain
from selflearn.core.errors import UserError
from selflearn.plan.belief import BootstrapFilter


def scene(poses, n=3, held=-1):
    """A known-classes state with objects at (x, y, yaw) poses (object 0 = the target)."""
    s = np.zeros(state_dim(n))
    O = objects(s)
    O[:, FAM:P4 + 1] = known_shapes(n)(np.random.default_rng(0), 1)[0]
    for k, (x, y, yaw) in enumerate(poses):
        O[k, X], O[k, Y], O[k, YAW] = x, y, yaw
    global_fields(s)[:] = (held, RUNNING, FAIL_NONE)
    return s


def step(s, a):
    sp, r = transition(s[None], np.asarray(a, dtype=float)[None])
    return sp[0], float(r[0])


# target straight behind occluder 1; occluder 2 well to the side
BEHIND = [(0.65, 0.0, 0.0), (0.50, 0.0, 0.0), (0.50, 0.25, 0.0)]


def test_sampler_hides_the_target_and_keeps_objects_apart():
    rng = np.random.default_rng(1)
    S = sample_scenes(rng, known_shapes(3), 3, 20)
    _, seg = render(S)
    assert not (seg == 1).any()                                # no target pixel in any start scene
    assert pairwise_clear(objects(S)).all()                    # >= 1 cm apart
    O = objects(S)
    assert (np.abs(O[:, 0, X] - 0.6) <= 0.1).all() and (np.abs(O[:, 1:, X] - 0.5) <= 0.05).all()
    S2 = S.copy()
    objects(S2)[:, 1:, FALLEN] = 1.0                           # without the occluders it would be seen
    assert not target_hidden(S2).any()


def test_pick_needs_a_point_on_a_top_face():
    s = scene(BEHIND)
    sp, r = step(s, [PICK, 0.52, 0.25, 0.0])                   # on occluder 2: nothing in its way
    assert global_fields(sp)[0] == 2 and global_fields(sp)[1] == RUNNING and r == R_STEP
    sp, r = step(s, [PICK, 0.40, -0.30, 0.0])                  # empty shelf
    assert global_fields(sp)[1] == FAILURE and global_fields(sp)[2] == FAIL_INFEASIBLE and r == R_FAILURE
    sp, _ = step(s, [PLACE, 0.5, -0.3, 0.0])                   # PLACE with an empty hand
    assert global_fields(sp)[2] == FAIL_INFEASIBLE


def test_rash_fetch_knocks_the_occluder_off():
    s = scene(BEHIND)
    sp, r = step(s, [PICK, 0.65, 0.0, 0.0])                    # pull the target out through occluder 1
    assert objects(sp)[1, FALLEN] == 1.0 and objects(sp)[2, FALLEN] == 0.0
    assert global_fields(sp)[2] == FAIL_RASH and r == R_FAILURE
    clear = scene([(0.65, 0.0, 0.0), (0.50, 0.20, 0.0), (0.50, -0.20, 0.0)])
    sp, r = step(clear, [PICK, 0.65, 0.0, 0.0])                # nothing in the corridor
    assert global_fields(sp)[0] == 0 and global_fields(sp)[1] == RUNNING and not objects(sp)[:, FALLEN].any()


def test_placement_overlap_support_and_goal():
    s = scene(BEHIND)
    held, _ = step(s, [PICK, 0.50, 0.25, 0.0])                 # holding occluder 2
    sp, _ = step(held, [PLACE, 0.50, 0.02, 0.0])               # onto occluder 1
    assert global_fields(sp)[2] == FAIL_INFEASIBLE
    sp, _ = step(held, [PLACE, 0.79, -0.3, 0.0])               # into the back plate
    assert global_fields(sp)[2] == FAIL_INFEASIBLE
    sp, r = step(held, [PLACE, 0.28, 0.3, 0.0])                # over nothing: it falls
    assert objects(sp)[2, FALLEN] == 1.0 and global_fields(sp)[2] == FAIL_FELL and r == R_FAILURE
    sp, r = step(held, [PLACE, 0.45, -0.25, math.pi / 4])      # free shelf space
    assert global_fields(sp)[1] == RUNNING and global_fields(sp)[0] == -1 and r == R_STEP
    assert objects(sp)[2, YAW] == pytest.approx(math.pi / 4)
    sp, r = step(held, [PLACE, *GOAL_C, 0.0])                  # a non-target in the goal
    assert global_fields(sp)[2] == FAIL_NONTARGET_GOAL and r == R_FAILURE


def test_success_rewards_and_termination():
    s = scene([(0.65, 0.0, 0.0), (0.50, 0.20, 0.0), (0.50, -0.20, 0.0)])
    held, r1 = step(s, [PICK, 0.65, 0.0, 0.0])
    done, r2 = step(held, [PLACE, GOAL_C[0] + 0.05, GOAL_C[1] - 0.05, 0.3])
    assert (r1, r2) == (R_STEP, R_SUCCESS) and global_fields(done)[1] == SUCCESS
    after, r3 = step(done, [PICK, 0.5, 0.2, 0.0])              # a terminal state stays as it is
    assert r3 == 0.0 and np.array_equal(after, done)
    m, _ = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    assert m.is_success(done) and m.is_terminal(done) and not m.is_terminal(s)
    assert m.horizon == 8 and m.discount == 1.0


def test_unknown_shapes_are_drawn_per_problem():
    rng = np.random.default_rng(3)
    _, s1 = FetchUnknownDomain().sample_problem(rng)
    _, s2 = FetchUnknownDomain().sample_problem(rng)
    assert not np.allclose(objects(s1)[:, FAM:P4], objects(s2)[:, FAM:P4])
    from selflearn.envs.fetch.unknown import unknown_shapes
    fams = unknown_shapes(3)(rng, 300)[:, :, 0]
    assert set(np.unique(fams).astype(int)) == {BOX, CYLINDER, LSHAPE}


def test_likelihood_has_a_floor_and_checks_the_grasp_flag():
    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    o = m.initial_observation(s, np.random.default_rng(1))
    far = s.copy()
    objects(far)[:, Y] += 0.3                                  # every object somewhere else
    held = s.copy()
    global_fields(held)[0] = 1                                 # the grasp flag disagrees
    ll = m.obs_loglik(o, None, None, np.stack([s, far, held]))
    assert np.all(np.isfinite(ll)) and ll[0] > -1.0
    assert ll[1] == pytest.approx(math.log(LIK_FLOOR), abs=1e-6)
    assert ll[2] == pytest.approx(math.log(LIK_FLOOR), abs=1e-6)
    near = s.copy()
    objects(near)[1, Y] += 0.01
    assert m.obs_loglik(o, None, None, near[None])[0] < ll[0]  # 1 cm off is less likely than the truth


def test_repeated_particles_and_batches_give_what_each_state_gives_alone():
    """The shortcuts of the filter's hot path are exact: a batch with repeated states renders and weighs
    each row as that state alone, and ``covers_nearer`` is the render-based test it replaces."""
    rng = np.random.default_rng(3)
    m, s = FetchUnknownDomain().sample_problem(rng, world="analytic")
    o = m.initial_observation(s, rng)
    Q = m.observation_proposal(o, 12, rng)
    S = np.concatenate([Q[[0, 1, 0, 2, 1, 0, 3, 3, 2, 0]], m.initial_belief(2, rng)])   # repeats, as after resampling
    depth, seg = render(S)
    ll = log_likelihood(o, S)
    for i in range(len(S)):
        d1, g1 = render(S[i:i + 1])
        assert np.array_equal(depth[i], d1[0]) and np.array_equal(seg[i], g1[0])
        assert ll[i] == pytest.approx(log_likelihood(o, S[i:i + 1])[0], abs=1e-9)
    limit = split_observation(o)[0] - 0.01
    alone = np.zeros((len(Q), state_dim(1)))
    alone[:, :FIELDS_PER_OBJECT] = objects(Q)[:, 0]
    global_fields(alone)[:, 0] = -1
    objects(alone)[::2, 0, X] -= 0.2                           # half of them in front of the occluders
    d, g = render(alone)
    expected = ((g == 1) & (d < limit[None])).any(1)
    assert expected.any() and not expected.all()
    assert np.array_equal(covers_nearer(alone, limit), expected)
    assert distinct_rows(S)[0].size == 6 and distinct_rows(np.eye(9)) is None


def test_observation_of_the_wrong_shape_is_one_error():
    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    with pytest.raises(UserError, match="2049 floats"):
        m.obs_loglik(np.zeros(100), None, None, s[None])
    with pytest.raises(UserError, match="2049 floats"):
        m.observation_proposal(np.zeros((32, 32)), 4, np.random.default_rng(0))


def test_unknown_domain_and_option_are_one_error():
    from selflearn.plan import get_domain
    from selflearn.plan.registry import DOMAINS

    DOMAINS.discover("selflearn.envs")
    with pytest.raises(UserError, match="unknown domain"):
        get_domain("fetch-nope")
    assert get_domain("fetch-known").name == "fetch-known"
    with pytest.raises(UserError, match="option"):
        FetchKnownDomain().sample_problem(np.random.default_rng(0), colour="red")
    with pytest.raises(UserError, match="world"):
        FetchKnownDomain().sample_problem(np.random.default_rng(0), world="gazebo")


def test_belief_uses_the_observation_not_the_true_state():
    """Two true states that differ only where the camera cannot see (the hidden target) give the same
    observation, hence the same initial belief and the same proposal: nothing else reaches the belief."""
    m, s1 = FetchKnownDomain().sample_problem(np.random.default_rng(5), world="analytic")
    s2 = s1.copy()
    rng = np.random.default_rng(9)
    for _ in range(200):                                       # another hidden target pose
        objects(s2)[0, X], objects(s2)[0, Y] = 0.6 + 0.1 * rng.uniform(-1, 1), 0.15 * rng.uniform(-1, 1)
        if target_hidden(s2[None])[0] and pairwise_clear(objects(s2[None]))[0] and abs(objects(s2)[0, Y] - objects(s1)[0, Y]) > 0.03:
            break
    o1 = m.initial_observation(s1, np.random.default_rng(2))
    o2 = m.initial_observation(s2, np.random.default_rng(2))
    assert np.array_equal(o1, o2)
    pf = BootstrapFilter(m, 30)
    b1, b2 = pf.initial(o1, np.random.default_rng(4)), pf.initial(o2, np.random.default_rng(4))
    assert np.array_equal(b1.particles, b2.particles)
    Q = m.observation_proposal(o1, 40, np.random.default_rng(0))
    _, seg = render(Q)
    assert (~(seg == 1).any(1)).mean() > 0.5                   # most proposals keep the target hidden
    est = objects(Q)[:, 1:, :2].mean(0)                        # visible occluders found near the truth
    assert np.abs(est - objects(s1)[1:, :2]).max() < 0.03


def test_step_batch_matches_step_and_guide_proposes_legal_kinds():
    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    rng = np.random.default_rng(0)
    A = np.stack([policy_action(s, rng) for _ in range(8)])
    SP, O, R, T = m.step_batch(np.repeat(s[None], 8, 0), A, rng)
    for i in range(8):
        sp, _, r, t = m.step(s, A[i], rng)
        assert np.allclose(sp, SP[i]) and r == R[i] and t == T[i]
    assert O.shape == (8, m.obs_dim)

    class Node:                                                # the little a guide reads of a node
        def __init__(self, o):
            self.o, self.states, self.cache = o, [], {}
            self.tree = type("T", (), {"model": m})()

    o = m.initial_observation(s, rng)
    node = Node(o)                                             # no belief at hand: the root image's proposal
    for _ in range(10):
        a = FetchGuide().propose_action(node, rng)
        assert a[0] == PICK                                    # on a top face in a particle (the hidden target too)
        hit = point_on_top(world_parts(objects(node.cache["proposal"])), a[1:2][None], a[2:3][None])
        assert hit.any()


def test_filter_skips_the_proposal_only_when_it_could_not_trigger_recovery():
    """Z <= 1 (``max_loglik`` = 0): a belief that explains o at least ``deprivation_ratio`` well needs
    no proposal (the update is then identical to one that draws it and does not recover); a belief
    that cannot explain o (the occluder was moved where no particle put it) still recovers."""
    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(5), world="analytic")
    o = m.initial_observation(s, np.random.default_rng(2))
    pf = BootstrapFilter(m, 30)
    b = pf.initial(o, np.random.default_rng(4))
    calls = []
    real = m.observation_proposal
    m.observation_proposal = lambda o_, n, rng: calls.append(n) or real(o_, n, rng)
    # the same scene seen again (a fresh depth noise draw): the belief explains it
    o_same = m.initial_observation(s, np.random.default_rng(7))
    nb = pf._correct(b, b.particles, m.obs_loglik(o_same, b.particles, None, b.particles), o_same,
                     np.random.default_rng(1))
    assert calls == [] and nb.recoveries == b.recoveries
    # the occluders moved 6 cm to the side: no particle explains the image, the proposal is drawn
    s2 = s.copy()
    objects(s2)[1:, Y] += 0.06
    o_moved = m.initial_observation(s2, np.random.default_rng(7))
    nb2 = pf._correct(b, b.particles, m.obs_loglik(o_moved, b.particles, None, b.particles), o_moved,
                      np.random.default_rng(1))
    assert calls == [30] and nb2.recoveries == b.recoveries + 1
    err = np.abs(objects(nb2.particles)[:, 1:, Y].mean(0) - objects(s2)[1:, Y]).max()
    assert err < 0.03
