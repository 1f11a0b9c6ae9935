"""The hostile user's round, Part B: a user's domain that breaks the model protocol, a planner factory that
returns no guide, and budgets no machine can meet. Each is refused with one line (exit 2 on the command
line, one UserError from Python), never a traceback, and leaves no row in the results store and no file.

The user code lives in this module (importable as ``test_domain_hostile``: tests/ is on sys.path, and on
PYTHONPATH for the subprocess with worker processes): ``Line`` is a well-behaved 1-D domain, and each
broken domain below overrides one member of it to return something the protocol does not allow.

Sections: 1. contract (``test_contract_*``), 2. planner factories (``test_planner_*``), 3. budgets
(``test_budget_*``).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clirun import run_cli

from selflearn.core.errors import UserError
from selflearn.partB import evaluator as P
from selflearn.plan import get_domain
from selflearn.plan.budget import MAX_EPISODES, MAX_SIMS, check_budgets, filter_bytes, tree_bytes
from selflearn.plan.contract import ContractError
from selflearn.plan.episode import run_episode
from selflearn.plan.pomcpow import POMCPOWParams
from selflearn.runs.executor import LocalExecutor
from selflearn.runs.store import ResultsStore

HERE = Path(__file__).resolve().parent
MODULE = Path(__file__).stem

# ---- the user's code ------------------------------------------------------------------------------------
# the model is the 1-D line of tests/test_plan_extension.py (docs/planning.md's example); the broken domains below
# replace one member of it each
from test_plan_extension import GOAL, Line  # noqa: E402


class GoodDomain:
    name = "good-line"
    model = Line

    def sample_problem(self, rng, **options):
        return self.model(), np.zeros(1)


def broken(name: str, **members):
    """A domain whose model is Line with ``members`` replaced."""
    model = type(f"{name}Model", (Line,), members)
    return type(name, (GoodDomain,), {"model": model, "name": name.lower(), "__module__": __name__})


# start state / sample_problem
class StartWrongShape(GoodDomain):
    def sample_problem(self, rng, **options):
        return Line(), np.zeros(2)


class StartNaN(GoodDomain):
    def sample_problem(self, rng, **options):
        return Line(), np.array([np.nan])


class ProblemNone(GoodDomain):
    def sample_problem(self, rng, **options):
        return None


class StartNone(GoodDomain):
    def sample_problem(self, rng, **options):
        return Line(), None


class ModelClass(GoodDomain):
    def sample_problem(self, rng, **options):
        return Line, np.zeros(1)


# the model's attributes
ZeroStateDim = broken("ZeroStateDim", state_dim=0)
DiscountTwo = broken("DiscountTwo", discount=2.0)
NoStepBatch = broken("NoStepBatch", step_batch=None)
# what the members return (checked once per problem, by the probe, before any planning)
ObsWrongShape = broken("ObsWrongShape", step=lambda self, s, a, rng: (s + a, np.zeros(3), -1.0, False))
RewardNaN = broken("RewardNaN", step=lambda self, s, a, rng: (s + a, s + a, float("nan"), False))
RewardNone = broken("RewardNone", step=lambda self, s, a, rng: (s + a, s + a, None, False))
StepNone = broken("StepNone", step=lambda self, s, a, rng: None)
NextStateInf = broken("NextStateInf", step=lambda self, s, a, rng: (np.array([np.inf]), s + a, -1.0, False))
TerminalNone = broken("TerminalNone", is_terminal=lambda self, s: None)
ActionNone = broken("ActionNone", sample_action=lambda self, rng, hint=False: None)
ObsLikNaN = broken("ObsLikNaN", obs_lik=lambda self, o, s, a, sp: float("nan"))
LoglikNaN = broken("LoglikNaN", obs_loglik=lambda self, o, S, a, SP: np.full(len(SP), np.nan))
LoglikWrongShape = broken("LoglikWrongShape", obs_loglik=lambda self, o, S, a, SP: np.zeros((len(SP), 2)))
BatchWrongShape = broken("BatchWrongShape", step_batch=lambda self, S, A, rng: (
    np.zeros((len(S), 3)), S.copy(), np.zeros(len(S)), np.zeros(len(S), bool)))
InitialObsNone = broken("InitialObsNone", initial_observation=lambda self, s, rng: None)
InitialBeliefWrongShape = broken("InitialBeliefWrongShape", initial_belief=lambda self, n, rng: np.zeros((n, 2)))


def _raises(self, s, a, rng):
    raise ZeroDivisionError("a bug in the user's step")


StepRaises = broken("StepRaises", step=_raises)


# breaks only later in the episode: at x >= 2.5 the observation is NaN (the deterministic planner below
# steps +1 each time, so the third executed step is the first to see it; the probe at x = 0 does not)
def _late_nan_obs(self, s, a, rng):
    sp = s + np.clip(a, -1.0, 1.0)
    done = bool(abs(sp[0] - GOAL) <= 0.5)
    return sp, (np.array([np.nan]) if sp[0] >= 2.5 else sp.copy()), (10.0 if done else -1.0), done


LateNaNObs = broken("LateNaNObs", step=_late_nan_obs)


# a NaN reward three steps after the start: the probe (one step) passes, the search sees it at once
class Clock(Line):
    """Line with a clock: state (x, t); a NaN reward from t = 3 on."""

    state_dim = 2

    def initial_belief(self, n, rng):
        return np.zeros((n, 2))

    def initial_observation(self, s, rng):
        return s[:1].copy()

    def step(self, s, a, rng):
        sp = np.array([s[0] + float(np.clip(a[0], -1.0, 1.0)), s[1] + 1.0])
        return sp, sp[:1].copy(), (float("nan") if sp[1] >= 3 else -1.0), False

    def step_batch(self, S, A, rng):
        SP = np.column_stack([S[:, 0] + np.clip(np.broadcast_to(A, (len(S), 1))[:, 0], -1, 1), S[:, 1] + 1])
        return SP, SP[:, :1].copy(), np.full(len(S), -1.0), np.zeros(len(S), bool)

    def obs_lik(self, o, s, a, sp):
        return 1.0

    def obs_loglik(self, o, S, a, SP):
        return np.zeros(len(SP))

    def is_success(self, s):
        return False

    is_terminal = is_success


class LateNaNReward(GoodDomain):
    name = "late-nan-reward"

    def sample_problem(self, rng, **options):
        return Clock(), np.zeros(2)


class SomeStartsNaN(GoodDomain):
    """A NaN start state for some problems only: the driver's check of the first one passes."""

    name = "some-starts-nan"

    def sample_problem(self, rng, **options):
        return Line(), (np.array([np.nan]) if rng.random() < 0.5 else np.zeros(1))


