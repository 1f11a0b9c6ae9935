"""The PGP networks (PGP slides 12-16): causal backbone with incremental encoding, Bradley-Terry loss, the
Q-weighted VAE loss, and the numpy inference copy used inside the search."""

import numpy as np
import pytest
import torch

from selflearn.pgp.networks import FastEncoder, GuideModel, HistoryNet, NetConfig, bradley_terry_loss
from selflearn.pgp.vae import ActionVAE, elbo_loss, q_weights, weighted_elbo_loss

torch.set_num_threads(1)
CFG = NetConfig(d_model=32, n_layers=2, n_heads=2, d_ff=64, dropout=0.1, max_len=16, head_hidden=32, vae_hidden=32)


def random_history(rng, T, cfg=CFG):
    g = rng.normal(size=(1, cfg.goal_dim)).astype(np.float32)
    a = rng.normal(size=(1, T + 1, cfg.act_dim)).astype(np.float32)
    a[:, 0] = 0.0  # position 0 carries o_0 only
    o = rng.normal(size=(1, T + 1, cfg.obs_dim)).astype(np.float32)
    return torch.from_numpy(g), torch.from_numpy(a), torch.from_numpy(o)


def test_incremental_encoding_equals_full_history_encoding():
    torch.manual_seed(0)
    net = HistoryNet(CFG).eval()
    g, a, o = random_history(np.random.default_rng(0), T=10)
    with torch.no_grad():
        full = net.encode(g, a, o)  # (1, 12, d): z for every prefix
        z, cache = net.encode_with_cache(g, a[:, :4], o[:, :4])  # h_3
        np.testing.assert_allclose(z[0, -1], full[0, 4], atol=1e-5)
        for t in range(4, 11):  # add one step at a time from the cache
            z_t, cache = net.encode_step(cache, a[:, t], o[:, t])
            np.testing.assert_allclose(z_t[0], full[0, t + 1], atol=1e-5)
        # the parent's cache stays valid: a second child of h_3 equals its own full encoding
        _, parent = net.encode_with_cache(g, a[:, :4], o[:, :4])
        other_a, other_o = torch.randn(1, 2), torch.randn(1, 2)
        z_child, _ = net.encode_step(parent, other_a, other_o)
        z_again, _ = net.encode_step(parent, a[:, 4], o[:, 4])
        a2, o2 = a[:, :5].clone(), o[:, :5].clone()
        a2[:, 4], o2[:, 4] = other_a, other_o
        np.testing.assert_allclose(z_child[0], net.encode(g, a2, o2)[0, -1], atol=1e-5)
        np.testing.assert_allclose(z_again[0], full[0, 5], atol=1e-5)


def test_encoding_is_causal_future_steps_do_not_change_a_prefix():
    torch.manual_seed(1)
    net = HistoryNet(CFG).eval()
    g, a, o = random_history(np.random.default_rng(1), T=8)
    a2, o2 = a.clone(), o.clone()
    a2[:, 6:], o2[:, 6:] = 5.0, -5.0
    with torch.no_grad():
        z1, z2 = net.encode(g, a, o), net.encode(g, a2, o2)
    np.testing.assert_allclose(z1[:, :7], z2[:, :7], atol=1e-6)  # tokens 0..6 = goal + positions 0..5
    assert not np.allclose(z1[:, 7:], z2[:, 7:])


def test_numpy_fast_encoder_matches_the_torch_model():
    torch.manual_seed(2)
    for heads in (1, 2):
        cfg = NetConfig(d_model=32, n_layers=2, n_heads=heads, d_ff=64, max_len=16, head_hidden=32, vae_hidden=32)
        model = GuideModel(cfg).eval()
        fast = FastEncoder(model)
        g, a, o = random_history(np.random.default_rng(heads), T=9, cfg=cfg)
        with torch.no_grad():
            full = model.net.encode(g, a, o)[0]
            v = model.net.value(full)
            acts = torch.randn(5, 2)
            q = model.net.q_value(full[-1].expand(5, -1), acts)
            u = torch.randn(3, cfg.latent_dim)
            dec = model.vae.decode(full[-1].expand(3, -1), u)
        state = fast.encode(g[0].numpy(), a[0, 1:].numpy(), o[0].numpy())
        np.testing.assert_allclose(state[0], full[-1].numpy(), atol=1e-5)
        assert fast.value(state[0]) == pytest.approx(float(v[-1]), abs=1e-5)
        np.testing.assert_allclose(fast.q_value(state[0], acts.numpy()), q.numpy(), atol=1e-5)
        np.testing.assert_allclose(fast.decode(state[0], u.numpy()), dec.numpy(), atol=1e-5)
        # step by step equals every prefix's encoding
        st = fast.step(fast.start(g[0].numpy()), np.zeros(2), o[0, 0].numpy())
        for t in range(1, 10):
            st = fast.step(st, a[0, t].numpy(), o[0, t].numpy())
            np.testing.assert_allclose(st[0], full[t + 1].numpy(), atol=1e-5)


def test_bradley_terry_loss_is_the_softmax_cross_entropy():
    f_i, f_j = torch.tensor([2.0, 0.0, -1.0]), torch.tensor([0.0, 0.0, 1.0])
    y = torch.tensor([1.0, 0.5, 0.0])
    p = torch.sigmoid(f_i - f_j)  # softmax(f_i, f_j)_0
    expect = -(y * torch.log(p) + (1 - y) * torch.log(1 - p)).mean()
    assert float(bradley_terry_loss(f_i, f_j, y)) == pytest.approx(float(expect), rel=1e-6)
    # a tie is minimised by equal scores
    f = torch.zeros(1, requires_grad=True)
    loss = bradley_terry_loss(f, torch.zeros(1), torch.tensor([0.5]))
    loss.backward()
    assert float(f.grad) == pytest.approx(0.0, abs=1e-7)


