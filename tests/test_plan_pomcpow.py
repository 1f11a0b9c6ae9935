"""POMCPOW (POMCPOW.jl's order; docs/planning.md): widening, UCB, node beliefs, final action, guidance, recording, determinism."""


import numpy as np
import pytest

from selflearn.envs.lightdark import LightDark, LightDarkDomain
from selflearn.core.errors import UserError
from selflearn.plan.belief import ParticleBelief
from selflearn.plan.episode import run_episode
from selflearn.plan.model import ExecutedHistory, Rollout
from selflearn.plan.pomcpow import POMCPOW, ActionNode, ObsNode, POMCPOWParams, SearchTree, select_ucb


def setup(goal=(-1.5, 0.0), start=(1.0, 4.0), n=100, seed=0):
    m = LightDark(goal)
    rng = np.random.default_rng(seed)
    belief = ParticleBelief.uniform(m.initial_belief(n, rng))
    o0 = np.asarray(start) + rng.standard_normal(2)
    return m, belief, ExecutedHistory(goal=m.goal, action_dim=2, obs_dim=2, observations=[o0]), rng


def widening_count(visits, k, alpha):
    """Children after `visits` checks of |C| <= k N^alpha (N = visits before this one)."""
    c = 0
    for n in range(visits):
        if c <= k * n ** alpha:
            c += 1
    return c


def walk(root):
    stack = [root]
    while stack:
        h = stack.pop()
        yield h
        for ha in h.children:
            stack.extend(ha.children)


@pytest.mark.parametrize("k_a,alpha_a,k_o,alpha_o", [(0.5, 0.5, 2.0, 0.5), (2.0, 0.3, 1.0, 0.7), (1.0, 0.5, 3.0, 0.25)])
def test_widening_obeys_k_n_alpha(k_a, alpha_a, k_o, alpha_o):
    m, belief, executed, rng = setup()
    params = POMCPOWParams(sims=300, k_a=k_a, alpha_a=alpha_a, k_o=k_o, alpha_o=alpha_o)
    res = POMCPOW(params).plan(m, belief, executed, rng, keep_tree=True)
    root = res.tree.root
    assert root.total_n == 300
    assert len(root.children) == widening_count(300, k_a, alpha_a)
    assert len(root.children) <= k_a * 300 ** alpha_a + 1
    checked = 0
    for h in walk(root):
        if h.total_n and not m.is_terminal(h.states[0] if h.states else np.zeros(2)):
            assert len(h.children) <= k_a * h.total_n ** alpha_a + 1
        for ha in h.children:
            assert len(ha.children) == widening_count(ha.n, k_o, alpha_o)   # observation widening
            assert len(ha.children) <= k_o * ha.n ** alpha_o + 1
            checked += 1
    assert checked > 5


def test_ucb_tries_unvisited_actions_first():
    m, belief, executed, rng = setup()
    tree = SearchTree(m, executed, 10, False)
    h = tree.root
    h.total_n = 50
    for q, n in [(100.0, 40), (90.0, 10)]:
        ha = ActionNode(h, np.zeros(2))
        ha.q, ha.n = q, n
        h.children.append(ha)
    fresh = ActionNode(h, np.ones(2))
    fresh.q = -1e9
    h.children.append(fresh)
    assert select_ucb(h, 10.0, rng) is fresh
    fresh.n = 1                                   # visited now: UCB value decides
    c, ltn = 10.0, np.log(50)
    scores = [ha.q + c * np.sqrt(ltn / ha.n) for ha in h.children]
    assert select_ucb(h, c, rng) is h.children[int(np.argmax(scores))]


def test_every_widened_action_gets_tried():
    m, belief, executed, rng = setup()
    res = POMCPOW(POMCPOWParams(sims=60, k_a=100.0)).plan(m, belief, executed, rng, keep_tree=True)
    root = res.tree.root
    assert len(root.children) == 60 and all(ha.n == 1 for ha in root.children)


