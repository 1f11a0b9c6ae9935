"""The compiled single-state paths of object fetching (``envs/fetch/fast.py``) give the reference numpy
paths' results bitwise, on random states of both domains (held and fallen objects, L-shapes, cylinders,
drags that hit, placements in and off the shelf, terminal states); the model's fast step, likelihood and
rollout plan exactly as the reference ones; and ``benchmarks/fetch_speed.py`` side by side at a toy size."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from selflearn.envs.fetch import fast
from selflearn.envs.fetch import geometry as G
from selflearn.envs.fetch.camera import DEPTH_NOISE, MAX_DEPTH, render
from selflearn.envs.fetch.known import FetchKnownDomain
from selflearn.envs.fetch.likelihood import distances, log_likelihood, object_clouds
from selflearn.envs.fetch.model import FetchModel
from selflearn.envs.fetch.scene import (CYLINDER, FAILURE, FALLEN, FAM, LSHAPE, P1, P2, P4, PICK, PLACE, RUNNING,
                                        SUCCESS, X, Y, YAW, objects)
from selflearn.envs.fetch.transition import transition
from selflearn.envs.fetch.unknown import FetchUnknownDomain
from selflearn.plan.model import Rollout

ROOT = Path(__file__).resolve().parents[1]
DOMAINS = [FetchKnownDomain(), FetchUnknownDomain()]


def random_action(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A PICK near a random object's centre (often on its top face: drags that hit their neighbours), a
    uniform PICK, or a PLACE anywhere from the goal square to beyond the back plate; the kind mostly
    the one the hand allows."""
    holding = s[-3] >= 0
    if rng.random() < 0.1:
        holding = not holding
    if holding:
        return np.array([PLACE, rng.uniform(0.0, 0.85), rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi)])
    O = objects(s)
    if rng.random() < 0.8:
        k = int(rng.integers(len(O)))
        return np.array([PICK, O[k, X] + rng.normal() * 0.02, O[k, Y] + rng.normal() * 0.02, 0.0])
    return np.array([PICK, rng.uniform(0.3, 0.8), rng.uniform(-0.3, 0.3), 0.0])


