"""The fetching belief (docs/fetching.md, issue 27): per-particle fits, rejuvenation after resampling
(resample-move), the shape posterior, and the calibration benchmark's code path at a toy size."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from selflearn.envs.fetch.camera import EYE
from selflearn.envs.fetch.known import FetchKnownDomain
from selflearn.envs.fetch.rejuvenation import Rejuvenator
from selflearn.envs.fetch.scene import FAM, P1, P4, X, Y, YAW, distinct_rows, objects
from selflearn.envs.fetch.unknown import FetchUnknownDomain, unknown_shapes
from selflearn.envs.lightdark import LightDark
from selflearn.plan.belief import BootstrapFilter

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "belief_calibration.py"


def _distinct(P: np.ndarray) -> int:
    rep = distinct_rows(P, 1)
    return len(P) if rep is None else len(rep[0])


def _problem(domain=FetchKnownDomain, seed=5):
    m, s = domain().sample_problem(np.random.default_rng(seed), world="analytic")
    return m, s, m.initial_observation(s, np.random.default_rng(2))


# ---- the filter's hook ------------------------------------------------------------------------------
def test_models_without_the_hook_filter_exactly_as_before():
    """Light-dark has no ``rejuvenate``: the filter leaves its particles alone; an identity hook (which
    draws nothing) gives bit-identical beliefs, so the hook's call site changes nothing else."""
    model = LightDark(goal=(-1.5, 0.0))
    assert not hasattr(model, "rejuvenate")

    class WithIdentityHook(LightDark):
        calls = 0

        def rejuvenate(self, particles, a, o, rng):
            WithIdentityHook.calls += 1
            return particles

    def run(m):
        pf, rng = BootstrapFilter(m, 50), np.random.default_rng(3)
        s = m.initial_belief(1, np.random.default_rng(1))[0]
        b = pf.initial(None, rng)
        out = []
        for t in range(6):
            a = np.array([0.5, -0.3])
            s, o, _, _ = m.step(s, a, rng)
            b = pf.update(b, a, o, rng)
            out.append((b.particles.copy(), b.weights.copy()))
        return out

    plain, hooked = run(LightDark(goal=(-1.5, 0.0))), run(WithIdentityHook(goal=(-1.5, 0.0)))
    for (p1, w1), (p2, w2) in zip(plain, hooked):
        assert np.array_equal(p1, p2) and np.array_equal(w1, w2)
    assert WithIdentityHook.calls > 0                     # it was called (after the resamplings)


def test_the_hook_runs_right_after_resampling_and_its_particles_are_checked():
    m, s, o = _problem()
    seen = []
    real = m.rejuvenate
    m.rejuvenate = lambda P, a, o_, rng: seen.append((len(P), a)) or real(P, a, o_, rng)
    pf = BootstrapFilter(m, 30)
    b = pf.initial(o, np.random.default_rng(4))               # prior particles miss the occluders: recovery
    assert seen == [(30, None)] and np.allclose(b.weights, 1 / 30)
    m.rejuvenate = lambda P, a, o_, rng: P[:5]
    from selflearn.plan.contract import ContractError
    with pytest.raises(ContractError, match="rejuvenate"):
        pf.initial(o, np.random.default_rng(4))


# ---- the fetch model's rejuvenation ------------------------------------------------------------------
def test_rejuvenation_makes_particles_distinct_and_keeps_them_consistent_with_the_image():
    m, s, o = _problem()
    without = BootstrapFilter(m, 60)
    m.rejuvenate = None                                        # the hook switched off: resampled copies
    b0 = without.initial(o, np.random.default_rng(4))
    del m.rejuvenate
    b1 = BootstrapFilter(m, 60).initial(o, np.random.default_rng(4))
    assert _distinct(b1.particles) >= 30 > _distinct(b0.particles)
    ll0 = m.obs_loglik(o, b0.particles, None, b0.particles)
    ll1 = m.obs_loglik(o, b1.particles, None, b1.particles)
    assert np.median(ll1) > -6.0 and np.median(ll1) > np.median(ll0) - 3.0   # still explain the image
    from selflearn.envs.fetch.camera import render
    assert (~(render(b1.particles)[1] == 1).any(1)).mean() > 0.9            # the target stays hidden
    est = objects(b1.particles)[:, 1:, :2].mean(0)                          # occluders near the truth
    assert np.abs(est - objects(s)[1:, :2]).max() < 0.02