def test_node_beliefs_carry_likelihood_weights():
    m, belief, executed, rng = setup()
    res = POMCPOW(POMCPOWParams(sims=400)).plan(m, belief, executed, rng, keep_tree=True)
    multi = 0
    for h in walk(res.tree.root):
        if h.parent is None:
            continue
        states, w = h.belief_weights()
        raw = np.diff([0.0] + h.cum)
        expected = np.array([m.obs_lik(h.o, None, h.a, sp) for sp in states])   # Z(o | s, a, s')
        assert np.allclose(raw, expected)
        assert np.isclose(w.sum(), 1.0)
        multi += len(states) > 1
    assert multi > 0   # some nodes were revisited and grew a weighted belief


def test_final_action_is_the_roots_best_q():
    m, belief, executed, rng = setup()
    res = POMCPOW(POMCPOWParams(sims=200)).plan(m, belief, executed, rng, keep_tree=True)
    children = res.tree.root.children
    best = max(children, key=lambda ha: ha.q)
    assert np.array_equal(res.action, best.a)
    assert len(children) > 3 and len({ha.q for ha in children}) > 1


class EasyDomain:
    """Start at the light, known exactly; goal 3 steps away."""

    name = "easy"

    def sample_problem(self, rng, **options):
        class Known(LightDark):
            def initial_belief(self, n, rng):
                return np.array([4.0, 0.0]) + 0.01 * rng.standard_normal((n, 2))
        return Known(goal=(-1.0, 0.0)), np.array([4.0, 0.0])


def test_planner_reaches_the_goal_from_an_easy_fixed_start():
    for seed in range(3):
        ep = run_episode(EasyDomain(), seed, POMCPOWParams(sims=300))
        assert ep.success and ep.steps <= 20 and ep.rewards[-1] == 100.0


def test_same_seed_same_episode():
    d = LightDarkDomain()
    a = run_episode(d, 7, POMCPOWParams(sims=30))
    b = run_episode(d, 7, POMCPOWParams(sims=30))
    c = run_episode(d, 8, POMCPOWParams(sims=30))
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
    assert np.array_equal(a.observations, b.observations) and a.success == b.success
    assert not np.array_equal(a.states[0], c.states[0])


def test_recorded_histories_are_complete_and_labelled():
    ep = run_episode(LightDarkDomain(), 3, POMCPOWParams(sims=40), record=True)
    h = ep.simulated
    assert len(h) == 40 * ep.steps
    assert h.actions.shape[1] <= 30 and np.all(h.lengths <= 30)
    for t in range(ep.steps):                          # the executed prefix starts every history of step t
        rows = np.flatnonzero(h.prefix == t)
        assert len(rows) == 40
        assert np.allclose(h.actions[rows, :t], ep.actions[:t].astype(np.float32))
        assert np.allclose(h.observations[rows, : t + 1], ep.observations[: t + 1].astype(np.float32))
    for i in range(len(h)):
        a, o, r = h.history(i)
        assert len(a) == len(r) == h.lengths[i] and len(o) == h.lengths[i] + 1
        assert 1 <= h.tree_steps[i] <= h.lengths[i] - h.prefix[i]
        assert h.success[i] == (r[-1] == 100.0)        # success: entered the goal at the last step
        assert np.all(r[h.prefix[i]:-1] == -1.0)
        if h.success[i]:
            assert h.remaining_steps(h.prefix[i])[i] == h.lengths[i] - h.prefix[i]
        else:
            assert h.lengths[i] == 30 or h.remaining_steps(0)[i] == -1
    assert h.success.any() and (~h.success).any()
    e = ep.executed_batch()
    assert len(e) == 1 and e.lengths[0] == ep.steps and e.success[0] == ep.success


