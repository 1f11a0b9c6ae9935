"""IGP has PGP's structure (VAE on a detached backbone) and each method keeps the weights of its own
held-out selection score (PGP / SF-PGP: preference accuracy; IGP: value loss)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

torch.set_num_threads(1)
TINY_NET = dict(d_model=16, n_layers=1, n_heads=1, d_ff=32, head_hidden=16, vae_hidden=16, latent_dim=4)
TINY = dict(steps=12, eval_every=4, batch_pairs=32, value_batch=32, policy_batch=32, vae_histories=8,
            vae_actions=8, heldout_pairs=64, net=TINY_NET)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from selflearn.partB.pipeline import collect

    return collect(tmp_path_factory.mktemp("sel") / "data.npz", episodes=3, sims=10, seed=500, workers=1, progress=False)


def _objective(ds, method):
    from selflearn.partB.pipeline import policy_actions
    from selflearn.pgp.networks import GuideModel
    from selflearn.pgp.train import TrainConfig, make_objective, net_config_for, split_rows

    cfg = TrainConfig(method=method, **TINY)
    torch.manual_seed(0)
    model = GuideModel(net_config_for(ds, cfg.net))
    rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
    obj = make_objective(model, ds, cfg, split_rows(ds, cfg), policy_actions("lightdark")[0], rng, gen)
    return model, obj


def test_igp_policy_loss_does_not_reach_the_backbone(data):
    """The backbone's gradient of IGP's whole loss equals that of its value loss alone."""
    import torch.nn.functional as F

    from selflearn.pgp.train import _encode_nodes

    model, obj = _objective(data, "igp")
    model.eval()  # no dropout: the two passes see the same network
    batch = obj.heldout_batch
    model.zero_grad(set_to_none=True)
    loss, parts = obj.step(batch)
    loss.backward()
    total = {n: p.grad.clone() for n, p in model.net.named_parameters() if p.grad is not None}
    assert parts["loss_pi"] != 0.0 and any(p.grad is not None for p in model.vae.parameters())
    vh, vt, ph, pt = batch
    model.zero_grad(set_to_none=True)
    z_t, _, _ = _encode_nodes(model, data, np.concatenate([vh, ph]), np.concatenate([vt, pt]))
    target = torch.from_numpy(data.success[vh].astype(np.float32))
    F.mse_loss(torch.sigmoid(model.net.value(z_t[:len(vh)])), target).backward()
    value_only = {n: p.grad.clone() for n, p in model.net.named_parameters() if p.grad is not None}
    assert total.keys() == value_only.keys() and total
    for n in total:
        assert torch.allclose(total[n], value_only[n], atol=1e-6), n


def test_selection_scores(data):
    _, igp = _objective(data, "igp")
    _, pgp = _objective(data, "pgp")
    _, sf = _objective(data, "sf-pgp")
    acc = {"acc": 0.7, "acc_sf": 0.8, "acc_steps": 0.6}
    assert igp.selection({"loss_v": 0.21, "loss_pi": 50.0}, acc) == pytest.approx(0.21)
    assert pgp.selection({"loss_v": 0.5}, acc) == pytest.approx(-0.7)
    assert sf.selection({"loss_v": 0.5}, acc) == pytest.approx(-0.8)
    assert sf.selection({}, {"acc": 0.7, "acc_sf": float("nan")}) == pytest.approx(-0.7)


def test_training_records_the_selection_score_and_keeps_the_best(data, tmp_path, monkeypatch):
    """The curve records every evaluation's selection score, and the saved checkpoint holds the weights of
    the evaluation with the lowest one (snapshots taken as each evaluation is recorded)."""
    from selflearn.partB.pipeline import train
    from selflearn.pgp import train as train_module
    from selflearn.pgp.checkpoint import load_checkpoint
    from selflearn.pgp.networks import GuideModel

    snapshots = {}
    record = train_module._Best.update

    def spy(self, model, loss, step):
        if isinstance(model, GuideModel):                  # the backbone's evaluations (not a policy phase)
            snapshots[step] = {k: v.clone() for k, v in model.state_dict().items()}
        return record(self, model, loss, step)

    monkeypatch.setattr(train_module._Best, "update", spy)
    # a high learning rate: the score stops improving by MIN_IMPROVEMENT well before the last evaluation,
    # so keeping the best is not keeping the last
    res = train(data, "igp", tmp_path / "igp", {**TINY, "steps": 24, "eval_every": 2, "lr": 0.03, "patience": 20},
                progress=False)
    assert all("selection" in c for c in res.curve) and sorted(snapshots) == [c["step"] for c in res.curve]
    lowest, best_step = float("inf"), None
    for c in res.curve:                                     # the rule: an improvement by more than MIN_IMPROVEMENT
        if c["selection"] < lowest - train_module.MIN_IMPROVEMENT:
            lowest, best_step = c["selection"], c["step"]
    assert res.best_step == best_step != res.curve[-1]["step"]
    saved = load_checkpoint(tmp_path / "igp").model.state_dict()
    assert saved.keys() == snapshots[best_step].keys()
    for name, value in snapshots[best_step].items():
        assert torch.equal(saved[name], value), name
    assert any(not torch.equal(saved[n], v) for n, v in snapshots[res.curve[-1]["step"]].items())


def test_the_checkpoint_records_the_cap_and_whether_early_stopping_fired(data, tmp_path):
    """Patience 1 with a cap far beyond it: training stops at the first evaluation without gain, before
    the cap, and says so; patience larger than the number of evaluations: it runs to the cap."""
    import json

    from selflearn.partB.pipeline import train

    early = train(data, "igp", tmp_path / "early", {**TINY, "steps": 400, "patience": 1}, progress=False)
    assert early.stopped_early and early.steps_run < 400
    assert early.steps_run == early.curve[-1]["step"] and early.best_step < early.steps_run
    extra = json.loads((tmp_path / "early" / "config.json").read_text())["extra"]
    assert extra["steps_cap"] == 400 and extra["steps_run"] == early.steps_run and extra["stopped_early"] is True

    capped = train(data, "igp", tmp_path / "capped", {**TINY, "patience": 100}, progress=False)
    assert not capped.stopped_early and capped.steps_run == TINY["steps"]


def test_the_policy_learns_only_at_decision_points_of_the_kind_it_proposes(data):
    """A domain whose policy proposes only some actions (fetch: PLACE) restricts the VAE's decision points:
    IGP imitates only such actions, PGP's Q-weighted VAE sits out a batch without such decision points."""
    from selflearn.partB.pipeline import policy_actions
    from selflearn.pgp.networks import GuideModel
    from selflearn.pgp.train import TrainConfig, make_objective, net_config_for, split_rows

    def objective(method, keep):
        cfg = TrainConfig(method=method, **TINY)
        model = GuideModel(net_config_for(data, cfg.net))
        rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
        return make_objective(model, data, cfg, split_rows(data, cfg), policy_actions("lightdark")[0], rng, gen,
                              policy_filter=keep)

    rightward = lambda a: np.asarray(a)[..., 0] > 0  # noqa: E731  (a stand-in for "is a PLACE")
    igp = objective("igp", rightward)
    _, _, ph, pt = igp.heldout_batch
    taken = data.actions[ph, pt - 1]
    assert len(ph) and np.all(taken[:, 0] > 0)
    assert np.any(data.actions[data.success][:, :, 0] < 0)  # the filter did drop some success actions
    _, parts = objective("pgp", lambda a: np.zeros(len(a), bool)).step()
    assert parts["loss_pi"] == 0.0
    _, parts = objective("pgp", None).step()
    assert parts["loss_pi"] != 0.0


