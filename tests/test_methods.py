"""DQN, DDQN and DDPG updates on hand-computable cases, and the paper's action conversions."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from selflearn.core.errors import UserError
from selflearn.rl.build import adapt_actions, section_index, torque_values
from selflearn.rl.memory.base import Batch
from selflearn.rl.methods import DDPG, DDQN, DQN, build_method

torch.set_num_threads(1)


def _batch(obs, action, reward, next_obs, done=0.0, weights=1.0, action_dtype=np.int64):
    return Batch(obs=np.array([obs], np.float32), action=np.array([action], action_dtype),
                 reward=np.array([reward], np.float32), next_obs=np.array([next_obs], np.float32),
                 done=np.array([done], np.float32), weights=np.array([weights], np.float32), indices=np.array([0]))


def _set_linear(layer, weight, bias):
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight, dtype=torch.float32))
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))


def test_dqn_target_uses_its_own_max():
    m = DQN(2, 2, hidden=(), gamma=0.5)
    _set_linear(m.q[0], [[1, 0], [0, 1]], [0, 0])            # Q(s) = s
    td = m.update(_batch([1, 2], 0, 1.0, [3, 5]))
    # y = 1 + 0.5 * max(3, 5) = 3.5; Q(s, 0) = 1 -> |td| = 2.5
    assert td.tolist() == pytest.approx([2.5])
    assert m.q_values(np.array([1, 2], np.float32))[0] > 1.0  # moved towards the target


def test_dqn_done_stops_bootstrap():
    m = DQN(2, 2, hidden=(), gamma=0.5)
    _set_linear(m.q[0], [[1, 0], [0, 1]], [0, 0])
    td = m.update(_batch([1, 2], 1, 1.0, [3, 5], done=1.0))
    assert td.tolist() == pytest.approx([1.0])               # y = r = 1, Q(s, 1) = 2


def test_ddqn_online_selects_target_evaluates():
    m = DDQN(2, 2, hidden=(), gamma=0.5, tau=0.1)
    _set_linear(m.q[0], [[1, 0], [0, 1]], [0, 0])            # online Q(s') = [3, 5] -> a* = 1
    _set_linear(m.q_target[0], [[10, 0], [0, 0.4]], [0, 0])   # target Q'(s') = [30, 2]
    online_before = m.q[0].weight.detach().clone()
    target_before = m.q_target[0].weight.detach().clone()
    td = m.update(_batch([1, 2], 0, 1.0, [3, 5]))
    # y = 1 + 0.5 * Q'(s', argmax Q(s')) = 1 + 0.5 * 2 = 2 (not 1 + 0.5*5 = 3.5, not 1 + 0.5*30 = 16)
    assert td.tolist() == pytest.approx([1.0])
    # soft update: theta' <- tau theta + (1 - tau) theta'
    expected = 0.1 * m.q[0].weight.detach() + 0.9 * target_before
    assert torch.allclose(m.q_target[0].weight, expected, atol=1e-6)
    assert not torch.equal(m.q[0].weight.detach(), online_before)


def _gradient_of_update(m, batch):
    """The flat gradient ``update()`` writes just before its optimizer steps (the step itself skipped)."""
    seen = []
    m.optimizer.step = lambda: seen.append(m.q_flat.grad.clone())
    m.update(batch)
    return seen[0]


@pytest.mark.parametrize("backward", ["manual", "autograd"])
def test_importance_weights_multiply_the_loss(backward):
    a = DQN(2, 2, hidden=(4,), backward=backward)
    before = [p.detach().clone() for p in a.q.parameters()]
    a.update(_batch([1, 2], 0, 1.0, [3, 5], weights=0.0))      # weight 0: no gradient, no change
    assert all(torch.equal(p, q) for p, q in zip(a.q.parameters(), before))
    grads = []
    for w in (1.0, 2.0):                                         # the update's gradient scales with the weight
        m = DQN(2, 2, hidden=(4,), backward=backward)
        m.load_state_dict(*a.state_dict())
        grads.append(_gradient_of_update(m, _batch([1, 2], 0, 1.0, [3, 5], weights=w)))
    assert grads[0].abs().sum() > 0 and torch.allclose(grads[1], 2 * grads[0])


def test_ddpg_update_hand_computed():
    m = DDPG(1, 1, hidden=(), gamma=0.5, tau=0.5)
    _set_linear(m.actor_target[0], [[0.0]], [0.0])            # mu'(s') = tanh(0) = 0
    _set_linear(m.critic_target[0], [[1.0, 1.0]], [0.0])      # Q'(s', a) = s' + a
    _set_linear(m.critic[0], [[1.0, 1.0]], [0.0])             # Q(s, a) = s + a
    _set_linear(m.actor[0], [[0.0]], [0.0])
    td = m.update(_batch([1.0], [0.5], 1.0, [2.0], action_dtype=np.float32))
    # y = 1 + 0.5 * Q'(2, 0) = 2; Q(1, 0.5) = 1.5 -> |td| = 0.5
    assert td.tolist() == pytest.approx([0.5])
    # dQ/da = 1 > 0, so the actor moved towards larger actions
    assert m.act(np.array([1.0], np.float32))[0] > 0.0
    assert -1.0 <= m.act(np.array([100.0], np.float32))[0] <= 1.0


def test_ddpg_actor_loss_does_not_touch_critic_grads_and_weights_scale_critic():
    m = DDPG(3, 2, hidden=(8,))
    before = [p.detach().clone() for p in m.critic.parameters()]
    batch = Batch(obs=np.ones((4, 3), np.float32), action=np.zeros((4, 2), np.float32), reward=np.ones(4, np.float32),
                  next_obs=np.ones((4, 3), np.float32), done=np.zeros(4, np.float32), weights=np.zeros(4, np.float32),
                  indices=np.arange(4))
    m.update(batch)  # critic weights are zero: the critic must not move
    assert all(torch.equal(p, q) for p, q in zip(m.critic.parameters(), before))
    assert all(p.requires_grad for p in m.critic.parameters())


@pytest.mark.parametrize("name,size", [("dqn", 3), ("ddqn", 3), ("ddpg", 2)])
def test_act_is_greedy_without_autograd(name, size):
    m = build_method(name, 4, size)
    x = np.arange(4, dtype=np.float32)
    a = m.act(x)
    flat = m.q_flat if name != "ddpg" else m.actor_flat
    assert not flat.grad.any()                                      # acting leaves no gradient
    net = m.q if name != "ddpg" else m.actor
    with torch.no_grad():
        reference = net(torch.from_numpy(x)).numpy()                # numpy acting == the torch module
    assert np.allclose(m.act(x) if name == "ddpg" else flat.forward_np(x), reference, atol=1e-5)
    if name == "ddpg":
        assert a.shape == (2,)
    else:
        assert a == int(np.argmax(m.q_values(x)))


@pytest.mark.parametrize("name,size", [("dqn", 3), ("ddqn", 3), ("ddpg", 2)])
def test_state_dict_round_trip_continues_identically(name, size):
    torch.manual_seed(0)
    a = build_method(name, 4, size)
    rng = np.random.default_rng(0)
    act = rng.integers(0, size, 8) if name != "ddpg" else rng.uniform(-1, 1, (8, size)).astype(np.float32)
    batch = Batch(obs=rng.normal(size=(8, 4)).astype(np.float32), action=act, reward=rng.normal(size=8).astype(np.float32),
                  next_obs=rng.normal(size=(8, 4)).astype(np.float32), done=np.zeros(8, np.float32),
                  weights=np.ones(8, np.float32), indices=np.arange(8))
    a.update(batch)
    torch.manual_seed(1)
    b = build_method(name, 4, size)
    b.load_state_dict(*a.state_dict())
    assert np.allclose(a.update(batch), b.update(batch))
    assert np.allclose(a.update(batch), b.update(batch))


def test_unknown_method():
    with pytest.raises(UserError, match="choose one of: ddpg, ddqn, dqn"):
        build_method("dqm", 2, 2)


# -- the paper's action conversions --------------------------------------------------------------------
def test_21_torques_from_minus_one_to_one():
    assert torque_values(-1.0, 1.0) == pytest.approx(np.round(np.arange(-1.0, 1.01, 0.1), 6))
    from selflearn.envs.pendulum import PaperPendulumEnv

    env = adapt_actions(PaperPendulumEnv(), "ddqn")
    assert env.action_space == gym.spaces.Discrete(21)
    assert env.action(0).tolist() == [-1.0] and env.action(10).tolist() == [0.0] and env.action(20).tolist() == [1.0]
    assert env.action(13)[0] == pytest.approx(0.3)


def test_ddpg_output_split_into_n_sections():
    n = 4  # sections [-1,-.5) [-.5,0) [0,.5) [.5,1]
    assert [section_index(v, n) for v in (-1.0, -0.6, -0.49, 0.0, 0.3, 0.5, 0.99, 1.0)] == [0, 0, 1, 2, 2, 3, 3, 3]
    from selflearn.envs.bitflip import BitFlipEnv

    env = adapt_actions(BitFlipEnv(n_bits=n), "ddpg")
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (1,)
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.7], np.float32))
    assert obs.tolist() == [0, 0, 0, 1]


def test_ddpg_rescales_box_and_refuses_multi_dim_box_for_dqn():
    env = adapt_actions(gym.make("Pendulum-v1"), "ddpg")
    assert env.action_space.low.tolist() == [-1.0]
    assert env.action(np.array([0.5], np.float32)).tolist() == pytest.approx([1.0])  # [-2, 2] bounds

    class TwoDim(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (2,))
        action_space = gym.spaces.Box(-1, 1, (2,))

    with pytest.raises(UserError, match="1-D Box"):
        adapt_actions(TwoDim(), "dqn")
    assert adapt_actions(TwoDim(), "ddpg").action_space.shape == (2,)


def _random_batch(rng, n, obs_dim, act, discrete):
    action = rng.integers(0, act, n) if discrete else rng.uniform(-1, 1, (n, act)).astype(np.float32)
    return Batch(obs=rng.normal(size=(n, obs_dim)).astype(np.float32), action=action,
                 reward=rng.normal(size=n).astype(np.float32), next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
                 done=(rng.random(n) < 0.2).astype(np.float32), weights=rng.uniform(0.1, 1, n).astype(np.float32),
                 indices=np.arange(n))


@pytest.mark.parametrize("name,size,hidden", [("dqn", 3, (7, 6)), ("ddqn", 3, (7, 6)), ("ddpg", 2, (7, 6)),
                                               ("dqn", 2, ()), ("ddpg", 1, ())])
def test_written_out_backward_equals_autograd_through_update(name, size, hidden):
    """Both backward paths, each through the method's own update(): same TD errors, same parameters after a
    few updates (Adam, targets and soft updates included)."""
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    cls = {"dqn": DQN, "ddqn": DDQN, "ddpg": DDPG}[name]
    manual = cls(5, size, hidden=hidden, backward="manual")
    torch.manual_seed(1)
    autograd = cls(5, size, hidden=hidden, backward="autograd")
    autograd.load_state_dict(*manual.state_dict())
    for _ in range(4):
        batch = _random_batch(rng, 11, 5, size, name != "ddpg")
        assert np.allclose(manual.update(batch), autograd.update(batch), atol=1e-5)
    a_tensors, _ = manual.state_dict()
    b_tensors, _ = autograd.state_dict()
    assert a_tensors.keys() == b_tensors.keys()
    for key in a_tensors:
        assert torch.allclose(a_tensors[key], b_tensors[key], atol=1e-5), key
    torch.manual_seed(0)
    untrained, _ = cls(5, size, hidden=hidden).state_dict()
    assert not torch.allclose(untrained[next(iter(untrained))], a_tensors[next(iter(untrained))])  # it did learn


def test_flat_params_refuses_what_it_cannot_back_propagate():
    from selflearn.rl.methods.networks import FlatParams

    for net in (nn.Sequential(nn.Linear(2, 3), nn.Sigmoid(), nn.Linear(3, 1)),
                nn.Sequential(nn.Linear(2, 3), nn.LayerNorm(3), nn.ReLU(), nn.Linear(3, 1)),
                nn.Sequential(nn.Linear(2, 3, bias=False)),
                nn.Sequential(nn.Linear(2, 3), nn.ReLU()),
                nn.Sequential(nn.Linear(2, 3), nn.Tanh(), nn.Linear(3, 1))):
        with pytest.raises(TypeError, match="FlatParams supports|ends with a Linear"):
            FlatParams(net)


@pytest.mark.parametrize("kernel", ["fused kernel", "public function"])
def test_flat_adam_matches_torch_adam(kernel, monkeypatch):
    from selflearn.rl.methods import networks
    from selflearn.rl.methods.networks import FlatAdam, FlatParams, mlp

    if kernel == "public function":
        monkeypatch.setattr(networks, "_FUSED_ADAM_KERNEL", None)

    torch.manual_seed(0)
    a = mlp(3, 2, (4,))
    b = mlp(3, 2, (4,))
    b.load_state_dict(a.state_dict())
    flat = FlatParams(a)
    ours, ref = FlatAdam(flat, 1e-2), torch.optim.Adam(b.parameters(), lr=1e-2)
    x = torch.randn(5, 3)
    for _ in range(5):
        flat.grad.zero_()
        a(x).square().sum().backward()
        with torch.no_grad():
            ours.step()
        ref.zero_grad()
        b(x).square().sum().backward()
        ref.step()
    assert ours.t == 5
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.allclose(p, q, atol=1e-6)