class StepRight:
    """A guide: always a step of +1, every node valued 0."""

    def propose_action(self, node, rng):
        return np.array([1.0])

    def value(self, node, state, rng):
        return 0.0


def right_factory(domain, params, model_dir):
    return StepRight()


# planner factories that return no guide
def none_factory(domain, params, model_dir):
    return None


def half_factory(domain, params, model_dir):
    class OnlyProposes:
        def propose_action(self, node, rng):
            return np.array([1.0])

    return OnlyProposes()


def class_factory(domain, params, model_dir):
    return StepRight


def string_factory(domain, params, model_dir):
    return "pomcpow"


def bad_begin_factory(domain, params, model_dir):
    guide = StepRight()
    guide.begin_step = 3
    return guide


def none_value_factory(domain, params, model_dir):
    """A guide whose value is None: refused inside the search, naming value."""
    class NoneValue(StepRight):
        def value(self, node, state, rng):
            return None

    return NoneValue()


def nan_action_factory(domain, params, model_dir):
    class NaNAction(StepRight):
        def propose_action(self, node, rng):
            return np.array([np.nan])

    return NaNAction()


# ---- helpers ----------------------------------------------------------------------------------------------
def refused(argv: list[str], *mentions: str) -> str:
    """``selflearn argv``: exit 2, one stderr line 'selflearn: error: ...' naming each of ``mentions``."""
    code, out, err = run_cli(argv)
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert len(lines) == 1 and lines[0].startswith("selflearn: error:"), err
    assert "Traceback" not in err + out
    for m in mentions:
        assert m in lines[0], (m, lines[0])
    return lines[0]