def random_states(domain, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """States reached by random actions from sampled problems, some with objects made fallen, some with a
    family forced (cylinders and L-shapes on fetch-unknown), terminal ones included."""
    out: list[np.ndarray] = []
    while len(out) < n:
        _, s = domain.sample_problem(rng, world="analytic")
        O = objects(s)
        if domain.name == "fetch-unknown" and rng.random() < 0.5:       # all cylinders or all L-shapes
            fam = CYLINDER if rng.random() < 0.5 else LSHAPE
            for k in range(len(O)):
                O[k, FAM] = fam
                if fam == CYLINDER:
                    O[k, P2] = O[k, P1] = 0.03 + 0.03 * rng.random()
                else:
                    O[k, P1], O[k, P2], O[k, P4] = 0.06 + 0.08 * rng.random(), 0.06 + 0.08 * rng.random(), 0.03
        if rng.random() < 0.2:
            O[int(rng.integers(len(O))), FALLEN] = 1.0
        for _ in range(5):
            out.append(s.copy())
            sp, _ = transition(s[None], random_action(s, rng)[None])
            s = sp[0]
            if s[-2] != RUNNING:
                out.append(s.copy())
                break
    return out


needs_mirror = pytest.mark.skipif(not fast.mirrors_transition(), reason="fast.transition1 does not mirror "
                                  "transition.py: see test_fast_transition_mirrors_transition_py")


def test_fast_transition_mirrors_transition_py():
    """transition.py is a source fast._transition_kernel mirrors; after a change of transition.py, port it
    into fast._transition_kernel and add the new sha256 to fast.TRANSITION_SOURCES (until then the model
    steps with transition.py: right, but without the compiled speed)."""
    assert fast.mirrors_transition(), (f"transition.py's code hash {fast.transition_source_hash()} is not in "
                                       f"fast.TRANSITION_SOURCES (nor its transition function's, "
                                       f"{fast.transition_function_hash()}, in fast.TRANSITION_FUNCTIONS): port "
                                       f"its rules into fast._transition_kernel")


def test_fast_kernels_call_the_code_they_were_compiled_with():
    """The camera's and the geometry's kernels that fast.py's cached kernels call are unchanged (numba's
    cache would keep a changed callee compiled in); after a change, put the new hashes in fast.CALLEES."""
    assert fast.kernels_current(), f"update fast.CALLEES to {fast.callee_hashes()}"


@needs_mirror
@pytest.mark.parametrize("domain", DOMAINS, ids=lambda d: d.name)
def test_transition1_is_transition_bitwise(domain):
    rng = np.random.default_rng(11)
    states = random_states(domain, rng, 300)
    kinds = set()
    for s in states:
        for _ in range(3):
            a = random_action(s, rng)
            SP, R = transition(s[None], a[None])
            sp, r = fast.transition1(s, a)
            assert np.array_equal(SP[0], sp, equal_nan=True) and R[0] == r, (s, a, SP[0], sp)
            knocked = bool((objects(sp)[:, FALLEN] > objects(s)[:, FALLEN]).any())
            bystander = np.arange(len(objects(s))) != int(sp[-3])
            pushed = bool((bystander & (objects(sp)[:, X] != objects(s)[:, X]) & (objects(sp)[:, FALLEN] < 0.5)).any())
            kinds.add((int(sp[-3] >= 0), int(sp[-2]), int(sp[-1]), knocked, pushed and a[0] < 0.5))
    assert any(k[4] for k in kinds)                                     # the push rule moves objects aside
    statuses = {k[1] for k in kinds}
    assert {RUNNING, SUCCESS, FAILURE} <= statuses or {RUNNING, FAILURE} <= statuses
    assert any(k[3] for k in kinds) and any(k[0] for k in kinds)       # knocked objects, held objects


@needs_mirror
def test_transition1_drag_hits_carry_or_push_aside():
    """A box dragged through a neighbour standing in front of it: the same outcome as transition.py for
    every lateral offset (carried and fallen, pushed aside, missed)."""
    rng = np.random.default_rng(3)
    _, s = FetchKnownDomain().sample_problem(rng, world="analytic")
    O = objects(s)
    O[:, YAW] = 0.0
    O[0, X], O[0, Y] = 0.7, 0.0
    O[2, X], O[2, Y] = 0.7, 0.35
    outcomes = set()
    for dy in np.linspace(-0.2, 0.2, 81):
        t = s.copy()
        objects(t)[1, X], objects(t)[1, Y] = 0.5, dy
        a = np.array([PICK, 0.7, 0.0, 0.0])
        SP, R = transition(t[None], a[None])
        sp, r = fast.transition1(t, a)
        assert np.array_equal(SP[0], sp) and R[0] == r
        outcomes.add((bool(objects(sp)[1, FALLEN]), bool(objects(sp)[1, Y] != dy)))
    assert (True, False) in outcomes and (False, False) in outcomes


@pytest.mark.parametrize("domain", DOMAINS, ids=lambda d: d.name)
def test_render1_and_hausdorff1_are_the_numpy_paths_bitwise(domain):
    rng = np.random.default_rng(5)
    model, s0 = domain.sample_problem(rng, world="analytic")
    clouds_of = []
    for _ in range(3):                                            # observations of other problems, too
        m, s = domain.sample_problem(rng, world="analytic")
        clouds_of.append(m.initial_observation(s, rng))
    for s in random_states(domain, rng, 150):
        d, g = render(s[None])
        d1, g1 = fast.render1(s)
        assert np.array_equal(d[0], d1) and np.array_equal(g[0], g1)
        for o in clouds_of + [model.initial_observation(s, rng)]:
            clouds = object_clouds(o, len(objects(s)))
            packed = fast.pack_observation(o, len(objects(s)))
            assert fast.hausdorff1(packed, s, d1, g1) == distances(clouds, s[None], d, g)[0]


def test_pack_observation_is_pack_clouds_of_object_clouds():
    """The same point sets, per object; an object of more than CLOUD_POINTS pixels takes the numpy path."""
    rng = np.random.default_rng(2)
    m, s = FetchUnknownDomain().sample_problem(rng, world="analytic")
    o = m.initial_observation(s, rng)
    big = o.copy()
    big[1024:2048] = np.where(np.arange(1024) < 700, 2.0, big[1024:2048])    # object 1 on 700 pixels
    big[:700] = 0.5 + rng.random(700)
    for obs in (o, big):
        pts, off = fast.pack_observation(obs, 3)
        ref_pts, ref_off = fast.pack_clouds(object_clouds(obs, 3))
        assert np.array_equal(off, ref_off)
        for k in range(3):
            a, b = pts[off[k]:off[k + 1]], ref_pts[ref_off[k]:ref_off[k + 1]]
            assert np.array_equal(a[np.lexsort(a.T[::-1])], b[np.lexsort(b.T[::-1])])
            assert np.all(np.diff(a[:, 0]) >= 0)                                 # sorted by x


def test_noisy_observation_is_the_numpy_formula():
    rng = np.random.default_rng(0)
    depth, seg, noise = rng.uniform(0.1, 3.0, 1024), rng.integers(0, 4, 1024).astype(float), rng.standard_normal(1024)
    ref = np.concatenate([np.minimum(noise * DEPTH_NOISE + depth, MAX_DEPTH), seg, [1.0]])
    assert np.array_equal(fast.noisy_observation(noise, depth, seg, True), ref)


class RefModel(FetchModel):
    """FetchModel with the reference numpy step, likelihood and rollout (the code before fast.py)."""

    def step(self, s, a, rng):
        SP, R = transition(np.asarray(s, dtype=float)[None], np.asarray(a, dtype=float)[None])
        depth, seg = render(SP, self.image)
        r = depth.shape[1]
        out = np.empty((1, 2 * r + 1))
        noise = rng.standard_normal((1, r))
        noise *= DEPTH_NOISE
        noise += depth
        np.minimum(noise, MAX_DEPTH, out=out[:, :r])
        out[:, r:2 * r] = seg
        out[:, 2 * r] = SP[:, -3] >= 0
        return SP[0], out[0], float(R[0]), bool(SP[0, -2] != RUNNING)

    def obs_lik(self, o, s, a, sp):
        return math.exp(float(log_likelihood(o, np.asarray(sp)[None], self.image)[0]))

    def rollout(self, s, depth, rng, record=False):
        from selflearn.envs.fetch.guide import policy_action

        value, steps, reached = 0.0, 0, False
        s = np.asarray(s, dtype=float)
        for _ in range(depth):
            if s[-2] != RUNNING:
                break
            SP, R = transition(s[None], policy_action(s, rng)[None])
            s, r = SP[0], float(R[0])
            value, steps = value + r, steps + 1
            if s[-2] != RUNNING:
                reached = bool(s[-2] == SUCCESS)
                break
        return Rollout(value, steps, reached)


def _as_ref(model: FetchModel) -> RefModel:
    ref = copy.copy(model)
    ref.__class__ = RefModel
    return ref


@needs_mirror
@pytest.mark.parametrize("domain", DOMAINS, ids=lambda d: d.name)
def test_model_fast_paths_are_the_reference_bitwise(domain):
    rng = np.random.default_rng(9)
    model, _ = domain.sample_problem(rng, world="analytic")
    ref = _as_ref(model)
    o_prev = None
    for i, s in enumerate(random_states(domain, rng, 60)):
        a = random_action(s, rng)
        got = model.step(s, a, np.random.default_rng(i))
        want = ref.step(s, a, np.random.default_rng(i))
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and got[2:] == want[2:]
        for o in (got[1], o_prev) if o_prev is not None else (got[1],):
            assert model.obs_lik(o, s, a, got[0]) == ref.obs_lik(o, s, a, want[0])
            assert model.obs_lik(o, s, a, want[0].copy()) == ref.obs_lik(o, s, a, want[0])   # not the cached render
        o_prev = got[1]
        r1, r2 = model.rollout(s, 8, np.random.default_rng(i)), ref.rollout(s, 8, np.random.default_rng(i))
        assert (r1.value, r1.steps, r1.reached) == (r2.value, r2.steps, r2.reached)


@needs_mirror
@pytest.mark.parametrize("domain", DOMAINS, ids=lambda d: d.name)
def test_pomcpow_plans_the_same_with_the_fast_paths(domain):
    from selflearn.envs.fetch.domain import POMCPOW_DEFAULTS
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import POMCPOW, POMCPOWParams

    params = POMCPOWParams(**{**POMCPOW_DEFAULTS, "sims": 30})
    for seed in range(2):
        rng = np.random.default_rng(seed)
        model, s = domain.sample_problem(rng, world="analytic")
        o = model.initial_observation(s, rng)
        b = BootstrapFilter(model, 30).initial(o, rng)
        runs = []
        for m in (model, _as_ref(model)):
            ex = ExecutedHistory(m.goal, m.action_dim, m.obs_dim, observations=[o])
            res = POMCPOW(params, domain.random_guide(params)).plan(m, b, ex, np.random.default_rng(100 + seed),
                                                                     keep_tree=True)
            runs.append((res.action, [(ha.n, ha.q) for ha in res.tree.root.children], res.tree.size()))
        assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1:] == runs[1][1:]


