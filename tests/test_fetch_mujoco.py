"""MuJoCo as the fetching world and referee: same camera image, same rules on clear cases, clean errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from selflearn.envs.fetch import mujoco_world  # noqa: E402
from selflearn.envs.fetch.known import FetchKnownDomain  # noqa: E402
from selflearn.envs.fetch.scene import (FAIL_INFEASIBLE, FAIL_RASH, FALLEN, PICK, PLACE, R_FAILURE, R_STEP,  # noqa: E402
                                        global_fields, objects)
from selflearn.envs.fetch.unknown import FetchUnknownDomain  # noqa: E402
from selflearn.core.errors import UserError  # noqa: E402
from test_fetch_model import BEHIND, scene  # noqa: E402  (same folder)


def test_ray_caster_matches_mujoco_depth_and_segmentation():
    for D, seed in ((FetchKnownDomain(), 0), (FetchUnknownDomain(), 4)):
        m, s = D.sample_problem(np.random.default_rng(seed))
        o_mj = mujoco_world.MujocoWorld(m, s).observe(None)
        o_np = m.initial_observation(s, None)
        r = m.image ** 2
        assert np.mean(o_mj[r:2 * r] == o_np[r:2 * r]) > 0.99
        same = o_mj[r:2 * r] == o_np[r:2 * r]
        assert np.abs(o_mj[:r] - o_np[:r])[same].max() < 1e-3


def test_mujoco_world_executes_the_rules_on_clear_cases():
    m, _ = FetchKnownDomain().sample_problem(np.random.default_rng(0))
    world = mujoco_world.MujocoWorld(m, scene(BEHIND))
    s, o, r, done = world.execute(np.array([PICK, 0.65, 0.0, 0.0]))        # rash fetch
    assert done and r == R_FAILURE and global_fields(s)[2] == FAIL_RASH and objects(s)[1, FALLEN] == 1.0
    world = mujoco_world.MujocoWorld(m, scene(BEHIND))
    s, o, r, done = world.execute(np.array([PICK, 0.52, 0.25, 0.0]))       # a free occluder
    assert not done and r == R_STEP and global_fields(s)[0] == 2 and o[-1] == 1.0
    s, o, r, done = world.execute(np.array([PLACE, 0.45, -0.25, 0.0]))     # set down elsewhere
    assert not done and global_fields(s)[0] == -1
    assert np.allclose(objects(s)[2, :2], (0.45, -0.25), atol=0.01)
    s, o, r, done = world.execute(np.array([PICK, 0.40, -0.35, 0.0]))      # no object there
    assert done and global_fields(s)[2] == FAIL_INFEASIBLE


def test_agreement_check_counts_disagreements():
    res = mujoco_world.check_agreement(FetchKnownDomain(), pairs=12, seed=3)
    assert res["pairs"] == 12 and 0.0 <= res["agreement"] <= 1.0
    disagreeing = sum(res["disagreements"].values())
    assert res["agreement"] == 1.0 or disagreeing >= 1
    assert set(res["per_field"]) == {"feasible", "fell", "success"}


def test_a_scene_that_fails_to_load_is_one_line():
    with pytest.raises(UserError) as err:
        mujoco_world.load_scene("<mujoco><worldbody><geom type='box' size='0.1'")
    assert "failed to load" in str(err.value) and "\n" not in str(err.value)


def test_fetch_check_command(capsys):
    from selflearn.cli import main

    main(["fetch", "check", "--domain", "fetch-known", "--pairs", "3", "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["pairs"] == 3 and out["domain"] == "fetch-known"
    with pytest.raises(SystemExit) as exc:
        main(["fetch", "check", "--domain", "lightdark"])
    assert exc.value.code == 2