def refused_during_run(argv: list[str], *mentions: str) -> str:
    """As ``refused``, for a refusal that comes from an episode job once the run has started: the progress
    lines of the run may come before it, but the last line is the one error, nothing says 'failed'."""
    code, out, err = run_cli(argv)
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert lines[-1].startswith("selflearn: error:") and sum(ln.startswith("selflearn:") for ln in lines) == 1, err
    assert "Traceback" not in err + out and "episode(s) failed" not in err + out, err
    assert not any(ln.startswith("failed ") for ln in lines), err      # the grid's line of a stored failure
    for m in mentions:
        assert m in lines[-1], (m, lines[-1])
    return lines[-1]


def plan_argv(domain: str, store: Path, *extra: str, planner: str = "pomcpow") -> list[str]:
    return ["plan", "--domain", f"{MODULE}:{domain}", "--planner", planner if ":" in planner or planner == "pomcpow"
            else f"{MODULE}:{planner}", "--sims", "3", "--episodes", "1", "--store", str(store), *extra]


def collect_argv(domain: str, out: Path, *extra: str) -> list[str]:
    return ["pgp", "collect", "--domain", f"{MODULE}:{domain}", "--episodes", "1", "--sims", "3", "--out", str(out),
            *extra]


def stored_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with ResultsStore(path) as store:
        return store.rows(P.KIND, status=None)


def nothing_written(out: Path) -> None:
    """A refused collection leaves neither its file nor its parts folder (nor anything else beside them)."""
    assert not out.exists() and not out.with_name(out.name + ".parts").exists()
    assert sorted(p.name for p in out.parent.iterdir()) == [], list(out.parent.iterdir())


# ---- 1. a domain that breaks the model protocol ------------------------------------------------------
#: broken domain -> what the one line must name (the member and what it returned)
BROKEN = {
    "StartWrongShape": ("sample_problem(rng)", "start state of shape (2,)", "(state_dim,) = (1,)"),
    "StartNaN": ("sample_problem(rng)", "start state with NaN"),
    "ProblemNone": ("sample_problem(rng) returned None",),
    "StartNone": ("sample_problem(rng) returned None as the start state",),
    "ModelClass": ("sample_problem(rng) returned the class Line as the model",),
    "ZeroStateDim": ("state_dim is 0",),
    "DiscountTwo": ("discount is 2.0",),
    "NoStepBatch": ("has no method step_batch",),
    "ObsWrongShape": ("step(s, a, rng)", "observation of shape (3,)", "(obs_dim,) = (1,)"),
    "RewardNaN": ("step(s, a, rng)", "reward nan", "finite number"),
    "RewardNone": ("step(s, a, rng) returned None as the reward",),
    "StepNone": ("step(s, a, rng) returned None", "(s', o, r, terminal)"),
    "NextStateInf": ("step(s, a, rng)", "next state s' with infinity"),
    "TerminalNone": ("is_terminal(s) returned None", "True or False"),
    "ActionNone": ("sample_action(rng) returned None",),
    "ObsLikNaN": ("obs_lik(o, s, a, s')", "likelihood nan"),
    "LoglikNaN": ("obs_loglik(o, S, a, S')", "log-likelihoods with NaN"),
    "LoglikWrongShape": ("obs_loglik(o, S, a, S')", "shape (2, 2)"),
    "BatchWrongShape": ("step_batch(S, A, rng)", "next states S' of shape (2, 3)"),
    "InitialObsNone": ("initial_observation(s, rng) returned None",),
    "InitialBeliefWrongShape": ("initial_belief(n, rng)", "shape (2, 2)", "(n, state_dim) = (2, 1)"),
}