def test_the_true_state_never_reaches_the_rejuvenated_belief():
    """Two true states that differ only behind the occluders give the same images, hence the same
    belief after the first update (with its proposal, resampling and rejuvenation)."""
    m, s1, _ = _problem()
    from selflearn.envs.fetch.start_scenes import pairwise_clear, target_hidden
    s2, rng = s1.copy(), np.random.default_rng(9)
    for _ in range(300):
        objects(s2)[0, X], objects(s2)[0, Y] = 0.6 + 0.1 * rng.uniform(-1, 1), 0.15 * rng.uniform(-1, 1)
        far = abs(objects(s2)[0, Y] - objects(s1)[0, Y]) > 0.03
        if far and target_hidden(s2[None])[0] and pairwise_clear(objects(s2[None]))[0]:
            break
    o1, o2 = (m.initial_observation(s, np.random.default_rng(2)) for s in (s1, s2))
    assert np.array_equal(o1, o2)
    pf = BootstrapFilter(m, 30)
    b1, b2 = pf.initial(o1, np.random.default_rng(4)), pf.initial(o2, np.random.default_rng(4))
    a = np.array([1.0, 0.5, 0.3, 0.0])                         # an infeasible PLACE: nothing moves
    n1 = pf.update(b1, a, o1, np.random.default_rng(6))
    n2 = pf.update(b2, a, o2, np.random.default_rng(6))
    assert np.array_equal(n1.particles, n2.particles) and np.array_equal(n1.weights, n2.weights)


def _toy(model, log_pi):
    """A Rejuvenator whose target density is the toy ``log_pi`` (the moves and their ratios are real)."""
    o = model.initial_observation(model.initial_belief(1, np.random.default_rng(0))[0], np.random.default_rng(0))
    R = Rejuvenator(model, o, np.random.default_rng(11))
    R.log_target = lambda S, only=None, where=None: np.where(True if where is None else where, log_pi(S), -np.inf)
    return R


def test_pose_and_fit_moves_leave_a_known_posterior_invariant():
    """Toy target: object 1's x, y ~ N((0.5, 0.0), 1 cm^2), yaw ~ N(0.3, 0.1^2). Starting from exact
    draws, random walks and the fit-mixture independence moves (with arbitrary fits) keep it."""
    m, s, _ = _problem()
    mu, sd = np.array([0.5, 0.0, 0.3]), np.array([0.01, 0.01, 0.1])

    def log_pi(S):
        z = (objects(S)[:, 1, X:YAW + 1] - mu) / sd
        return -0.5 * (z ** 2).sum(1)

    R = _toy(m, log_pi)
    rng = np.random.default_rng(1)
    n = 4000
    S = np.repeat(s[None], n, 0)
    objects(S)[:, 1, X:YAW + 1] = mu + sd * rng.standard_normal((n, 3))
    F = np.repeat(objects(s)[1][None], 40, 0)                  # fits off-centre and too narrow: q != pi
    F[:, X:YAW + 1] = mu + [0.006, -0.004, 0.05] + 0.5 * sd * rng.standard_normal((40, 3))
    logp = R.log_target(S)
    for _ in range(6):
        R.pose_walk(S, logp, 1)
        R.fit_draw(S, logp, 1, F)
    got = objects(S)[:, 1, X:YAW + 1]
    assert np.all(np.abs(got.mean(0) - mu) < 4 * sd / math.sqrt(n))     # 4 standard errors
    assert np.all(np.abs(got.std(0) / sd - 1) < 0.05)
    assert (got != mu + 0).any()