def test_the_fetching_policy_proposes_places_only():
    from selflearn.envs.fetch.scene import PLACE
    from selflearn.partB.pipeline import policy_actions

    sampler, keep = policy_actions("fetch-known")
    acts = sampler(200, np.random.default_rng(0))
    assert acts.shape == (200, 4) and np.all(acts[:, 0] == PLACE) and np.all(keep(acts))
    assert not keep(np.array([[0.0, 0.6, 0.0, 0.0]]))[0]  # a PICK
    sampler, keep = policy_actions("lightdark")
    assert keep is None and sampler(5, np.random.default_rng(0)).shape == (5, 2)


def test_the_policy_phase_moves_only_the_vae_and_keeps_its_best_held_out_loss(data):
    from selflearn.pgp.train import TrainConfig, fit_policy, heldout_loss

    model, obj = _objective(data, "pgp")
    cfg = TrainConfig(method="pgp", **TINY)
    net_before = {k: v.clone() for k, v in model.net.state_dict().items()}
    vae_before = {k: v.clone() for k, v in model.vae.state_dict().items()}
    start = heldout_loss(model, obj, cfg)[1]["loss_pi"]
    info = fit_policy(model, cfg, obj, show_progress=False)
    assert all(torch.equal(v, model.net.state_dict()[k]) for k, v in net_before.items())
    assert all(p.requires_grad for p in model.net.parameters())  # unfrozen again for whoever trains next
    assert 0 < info["policy_steps_run"] <= cfg.steps and info["policy_best_step"] % cfg.eval_every == 0
    assert info["policy_heldout_loss"] <= start
    assert abs(heldout_loss(model, obj, cfg)[1]["loss_pi"] - info["policy_heldout_loss"]) < 1e-5  # best weights kept
    if info["policy_best_step"] > 0:
        assert any(not torch.equal(v, model.vae.state_dict()[k]) for k, v in vae_before.items())


def test_the_policy_phase_is_the_domains_choice_unless_the_run_sets_it():
    """On for the fetching domains (their selected step comes before the VAE has learned), off on
    light-dark (measured worse there: docs/benchmarks.md); an explicit setting wins."""
    from selflearn.partB.pipeline import train_config

    assert train_config("pgp", domain="fetch-known").policy_phase is True
    assert train_config("igp", domain="fetch-unknown").policy_phase is True
    assert train_config("pgp", domain="lightdark").policy_phase is False
    assert train_config("sf-pgp").policy_phase is False
    assert train_config("pgp", {"policy_phase": False}, domain="fetch-known").policy_phase is False
    assert train_config("igp", {"policy_phase": True}, reference=True).policy_phase is True