class FakeClock:
    """A perf_counter that moves 10 ms per call, so the deadline logic is tested without timing anything."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        self.now += 0.01
        return self.now


def test_time_budget_stops_the_search(monkeypatch):
    import selflearn.plan.pomcpow as pomcpow_module

    sims = {}
    for budget in (0.05, 0.5):
        monkeypatch.setattr(pomcpow_module, "time", FakeClock())
        m, belief, executed, rng = setup()
        sims[budget] = POMCPOW(POMCPOWParams(sims=None, time_budget=budget)).plan(m, belief, executed, rng).sims
    assert 1 <= sims[0.05] < sims[0.5] < 60          # stops at the deadline, later for a larger budget
    monkeypatch.setattr(pomcpow_module, "time", FakeClock())
    m, belief, executed, rng = setup()
    assert POMCPOW(POMCPOWParams(sims=7, time_budget=100.0)).plan(m, belief, executed, rng).sims == 7  # sims first


def test_params_are_validated():
    with pytest.raises(UserError):
        POMCPOWParams(sims=0)
    with pytest.raises(UserError):
        POMCPOWParams.from_dict({"nope": 1})
    with pytest.raises(UserError):
        POMCPOWParams.from_dict({"c": "ten"})
    with pytest.raises(UserError):
        POMCPOWParams(sims=None)
    p = POMCPOWParams.from_dict({"c": "3", "max_depth": "none", "first_step_hint": "on", "sims": "7"})
    assert (p.c, p.max_depth, p.first_step_hint, p.sims) == (3.0, None, True, 7)
    d = POMCPOWParams()
    assert (d.c, d.k_a, d.alpha_a, d.k_o, d.alpha_o, d.sims) == (10.0, 0.5, 0.5, 2.0, 0.5, 100)


class SpyGuide:
    """A learned-guide stand-in: constant value, actions towards +x, checks what nodes expose."""

    def __init__(self):
        self.steps, self.values, self.proposals = [], 0, 0

    def begin_step(self, tree):
        self.steps.append(tree.executed.step)

    def propose_action(self, node, rng):
        self.proposals += 1
        acts, obs = node.history()
        assert len(obs) == len(acts) + 1 == node.step + 1
        assert np.array_equal(node.tree.goal, node.tree.model.goal)
        return np.array([1.0, rng.uniform(-1, 1)])

    def value(self, node, state, rng):
        self.values += 1
        parent = node.parent_obs
        acts, obs = node.history()
        pa, po = parent.history()
        assert np.array_equal(acts[:-1], pa) and np.array_equal(obs[:-1], po)   # child = parent + one step
        assert np.array_equal(acts[-1], node.a) and np.array_equal(obs[-1], node.o)
        assert node.cache == {}
        node.cache["enc"] = parent.cache.get("enc", 0) + 1                       # incremental encoding slot
        assert node.cache["enc"] == node.depth           # every ancestor was encoded when it was made
        return 5.0


def test_a_guide_plugs_in_and_sees_histories():
    spy = SpyGuide()
    ep = run_episode(LightDarkDomain(), 2, POMCPOWParams(sims=25), guide=spy)
    assert spy.steps == list(range(ep.steps))
    assert spy.values > 0 and spy.proposals > 0
    assert np.all(ep.actions[:, 0] == 1.0)              # only the guide's actions were executed


def test_rollout_guide_values_are_rollouts():
    from selflearn.plan.guide import RandomGuide, random_rollout

    m, belief, executed, rng = setup()
    tree = SearchTree(m, executed, 5, recording=True)
    node = ObsNode(tree, None, np.zeros(2), 0, 5)
    ro = RandomGuide().value(node, np.array([0.0, 0.0]), rng)
    assert isinstance(ro, Rollout) and ro.actions is not None and ro.steps <= 5

    class NoFastRollout:                                   # the generic loop for models without rollout()
        def __init__(self, inner):
            self.inner = inner
            self.action_dim, self.obs_dim, self.discount = 2, 2, 1.0

        def __getattr__(self, k):
            if k == "rollout":
                raise AttributeError(k)
            return getattr(self.inner, k)

    slow = random_rollout(NoFastRollout(LightDark(goal=(0.3, 0.0))), np.zeros(2), 8, np.random.default_rng(0), True)
    assert slow.value == pytest.approx(slow.rewards.sum()) and slow.actions.shape == (slow.steps, 2)


def test_the_documented_example_domain_plans():
    """docs/planning.md's 'new domain' example runs as written (filter, planner, generic rollout)."""
    import pathlib
    import re

    text = (pathlib.Path(__file__).parents[1] / "docs" / "planning.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "class LineDomain" in b)
    ns: dict = {}
    exec(compile(code, "planning.md", "exec"), ns)
    ep = run_episode(ns["LineDomain"](), 0, POMCPOWParams(sims=200))
    assert ep.steps >= 1 and ep.states.shape[1] == 1
    wins = sum(run_episode(ns["LineDomain"](), s, POMCPOWParams(sims=200)).success for s in range(4))
    assert wins >= 3


def test_the_planner_imports_no_torch():
    import subprocess
    import sys

    code = ("import sys\n"
            "from selflearn.partB.evaluator import plan_configs, plan_episode_job, collect_job\n"
            "import selflearn.plan.pomcpow, selflearn.plan.belief, selflearn.plan.history, selflearn.plan.guide\n"
            "plan_episode_job(plan_configs('lightdark', 'pomcpow', [5], 1)[0])\n"
            "print('torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_the_plan_command_imports_no_torch_for_unguided_planning(tmp_path):
    """``selflearn plan`` with an unguided planner, in process (``--workers 1``) through the executor and
    the store, never loads torch (docs/architecture.md)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from selflearn.cli import main\n"
            "try:\n"
            f"    main(['plan', '--sims', '5', '--episodes', '2', '--workers', '1', '--store', {str(tmp_path / 's.sqlite')!r}])\n"
            "except SystemExit as exc:\n"
            "    assert not exc.code, exc.code\n"
            "print('torch' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_episode_can_hand_back_its_search_trees():
    ep = run_episode(LightDarkDomain(), 5, POMCPOWParams(sims=30), keep_trees=True)
    trees = ep.extra["trees"]
    assert len(trees) == ep.steps
    for t, tree in enumerate(trees):
        assert tree.executed.step == t and tree.root.step == 0 + t    # each tree keeps its own prefix
        assert tree.root.total_n <= 30 and tree.size()[0] > 1
        assert np.array_equal(tree.root.history()[0], ep.actions[:t])


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(k_a=st.floats(0.2, 4.0), alpha_a=st.floats(0.0, 0.9), k_o=st.floats(0.2, 4.0), alpha_o=st.floats(0.0, 0.9),
       c=st.floats(0.0, 50.0), sims=st.integers(1, 150), seed=st.integers(0, 10_000))
def test_tree_invariants_hold_for_any_parameters(k_a, alpha_a, k_o, alpha_o, c, sims, seed):
    m, belief, executed, rng = setup(seed=seed)
    params = POMCPOWParams(sims=sims, c=c, k_a=k_a, alpha_a=alpha_a, k_o=k_o, alpha_o=alpha_o)
    res = POMCPOW(params).plan(m, belief, executed, rng, keep_tree=True)
    root = res.tree.root
    assert res.sims == sims and root.total_n == sims
    for h in walk(root):
        assert h.total_n == sum(ha.n for ha in h.children)          # every visit goes through one action
        assert np.all(np.diff(h.cum) >= 0) if h.cum else True
        for ha in h.children:
            assert len(ha.children) == widening_count(ha.n, k_o, alpha_o)
            # each visit made a new node or descended into a child (which counts it unless it ended there:
            # a terminal state or the depth limit)
            assert ha.n >= len(ha.children) + sum(child.total_n for child in ha.children)
            if h.steps_left > 2 and ha.children and not any(r == 100.0 for child in ha.children for r in child.rewards):
                assert ha.n == len(ha.children) + sum(child.total_n for child in ha.children)
            assert -30.0 <= ha.q <= 100.0                           # returns of light-dark (discount 1)


class GenericLightDark(LightDark):
    """Light-dark without its fast rollout: every rollout step is a ``model.step`` call (the generic path)."""

    rollout = None


#: Fixed-seed plans pinned to the values the planner gave before its core was made faster (computed with
#: the code of commit 1c3ce65, by running ``_pinned_plan`` below and printing its result): the speed-ups
#: must keep the same random draws in the same order, so the chosen action, the root's visit counts and
#: Q values, the tree's size and the generator's next draw after the search are all unchanged.
PINNED = {
    ("LightDark", 300, False, 3): dict(
        action=[-1.3967922022872021, -0.27602905411653744], visits=[70, 10, 10, 136, 10, 10, 10, 10, 34],
        q=[-25.242857143, -30.0, -30.0, -24.419117647, -30.0, -30.0, -30.0, -30.0, -26.470588235],
        size=(301, 99), after=0.8406141795063925),
    ("LightDark", 200, True, 4): dict(
        action=[-1.8617887993662614, -0.20578605741557388], visits=[16, 16, 16, 45, 16, 71, 16, 4],
        q=[-30.0, -30.0, -30.0, -27.666666667, -30.0, -26.929577465, -30.0, -30.0],
        size=(201, 68), after=0.9574501890968139, rec=((200, 30, 2), -5677.0)),
    ("GenericLightDark", 300, False, 3): dict(
        action=[-1.3049493099514864, -1.4785245754781793], visits=[16, 16, 16, 16, 208, 7, 7, 7, 7],
        q=[-30.0, -30.0, -30.0, -30.0, -22.336538462, -30.0, -30.0, -30.0, -30.0],
        size=(301, 100), after=0.6578435741619733),
    ("GenericLightDark", 200, True, 4): dict(
        action=[-0.6430003405950144, -1.235897920233788], visits=[36, 40, 11, 11, 35, 11, 52, 4],
        q=[-27.111111111, -26.9, -30.0, -30.0, -27.057142857, -30.0, -25.269230769, -30.0],
        size=(201, 65), after=0.4632572800710507, rec=((200, 30, 2), -5423.0)),
}


def _pinned_plan(cls, sims, record, seed):
    m = cls((-1.5, 0.0))
    rng = np.random.default_rng(seed)
    belief = ParticleBelief.uniform(m.initial_belief(100, rng))
    executed = ExecutedHistory(goal=m.goal, action_dim=2, obs_dim=2, observations=[np.array([1.0, 4.0])])
    res = POMCPOW(POMCPOWParams(sims=sims)).plan(m, belief, executed, rng, record=record, keep_tree=True)
    root = res.tree.root
    out = dict(action=res.action.tolist(), visits=[ha.n for ha in root.children],
               q=[round(ha.q, 9) for ha in root.children], size=res.tree.size(), after=float(rng.random()))
    if record:
        out["rec"] = (res.simulations.actions.shape, float(np.nansum(res.simulations.rewards)))
    return out


@pytest.mark.parametrize("key", list(PINNED), ids=lambda k: "-".join(map(str, k)))
def test_fixed_seed_plans_are_unchanged(key):
    cls = {"LightDark": LightDark, "GenericLightDark": GenericLightDark}[key[0]]
    assert _pinned_plan(cls, *key[1:]) == PINNED[key]


class FloatValueGuide:
    """Uniform actions; a new node's value is a float, -(steps left) + a draw, so the guide's draws interleave
    with the planner's (the learned-guide path: ``value`` returns a number, not a Rollout)."""

    def propose_action(self, node, rng):
        return node.tree.model.sample_action(rng)

    def value(self, node, state, rng):
        return -float(node.steps_left) + rng.random()


def test_fixed_seed_guided_plan_is_unchanged():
    """Pinned like ``PINNED`` (values from the code of commit 1c3ce65, same procedure), with a float-valued guide."""
    m = LightDark((-1.5, 0.0))
    rng = np.random.default_rng(6)
    belief = ParticleBelief.uniform(m.initial_belief(100, rng))
    executed = ExecutedHistory(goal=m.goal, action_dim=2, obs_dim=2, observations=[np.array([1.0, 4.0])])
    res = POMCPOW(POMCPOWParams(sims=250), FloatValueGuide()).plan(m, belief, executed, rng, keep_tree=True)
    root = res.tree.root
    assert res.action.tolist() == [0.6063024680704692, -0.4398342336959906]
    assert [ha.n for ha in root.children] == [31, 31, 31, 31, 31, 32, 32, 31]
    assert [round(ha.q, 9) for ha in root.children] == [-29.538245673, -29.554410487, -29.544469073, -29.539146332,
                                                        -29.525740224, -29.468368639, -29.507097088, -29.508169929]
    assert res.tree.size() == (251, 81) and float(rng.random()) == 0.48250289984023986