def test_contract_the_good_domain_plans_and_collects(tmp_path):
    """The well-behaved Line passes every check, from the command line and from Python."""
    code, _, err = run_cli(plan_argv("GoodDomain", tmp_path / "s.sqlite"))
    assert code == 0, err
    assert len(stored_rows(tmp_path / "s.sqlite")) == 1
    code, _, err = run_cli(collect_argv("GoodDomain", tmp_path / "d" / "h.npz"))
    assert code == 0, err
    assert run_episode(GoodDomain(), 0, {"sims": 3}).steps >= 1


@pytest.mark.parametrize("domain", sorted(BROKEN))
def test_contract_plan_refuses_a_broken_domain_before_any_episode(domain, tmp_path):
    store = tmp_path / "s.sqlite"
    line = refused(plan_argv(domain, store), f"{MODULE}:{domain}", "episode seed 0", *BROKEN[domain])
    assert "failed" not in line
    assert not store.exists()          # refused in the driver, before the store was opened


@pytest.mark.parametrize("domain", sorted(BROKEN))
def test_contract_collect_refuses_a_broken_domain(domain, tmp_path):
    out = tmp_path / "d" / "h.npz"
    out.parent.mkdir()
    refused(collect_argv(domain, out), f"{MODULE}:{domain}", *BROKEN[domain])
    nothing_written(out)


@pytest.mark.parametrize("domain", sorted(BROKEN))
def test_contract_run_episode_raises_one_contract_error(domain):
    with pytest.raises(ContractError) as exc:
        run_episode(globals()[domain](), 0, {"sims": 3})
    msg = str(exc.value)
    assert "\n" not in msg and f"{MODULE}:{domain}" in msg and "episode seed 0" in msg
    for m in BROKEN[domain]:
        assert m in msg, (m, msg)


@pytest.mark.parametrize("domain", sorted(BROKEN))
def test_contract_the_evaluator_stores_no_row_for_a_broken_domain(domain, tmp_path):
    """Configs built past plan_configs' driver check (by hand) still store nothing: the job is refused."""
    with pytest.raises(ContractError):
        P.plan_configs(f"{MODULE}:{domain}", "pomcpow", [3], 1)
    configs = P.plan_configs(f"{MODULE}:GoodDomain", "pomcpow", [3], 2)
    configs = [dict(c, domain=f"{MODULE}:{domain}") for c in configs]
    with ResultsStore(tmp_path / "s.sqlite") as store:
        with pytest.raises(UserError) as exc:
            P.evaluate(store, configs, LocalExecutor(1), show_progress=False)
        assert store.rows(P.KIND, status=None) == [] and store.leases() == []
    assert BROKEN[domain][0] in str(exc.value) and "\n" not in str(exc.value)


def test_contract_a_step_that_breaks_later_is_refused_at_that_step(tmp_path):
    """The probe at the start passes; the third executed step's observation is NaN."""
    store = tmp_path / "s.sqlite"
    refused_during_run(plan_argv("LateNaNObs", store, planner="right_factory"),
            "episode seed 0", "step 3:", "step(s, a, rng) returned the observation with NaN")
    assert stored_rows(store) == []    # the store was opened (the driver's check passed), but holds no row
    with pytest.raises(ContractError, match=r"episode seed 0: step 3: step\(s, a, rng\) returned the observation"):
        run_episode(LateNaNObs(), 0, {"sims": 3}, guide=StepRight())


def test_contract_a_nan_reward_inside_the_search_is_refused_once_per_step(tmp_path):
    """The NaN rewards come from simulated steps only: the root's values tell, after the step's search."""
    refused_during_run(plan_argv("LateNaNReward", tmp_path / "s.sqlite"), "step 1:", "action values are not finite",
            "non-finite reward")
    assert stored_rows(tmp_path / "s.sqlite") == []
    out = tmp_path / "d" / "h.npz"
    out.parent.mkdir()
    refused_during_run(collect_argv("LateNaNReward", out), "step 1:", "action values are not finite")
    nothing_written(out)
    with pytest.raises(ContractError, match="action values are not finite"):
        run_episode(LateNaNReward(), 0, {"sims": 5})


