"""The fetching referee (docs/fetching.md, "MuJoCo: the world and the referee"): the analytic drag's
pushes against MuJoCo on constructed cases, the outcome classes and their scores, the pair sampler, and
MuJoCo's state of a held object."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from selflearn.envs.fetch import mujoco_world  # noqa: E402
from selflearn.envs.fetch.geometry import point_on_top, world_parts  # noqa: E402
from selflearn.envs.fetch.known import FetchKnownDomain  # noqa: E402
from selflearn.envs.fetch.mujoco_world import CLASSES, PAIR_KINDS, classes_of, confusion_scores  # noqa: E402
from selflearn.envs.fetch.scene import (FAIL_RASH, FALLEN, PICK, PLACE, X, Y, YAW, global_fields,  # noqa: E402
                                        objects)
from test_fetch_model import BEHIND, scene, step  # noqa: E402  (same folder)


@pytest.fixture(scope="module")
def model():
    return FetchKnownDomain().sample_problem(np.random.default_rng(0))[0]


def both(model, s, a):
    """(analytic next state, MuJoCo next state) of action a from state s."""
    a = np.asarray(a, dtype=float)
    sp, _ = step(s, a)
    sm, _, _, _ = mujoco_world.MujocoWorld(model, s).execute(a)
    return sp, sm


def test_a_target_pick_through_its_occluder_is_a_rash_fetch_in_both(model):
    s = scene(BEHIND)                                          # occluder 1 straight in front of the target
    a = [PICK, 0.65, 0.0, 0.0]
    sp, sm = both(model, s, a)
    for out in (sp, sm):
        c = classes_of(s, np.array(a), out)
        assert c["rash fetch"] and c["fell"] and c["feasible"] and not c["success"]
        assert global_fields(out)[2] == FAIL_RASH and objects(out)[1, FALLEN] == 1.0 and objects(out)[2, FALLEN] == 0.0


def test_a_glancing_hit_turns_the_occluder_aside_in_both(model):
    # occluder 1's footprint (y 0.015 .. 0.175) overlaps the target's corridor (y +-0.03) by 1.5 cm
    s = scene([(0.65, 0.0, 0.0), (0.50, 0.095, 0.0), (0.50, -0.25, 0.0)])
    a = np.array([PICK, 0.65, 0.0, 0.0])
    sp, sm = both(model, s, a)
    before = objects(s)[1]
    for out in (sp, sm):
        c = classes_of(s, a, out)
        assert c["feasible"] and not c["fell"] and c["bystander moved"]
        o = objects(out)[1]
        assert o[X] < before[X] - 0.005 and o[Y] > before[Y] + 0.005 and o[YAW] < -0.05   # back, aside, turned away
        assert objects(out)[2, X] == pytest.approx(0.50, abs=0.003)                     # the other one untouched
    # (how far: the push's size is a fit over all hit objects, benchmarks/fetch_push_fit.py; since the
    # drag is kinematic, MuJoCo shoves this one 7 cm back and turns it 0.9 rad, the model 2 cm and 0.1 rad)


def test_placements_next_to_an_object_agree(model):
    s = scene(BEHIND, held=2)                                  # occluder 2 in the hand
    # occluder 1 spans y -0.08 .. 0.08; the held one (yaw 0) set down 5 mm beside it fits, 1 cm into it does not
    for y, feasible in ((0.165, True), (0.15, False)):
        a = np.array([PLACE, 0.50, y, 0.0])
        sp, sm = both(model, s, a)
        for out in (sp, sm):
            c = classes_of(s, a, out)
            assert c["feasible"] == feasible and not c["fell"] and not c["bystander moved"]


def test_confusion_scores_on_a_toy_confusion():
    pred = [True, True, False, False, True, False]
    true = [True, False, True, False, True, False]
    r = confusion_scores(pred, true)
    assert (r["tp"], r["fp"], r["fn"], r["tn"]) == (2, 1, 1, 2)
    assert r["precision"] == pytest.approx(2 / 3) and r["recall"] == pytest.approx(2 / 3)
    assert r["false_positive_rate"] == pytest.approx(1 / 3)
    none = confusion_scores([False, False], [False, False])
    assert none["precision"] is None and none["recall"] is None and none["false_positive_rate"] == 0.0


def test_outcome_classes_of_one_step():
    s = scene(BEHIND)
    a = np.array([PICK, 0.52, 0.25, 0.0])                      # occluder 2: nothing in its way
    sp, _ = step(s, a)
    c = classes_of(s, a, sp)
    assert set(c) == set(CLASSES) and c["feasible"] and not any(c[k] for k in CLASSES if k != "feasible")
    moved = sp.copy()
    objects(moved)[1, X] -= 0.02                               # a bystander shifted by 2 cm
    assert classes_of(s, a, moved)["bystander moved"] and classes_of(s, a, moved)["bystander moved by a PICK"]
    objects(moved)[1, X] += 0.015                              # by 5 mm: not moved
    assert not classes_of(s, a, moved)["bystander moved"]
    held = s.copy()                                            # a PLACE that shoves a neighbour: moved, not by a PICK
    global_fields(held)[0] = 1
    place = np.array([PLACE, 0.5, -0.2, 0.0])
    after = held.copy()
    global_fields(after)[0] = -1
    objects(after)[2, X] += 0.02
    c = classes_of(held, place, after)
    assert c["bystander moved"] and not c["bystander moved by a PICK"]


def test_the_pair_sampler_makes_each_kind():
    pairs = mujoco_world.sample_pairs(FetchKnownDomain(), 60, seed=2)
    kinds = {k for _, _, _, k in pairs}
    assert kinds == set(PAIR_KINDS)
    for _, s, a, kind in pairs:
        G, O = global_fields(s), objects(s)
        if kind == "target pick":
            assert a[0] == PICK and G[0] < 0
            assert point_on_top(world_parts(O[None]), a[None, 1:2], a[None, 2:3])[0, 0]
        elif kind == "place next to":
            assert a[0] == PLACE and G[0] >= 0
        elif kind == "edge pick":
            assert a[0] == PICK and G[0] < 0


def test_the_referee_reports_every_class_on_a_few_pairs():
    res = mujoco_world.check_agreement(FetchKnownDomain(), pairs=8, seed=3)
    assert set(res["classes"]) == set(CLASSES)
    for c in res["classes"].values():
        assert c["tp"] + c["fp"] + c["fn"] + c["tn"] == 8
    assert sum(k["pairs"] for k in res["by_kind"].values()) == 8
    assert 0.0 <= res["unexplained_images"] <= 1.0 and 0.0 <= res["agreement"] <= res["agreement_feasible_fell_success"]


def test_mujoco_state_of_an_object_placed_and_picked_again(model):
    world = mujoco_world.MujocoWorld(model, scene(BEHIND))
    s1, _, _, _ = world.execute(np.array([PICK, 0.52, 0.25, 0.0]))        # occluder 2 from (0.50, 0.25, 0)
    assert global_fields(s1)[0] == 2 and np.allclose(objects(s1)[2, [X, Y, YAW]], (0.50, 0.25, 0.0), atol=1e-6)
    s2, _, _, _ = world.execute(np.array([PLACE, 0.45, -0.25, 0.5]))      # set down elsewhere, turned
    placed = objects(s2)[2, [X, Y, YAW]]
    assert np.allclose(placed, (0.45, -0.25, 0.5), atol=0.01)
    s3, _, _, done = world.execute(np.array([PICK, 0.45, -0.25, 0.0]))    # and picked again
    assert not done and global_fields(s3)[0] == 2
    # the held object's pose is the one it had when picked (not the episode's start pose) ...
    assert np.allclose(objects(s3)[2, [X, Y, YAW]], placed, atol=1e-9)
    # ... which is what the analytic model keeps for it
    sa, _ = step(s2, [PICK, 0.45, -0.25, 0.0])
    assert global_fields(sa)[0] == 2 and np.allclose(objects(sa)[2, [X, Y, YAW]], objects(s3)[2, [X, Y, YAW]])
    # a PLACE turns it from there, in both
    a = np.array([PLACE, 0.55, -0.2, -0.5])
    s4, _, _, _ = world.execute(a)
    sb, _ = step(s3, a)
    assert abs(math.remainder(objects(s4)[2, YAW] - objects(sb)[2, YAW], 2 * math.pi)) < 0.02
    assert np.allclose(objects(s4)[2, [X, Y]], objects(sb)[2, [X, Y]], atol=0.01)


def test_a_dragged_object_pushes_what_it_meets_and_keeps_its_mass():
    """MuJoCo's drag is kinematic: a small cylinder dragged straight at a large one carries it off the shelf
    (its own small mass used to let it sink 7 cm into the other and pass through); a glancing drag shoves the
    other aside by centimetres; the dragged body's mass and inertia are its own again afterwards."""
    from selflearn.envs.fetch.unknown import FetchUnknownDomain

    model, s = FetchUnknownDomain().sample_problem(np.random.default_rng(0))
    O = objects(s)
    O[:, 3:9] = ((1, 0.025, 0.025, 0.045, 0, 0), (1, 0.06, 0.06, 0.09, 0, 0), (0, 0.04, 0.08, 0.1, 0, 0))
    O[:, [X, Y, YAW]] = ((0.62, 0.0, 0.3), (0.47, 0.0, 0.2), (0.5, -0.3, 0.0))
    global_fields(s)[:] = (-1, 0, 0)
    a = np.array([PICK, 0.62, 0.0, 0.0])
    world = mujoco_world.MujocoWorld(model, s)
    mass, inertia = world.m.body_mass.copy(), world.m.body_inertia.copy()
    sm, _, _, _ = world.execute(a)
    assert objects(sm)[1, FALLEN] == 1.0 and global_fields(sm)[2] == FAIL_RASH
    assert np.array_equal(world.m.body_mass, mass) and np.array_equal(world.m.body_inertia, inertia)
    objects(s)[1, Y] = 0.03                                    # 5.5 cm of the large one in the corridor
    sm, _, _, _ = mujoco_world.MujocoWorld(model, s).execute(a)
    assert objects(sm)[1, FALLEN] == 0.0 and objects(sm)[1, Y] > 0.06 and objects(sm)[1, X] < 0.44
