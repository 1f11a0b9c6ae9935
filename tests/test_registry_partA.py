"""Part A's registries: a toy sampler, exploration and method defined here run through ``train`` (Python and
``selflearn train`` with module:Name) without touching any other file; the registry refuses duplicates,
unknown names and bad parameters with one line; flat keys route to the component that declares them."""

import json
import sys

import numpy as np
import pytest
import torch
from pydantic import Field

from selflearn.core.errors import UserError
from selflearn.core.registry import ComponentParams, Registry
from selflearn.rl.config import RunConfig
from selflearn.rl.explore import Exploration
from selflearn.rl.methods import DQN, MethodParams
from selflearn.rl.trainer import train

torch.set_num_threads(1)
HERE = __name__  # module:Name references to the toys below
FAST = dict(n_bits=3, episodes=2, max_episode_steps=20, batch_size=8, hidden=(8,), learning_starts=8, eval_episodes=1)


# -- the toys: each a component that a user could write in their own module ------------------------------
class ToySamplerParams(ComponentParams):
    weight: float = Field(1.0, gt=0, le=1)
    flat_names = {"weight": "toy_weight"}


class ToySampler:
    """A base sampler: uniform indices, every importance weight ``weight``; counts its calls."""

    Params = ToySamplerParams
    registry_info = {"role": "base", "needs": "flat"}
    calls = 0

    def __init__(self, capacity=None, total_steps=None, weight=1.0):
        self.weight = weight

    def on_add(self, index):
        pass

    def sample(self, size, batch_size, rng):
        ToySampler.calls += 1
        return rng.integers(0, size, size=batch_size), np.full(batch_size, self.weight, dtype=np.float32)

    def update_priorities(self, indices, td_errors):
        assert np.all(np.isfinite(td_errors))

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class ToyExplorationParams(ComponentParams):
    p: float = Field(0.5, ge=0, le=1)
    flat_names = {"p": "toy_p"}


class ToyExploration(Exploration):
    """Discrete actions: uniform with probability p, else greedy (no schedule)."""

    Params = ToyExplorationParams
    registry_info = {"actions": ("discrete",)}
    selected = 0

    def __init__(self, n_actions, rng, p=0.5):
        super().__init__(rng)
        self.n_actions, self.p = n_actions, p

    def level(self, t):
        return self.p

    def select(self, act, x, t):
        ToyExploration.selected += 1
        return int(self.rng.integers(self.n_actions)) if self.rng.random() < self.p else act(x)


class ToyDQN(DQN):
    """DQN under another name."""

    Params = MethodParams
    registry_info = {"actions": "discrete", "default_explore": "eg"}


# -- the toys through train --------------------------------------------------------------------------------
def test_toy_sampler_and_exploration_train_through_the_python_api():
    ToySampler.calls = ToyExploration.selected = 0
    config = RunConfig(method=f"{HERE}:ToyDQN", memory=f"{HERE}:ToySampler", explore=f"{HERE}:ToyExploration",
                       toy_weight=0.5, toy_p=0.25, **FAST)
    assert config.memory.params.weight == 0.5 and config.explore.params.p == 0.25 and config.toy_p == 0.25
    result = train(config)
    assert result["env_steps"] == 40 and result["updates"] > 0
    assert ToySampler.calls == result["updates"] and ToyExploration.selected == 40
    assert {m["explore"] for m in result["metrics"]} == {0.25}
    again = train(RunConfig.from_dict(config.to_dict()))          # the nested form reads back: same run
    assert [m["td_abs_mean"] for m in again["metrics"]] == [m["td_abs_mean"] for m in result["metrics"]]


def test_toy_sampler_under_a_transform_and_hindsight_rules():
    result = train(RunConfig(memory="hergd", memory_base=f"{HERE}:ToySampler", explore=f"{HERE}:ToyExploration", **FAST))
    assert result["memory"] == "hergd" and result["updates"] > 0
    with pytest.raises(UserError, match="does not work with method 'ddpg'"):
        RunConfig(method="ddpg", explore=f"{HERE}:ToyExploration")