def test_place_feasible_and_covered_are_the_transition_rules():
    """fast.place_feasible is transition.py's PLACE feasibility (a PLACE that is not infeasible), and
    fast.covered says no point is covered in the sampled (non-overlapping) scenes; both agree with the
    guide's numpy versions where guide.py has them."""
    from selflearn.envs.fetch import guide
    from selflearn.envs.fetch.scene import FAIL_INFEASIBLE

    rng = np.random.default_rng(4)
    for domain in DOMAINS:
        for s in random_states(domain, rng, 80):
            if s[-3] >= 0 and s[-2] == RUNNING:
                A = np.stack([random_action(s, rng) for _ in range(8)])
                A[:, 0] = PLACE
                ok = fast.place_feasible(s, A)
                SP, _ = transition(np.repeat(s[None], len(A), 0), A)
                assert np.array_equal(ok, SP[:, -1] != FAIL_INFEASIBLE)
                if hasattr(guide, "place_feasible"):
                    assert np.array_equal(ok, guide.place_feasible(s, A))
            for k in range(len(objects(s))):
                x, y = objects(s)[k, X] + rng.normal() * 0.03, objects(s)[k, Y] + rng.normal() * 0.03
                if hasattr(guide, "covered"):
                    assert fast.covered(s, k, x, y) == guide.covered(s, k, x, y)


