"""Bad input through the planning Python API is one clear UserError (what is wrong, what would be right),
never a deep internal error and never a silently wrong result: registries, POMCPOWParams, run_episode,
get_domain and module:Name references."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from selflearn.core.errors import UserError
from selflearn.plan import PLANNERS, get_domain
from selflearn.plan.episode import run_episode
from selflearn.plan.guide import RandomGuide
from selflearn.plan.pomcpow import POMCPOWParams

MODULE = Path(__file__).stem  # importable as a top-level module: tests/ is on sys.path
LIGHTDARK = "selflearn.envs.lightdark:LightDarkDomain"


def fresh(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


# -- 1. the registries, from the public API in a fresh process ------------------------------------------
def test_a_fresh_process_finds_the_shipped_domains_and_planners_without_torch_for_unguided_planning():
    """docs/planning.md: ``run_episode(get_domain(...))`` works without first telling the registries to
    discover anything; the learned planners are found too, but only a lookup of one imports torch."""
    out = fresh("import sys\n"
                "from selflearn.plan import get_domain, PLANNERS\n"
                "from selflearn.plan.episode import run_episode\n"
                "from selflearn.plan.pomcpow import POMCPOWParams\n"
                "d = get_domain('lightdark')\n"
                "assert PLANNERS.get('pomcpow').name == 'pomcpow'\n"
                "run_episode(d, 0, POMCPOWParams(sims=3))\n"
                "print('torch' in sys.modules)\n"
                "assert PLANNERS.get('pgp').info['needs_model']\n"
                "print('ok')\n")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "ok"]


def test_a_fresh_process_finds_the_plan_layers_own_planner_without_any_discovery():
    out = fresh("import sys\n"
                "from selflearn.plan import PLANNERS\n"
                "print(PLANNERS.get('pomcpow').name, 'torch' in sys.modules)\n")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["pomcpow", "False"]


def test_an_unknown_name_never_ends_in_an_empty_list_of_choices():
    from selflearn.plan.registry import PlanRegistry

    reg = PlanRegistry("domain", hint="name a class as module:Class")
    for bad in ("lightdark", "", None, 3):
        with pytest.raises(UserError) as exc:
            reg.get(bad)
        msg = str(exc.value)
        assert "choose one of" not in msg and not msg.rstrip().endswith(":"), msg
    with pytest.raises(UserError, match="no domain is registered in this process; name a class as module:Class"):
        reg.get("lightdark")
    reg.add("line", type("LineDomain", (), {"sample_problem": lambda self, rng: None}))
    with pytest.raises(UserError, match="unknown domain 'nope'; choose one of: line$"):
        reg.get("nope")
    with pytest.raises(UserError, match=r"non-empty string .*got None; choose one of: line$"):
        reg.get(None)


def test_a_registered_name_scans_nothing():
    from selflearn.plan.registry import PlanRegistry

    reg = PlanRegistry("planner", hint="h", discover=("no_such_package_to_scan",))
    reg.add("mine", lambda domain, params, model_dir: RandomGuide())
    assert reg.get("mine").name == "mine"     # the package above was never imported
    with pytest.raises(ModuleNotFoundError):  # an unknown name does scan
        reg.get("other")


def test_the_public_registries_in_this_process_list_real_choices():
    with pytest.raises(UserError) as exc:
        PLANNERS.get("no-such-planner")
    assert "pomcpow" in str(exc.value).split("choose one of:")[-1]


# -- 2. POMCPOWParams ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs,name", [
    ({"time_budget": "1"}, "time_budget"), ({"max_depth": "3"}, "max_depth"), ({"sims": "5"}, "sims"),
    ({"c": "10"}, "c"),
    ({"max_depth": 2.5}, "max_depth"), ({"max_depth": math.nan}, "max_depth"), ({"max_depth": math.inf}, "max_depth"),
    ({"max_depth": 0}, "max_depth"), ({"max_depth": True}, "max_depth"),
    ({"sims": True}, "sims"), ({"sims": 2.0}, "sims"), ({"sims": 0}, "sims"), ({"sims": -3}, "sims"),
    ({"c": True}, "c"), ({"k_a": False}, "k_a"), ({"alpha_o": math.nan}, "alpha_o"), ({"k_o": -1.0}, "k_o"),
    ({"alpha_a": math.inf}, "alpha_a"), ({"c": None}, "c"),
    ({"time_budget": True}, "time_budget"), ({"time_budget": 0.0}, "time_budget"),
    ({"time_budget": math.inf}, "time_budget"), ({"time_budget": math.nan}, "time_budget"),
    ({"first_step_hint": "no"}, "first_step_hint"), ({"first_step_hint": 2}, "first_step_hint"),
    ({"first_step_hint": 1}, "first_step_hint"), ({"first_step_hint": None}, "first_step_hint"),
])
def test_bad_params_are_one_user_error_naming_the_parameter(kwargs, name):
    with pytest.raises(UserError, match=f"parameter {name} must be"):
        POMCPOWParams(**kwargs)


def test_params_strings_are_pointed_to_from_dict():
    with pytest.raises(UserError, match="the string '3' .*from_dict parses strings"):
        POMCPOWParams(max_depth="3")
    assert POMCPOWParams.from_dict({"max_depth": "3", "time_budget": "1"}).max_depth == 3


def test_good_params_still_pass():
    p = POMCPOWParams(c=1, k_a=0.0, max_depth=np.int64(4), sims=np.int64(5), time_budget=2, first_step_hint=np.True_)
    assert (p.c, p.max_depth, p.sims, p.time_budget) == (1, 4, 5, 2)
    assert POMCPOWParams(sims=None, time_budget=0.5).sims is None
    assert POMCPOWParams(c=np.float64(3.5)).c == 3.5


@pytest.mark.parametrize("d", [[("sims", 5)], None, "sims=5", 5])
def test_from_dict_of_a_non_mapping_is_a_user_error(d):
    with pytest.raises(UserError, match="POMCPOW parameters must be a mapping"):
        POMCPOWParams.from_dict(d)


@pytest.mark.parametrize("d,name", [({"nope": 1}, "nope"), ({"max_depth": "inf"}, "max_depth"),
                                    ({"max_depth": "2.5"}, "max_depth"), ({"sims": "1e3"}, "sims"),
                                    ({"first_step_hint": "maybe"}, "first_step_hint"), ({"c": "nan"}, "c"),
                                    ({"max_depth": 2.5}, "max_depth"), ({"first_step_hint": 2}, "first_step_hint")])
def test_from_dict_bad_values_name_the_parameter(d, name):
    with pytest.raises(UserError, match=name):
        POMCPOWParams.from_dict(d)


def test_from_dict_still_parses_strings_and_takes_params():
    p = POMCPOWParams.from_dict({"c": "3", "max_depth": "none", "first_step_hint": "off", "sims": " 7 ",
                                 "time_budget": "0.5"})
    assert (p.c, p.max_depth, p.first_step_hint, p.sims, p.time_budget) == (3.0, None, False, 7, 0.5)
    assert POMCPOWParams.from_dict(p) is p


def test_an_unknown_keyword_stays_the_normal_dataclass_error_and_from_dict_names_it():
    with pytest.raises(TypeError, match="unexpected keyword argument 'simz'"):
        POMCPOWParams(simz=5)
    with pytest.raises(UserError, match="unknown POMCPOW parameter 'simz'; choose from: .*sims"):
        POMCPOWParams.from_dict({"simz": 5})


# -- 3. run_episode ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def domain():
    return get_domain(LIGHTDARK)


FAST = POMCPOWParams(sims=2)


@pytest.mark.parametrize("seed", [-1, "a", None, math.nan, 1.5, True, 2**32])
def test_bad_seeds_are_refused(domain, seed):
    with pytest.raises(UserError, match="seed must be"):
        run_episode(domain, seed, FAST)


@pytest.mark.parametrize("n", ["10", 2.5, 0, -1, None, True])
def test_bad_particle_counts_are_refused(domain, n):
    with pytest.raises(UserError, match="n_particles must be a whole number >= 1"):
        run_episode(domain, 0, FAST, n_particles=n)


def test_a_dict_of_params_and_a_domain_name_are_accepted(domain):
    ep = run_episode(LIGHTDARK, 4, {"sims": "2"}, n_particles=np.int64(20))
    same = run_episode(domain, np.int64(4), FAST, n_particles=20)
    assert ep.seed == same.seed == 4 and np.array_equal(ep.states, same.states)
    assert ep.sims[0] == 2


@pytest.mark.parametrize("params,match", [({"simz": 5}, "unknown POMCPOW parameter 'simz'"),
                                          ({"sims": 2.5}, "parameter sims must be"),
                                          ([("sims", 5)], "params must be a POMCPOWParams"),
                                          ("sims=5", "params must be a POMCPOWParams"),
                                          (5, "params must be a POMCPOWParams")])
def test_bad_params_objects_are_refused(domain, params, match):
    with pytest.raises(UserError, match=match):
        run_episode(domain, 0, params)


def test_bad_domains_are_refused(domain):
    with pytest.raises(UserError, match="needs a domain instance, got the class LightDarkDomain; pass LightDarkDomain()"):
        run_episode(type(domain), 0, FAST)
    with pytest.raises(UserError, match="domain must have sample_problem"):
        run_episode(object(), 0, FAST)
    with pytest.raises(UserError, match="unknown domain 'no-such-domain'"):
        run_episode("no-such-domain", 0, FAST)


class NoValue:
    def propose_action(self, node, rng):
        return np.zeros(2)


@pytest.mark.parametrize("guide,missing", [("pgp", "propose_action, value"), (object(), "propose_action, value"),
                                           (NoValue(), "has no value")])
def test_bad_guides_are_refused_before_the_search(domain, guide, missing):
    with pytest.raises(UserError, match=f"guide must be an object with propose_action.*{missing}"):
        run_episode(domain, 0, FAST, guide=guide)


def test_a_planner_name_as_guide_points_to_the_factory(domain):
    with pytest.raises(UserError, match=r"PLANNERS.get\('pgp'\).obj\(domain, params, model_dir\)"):
        run_episode(domain, 0, FAST, guide="pgp")


@pytest.mark.parametrize("option", ["problem_options", "filter_options"])
def test_options_must_be_a_dict(domain, option):
    with pytest.raises(UserError, match=f"{option} must be a dict"):
        run_episode(domain, 0, FAST, **{option: ["x"]})


# -- 4. get_domain of a class that needs constructor arguments -------------------------------------------
class NeedsArgs:
    def __init__(self, goal):
        self.goal = goal

    def sample_problem(self, rng):
        raise AssertionError("never reached")


class BrokenInit:
    """A constructor that takes no arguments but fails inside: its own error is not disguised."""

    def __init__(self):
        raise TypeError("a bug inside the domain")

    def sample_problem(self, rng):
        raise AssertionError("never reached")


def test_a_domain_class_that_needs_arguments_is_one_user_error():
    with pytest.raises(UserError, match=r"NeedsArgs' must be constructible with no arguments \(it takes \(goal\)\)"):
        get_domain(f"{MODULE}:NeedsArgs")
    with pytest.raises(TypeError, match="a bug inside the domain"):
        get_domain(f"{MODULE}:BrokenInit")


# -- 5. relative module:Name references -------------------------------------------------------------------
@pytest.mark.parametrize("ref", [".foo:Bar", "..foo.bar:Baz", ".:X"])
def test_a_relative_reference_is_the_cannot_import_user_error(ref):
    with pytest.raises(UserError, match=f"cannot import module '{ref.split(':')[0]}' for domain"):
        get_domain(ref)
    with pytest.raises(UserError, match="cannot import module .* for planner .*give the full module path"):
        PLANNERS.get(ref)


def test_a_relative_method_reference_in_a_run_config_is_one_user_error():
    from selflearn.rl.config import RunConfig

    with pytest.raises(UserError, match=r"cannot import module '.x' for method '.x:Y'.*full module path"):
        RunConfig(method=".x:Y")