def test_family_switch_keeps_a_flat_posterior_flat():
    """Toy target: object 1 uniform in a square of x, y and in yaw, family and sizes from the prior. The
    family switch moves the centre along the view ray; with its Jacobian rho' / rho the square stays
    uniform (also with the yaw redrawn from the image's faces, q_o in the ratio)."""
    m, s = FetchUnknownDomain().sample_problem(np.random.default_rng(3), world="analytic")
    lo, hi = np.array([0.45, -0.05]), np.array([0.55, 0.05])

    def log_pi(S):
        xy = objects(S)[:, 1, X:Y + 1]
        return np.where(((xy >= lo) & (xy <= hi)).all(1), 0.0, -np.inf)

    R = _toy(m, log_pi)
    rng = np.random.default_rng(2)
    n = 4000
    S = np.repeat(s[None], n, 0)
    objects(S)[:, 1, X:Y + 1] = lo + (hi - lo) * rng.random((n, 2))
    objects(S)[:, 1, FAM:P4 + 1] = unknown_shapes(3)(rng, n, 1)
    objects(S)[:, 1, YAW] = rng.uniform(-math.pi, math.pi, n)  # yaw flat too (half the switches redraw it)
    objects(S)[:, 0, X] = 0.7                                  # the others out of the way
    logp = R.log_target(S)
    moved = np.zeros(n, dtype=bool)
    for _ in range(8):
        before = objects(S)[:, 1, X].copy()
        R.family_switch(S, logp, 1)
        moved |= objects(S)[:, 1, X] != before
    assert moved.mean() > 0.5
    rho = np.hypot(objects(S)[:, 1, X] - EYE[0], objects(S)[:, 1, Y] - EYE[1])
    # uniform in the square: the mean distance from the eye and the share in the near half
    ref = lo + (hi - lo) * np.random.default_rng(5).random((200000, 2))
    rho_ref = np.hypot(ref[:, 0] - EYE[0], ref[:, 1] - EYE[1])
    assert abs(rho.mean() - rho_ref.mean()) < 4 * rho_ref.std() / math.sqrt(n)
    fams = np.round(objects(S)[:, 1, FAM])
    assert all(abs((fams == f).mean() - 1 / 3) < 0.05 for f in range(3))


def test_unknown_shapes_prior_support_and_steps():
    fn = unknown_shapes(3)
    rng = np.random.default_rng(0)
    for k in (0, 1):
        draws = fn(rng, 500, k)
        assert fn.in_support(draws, k).all()
        bad = draws.copy()
        bad[:, 1] += 1.0
        assert not fn.in_support(bad, k).any()
        steps = fn.size_steps(draws[:, 0], k)
        assert (steps[draws[:, 0] == 1][:, 1] == 0).all() and (steps[draws[:, 0] == 0][:, 3] == 0).all()


def test_unknown_belief_weighs_the_true_family():
    """fetch-unknown: the belief's weight on each visible object's true family beats the prior's 1/3
    on average, and it is near 1 where the image tells the families apart (a few problems; the benchmark
    measures it on many; where a yawed box and a cylinder look alike within the likelihood's 8.5 mm the
    weight is split)."""
    weights = []
    for seed in range(6):
        m, s, o = _problem(FetchUnknownDomain, seed)
        b = BootstrapFilter(m, 60).initial(o, np.random.default_rng(seed))
        seg = o[m.image ** 2:2 * m.image ** 2]
        for k in range(1, m.n_objects):
            if (seg == k + 1).any():
                weights.append(b.weights @ (np.round(objects(b.particles)[:, k, FAM]) == objects(s)[k, FAM]))
    assert np.mean(weights) > 1 / 3 and max(weights) > 0.8


# ---- the benchmark at a toy size -------------------------------------------------------------------
def _bench():
    spec = importlib.util.spec_from_file_location("belief_calibration", BENCH)
    mod = importlib.util.module_from_spec(spec)
    import sys
    sys.path.insert(0, str(BENCH.parent))
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(BENCH.parent))
    return mod