def _cli(argv, capsys):
    from selflearn.cli import main

    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = exc.code or 0
    out = capsys.readouterr()
    return code, out.out, out.err


def test_toys_through_the_command_line(capsys):
    code, out, err = _cli(["train", "--method", f"{HERE}:ToyDQN", "--memory", f"{HERE}:ToySampler",
                           "--explore", f"{HERE}:ToyExploration", "--set", "toy_weight=0.5", "--set", "toy_p=0.1",
                           "--n-bits", "3", "--episodes", "2", "--batch-size", "8", "--hidden", "8",
                           "--learning-starts", "8", "--eval-episodes", "1", "--backward", "autograd", "--quiet",
                           "--json"], capsys)
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["memory"] == f"{HERE}:ToySampler" and result["explore"] == f"{HERE}:ToyExploration"
    assert result["config"]["memory"]["params"] == {"weight": 0.5}
    assert result["config"]["method"]["params"]["backward"] == "autograd" and result["updates"] > 0
    code, _, err = _cli(["train", "--memory", f"{HERE}:NoSuchSampler"], capsys)
    assert code == 2 and "has no 'NoSuchSampler'" in err and len(err.strip().splitlines()) == 1


# -- the registry itself -----------------------------------------------------------------------------------
class _Params(ComponentParams):
    width: int = Field(4, ge=1)


def test_registry_refuses_duplicates_unknown_names_and_bad_params():
    reg = Registry("widget")

    @reg.register("a", params=_Params, description="the first")
    def a():
        return 1

    def other():
        return 2

    reg.register("a", params=_Params)(a)                               # the same object again is fine (re-import)
    with pytest.raises(ValueError, match="registered twice"):
        reg.add("a", other)
    with pytest.raises(UserError) as info:
        reg.get("b")
    assert str(info.value) == "unknown widget 'b'; choose one of: a"
    with pytest.raises(UserError) as info:
        reg.get("a").make_params({"width": 0})
    assert "\n" not in str(info.value) and "width" in str(info.value)
    with pytest.raises(UserError, match="unknown key .depth. for widget a; valid keys: width"):
        reg.get("a").make_params({"depth": 3})
    with pytest.raises(UserError, match="finite"):
        reg.get("a").make_params({"width": float("nan")})