def test_contract_good_episodes_are_kept_and_the_broken_one_leaves_no_row(tmp_path):
    """The first problem passes the driver's check; a later seed's start state is NaN: the run stops with
    one line, the good episodes before it stay stored (status ok), and nothing is stored for the bad one."""
    from selflearn.plan.episode import episode_rngs

    nan_start = [episode_rngs(s)[0].random() < 0.5 for s in range(64)]   # SomeStartsNaN's first draw
    first = nan_start.index(False)
    bad = nan_start.index(True, first)
    store = tmp_path / "s.sqlite"
    refused_during_run(["plan", "--domain", f"{MODULE}:SomeStartsNaN", "--sims", "2",
                        "--episodes", str(bad - first + 1), "--seed", str(first), "--store", str(store)], f"episode seed {bad}", "start state with NaN")
    rows = stored_rows(store)
    assert len(rows) == bad - first and all(r["status"] == "ok" for r in rows)
    assert bad not in {r["config"]["seed"] for r in rows}


def test_contract_a_refusal_in_a_worker_process_stops_the_run(tmp_path):
    """With worker processes the refusal comes back from the worker and stops the others: one line, exit 2,
    no row of the broken episodes."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    store = tmp_path / "s.sqlite"
    argv = ["plan", "--domain", f"{MODULE}:LateNaNObs", "--planner", f"{MODULE}:right_factory", "--sims", "3",
            "--episodes", "3", "--workers", "2", "--store", str(store)]
    out = subprocess.run([sys.executable, "-c", "from selflearn.cli import main; main()", *argv],
                         capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert lines[-1].startswith("selflearn: error:") and "step 3:" in lines[-1] and "Traceback" not in out.stderr
    assert stored_rows(store) == []


def test_contract_the_domains_own_exception_is_a_failed_episode_not_a_refusal(tmp_path):
    """An exception the user's code raises is no contract error: the episode fails and is stored as failed
    with its error (exit 1), as before; the driver's check does not turn it into a traceback."""
    store = tmp_path / "s.sqlite"
    code, out, err = run_cli(plan_argv("StepRaises", store))
    assert code == 1 and "Traceback" not in out + err and "1 episode(s) failed" in out + err, (code, out, err)
    rows = stored_rows(store)
    assert [r["status"] for r in rows] == ["failed"] and "a bug in the user's step" in rows[0]["error"]


def test_contract_checks_leave_episodes_unchanged():
    """The probe draws from its own stream: the same seed gives the same episode as the planner alone."""
    from selflearn.plan.belief import BootstrapFilter
    from selflearn.plan.episode import episode_rngs
    from selflearn.plan.model import ExecutedHistory
    from selflearn.plan.pomcpow import POMCPOW

    d = get_domain("lightdark")
    ep = run_episode(d, 7, {"sims": 20})
    rng_problem, rng_env, rng_plan = episode_rngs(7)     # the loop of run_episode without any check
    model, s = d.sample_problem(rng_problem)
    pf, planner = BootstrapFilter(model, 100), POMCPOW(POMCPOWParams(sims=20))
    o = model.initial_observation(s, rng_env)
    belief, executed, states = pf.initial(o, rng_plan), ExecutedHistory(model.goal, 2, 2, observations=[o]), [s]
    for _ in range(model.horizon):
        a = planner.plan(model, belief, executed, rng_plan).action
        s, o, r, done = model.step(s, a, rng_env)
        executed.actions.append(a), executed.observations.append(o), executed.rewards.append(r), states.append(s)
        if done:
            break
        belief = pf.update(belief, a, o, rng_plan)
    assert np.array_equal(ep.states, np.asarray(states))