@pytest.mark.parametrize("domain", ["fetch-known", "fetch-unknown"])
def test_calibration_benchmark_code_path_at_a_toy_size(domain):
    bench = _bench()
    res = bench.run_domain(domain, episodes=1, sims=2, particles=20, world="mujoco")
    assert res["steps"] >= 1 and 1 <= res["distinct_median"] <= 20
    q = res["quantities"]
    assert "visible x" in q and "visible y" in q
    for key, v in q.items():
        assert v["coverage"] is None or 0.0 <= v["coverage"] <= 1.0
        assert v["n"] >= 1
    if domain == "fetch-unknown":
        assert "family" in q and "sizes" in q
    bench.show(res)


def test_weighted_quantiles_and_yaw_symmetry():
    bench = _bench()
    v, w = np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.01, 0.49, 0.49, 0.01])
    assert bench.wquantiles(v, w) == [1.0, 2.0]
    # a box's yaw counts modulo pi: particles around pi - 0.05 and a truth at -0.02 agree
    yaw = np.full(10, math.pi - 0.05) + 0.01 * np.arange(10)
    r = bench.measure_yaw(yaw, np.full(10, 0.1), -0.02, math.pi)
    assert r["inside"] == 1.0 and r["error"] < 0.05
    # a box with hx > hy is the same as its quarter-turn with the sides swapped
    o = np.zeros((1, 9))
    o[0, FAM], o[0, P1], o[0, P1 + 1], o[0, YAW] = 0, 0.08, 0.04, 0.1
    c = bench.canonical(o)[0]
    assert c[P1] == 0.04 and c[P1 + 1] == 0.08 and abs(c[YAW] - (0.1 + math.pi / 2)) < 1e-12


# ---- the shape moves of fetch-unknown (issue 27: the under-dispersed shape belief) --------------------
def _shape_toy(fam, n=20000, seed=1):
    """Object 1 of a fetch-unknown scene with toy target: x, y ~ N((0.5, 0), 2 cm^2), yaw ~ N(0.4, 0.5^2)
    (wrapped), family ``fam``, sizes uniform over the prior's ranges; n exact draws of it and a fresh
    independent reference sample."""
    from selflearn.envs.fetch.scene import wrap
    m, s = FetchUnknownDomain().sample_problem(np.random.default_rng(3), world="analytic")
    fn = unknown_shapes(3)
    mu, sd = np.array([0.5, 0.0]), 0.02

    def log_pi(S):
        O = objects(S)[:, 1]
        z = (O[:, X:Y + 1] - mu) / sd
        ok = fn.in_support(O[:, FAM:P4 + 1], 1) & (np.round(O[:, FAM]) == fam)
        return np.where(ok, -0.5 * (z ** 2).sum(1) - 0.5 * (wrap(O[:, YAW] - 0.4) / 0.5) ** 2, -np.inf)

    R = _toy(m, log_pi)
    R.seen_xy[1] = np.array([[0.45, 0.02], [0.47, -0.03], [0.52, 0.0]])   # pivots (any fixed points)
    R.faces[1] = np.array([0.1, 0.15, 0.5, 1.2])                           # face directions (any)

    def draw(rng):
        S = np.repeat(s[None], n, 0)
        d = fn(rng, 20 * n, 1)
        objects(S)[:, 1, FAM:P4 + 1] = d[d[:, 0] == fam][:n]
        objects(S)[:, 1, X:Y + 1] = mu + sd * rng.standard_normal((n, 2))
        objects(S)[:, 1, YAW] = wrap(0.4 + 0.5 * rng.standard_normal(n))
        objects(S)[:, 0, X] = 0.7                                           # the others out of the way
        return S

    return R, draw(np.random.default_rng(seed)), objects(draw(np.random.default_rng(seed + 100)))[:, 1]