def test_a_new_file_in_a_scanned_package_is_found(tmp_path, monkeypatch):
    pkg = tmp_path / "toy_components"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "registry.py").write_text("from selflearn.core.registry import Registry\nTHINGS = Registry('thing', "
                                     "discover=('toy_components',))\n")
    (pkg / "mine.py").write_text("from toy_components.registry import THINGS\n\n@THINGS.register('mine')\n"
                                 "class Mine:\n    '''my thing'''\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from toy_components.registry import THINGS

    assert THINGS.names() == ["mine"] and THINGS.get("mine").description == "my thing"
    for name in ("toy_components.mine", "toy_components.registry", "toy_components"):
        sys.modules.pop(name, None)


@pytest.mark.parametrize("kwargs, words", [
    (dict(memory="fifo"), ["unknown memory 'fifo'; choose one of: expr, her, hergd, pprop, prank"]),
    (dict(memory="her", memory_base="her"), ["unknown base memory 'her'", "pprop"]),
    (dict(alpha=-1, memory="pprop"), ["bad value for alpha"]),
    (dict(her_k=-1, memory="her"), ["bad value for her_k"]),
    (dict(ou_sigma=float("inf"), method="ddpg", explore="ou"), ["bad value for ou_sigma", "finite"]),
    (dict(backward="symbolic"), ["bad value for backward"]),
    (dict(lern_rate=0.1), ["unknown config key 'lern_rate'", "lr"]),
    (dict(explore={"name": "ou", "params": {"sigmaa": 1}}, method="ddpg"), ["unknown key 'sigmaa' for explore ou"]),
])
def test_bad_components_and_keys_are_one_line(kwargs, words):
    with pytest.raises(UserError) as info:
        RunConfig(**kwargs)
    assert "\n" not in str(info.value)
    for w in words:
        assert w in str(info.value)


def test_flat_keys_route_to_the_component_that_declares_them():
    c = RunConfig(method="ddpg", explore="oua", memory="hergd", memory_base="pprop", alpha=0.5, her_k=2, ou_sigma=0.2,
                  oua_decay_steps=7, n_bits=5, epsilon_decay_steps=9, lr=0.01)
    assert c.memory.base.params.alpha == 0.5 and c.memory.params.k == 2 and c.explore.params.sigma == 0.2
    assert c.explore.params.decay_steps == 7 and c.env.params.n_bits == 5 and c.method.params.lr == 0.01
    assert "epsilon_decay_steps" not in c.to_flat()               # eg's key: inert with oua, as it always was
    assert c.memory == "hergd" and c.memory_base == "pprop" and c.n_bits == 5 and str(c.explore) == "oua"
    assert c.replace(explore="ou").explore.params.sigma == 0.2      # parameters carry over where declared
    assert c.replace(reward="non-shaped").env.params.n_bits == 5
    assert RunConfig.from_dict(c.to_dict()) == c


def test_an_old_flat_checkpoint_config_resumes(tmp_path):
    config = RunConfig(memory="pprop", **FAST)
    train(config, save_dir=tmp_path, callback=lambda event: event["episode"] == 0)
    old = {**config.to_flat(), "memory_base": "expr", "reward": "shaped", "ou_theta": 0.15, "oua_end": 0.0,
           "her_strategy": "future", "end_on_success": False}     # the flat form older versions wrote
    (tmp_path / "config.json").write_text(json.dumps(old))
    resumed = train(config, resume_dir=tmp_path)
    full = train(config)
    assert [m["td_abs_mean"] for m in resumed["metrics"]] == [m["td_abs_mean"] for m in full["metrics"]]


class HalfTransform:
    """A relabelling memory (by its registry_info) that lacks ``end_episode``."""

    registry_info = {"role": "transform", "needs": "flat"}

    def policy_input(self, obs): ...
    def add(self, *transition): ...
    def sample(self, batch_size): ...
    def update_priorities(self, indices, td): ...
    def state_dict(self): ...
    def load_state_dict(self, state): ...


def test_a_module_name_object_must_meet_its_kinds_contract():
    """A ``module:Name`` object is checked against what its registry's components are, before it is built:
    the transform role asks for the transform's methods, a plain class for the sampler's."""
    from selflearn.rl.explore.registry import EXPLORATIONS
    from selflearn.rl.memory.registry import MEMORIES
    from selflearn.rl.methods.registry import METHODS

    with pytest.raises(UserError, match=r"HalfTransform has no end_episode; a memory is a sampler class"):
        MEMORIES.get(f"{HERE}:HalfTransform")
    with pytest.raises(UserError, match=r"Exploration has no on_add, sample, update_priorities"):
        MEMORIES.get("selflearn.rl.explore:Exploration")
    with pytest.raises(UserError, match=r"'numpy:zeros' is not a method: it is a .*, not a class"):
        METHODS.get("numpy:zeros")
    with pytest.raises(UserError, match=r"is not an exploration"):
        EXPLORATIONS.get("json:dumps")
    assert MEMORIES.get("selflearn.rl.memory.base:UniformSampler").name == "expr"   # registered objects pass


def test_a_base_memory_under_a_base_memory_is_refused_not_dropped():
    with pytest.raises(UserError, match=r"memory_base applies only to a memory that relabels over a base .*'expr'"):
        RunConfig(memory="expr", memory_base="pprop")
    with pytest.raises(UserError, match=r"memory_base applies only"):
        RunConfig(memory={"name": "pprop", "base": {"name": "prank"}})
    # the default and the memory's own name stay inert: older checkpoints and the grids write them for every memory
    assert RunConfig(memory="pprop", memory_base="expr").memory.base is None
    assert RunConfig(memory="pprop", memory_base="pprop").memory.base is None