def test_contract_a_guide_that_breaks_the_protocol_is_refused_by_name(tmp_path):
    """A guide's value of None and an executed action of NaN: one line naming the guide's member."""
    refused_during_run(plan_argv("GoodDomain", tmp_path / "s.sqlite", planner="none_value_factory"),
            "value(node, state, rng) returned None")
    refused_during_run(plan_argv("GoodDomain", tmp_path / "s.sqlite", planner="nan_action_factory"),
            "propose_action(node, rng)", "action with NaN")
    assert stored_rows(tmp_path / "s.sqlite") == []
    with pytest.raises(ContractError, match="value"):
        run_episode(GoodDomain(), 0, {"sims": 3}, guide=none_value_factory(None, None, None))


# ---- 2. a planner factory that returns no guide ------------------------------------------------------
FACTORIES = {"none_factory": "returned None", "half_factory": "without value", "class_factory": "returned the class",
             "string_factory": "without propose_action and value", "bad_begin_factory": "begin_step is 3"}


@pytest.mark.parametrize("factory", sorted(FACTORIES))
def test_planner_a_factory_without_a_guide_is_refused_on_the_command_line(factory, tmp_path):
    store = tmp_path / "s.sqlite"
    refused(plan_argv("GoodDomain", store, planner=factory), f"planner '{MODULE}:{factory}'", FACTORIES[factory])
    assert not store.exists()


@pytest.mark.parametrize("factory", sorted(FACTORIES))
def test_planner_a_factory_without_a_guide_is_refused_from_python(factory, tmp_path):
    planner = f"{MODULE}:{factory}"
    with pytest.raises(ContractError, match=FACTORIES[factory]):
        P.plan_configs(f"{MODULE}:GoodDomain", planner, [3], 1)
    config = dict(P.plan_configs(f"{MODULE}:GoodDomain", f"{MODULE}:right_factory", [3], 1)[0], planner=planner)
    with pytest.raises(UserError, match=FACTORIES[factory]):     # the job itself, as a worker runs it
        P.plan_episode_job(config)
    with ResultsStore(tmp_path / "s.sqlite") as store:          # through the evaluator: no row, not unguided
        with pytest.raises(UserError, match=FACTORIES[factory]):
            P.evaluate(store, [config], LocalExecutor(1), show_progress=False)
        assert store.rows(P.KIND, status=None) == []


def test_planner_run_episode_refuses_a_guide_class():
    with pytest.raises(UserError, match="got the class StepRight; pass an instance"):
        run_episode(GoodDomain(), 0, {"sims": 3}, guide=StepRight)


# ---- 3. budgets beyond any machine -----------------------------------------------------------------------
BEYOND = [  # (flags, what the line names, commands)
    (["--sims", "1e20"], ("100000000000000000000", f"limit of {MAX_SIMS} simulations per executed step"), "both"),
    (["--sims", "100000000000000000000"], ("100000000000000000000", f"limit of {MAX_SIMS}"), "both"),
    (["--sims", "1e8"], ("100000000", f"limit of {MAX_SIMS}"), "both"),
    (["--sims", "10,1e8"], ("--sims 100000000", f"limit of {MAX_SIMS}"), "plan"),
    (["--particles", "1e10"], ("--particles 10000000000", "the particle filter", "of memory", "give fewer particles"),
     "both"),
    (["--particles", "10000000000"], ("--particles 10000000000", "of memory"), "both"),
    (["--episodes", "1e20"], ("--episodes 100000000000000000000", f"limit of {MAX_EPISODES} episodes"), "both"),
    (["--episodes", "1e7"], ("--episodes 10000000", f"limit of {MAX_EPISODES}"), "both"),
    (["--episodes", "2.5"], ("--episodes", "not a whole number"), "both"),
    (["--particles", "nan"], ("--particles", "not a whole number"), "both"),
]
CASES = [(c, f, m) for f, m, where in BEYOND for c in ("plan", "collect") if where in ("both", c)]


@pytest.mark.parametrize("command, flags, mentions", CASES, ids=[f"{c}{' '.join(f)}" for c, f, _ in CASES])
def test_budget_beyond_any_machine_is_refused_before_work(command, flags, mentions, tmp_path):
    if command == "plan":
        store = tmp_path / "s.sqlite"
        refused(["plan", "--episodes", "1", "--store", str(store), *flags], *mentions)
        assert not store.exists()
    else:
        out = tmp_path / "d" / "h.npz"
        out.parent.mkdir()
        refused(["pgp", "collect", "--episodes", "1", "--out", str(out), *flags], *mentions)
        nothing_written(out)