@pytest.mark.parametrize("fam", [0, 1, 2])
def test_pivot_turns_anchored_sizes_mirrors_and_face_turns_keep_a_known_posterior(fam, monkeypatch):
    """Toy target per family (``_shape_toy``), started from exact draws: pivot turns, anchored size moves
    (random walk and prior draws, large steps), face turns and, for L-shapes, mirrors keep it: means
    within 5 standard errors of an independent sample, standard deviations within 3 %."""
    from selflearn.envs.fetch import rejuvenation as rj
    monkeypatch.setattr(rj, "ANCHOR_STEP", 0.5)
    monkeypatch.setattr(rj, "ANCHOR_PRIOR", 0.5)
    monkeypatch.setattr(rj, "TURN_STEP", 0.5)
    R, S, ref = _shape_toy(fam)
    logp = R.log_target(S)
    start = S.copy()
    moves = ["pivot_turn", "anchored_size"] + (["face_turn"] if fam != 1 else []) + (["l_mirror"] if fam == 2 else [])
    for _ in range(3):
        for move in moves:
            getattr(R, move)(S, logp, 1)
    got = objects(S)[:, 1]
    assert (got != objects(start)[:, 1]).any(1).mean() > 0.5                  # they move
    n = len(got)
    fields = [X, Y, YAW, P1, P1 + 1, P1 + 2] + ([P4] if fam == 2 else [])
    for f in fields:
        se = ref[:, f].std() * math.sqrt(2.0 / n)
        assert abs(got[:, f].mean() - ref[:, f].mean()) < 5 * se, f
        assert abs(got[:, f].std() / ref[:, f].std() - 1) < 0.03, f


def test_l_mirror_maps_the_footprint_to_its_mirror_image():
    """The three mirrors of an L: across arm A's or arm B's perpendicular bisector, or its diagonal (arms
    swapped): the new L covers exactly the mirror image of the old footprint."""
    from selflearn.envs.fetch.geometry import solid_sdf, world_parts
    from selflearn.envs.fetch.scene import P3

    m, s = FetchUnknownDomain().sample_problem(np.random.default_rng(3), world="analytic")
    R = _toy(m, lambda S: np.zeros(len(S)))
    S = s[None].copy()
    O = objects(S)[:, 1]
    O[:, FAM], O[:, P1], O[:, P1 + 1], O[:, P3], O[:, P4] = 2, 0.14, 0.11, 0.09, 0.04
    O[:, X], O[:, Y], O[:, YAW] = 0.5, 0.02, 0.3
    objects(S)[:, 0, X] = 0.7

    def inside(obj, pts):
        P = {k: v[:, 0] for k, v in world_parts(obj[:, None, :]).items()}
        return solid_sdf(P, np.full(len(obj), 0.6), obj[:, P3], pts)[0] < 0

    g = np.stack(np.meshgrid(np.linspace(0.3, 0.7, 121), np.linspace(-0.2, 0.24, 121)), -1).reshape(-1, 2)
    pts = np.concatenate([g, np.full((len(g), 1), 0.65)], 1)
    old = objects(S)[:, 1].copy()
    cx, cy, _, _ = R._corner_frame(old)
    c, sn = math.cos(0.3), math.sin(0.3)
    a = c * (pts[:, 0] - cx[0]) + sn * (pts[:, 1] - cy[0])                   # the old corner frame
    b = -sn * (pts[:, 0] - cx[0]) + c * (pts[:, 1] - cy[0])

    class Fixed:                                                               # picks the mirror, accepts
        def __init__(self, kind):
            self.kind = kind

        def integers(self, hi, size=None):
            return np.full(size, self.kind)

        def random(self, size):
            return np.full(size, 1e-12)

    for kind, (ma, mb) in enumerate([(0.14 - a, b), (a, 0.11 - b), (b, a)]):
        R.rng = Fixed(kind)
        S2 = S.copy()
        R.l_mirror(S2, np.zeros(1), 1)
        new = objects(S2)[:, 1]
        assert new[0, P1] == 0.11 and new[0, P1 + 1] == 0.14
        mirrored = np.stack([cx[0] + c * ma - sn * mb, cy[0] + sn * ma + c * mb, pts[:, 2]], 1)
        assert inside(old, pts).sum() > 500
        assert np.array_equal(inside(new, pts), inside(old, mirrored))


