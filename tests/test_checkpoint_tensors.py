"""Bad tensors in a checkpoint and observations off an env's declared space.

A checkpoint's safetensors arrays must have exactly the names, shapes and dtypes the run's config builds,
the weights and optimizer moments must be finite, and the replay counters must agree with the capacity, each
other and state.json: anything else is refused at load as a corrupt checkpoint (never broadcast into the
memory, never resumed on). An env whose observations do not have its observation_space's shape is named as
the cause, at reset and at the step where it happens (not a numpy broadcast error deep in the memory)."""

from __future__ import annotations

import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.numpy import load_file as load_numpy
from safetensors.numpy import save_file as save_numpy
from safetensors.torch import load_file as load_torch
from safetensors.torch import save_file as save_torch

from clirun import run_cli
from selflearn.core.errors import UserError

BITFLIP = ["train", "--env", "bitflip", "--n-bits", "4", "--quiet"]


@pytest.fixture
def ck(bitflip_checkpoint) -> Path:
    return bitflip_checkpoint    # tests/conftest.py: a fresh copy of a 2-episode bit-flip checkpoint


def _metadata(path: Path) -> dict:
    with safe_open(str(path), framework="numpy") as f:
        return f.metadata()


def edit_memory(ck: Path, edit) -> None:
    """Rewrite memory.safetensors after ``edit(arrays)``, keeping its metadata (the checkpoint id)."""
    path = ck / "memory.safetensors"
    meta, arrays = _metadata(path), load_numpy(str(path))
    edit(arrays)
    save_numpy({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(path), metadata=meta)


def edit_weights(ck: Path, edit) -> None:
    path = ck / "weights.safetensors"
    meta, tensors = _metadata(path), load_torch(str(path))
    edit(tensors)
    save_torch({k: v.contiguous() for k, v in tensors.items()}, str(path), metadata=meta)


def _refused(ck: Path, expect: str) -> None:
    """Refused with one clear message by Agent.load and by 'selflearn train --resume' alike."""
    from selflearn.agent import Agent

    with pytest.raises(UserError) as e:
        Agent.load(ck)
    message = str(e.value)
    assert message.startswith(f"corrupt checkpoint {str(ck)!r}: "), message
    assert expect in message, message
    assert message.endswith("restore the folder from a good copy"), message
    code, _, err = run_cli(BITFLIP + ["--episodes", "4", "--resume", str(ck)])
    lines = err.strip().splitlines()
    assert code != 0 and len(lines) == 1 and "Traceback" not in err, err
    assert expect in lines[0], err


def test_a_memory_array_of_another_shape_is_refused_not_broadcast(ck):
    edit_memory(ck, lambda a: a.update({"storage.absolute": a["storage.absolute"][:1].copy()}))
    _refused(ck, "memory.safetensors's storage.absolute has shape (1,), the run's config needs (100000,)")


def test_a_memory_field_of_another_shape_is_refused(ck):
    edit_memory(ck, lambda a: a.update({"storage.field.obs": np.zeros((100000, 5), np.float32)}))
    _refused(ck, "memory.safetensors's storage.field.obs has shape (100000, 5), the run's config needs (100000, 4)")


def test_a_memory_array_of_another_dtype_is_refused(ck):
    edit_memory(ck, lambda a: a.update({"storage.field.reward": a["storage.field.reward"].astype(np.float64)}))
    _refused(ck, "memory.safetensors's storage.field.reward has dtype float64, the run's config needs float32")


def test_impossible_memory_counters_are_refused(ck):
    edit_memory(ck, lambda a: a.update({"storage.counters": np.array([10**9, 10**9], np.int64)}))
    _refused(ck, "storage.counters say 1000000000 transitions were stored, but state.json counts 400 env steps")


def test_memory_counters_that_contradict_each_other_are_refused(ck):
    edit_memory(ck, lambda a: a.update({"storage.counters": np.array([400, 401], np.int64)}))
    _refused(ck, "storage.counters are (400, 401)")


def test_slots_that_contradict_the_counters_are_refused(ck):
    def edit(a):
        a["storage.absolute"][7] = 99
    edit_memory(ck, edit)
    _refused(ck, "storage.absolute has 99 at slot 7, but 400 stored transitions in a capacity of 100000 put 7 there")


def test_a_missing_or_extra_array_is_refused(ck, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(ck, other)
    edit_memory(ck, lambda a: a.pop("storage.episode_end"))
    _refused(ck, "memory.safetensors lacks storage.episode_end, which the run's config needs")
    edit_weights(other, lambda t: t.update({"q.9.weight": torch.zeros(3)}))
    _refused(other, "weights.safetensors holds q.9.weight, which the run's config does not build")


@pytest.mark.parametrize("dtype", [torch.int32, torch.float64])
def test_weights_of_another_dtype_are_refused(ck, dtype):
    edit_weights(ck, lambda t: t.update({k: v.to(dtype) for k, v in t.items()}))
    _refused(ck, f"has dtype {str(dtype)[6:]}, the run's config needs float32")


def test_weights_of_another_shape_are_refused(ck):
    edit_weights(ck, lambda t: t.update({"q.0.weight": torch.zeros(64, 5)}))
    _refused(ck, "weights.safetensors's q.0.weight has shape (64, 5), the run's config needs (64, 4)")


@pytest.mark.parametrize("key", ["q.0.weight", "opt.v"])
def test_non_finite_weights_or_optimizer_moments_are_refused(ck, key):
    edit_weights(ck, lambda t: t.update({key: torch.full_like(t[key], float("nan"))}))
    _refused(ck, f"weights.safetensors's {key} holds non-finite values")


def test_a_config_edited_after_the_save_is_refused_by_the_key_recorded_with_the_weights(ck):
    """state.json records ``core.keys.config_key`` of the config (the results store keys its rows with the same
    function): a config.json changed afterwards, still a valid config (another seed), is refused at load."""
    import json

    from selflearn.core.keys import config_key
    from selflearn.rl.checkpoint import load_checkpoint, read_config
    from selflearn.runs.store import config_key as store_key

    assert store_key is config_key
    assert json.loads((ck / "state.json").read_text())["config_key"] == config_key(read_config(ck).to_dict())
    load_checkpoint(ck)
    config = json.loads((ck / "config.json").read_text())
    (ck / "config.json").write_text(json.dumps({**config, "seed": config["seed"] + 1}))
    with pytest.raises(UserError, match=r"config.json was changed after the save"):
        load_checkpoint(ck)


def test_good_checkpoints_still_load_and_resume(tmp_path):
    """No false alarm: a ring buffer that wrapped, and a rank-prioritized memory, resume as before."""
    from selflearn.agent import Agent

    for extra in (["--capacity", "150", "--batch-size", "16", "--learning-starts", "20"],
                  ["--memory", "prank", "--capacity", "300", "--batch-size", "16", "--learning-starts", "20"]):
        folder = tmp_path / extra[1]
        code, _, err = run_cli(BITFLIP + ["--episodes", "2", "--save", str(folder)] + extra)
        assert code == 0, err
        Agent.load(folder)
        code, _, err = run_cli(BITFLIP + ["--episodes", "3", "--resume", str(folder)] + extra)
        assert code == 0, err


# -- observations off the declared observation_space ---------------------------------------------------------
class _OffSpaceEnv(gym.Env):
    """Declares Box shape (3,); returns shape (5,) from reset (bad_reset) or from its third step."""

    def __init__(self, bad_reset: bool = False):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.bad_reset, self.t = bad_reset, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(5 if self.bad_reset else 3, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(5 if self.t >= 3 else 3, np.float32), 0.0, False, self.t >= 10, {}


gym.register("test_checkpoint_tensors/OffSpaceReset-v0", entry_point=_OffSpaceEnv, kwargs={"bad_reset": True})
gym.register("test_checkpoint_tensors/OffSpaceStep-v0", entry_point=_OffSpaceEnv)


@pytest.mark.parametrize("name, where", [("test_checkpoint_tensors/OffSpaceReset-v0", "after reset"),
                                         ("test_checkpoint_tensors/OffSpaceStep-v0", "at step 2 of episode 0")])
def test_an_observation_off_its_space_names_the_env_and_where(name, where):
    from selflearn.agent import Agent

    with pytest.raises(UserError) as e:
        Agent.train(env=name, method="dqn", episodes=2, learning_starts=1, batch_size=2)
    message = str(e.value)
    assert f"the env {name!r} returned an observation of shape (5,) {where}" in message, message
    assert "Box(-1.0, 1.0, (3,), float32)" in message, message
