"""The image observation encoder of the learned guides (fetching domains): a CNN per observation token
behind the same causal transformer; incremental encoding equals the full one, the numpy inference copy
agrees, the domain's image shape chooses it, and a model of another domain is one clear error."""

import numpy as np
import pytest
import torch

from selflearn.core.errors import UserError
from selflearn.pgp.checkpoint import Checkpoint, save_checkpoint
from selflearn.pgp.guides import check_model_domain
from selflearn.pgp.networks import FastEncoder, GuideModel, HistoryNet, ImageEncoder, NetConfig
from selflearn.pgp.train import observation_image_of

torch.set_num_threads(1)
IMG = (2, 16, 16)
CFG = NetConfig(obs_dim=2 * 16 * 16 + 1, act_dim=4, goal_dim=4, d_model=32, n_layers=2, n_heads=1, d_ff=64,
                max_len=12, head_hidden=32, vae_hidden=32, latent_dim=4, obs_image=IMG, cnn_dim=24)


def image_history(rng, T, cfg=CFG):
    g = torch.from_numpy(rng.normal(size=(1, cfg.goal_dim)).astype(np.float32))
    a = torch.from_numpy(rng.normal(size=(1, T + 1, cfg.act_dim)).astype(np.float32))
    a[:, 0] = 0.0
    depth = rng.uniform(0.3, 3.0, size=(1, T + 1, 256))
    seg = rng.integers(0, 4, size=(1, T + 1, 256))
    flag = rng.integers(0, 2, size=(1, T + 1, 1))
    o = torch.from_numpy(np.concatenate([depth, seg, flag], -1).astype(np.float32))
    return g, a, o


def test_the_cnn_encodes_each_token_and_incremental_equals_full_encoding():
    torch.manual_seed(0)
    net = HistoryNet(CFG).eval()
    assert isinstance(net.obs_enc, ImageEncoder) and net.step_in.in_features == CFG.act_dim + 24 + 1
    g, a, o = image_history(np.random.default_rng(0), T=8)
    with torch.no_grad():
        full = net.encode(g, a, o)
        z, cache = net.encode_with_cache(g, a[:, :3], o[:, :3])
        np.testing.assert_allclose(z[0, -1], full[0, 3], atol=1e-5)
        for t in range(3, 9):
            z_t, cache = net.encode_step(cache, a[:, t], o[:, t])
            np.testing.assert_allclose(z_t[0], full[0, t + 1], atol=1e-5)
        o2 = o.clone()
        o2[0, 5, :256] += 0.5                               # a different depth image at step 5 changes z_5 on
        full2 = net.encode(g, a, o2)
    np.testing.assert_allclose(full2[0, :6], full[0, :6], atol=1e-6)
    assert not np.allclose(full2[0, 6], full[0, 6])


def test_numpy_inference_copy_runs_the_cnn_and_matches_torch():
    torch.manual_seed(1)
    model = GuideModel(CFG).eval()
    fast = FastEncoder(model)
    g, a, o = image_history(np.random.default_rng(1), T=6)
    with torch.no_grad():
        full = model.net.encode(g, a, o)[0]
    st = fast.step(fast.start(g[0].numpy()), np.zeros(4), o[0, 0].numpy())
    for t in range(1, 7):
        st = fast.step(st, a[0, t].numpy(), o[0, t].numpy())
        np.testing.assert_allclose(st[0], full[t + 1].numpy(), atol=1e-4)


def test_the_fetch_domains_declare_their_image_and_choose_the_cnn():
    assert observation_image_of({"domain": "fetch-known"}, 2049) == (2, 32, 32)
    assert observation_image_of({"domain": "fetch-unknown", "obs_image": [2, 32, 32]}, 2049) == (2, 32, 32)
    assert observation_image_of({"domain": "lightdark"}, 2) == ()
    assert observation_image_of({}, 2) == ()
    cfg = NetConfig(**{**CFG.to_dict()})                    # the JSON round trip keeps the image shape
    assert cfg == CFG and cfg.obs_image == IMG
    with pytest.raises(ValueError):
        NetConfig(obs_dim=10, obs_image=(2, 16, 16))


def test_a_model_trained_on_another_domain_is_one_user_error(tmp_path):
    torch.manual_seed(2)
    ck = Checkpoint(method="pgp", model=GuideModel(CFG), train={}, dataset={"domain": "fetch-known"},
                    calibration={"a": 1.0, "b": 0.0}, action_low=[0, 0, 0, 0], action_high=[1, 1, 1, 1])
    d = save_checkpoint(ck, tmp_path / "pgp")
    check_model_domain("pgp", str(d), "fetch-known")        # the same domain passes
    with pytest.raises(UserError) as err:
        check_model_domain("pgp", str(d), "lightdark")
    msg = str(err.value)
    assert "\n" not in msg and "fetch-known" in msg and "lightdark" in msg
    from selflearn.partB.evaluator import plan_configs
    with pytest.raises(UserError, match="trained on domain 'fetch-known'"):
        plan_configs("lightdark", "pgp", [10], 1, model_dir=str(tmp_path))


def test_each_distinct_image_goes_through_the_cnn_once_with_the_same_encodings_and_gradients():
    from selflearn.plan.history import HistoryBatch

    rng = np.random.default_rng(3)
    m, L = 6, 5
    _, _, o = image_history(rng, T=L)
    obs = np.repeat(o.numpy(), m, axis=0)                  # every history starts from the same prefix ...
    obs[3:, 3:] = obs[3:, 3:] + 0.25                       # ... and half of them sees other images later
    obs[:, 4:] *= np.arange(m)[:, None, None] % 2          # and some positions are the zero padding
    ds = HistoryBatch(actions=rng.normal(size=(m, L, CFG.act_dim)), observations=obs, rewards=np.zeros((m, L)),
                      lengths=np.full(m, L), prefix=np.zeros(m), tree_steps=np.zeros(m), success=np.zeros(m, bool),
                      executed=np.zeros(m, bool), goal=rng.normal(size=(m, CFG.goal_dim)), episode=np.zeros(m))
    rows = np.array([0, 1, 3, 4, 5, 0])
    g, a, full_obs = ds.gather(rows, L)
    g2, a2, distinct, index = ds.gather_distinct(rows, L)
    np.testing.assert_array_equal(distinct[index], full_obs)
    np.testing.assert_array_equal(a2, a), np.testing.assert_array_equal(g2, g)
    assert len(distinct) == len(np.unique(full_obs.reshape(-1, full_obs.shape[-1]), axis=0)) < full_obs[:, :, 0].size
    torch.manual_seed(0)
    net = HistoryNet(CFG).eval()
    z = net.encode(*(torch.from_numpy(x) for x in (g, a, full_obs)))
    z2 = net.encode(*(torch.from_numpy(x) for x in (g2, a2, distinct, index)))
    np.testing.assert_allclose(z2.detach(), z.detach(), atol=1e-6)
    grads = []
    for out in (z, z2):
        net.zero_grad()
        (out ** 2).sum().backward()
        grads.append(net.obs_enc.conv[0].weight.grad.clone())
    np.testing.assert_allclose(grads[1], grads[0], rtol=1e-4, atol=1e-5)