def test_anchored_size_keeps_the_faces_towards_the_camera():
    """A box seen face-on: its depth (the size along the view) changed by ``anchored_size`` moves the far
    face only; the near face, whose points the image holds, stays on the surface."""
    from selflearn.envs.fetch.geometry import solid_sdf, world_parts
    from selflearn.envs.fetch.scene import P3

    m, s = FetchUnknownDomain().sample_problem(np.random.default_rng(3), world="analytic")
    R = _toy(m, lambda S: np.zeros(len(S)))
    n = 200
    S = np.repeat(s[None], n, 0)
    O = objects(S)[:, 1]
    O[:, FAM], O[:, P1], O[:, P1 + 1], O[:, P3], O[:, YAW] = 0, 0.04, 0.08, 0.09, 0.0   # depth hx along x
    O[:, X], O[:, Y] = 0.5, 0.0
    objects(S)[:, 0, X] = 0.7
    R.rng = np.random.default_rng(0)
    R.anchored_size(S, np.zeros(n), 1)
    O = objects(S)[:, 1]
    changed = O[:, P1] != 0.04
    assert changed.sum() > 20
    near = np.array([[0.46, y, 0.65] for y in np.linspace(-0.07, 0.07, 8)])        # the face x = 0.46
    P = {k: v[:, 0] for k, v in world_parts(O[changed][:, None, :]).items()}
    d = solid_sdf(P, np.full(changed.sum(), 0.6), O[changed, P3], near)
    assert np.abs(d).max() < 1e-9
    assert np.allclose(O[changed, X] - O[changed, P1], 0.46)


def test_face_directions_of_the_image_and_their_density():
    """``face_angles`` of a rendered box recover its yaw modulo pi/2; ``sample_face_yaw`` draws from the
    density ``log_face_yaw`` gives (a histogram against it)."""
    from selflearn.envs.fetch import rejuvenation as rj
    from selflearn.envs.fetch.camera import render
    from selflearn.envs.fetch.scene import P3, state_dim, global_fields

    s = np.zeros(state_dim(1))
    O = objects(s[None])[0]
    O[0, X], O[0, Y], O[0, YAW], O[0, FAM], O[0, P1], O[0, P1 + 1], O[0, P3] = 0.5, 0.05, 0.5, 0, 0.04, 0.08, 0.09
    global_fields(s[None])[0, 0] = -1
    depth, seg = render(s[None])
    a = rj.face_angles(depth[0], seg[0], 0, 32)
    assert len(a) > 20
    err = np.abs((a - 0.5 + math.pi / 4) % (math.pi / 2) - math.pi / 4)
    assert np.median(err) < 0.02
    faces = np.array([0.1, 0.12, 1.5, 0.8])
    y = rj.sample_face_yaw(faces, 400000, np.random.default_rng(0))
    h, e = np.histogram(y, bins=100, range=(-math.pi, math.pi), density=True)
    q = np.exp(rj.log_face_yaw(faces, 0.5 * (e[1:] + e[:-1])))
    assert np.abs(h - q).max() < 0.1 * q.max()
    assert abs(q.sum() * (e[1] - e[0]) - 1) < 1e-6


def test_l_shape_yaw_is_explored_on_a_real_image():
    """fetch-unknown, a problem with a seen L-shaped occluder: from 60 copies of one state (the true one,
    only to have a start the image supports; the moves never look at it) one rejuvenation spreads the
    L's yaw and arm lengths and keeps the particles consistent with the image."""
    from selflearn.envs.fetch.scene import LSHAPE
    for seed in range(40):
        m, s, o = _problem(FetchUnknownDomain, seed)
        seg = o[m.image ** 2:2 * m.image ** 2]
        ks = [k for k in range(1, m.n_objects) if objects(s)[k, FAM] == LSHAPE and (seg == k + 1).sum() > 30]
        if ks:
            break
    k = ks[0]
    P = np.repeat(s[None], 60, 0)
    out = Rejuvenator(m, o, np.random.default_rng(1)).run(P)
    L = np.round(objects(out)[:, k, FAM]) == LSHAPE
    assert L.sum() >= 5 and _distinct(out) > 40
    yaw = objects(out)[L, k, YAW]
    assert np.abs(np.angle(np.exp(1j * (yaw - objects(s)[k, YAW])))).max() > 0.1
    assert objects(out)[L, k, P1].std() > 0.003
    ll = m.obs_loglik(o, out, None, out)
    assert np.median(ll) > -8.0