def test_budget_scientific_notation_within_the_limits_is_accepted(tmp_path):
    code, _, err = run_cli(["plan", "--sims", "3e0", "--episodes", "1e0", "--particles", "5e1", "--store",
                            str(tmp_path / "s.sqlite"), "--json"])
    assert code == 0, err
    assert len(stored_rows(tmp_path / "s.sqlite")) == 1


def test_budget_limits_from_python():
    with pytest.raises(UserError, match=f"limit of {MAX_SIMS} simulations"):
        POMCPOWParams(sims=10**20)
    assert POMCPOWParams(sims=MAX_SIMS).sims == MAX_SIMS
    with pytest.raises(UserError, match=f"limit of {MAX_EPISODES} episodes"):
        P.plan_configs("lightdark", "pomcpow", [3], 10**20)
    with pytest.raises(UserError, match=f"limit of {MAX_SIMS}"):
        P.plan_configs("lightdark", "pomcpow", [3, 10**20], 1)
    with pytest.raises(UserError, match="--particles 10000000000: the particle filter"):
        P.plan_configs("lightdark", "pomcpow", [3], 1, n_particles=10**10)
    with pytest.raises(UserError, match="n_particles .*10000000000: the particle filter"):
        run_episode("lightdark", 0, {"sims": 3}, n_particles=10**10)
    with pytest.raises(UserError, match=f"limit of {MAX_EPISODES} episodes"):
        P.check_collection("lightdark", 10**20, 100, 0)
    with pytest.raises(UserError, match="the particle filter"):
        P.check_collection("lightdark", 1, 100, 0, n_particles=10**10)


def test_budget_memory_estimates_are_checked_against_the_memory_available():
    model, _ = get_domain("lightdark").sample_problem(np.random.default_rng(0))
    assert 1000 < tree_bytes(1, 2, 2) < 1200 and filter_bytes(100, 2, 2) == 100 * 8 * 22
    check_budgets(model, [100, 1000], 100, kept_beliefs=31, available=2**30)      # the defaults fit in 1 GiB
    with pytest.raises(UserError, match=r"--sims 1000000: the search tree of one step .* needs about 1\.0 GiB "
                                        r"of memory but this machine has 1\.0 GiB available; give fewer simulations"):
        check_budgets(model, [100, 10**6], 100, available=2**30)
    with pytest.raises(UserError, match=r"--particles 10000000: the particle filter .*give fewer particles"):
        check_budgets(model, [100], 10**7, available=2**30)


@pytest.mark.parametrize("flags, mentions", [
    (["--sims", str(10**20)], ("--sims", f"limit of {MAX_SIMS} simulations")),
    (["--study-sims", str(10**8)], ("--study-sims", f"limit of {MAX_SIMS} simulations")),
    (["--episodes", str(10**7)], ("--episodes", f"limit of {MAX_EPISODES} episodes")),
    (["--eval-episodes", str(10**7)], ("--eval-episodes", f"limit of {MAX_EPISODES} episodes")),
])
def test_pgp_run_refuses_budgets_beyond_any_machine_before_the_collection(flags, mentions, tmp_path):
    """The whole pipeline checks its budgets up front (not at the evaluation, after collecting and training)."""
    out = tmp_path / "pgp"
    refused(["pgp", "run", "--out", str(out), *flags], *mentions)
    assert not out.exists()


def test_pgp_run_budgets_from_python():
    from selflearn.partB.pipeline import PipelineConfig

    with pytest.raises(UserError, match=f"limit of {MAX_SIMS} simulations"):
        PipelineConfig(eval_sims=(10, 10**20)).check()
    with pytest.raises(UserError, match=f"limit of {MAX_EPISODES} episodes"):
        PipelineConfig(data_sizes=(10, 10**7)).check()
