"""Issue 28 items 1-3: actions normalised to the domain's action box (old checkpoints read as the identity),
the value trained and selected on non-terminal pairs, c = 5 for the preference-guided planners on the
fetching domains, and the guide probe's code path at a toy size."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)
TINY_NET = dict(d_model=16, n_layers=1, n_heads=1, d_ff=32, head_hidden=16, vae_hidden=16, latent_dim=4)
TINY = dict(steps=8, eval_every=4, batch_pairs=32, value_batch=32, policy_batch=32, vae_histories=8,
            vae_actions=8, heldout_pairs=64, net=TINY_NET)
BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


@pytest.fixture(scope="module")
def lightdark(tmp_path_factory):
    from selflearn.partB.pipeline import collect, train

    root = tmp_path_factory.mktemp("ld")
    ds = collect(root / "data.npz", episodes=3, sims=10, seed=500, workers=1, progress=False)
    res = train(ds, "pgp", root / "pgp", TINY, progress=False)
    return root, ds, res


# ---- 1. the action box ------------------------------------------------------------------------------
def test_actions_are_normalised_to_the_box_and_mapped_back():
    from selflearn.pgp.networks import ActionNorm, FastEncoder, GuideModel, NetConfig

    low, high = (0.0, 0.05, -0.46, -math.pi), (1.0, 0.795, 0.46, math.pi)
    cfg = NetConfig(obs_dim=3, act_dim=4, goal_dim=2, act_low=low, act_high=high, **TINY_NET)
    norm = ActionNorm(cfg)
    a = torch.tensor([[1.0, 0.4, -0.25, 3.0], [0.0, 0.05, 0.46, -math.pi]])
    u = norm(a)
    assert torch.all(u.abs() <= 1.0 + 1e-6) and torch.allclose(u[1], torch.tensor([-1.0, -1.0, 1.0, -1.0]))
    torch.testing.assert_close(norm.inverse(u), a)
    # a checkpoint's config round trip keeps the box; the weights file holds no extra tensor for it
    again = NetConfig(**json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.act_low == low
    torch.manual_seed(0)
    model = GuideModel(cfg).eval()
    assert not any("centre" in k or "half_width" in k for k in model.state_dict())
    z = torch.randn(1, cfg.d_model)
    U = torch.randn(5, cfg.latent_dim)
    with torch.no_grad():
        raw = model.vae.dec(torch.cat([z.expand(5, -1), U], -1))     # the decoder's own (box) units
        dec = model.vae.decode(z.expand(5, -1), U)
        q = model.net.q_value(z.expand(2, -1), a)
        q_box = model.net.q_head(torch.cat([z.expand(2, -1), u], -1)).squeeze(-1)
    torch.testing.assert_close(dec, norm.inverse(raw))              # decoded actions in the domain's units
    torch.testing.assert_close(q, q_box)                            # Q reads the normalised action
    fast = FastEncoder(model)
    np.testing.assert_allclose(fast.decode(z[0].numpy(), U.numpy()), dec.numpy(), atol=1e-5)
    np.testing.assert_allclose(fast.q_value(z[0].numpy(), a.numpy()), q.numpy(), atol=1e-5)
    # the reconstruction is measured in box units: the same loss as an identity VAE fed normalised actions
    eps = torch.randn(2, cfg.latent_dim)
    with torch.no_grad():
        r1, k1 = model.vae.loss_terms(z.expand(2, -1), a, eps)
        model.vae.norm = None
        r2, k2 = model.vae.loss_terms(z.expand(2, -1), u, eps)
    torch.testing.assert_close(r1, r2)
    torch.testing.assert_close(k1, k2)


def test_a_malformed_action_box_is_refused():
    from selflearn.pgp.networks import NetConfig

    with pytest.raises(ValueError, match="act_low and act_high need 2"):
        NetConfig(act_low=(0.0,), act_high=(1.0,))
    with pytest.raises(ValueError, match="low <= high"):
        NetConfig(act_low=(0.0, 1.0), act_high=(1.0, 0.0))


def test_training_takes_the_box_the_collection_recorded(lightdark):
    from selflearn.pgp.checkpoint import load_checkpoint
    from selflearn.pgp.train import action_box_of

    root, ds, _ = lightdark
    assert ds.meta["action_low"] == [-2.0, -2.0] and ds.meta["action_high"] == [2.0, 2.0]
    cfg = load_checkpoint(root / "pgp").model.cfg
    assert cfg.act_low == (-2.0, -2.0) and cfg.act_high == (2.0, 2.0)
    assert action_box_of({}, 2) == ((), ())                               # no box recorded: identity
    assert action_box_of({"action_low": [0, 0, 0], "action_high": [1, 1, 1]}, 2) == ((), ())
    assert action_box_of({"action_low": [0, float("nan")], "action_high": [1, 1]}, 2) == ((), ())


def test_an_old_checkpoint_without_the_box_loads_as_the_identity_and_acts_as_before(lightdark, tmp_path):
    """A config.json from before issue 28 has no act_low / act_high: the network reads and decodes actions
    in the domain's own units, exactly the arithmetic of the code before (decoder output = the action,
    Q and the tokens read the raw action), and it plans."""
    from selflearn.partB.evaluator import get_domain
    from selflearn.pgp.checkpoint import load_checkpoint
    from selflearn.pgp.guides import LearnedGuide
    from selflearn.plan.episode import run_episode
    from selflearn.plan.pomcpow import POMCPOWParams

    root, _, _ = lightdark
    old = tmp_path / "old"
    shutil.copytree(root / "pgp", old)
    config = json.loads((old / "config.json").read_text())
    del config["net"]["act_low"], config["net"]["act_high"]
    config["net"]["vae_sigma"] = 0.1                                       # the former default
    (old / "config.json").write_text(json.dumps(config, indent=2))        # the weights (and their hash) as saved
    ck = load_checkpoint(old, "pgp")
    assert ck.model.cfg.act_low == () and ck.model.net.act_norm.identity and ck.model.vae.norm.identity
    new = load_checkpoint(root / "pgp", "pgp")
    for k, v in new.model.state_dict().items():                           # the same weights ...
        assert torch.equal(ck.model.state_dict()[k], v), k
    guide = LearnedGuide(ck)
    z = np.random.default_rng(0).standard_normal(TINY_NET["d_model"]).astype(np.float32)
    U = np.random.default_rng(1).standard_normal((4, TINY_NET["latent_dim"])).astype(np.float32)
    A = np.array([[1.5, -0.5], [0.2, 0.3]], np.float32)
    with torch.no_grad():
        zt = torch.from_numpy(z)
        raw_dec = ck.model.vae.dec(torch.cat([zt.expand(4, -1), torch.from_numpy(U)], -1)).numpy()
        raw_q = ck.model.net.q_head(torch.cat([zt.expand(2, -1), torch.from_numpy(A)], -1)).squeeze(-1).numpy()
    np.testing.assert_allclose(guide.fast.decode(z, U), raw_dec, atol=1e-5)  # ... decoded without a map
    np.testing.assert_allclose(guide.fast.q_value(z, A), raw_q, atol=1e-5)
    assert not np.allclose(LearnedGuide(new).fast.decode(z, U), raw_dec, atol=1e-3)  # the new model maps back
    ep = run_episode(get_domain("lightdark"), seed=3, params=POMCPOWParams(sims=8), guide=guide)
    assert ep.steps >= 1 and guide.calls["decode"] > 0


# ---- 2. non-terminal pairs ----------------------------------------------------------------------------
def _constructed():
    """Four histories from the episode start (prefix 0): two successes of 3 steps, two failures (one of 3
    steps, one of 2), goal and observations of one float."""
    from selflearn.plan.history import HistoryBatch

    M, L = 4, 3
    lengths = np.array([3, 3, 3, 2])
    obs = np.arange(M * (L + 1), dtype=np.float32).reshape(M, L + 1, 1)
    return HistoryBatch(np.ones((M, L, 1), np.float32), obs, np.zeros((M, L), np.float32), lengths,
                        np.zeros(M, np.int32), lengths, np.array([True, True, False, False]),
                        np.zeros(M, bool), np.zeros((M, 1), np.float32), np.arange(M))


def test_non_terminal_nodes_pools_and_masks():
    from selflearn.pgp.preferences import NodePool, PairSampler, Pairs, nonterminal_mask

    ds = _constructed()
    assert len(NodePool(ds, np.arange(4))) == 3 + 3 + 3 + 2
    pool = NodePool(ds, np.arange(4), nonterminal=True)
    assert len(pool) == 2 + 2 + 2 + 1
    h, t = pool.sample(500, np.random.default_rng(0))
    assert np.all(t < ds.lengths[h]) and np.all(t >= 1)
    pairs = PairSampler(ds, np.arange(4), "pgp", 0.5, np.random.default_rng(0), nonterminal=True).sample(300)
    assert nonterminal_mask(ds, pairs).all()
    p = Pairs(np.array([0, 0, 1]), np.array([3, 1, 2]), np.array([2, 3, 3]), np.array([1, 1, 2]),
              np.ones(3, np.float32))
    np.testing.assert_array_equal(nonterminal_mask(ds, p), [False, True, False])  # (0, 3) and (3, 2) are last nodes


def test_non_terminal_accuracy_on_a_constructed_set(monkeypatch):
    """V orders every non-terminal pair right and every pair with a terminal node wrong: acc_nt = 1, acc = 0."""
    from selflearn.pgp import train as T
    from selflearn.pgp.preferences import Pairs, nonterminal_mask, preference_labels

    ds = _constructed()
    hi, ti = np.array([0, 0, 1, 2, 0, 3]), np.array([1, 3, 2, 1, 2, 1])
    hj, tj = np.array([2, 3, 2, 1, 1, 0]), np.array([2, 2, 3, 1, 3, 2])
    y = preference_labels(ds.success[hi], ds.remaining_steps(ti, hi), ds.success[hj], ds.remaining_steps(tj, hj))
    pairs = Pairs(hi, ti, hj, tj, y.astype(np.float32))
    nt = nonterminal_mask(ds, pairs)
    assert nt.any() and (~nt).any() and not np.isnan(y).any()
    right = np.where(nt, 1.0, -1.0) * np.where(y > 0.5, 1.0, -1.0)  # + for V_i > V_j when right

    def scores(model, ds_, p):
        n = len(p)
        key = {(int(a), int(b), int(c), int(d)): s for a, b, c, d, s in zip(hi, ti, hj, tj, right)}
        s = torch.tensor([key[(int(a), int(b), int(c), int(d))] for a, b, c, d in zip(p.hist_i, p.t_i, p.hist_j, p.t_j)])
        return s, -s, None, None, None, None, None

    monkeypatch.setattr(T, "pair_scores", scores)
    model = torch.nn.Linear(1, 1)
    strict = y != 0.5
    acc = T.pair_accuracy(model, ds, pairs, nonterminal=pairs.take(np.flatnonzero(nt)))
    assert acc["acc"] == pytest.approx(np.mean(nt[strict]))
    assert acc["acc_nt"] == 1.0
    assert T.pair_accuracy(model, ds, pairs.take(np.flatnonzero(~nt)))["acc"] == 0.0


def test_selection_uses_the_non_terminal_accuracy():
    from selflearn.pgp.train import TrainConfig, _first_finite, selection_keys

    acc = {"acc": 0.9, "acc_sf": 0.8, "acc_nt": 0.6, "acc_sf_nt": 0.55}
    assert _first_finite(acc, selection_keys(TrainConfig(method="pgp"))) == 0.6
    assert _first_finite(acc, selection_keys(TrainConfig(method="sf-pgp"))) == 0.55
    assert _first_finite({**acc, "acc_nt": float("nan")}, selection_keys(TrainConfig(method="pgp"))) == 0.9
    assert _first_finite({**acc, "acc_sf_nt": float("nan")}, selection_keys(TrainConfig(method="sf-pgp"))) == 0.6
    assert _first_finite(acc, selection_keys(TrainConfig(method="pgp", value_pairs="all"))) == 0.9
    with pytest.raises(Exception, match="value_pairs"):
        TrainConfig(value_pairs="some")


def test_training_selects_on_the_non_terminal_accuracy_and_v_learns_only_there(lightdark):
    from selflearn.partB.pipeline import policy_actions
    from selflearn.pgp.networks import GuideModel
    from selflearn.pgp.preferences import nonterminal_mask
    from selflearn.pgp.train import MIN_IMPROVEMENT, TrainConfig, make_objective, net_config_for, split_rows

    root, ds, res = lightdark
    assert all("acc_nt" in c and math.isfinite(c["acc_nt"]) for c in res.curve)
    assert all(c["selection"] == pytest.approx(-c["acc_nt"]) for c in res.curve)
    lowest, best_step = float("inf"), None
    for c in res.curve:                                     # the rule: an improvement by more than MIN_IMPROVEMENT
        if c["selection"] < lowest - MIN_IMPROVEMENT:
            lowest, best_step = c["selection"], c["step"]
    assert res.best_step == best_step and "acc_nt" in res.heldout
    # half of each batch without a terminal node; V's loss on those pairs only, Q's on every pair
    cfg = TrainConfig(method="pgp", **TINY)
    model = GuideModel(net_config_for(ds, cfg.net)).eval()
    obj = make_objective(model, ds, cfg, split_rows(ds, cfg), policy_actions("lightdark")[0],
                         np.random.default_rng(0), torch.Generator().manual_seed(0))
    batch = obj.heldout_batch
    nt = nonterminal_mask(ds, batch)
    assert nt.mean() >= cfg.nonterminal_share and (~nt).any()
    _, parts = obj.step(batch)
    _, only_nt = obj.step(batch.take(np.flatnonzero(nt)))
    assert parts["loss_v"] == pytest.approx(only_nt["loss_v"], rel=1e-5)
    assert parts["loss_q"] != pytest.approx(only_nt["loss_q"], rel=1e-5)
    _, terminal = obj.step(batch.take(np.flatnonzero(~nt)))
    assert terminal["loss_v"] == 0.0 and terminal["loss_q"] > 0.0


# ---- 4. the search settings ---------------------------------------------------------------------------
def test_preference_guided_planners_search_with_c_5_on_the_fetching_domains(monkeypatch):
    from selflearn.partB import pipeline as P

    for domain in ("fetch-known", "fetch-unknown"):
        assert P.planner_params(domain, "pgp").c == 5.0 and P.planner_params(domain, "sf-pgp").c == 5.0
        assert P.planner_params(domain, "igp").c == 100.0 and P.planner_params(domain, "pomcpow").c == 100.0
        assert P.planner_params(domain, "pgp").k_a == 2.5                  # the rest: the domain's settings
    assert P.planner_params("lightdark", "pgp").c == P.planner_params("lightdark", "pomcpow").c
    assert P.planner_params("fetch-known", "pgp", {"c": 7}).c == 7.0      # the user's --param wins
    seen = {}
    monkeypatch.setattr(P.planning, "plan_configs",
                        lambda domain, planner, sims, episodes, seed, params, models: seen.setdefault(planner, params))
    cfg = P.PipelineConfig(domain="fetch-known")
    for planner in P.PLANNERS:
        cfg.episode_configs(planner, [10], Path("models"))
    assert {p: seen[p].c for p in P.PLANNERS} == {"pomcpow": 100.0, "igp": 100.0, "sf-pgp": 5.0, "pgp": 5.0}


# ---- 3. the probe ---------------------------------------------------------------------------------------
def _probe_module():
    import sys

    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location("guide_probe", BENCH / "guide_probe.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_probe_helpers():
    probe = _probe_module()
    assert probe.auc([3.0, 4.0], [1.0, 2.0]) == 1.0 and probe.auc([1.0], [1.0]) == 0.5
    assert probe.auc([1.0, 3.0], [2.0]) == 0.5 and math.isnan(probe.auc([], [1.0]))
    A = np.array([[1, 0.0, 0.0, 0], [1, 0.3, 0.4, 0]])
    assert probe.spread(A) == pytest.approx(0.25)
    np.testing.assert_array_equal(probe.in_goal(A, np.array([0.05, 0.0, 0.1, 0.1])), [True, False])


def test_the_probe_runs_on_a_toy_fetch_model(tmp_path):
    from selflearn.partB.pipeline import collect, train

    ds = collect(tmp_path / "h.npz", episodes=3, sims=10, seed=100_000, workers=1, domain="fetch-known",
                 progress=False)
    train(ds, "pgp", tmp_path / "pgp", {**TINY, "steps": 4, "eval_every": 2, "patience": 1,
                                         "net": {**TINY_NET, "cnn_dim": 8}},
          progress=False, dataset_path=str(tmp_path / "h.npz"))
    probe = _probe_module()
    r = probe.probe(tmp_path / "pgp", episodes=1, seed=10_000, sims=4, proposals=8, log=lambda line: None)
    assert r["episodes"] == 1 and r["decision_points"] >= 1
    for key in ("spread_ratio", "goal_share", "feasible_share", "auc_within_tree", "auc_pooled",
                "heldout_nonterminal_accuracy"):
        assert key in r
    assert r["hand_full_points"] == 0 or (math.isfinite(r["spread_cm"]) and 0 <= r["feasible_share"] <= 1)
    text = probe.report(r)
    assert "x/y spread" in text and "AUC of V" in text and "non-terminal" in text


def test_selflearn_plan_gives_the_learned_planners_their_own_settings(monkeypatch):
    """``selflearn plan --planner pgp`` on a fetching domain searches with c = 5 as the pipeline's evaluation
    does (``evaluator.PLANNER_PARAMS``), unguided POMCPOW with the domain's c = 100, and ``--param`` wins."""
    from typer.testing import CliRunner

    from selflearn.cli.app import app
    from selflearn.partB import evaluator as P

    assert "c=5.0" in P.domain_defaults("fetch-known", "pgp") and "c=100.0" in P.domain_defaults("fetch-known")
    seen = []

    def stop(domain, planner, budgets, episodes, seed, params, *rest):
        seen.append((planner, params.c))
        raise SystemExit(0)

    monkeypatch.setattr(P, "plan_configs", stop)
    runner = CliRunner()
    for planner, extra in (("pgp", []), ("sf-pgp", []), ("pomcpow", []), ("pgp", ["--param", "c=7"])):
        runner.invoke(app, ["plan", "--domain", "fetch-unknown", "--planner", planner, "--sims", "10", *extra])
    assert seen == [("pgp", 5.0), ("sf-pgp", 5.0), ("pomcpow", 100.0), ("pgp", 7.0)]