def _parts_meet_reference(P, Q, sweep=0.0, margin=0.0):
    """geometry.parts_meet as it was (axes by np.concatenate of broadcast views)."""
    shape = np.broadcast_shapes(P["cx"].shape, Q["cx"].shape)
    pax, pay = G._axes(P)
    qax, qay = G._axes(Q)
    dcx, dcy = Q["cx"] - P["cx"], Q["cy"] - P["cy"]
    dn = np.maximum(np.hypot(dcx, dcy), 1e-12)
    nx = np.concatenate([np.broadcast_to(pax, shape + (4,)), np.broadcast_to(qax, shape + (4,)), np.zeros(shape + (1,)),
                         np.broadcast_to((dcx / dn)[..., None], shape + (1,))], -1)
    ny = np.concatenate([np.broadcast_to(pay, shape + (4,)), np.broadcast_to(qay, shape + (4,)), np.ones(shape + (1,)),
                         np.broadcast_to((dcy / dn)[..., None], shape + (1,))], -1)
    d = dcx[..., None] * nx + dcy[..., None] * ny
    rp, rq = G.half_width(P, nx, ny), G.half_width(Q, nx, ny)
    shift = -sweep * nx
    hi, lo = rp + np.maximum(0.0, shift) + rq + margin, -rp + np.minimum(0.0, shift) - rq - margin
    return ((d <= hi) & (d >= lo)).all(-1)


def test_geometry_numpy_paths_unchanged():
    rng = np.random.default_rng(6)
    S = np.stack(random_states(FetchUnknownDomain(), rng, 200))
    O = objects(S)
    P = G.world_parts(O)
    c = np.cos(O[..., YAW])[..., None]
    assert np.array_equal(P["c"], np.broadcast_to(c, P["cx"].shape)) and P["c"].shape == P["cx"].shape
    a = {k: v[:, :, None, :, None] for k, v in P.items()}
    b = {k: v[:, None, :, None, :] for k, v in P.items()}
    for sweep in (0.0, 2.0):
        assert np.array_equal(G.parts_meet(a, b, sweep), _parts_meet_reference(a, b, sweep))


def test_fetch_speed_side_by_side_at_a_toy_size():
    """benchmarks/fetch_speed.py --baseline: two workers (here against this same tree), paired rounds, every
    round figure with both sides and a ratio."""
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "fetch_speed.py"), "--domain", "fetch-unknown",
                          "--baseline", str(ROOT), "--rounds", "2", "--repeats", "2", "--plans", "1", "--sims", "3",
                          "--filters", "1", "--json"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(res["figures"]) == {"analytic_step_ms", "step_plus_likelihood_ms", "filter_update_100_ms",
                                   "plan_step_100_sims_ms", "plan_sims_per_second"}
    for f in res["figures"].values():
        assert len(f["ratio_per_round"]) == 2 and f["this"] > 0 and f["baseline"] > 0 and math.isfinite(f["ratio"])
    assert "plan_sims_per_second" in out.stdout and "ratio" in out.stdout


@pytest.mark.parametrize("domain", DOMAINS, ids=lambda d: d.name)
def test_obs_loglik_of_a_batch_is_log_likelihood_bitwise(domain):
    """The model's batched likelihood (the filter's, rejuvenation's) with the compiled distances: the
    numpy log_likelihood, bitwise, on batches with repeated rows, held and fallen objects."""
    rng = np.random.default_rng(8)
    model, s = domain.sample_problem(rng, world="analytic")
    S = np.stack(random_states(domain, rng, 40))
    S = np.concatenate([S, S[:7]])                                    # repeated rows
    for o in (model.initial_observation(s, rng), model.initial_observation(S[3], rng)):
        assert np.array_equal(model.obs_loglik(o, S, None, S), log_likelihood(o, S, model.image))
        SP, O, _, _ = model.step_batch(S, np.array([PICK, 0.6, 0.0, 0.0]), rng)
        assert np.array_equal(model.obs_loglik(o, S, None, SP), log_likelihood(o, SP, model.image))