def test_loss_prefers_the_preferred_history_after_a_few_steps():
    """Toy pair set: histories drifting towards the goal are preferred to those drifting away."""
    torch.manual_seed(3)
    rng = np.random.default_rng(3)
    net = HistoryNet(CFG)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)

    def batch(n):
        g = torch.from_numpy(rng.normal(size=(n, 2)).astype(np.float32))
        good_a = g[:, None, :] * 0.3 + 0.1 * torch.randn(n, 6, 2)
        bad_a = -g[:, None, :] * 0.3 + 0.1 * torch.randn(n, 6, 2)
        o = torch.randn(n, 6, 2)
        good_a[:, 0], bad_a[:, 0] = 0.0, 0.0
        return g, good_a, bad_a, o

    g, ga, ba, o = batch(64)
    with torch.no_grad():
        before = (net.value(net.encode(g, ga, o)[:, -1]) > net.value(net.encode(g, ba, o)[:, -1])).float().mean()
    for _ in range(60):
        gg, a1, a2, oo = batch(64)
        y = torch.ones(64)
        v1, v2 = net.value(net.encode(gg, a1, oo)[:, -1]), net.value(net.encode(gg, a2, oo)[:, -1])
        loss = bradley_terry_loss(v1, v2, y)
        opt.zero_grad(); loss.backward(); opt.step()
    net.eval()
    with torch.no_grad():
        after = (net.value(net.encode(g, ga, o)[:, -1]) > net.value(net.encode(g, ba, o)[:, -1])).float().mean()
    assert float(after) > 0.9 and float(after) > float(before)


def test_weighted_vae_loss_equals_plain_elbo_with_uniform_weights():
    torch.manual_seed(4)
    vae = ActionVAE(cond_dim=8, act_dim=2, latent_dim=4, hidden=16)
    B, N = 5, 7
    cond = torch.randn(B, N, 8)
    acts = torch.randn(B, N, 2)
    eps = torch.randn(B, N, 4)
    uniform = torch.full((B, N), 1.0 / N)
    for beta in (1.0, 0.3):
        w = weighted_elbo_loss(vae, cond, acts, eps, uniform, beta)
        plain = elbo_loss(vae, cond.reshape(-1, 8), acts.reshape(-1, 2), eps.reshape(-1, 4), beta)
        assert w.item() == pytest.approx(plain.item(), rel=1e-6)
    # softmax(Q / tau) of equal Q values is uniform; higher Q gets more weight
    np.testing.assert_allclose(q_weights(torch.zeros(3, 4)), torch.full((3, 4), 0.25))
    w = q_weights(torch.tensor([[0.0, 1.0, 2.0]]), tau=1.0)
    assert float(w.sum()) == pytest.approx(1.0) and bool((w[0, 1:] > w[0, :-1]).all())
    # a weight concentrated on one action gives that action's own loss
    one_hot = torch.zeros(B, N)
    one_hot[:, 2] = 1.0
    recon, kl = vae.loss_terms(cond, acts, eps)
    expect = (recon[:, 2] + kl[:, 2]).mean()
    assert weighted_elbo_loss(vae, cond, acts, eps, one_hot).item() == pytest.approx(expect.item(), rel=1e-6)


def test_q_weighted_vae_learns_the_high_q_mode():
    """With Q high near a = (1, 1) only, decoded samples concentrate there (better than uniform)."""
    torch.manual_seed(5)
    rng = np.random.default_rng(5)
    vae = ActionVAE(cond_dim=4, act_dim=2, latent_dim=2, hidden=32)
    opt = torch.optim.Adam(vae.parameters(), lr=3e-3)
    target = torch.tensor([1.0, 1.0])
    for _ in range(300):
        acts = torch.from_numpy(rng.uniform(-2, 2, size=(16, 32, 2)).astype(np.float32))
        q = -4.0 * ((acts - target) ** 2).sum(-1)  # energy: high Q near the target
        loss = weighted_elbo_loss(vae, torch.zeros(16, 32, 4), acts, torch.randn(16, 32, 2), q_weights(q, 1.0), beta=1.0)
        opt.zero_grad(); loss.backward(); opt.step()
    with torch.no_grad():
        samples = vae.decode(torch.zeros(500, 4), torch.randn(500, 2))
    dist = (samples - target).norm(dim=-1).mean()
    uniform = (torch.from_numpy(rng.uniform(-2, 2, size=(500, 2)).astype(np.float32)) - target).norm(dim=-1).mean()
    assert float(dist) < 0.6 * float(uniform)


def test_reference_settings_stay_available():
    from selflearn.pgp.train import TrainConfig

    ref = TrainConfig.reference("pgp")
    assert (ref.lr, ref.vae_histories, ref.vae_actions, 2 * ref.batch_pairs, ref.tau, ref.beta) == (1e-4, 64, 64, 4096, 1.0, 1.0)
    net = NetConfig(**{**NetConfig().to_dict(), **ref.net})
    assert (net.d_model, net.n_layers, net.n_heads, net.d_ff, net.dropout, net.latent_dim) == (128, 3, 1, 512, 0.1, 16)
    assert NetConfig.reference().d_model == 128
    model = GuideModel(net)
    assert len(model.net.blocks) == 3
    with pytest.raises(Exception, match="unknown method"):
        TrainConfig(method="ppo")
