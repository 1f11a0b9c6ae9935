"""Object fetching (SPEC B.10): the analytic model's rules, the camera, the likelihood, the beliefs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selflearn.envs.fetch import model as F
from selflearn.envs.fetch.known import FetchKnownDomain, known_shapes
from selflearn.envs.fetch.unknown import FetchUnknownDomain
from selflearn.core.errors import UserError
from selflearn.plan.belief import BootstrapFilter


def scene(poses, n=3, held=-1):
    """A known-classes state with objects at (x, y, yaw) poses (object 0 = the target)."""
    s = np.zeros(F.state_dim(n))
    O = F.objects(s)
    O[:, F.FAM:F.P4 + 1] = known_shapes(n)(np.random.default_rng(0), 1)[0]
    for k, (x, y, yaw) in enumerate(poses):
        O[k, F.X], O[k, F.Y], O[k, F.YAW] = x, y, yaw
    F.glob(s)[:] = (held, F.RUNNING, F.FAIL_NONE)
    return s


def step(s, a):
    sp, r = F.transition(s[None], np.asarray(a, dtype=float)[None])
    return sp[0], float(r[0])


# target straight behind occluder 1; occluder 2 well to the side
BEHIND = [(0.65, 0.0, 0.0), (0.50, 0.0, 0.0), (0.50, 0.25, 0.0)]


def test_sampler_hides_the_target_and_keeps_objects_apart():
    rng = np.random.default_rng(1)
    S = F.sample_scenes(rng, known_shapes(3), 3, 20)
    _, seg = F.render(S)
    assert not (seg == 1).any()                                # no target pixel in any start scene
    assert F.pairwise_clear(F.objects(S)).all()                # >= 1 cm apart
    O = F.objects(S)
    assert (np.abs(O[:, 0, F.X] - 0.6) <= 0.1).all() and (np.abs(O[:, 1:, F.X] - 0.5) <= 0.05).all()
    S2 = S.copy()
    F.objects(S2)[:, 1:, F.FALLEN] = 1.0                       # without the occluders it would be seen
    assert not F.target_hidden(S2).any()


def test_pick_needs_a_point_on_a_top_face():
    s = scene(BEHIND)
    sp, r = step(s, [F.PICK, 0.52, 0.25, 0.0])                 # on occluder 2: nothing in its way
    assert F.glob(sp)[0] == 2 and F.glob(sp)[1] == F.RUNNING and r == F.R_STEP
    sp, r = step(s, [F.PICK, 0.40, -0.30, 0.0])                # empty shelf
    assert F.glob(sp)[1] == F.FAILURE and F.glob(sp)[2] == F.FAIL_INFEASIBLE and r == F.R_FAILURE
    sp, _ = step(s, [F.PLACE, 0.5, -0.3, 0.0])                 # PLACE with an empty hand
    assert F.glob(sp)[2] == F.FAIL_INFEASIBLE


def test_rash_fetch_knocks_the_occluder_off():
    s = scene(BEHIND)
    sp, r = step(s, [F.PICK, 0.65, 0.0, 0.0])                  # pull the target out through occluder 1
    assert F.objects(sp)[1, F.FALLEN] == 1.0 and F.objects(sp)[2, F.FALLEN] == 0.0
    assert F.glob(sp)[2] == F.FAIL_RASH and r == F.R_FAILURE
    clear = scene([(0.65, 0.0, 0.0), (0.50, 0.20, 0.0), (0.50, -0.20, 0.0)])
    sp, r = step(clear, [F.PICK, 0.65, 0.0, 0.0])              # nothing in the corridor
    assert F.glob(sp)[0] == 0 and F.glob(sp)[1] == F.RUNNING and not F.objects(sp)[:, F.FALLEN].any()


def test_placement_overlap_support_and_goal():
    s = scene(BEHIND)
    held, _ = step(s, [F.PICK, 0.50, 0.25, 0.0])               # holding occluder 2
    sp, _ = step(held, [F.PLACE, 0.50, 0.02, 0.0])             # onto occluder 1
    assert F.glob(sp)[2] == F.FAIL_INFEASIBLE
    sp, _ = step(held, [F.PLACE, 0.79, -0.3, 0.0])             # into the back plate
    assert F.glob(sp)[2] == F.FAIL_INFEASIBLE
    sp, r = step(held, [F.PLACE, 0.28, 0.3, 0.0])              # over nothing: it falls
    assert F.objects(sp)[2, F.FALLEN] == 1.0 and F.glob(sp)[2] == F.FAIL_FELL and r == F.R_FAILURE
    sp, r = step(held, [F.PLACE, 0.45, -0.25, math.pi / 4])    # free shelf space
    assert F.glob(sp)[1] == F.RUNNING and F.glob(sp)[0] == -1 and r == F.R_STEP
    assert F.objects(sp)[2, F.YAW] == pytest.approx(math.pi / 4)
    sp, r = step(held, [F.PLACE, *F.GOAL_C, 0.0])              # a non-target in the goal
    assert F.glob(sp)[2] == F.FAIL_NONTARGET_GOAL and r == F.R_FAILURE


def test_success_rewards_and_termination():
    s = scene([(0.65, 0.0, 0.0), (0.50, 0.20, 0.0), (0.50, -0.20, 0.0)])
    held, r1 = step(s, [F.PICK, 0.65, 0.0, 0.0])
    done, r2 = step(held, [F.PLACE, F.GOAL_C[0] + 0.05, F.GOAL_C[1] - 0.05, 0.3])
    assert (r1, r2) == (F.R_STEP, F.R_SUCCESS) and F.glob(done)[1] == F.SUCCESS
    after, r3 = step(done, [F.PICK, 0.5, 0.2, 0.0])            # a terminal state stays as it is
    assert r3 == 0.0 and np.array_equal(after, done)
    m, _ = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    assert m.is_success(done) and m.is_terminal(done) and not m.is_terminal(s)
    assert m.horizon == 8 and m.discount == 1.0


def test_unknown_shapes_are_drawn_per_problem():
    rng = np.random.default_rng(3)
    _, s1 = FetchUnknownDomain().sample_problem(rng)
    _, s2 = FetchUnknownDomain().sample_problem(rng)
    assert not np.allclose(F.objects(s1)[:, F.FAM:F.P4], F.objects(s2)[:, F.FAM:F.P4])
    from selflearn.envs.fetch.unknown import unknown_shapes
    fams = unknown_shapes(3)(rng, 300)[:, :, 0]
    assert set(np.unique(fams).astype(int)) == {F.BOX, F.CYLINDER, F.LSHAPE}


def test_likelihood_has_a_floor_and_checks_the_grasp_flag():
    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    o = m.initial_observation(s, np.random.default_rng(1))
    far = s.copy()
    F.objects(far)[:, F.Y] += 0.3                              # every object somewhere else
    held = s.copy()
    F.glob(held)[0] = 1                                        # the grasp flag disagrees
    ll = m.obs_loglik(o, None, None, np.stack([s, far, held]))
    assert np.all(np.isfinite(ll)) and ll[0] > -1.0
    assert ll[1] == pytest.approx(math.log(F.LIK_FLOOR), abs=1e-6)
    assert ll[2] == pytest.approx(math.log(F.LIK_FLOOR), abs=1e-6)
    near = s.copy()
    F.objects(near)[1, F.Y] += 0.01
    assert m.obs_loglik(o, None, None, near[None])[0] < ll[0]  # 1 cm off is less likely than the truth


def test_repeated_particles_and_batches_give_what_each_state_gives_alone():
    """The shortcuts of the filter's hot path are exact: a batch with repeated states renders and weighs
    each row as that state alone, and ``covers_nearer`` is the render-based test it replaces."""
    rng = np.random.default_rng(3)
    m, s = FetchUnknownDomain().sample_problem(rng, world="analytic")
    o = m.initial_observation(s, rng)
    Q = m.observation_proposal(o, 12, rng)
    S = np.concatenate([Q[[0, 1, 0, 2, 1, 0, 3, 3, 2, 0]], m.initial_belief(2, rng)])   # repeats, as after resampling
    depth, seg = F.render(S)
    ll = F.log_likelihood(o, S)
    for i in range(len(S)):
        d1, g1 = F.render(S[i:i + 1])
        assert np.array_equal(depth[i], d1[0]) and np.array_equal(seg[i], g1[0])
        assert ll[i] == pytest.approx(F.log_likelihood(o, S[i:i + 1])[0], abs=1e-9)
    limit = F.split_observation(o)[0] - 0.01
    alone = np.zeros((len(Q), F.state_dim(1)))
    alone[:, :F.NOBJ] = F.objects(Q)[:, 0]
    F.glob(alone)[:, 0] = -1
    F.objects(alone)[::2, 0, F.X] -= 0.2                       # half of them in front of the occluders
    d, g = F.render(alone)
    expected = ((g == 1) & (d < limit[None])).any(1)
    assert expected.any() and not expected.all()
    assert np.array_equal(F.covers_nearer(alone, limit), expected)
    assert F.distinct_rows(S)[0].size == 6 and F.distinct_rows(np.eye(9)) is None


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
        F.objects(s2)[0, F.X], F.objects(s2)[0, F.Y] = 0.6 + 0.1 * rng.uniform(-1, 1), 0.15 * rng.uniform(-1, 1)
        if F.target_hidden(s2[None])[0] and F.pairwise_clear(F.objects(s2[None]))[0] and abs(F.objects(s2)[0, F.Y] - F.objects(s1)[0, F.Y]) > 0.03:
            break
    o1 = m.initial_observation(s1, np.random.default_rng(2))
    o2 = m.initial_observation(s2, np.random.default_rng(2))
    assert np.array_equal(o1, o2)
    pf = BootstrapFilter(m, 30)
    b1, b2 = pf.initial(o1, np.random.default_rng(4)), pf.initial(o2, np.random.default_rng(4))
    assert np.array_equal(b1.particles, b2.particles)
    Q = m.observation_proposal(o1, 40, np.random.default_rng(0))
    _, seg = F.render(Q)
    assert (~(seg == 1).any(1)).mean() > 0.5                   # most proposals keep the target hidden
    est = F.objects(Q)[:, 1:, :2].mean(0)                      # visible occluders found near the truth
    assert np.abs(est - F.objects(s1)[1:, :2]).max() < 0.03


def test_step_batch_matches_step_and_guide_proposes_legal_kinds():
    from selflearn.envs.fetch.model import FetchGuide

    m, s = FetchKnownDomain().sample_problem(np.random.default_rng(0), world="analytic")
    rng = np.random.default_rng(0)
    A = np.stack([F.policy_action(s, rng) for _ in range(8)])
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
    visible = set(np.unique(o[1024:2048][o[1024:2048] > 0]).astype(int) - 1)
    for _ in range(10):
        a = FetchGuide().propose_action(Node(o), rng)
        assert a[0] == F.PICK
        hit = F.point_on_top(F.world_parts(F.objects(s)[None]), a[1:2][None], a[2:3][None])[0]
        assert not hit.any() or set(np.flatnonzero(hit)) <= visible  # never the hidden target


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
    F.objects(s2)[1:, F.Y] += 0.06
    o_moved = m.initial_observation(s2, np.random.default_rng(7))
    nb2 = pf._correct(b, b.particles, m.obs_loglik(o_moved, b.particles, None, b.particles), o_moved,
                      np.random.default_rng(1))
    assert calls == [30] and nb2.recoveries == b.recoveries + 1
    err = np.abs(F.objects(nb2.particles)[:, 1:, F.Y].mean(0) - F.objects(s2)[1:, F.Y]).max()
    assert err < 0.03
