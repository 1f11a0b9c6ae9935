"""DDPG (Lillicrap et al. 2015): deterministic actor mu(s) in [-1, 1]^d (tanh), critic Q(s, a), both with
soft-updated target networks (paper section 5.2: Adam, lr = 0.001, gamma = 0.98, tau = 0.001).

    y      = r + gamma * (1 - done) * Q'(s', mu'(s'))
    L_Q    = mean_i  w_i * (Q(s_i, a_i) - y_i)^2        (w_i: importance weights of prioritized replay)
    L_mu   = -mean_i Q(s_i, mu(s_i))                     (deterministic policy gradient)
    theta' <- tau * theta + (1 - tau) * theta'          (both targets, after every update)

Actions live in the normalised box [-1, 1]^d; the trainer's action adapter maps them to the env
(rescaled to a Box's bounds, or split into n equal sections for a Discrete(n) env, paper 5.1.1).
The importance weights multiply the critic's per-sample TD loss, the quantity whose error they
correct (Schaul et al. 2016); the actor's loss is the plain mean.

Speed: the gradients of these losses are written out (``FlatParams.backward``: the chain rule through
the MLP, no autograd graph) and Adam runs on one flat buffer; ``tests/test_methods.py`` checks both
against autograd and ``torch.optim.Adam``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from selflearn.rl.memory.base import Batch
from selflearn.rl.methods.networks import FlatAdam, FlatParams, as_tensor, mlp


class DDPG:
    name = "ddpg"
    discrete = False

    def __init__(self, input_dim: int, action_dim: int, hidden: Sequence[int] = (64, 64), lr: float = 1e-3,
                 gamma: float = 0.98, tau: float = 1e-3, critic_lr: float | None = None):
        self.input_dim, self.action_dim = int(input_dim), int(action_dim)
        self.gamma, self.tau = float(gamma), float(tau)
        self.actor = mlp(self.input_dim, self.action_dim, hidden, out_activation=nn.Tanh)
        self.critic = mlp(self.input_dim + self.action_dim, 1, hidden)
        self.actor_target = mlp(self.input_dim, self.action_dim, hidden, out_activation=nn.Tanh)
        self.critic_target = mlp(self.input_dim + self.action_dim, 1, hidden)
        # each network's parameters are views of one flat buffer: Adam and the soft update are whole-buffer ops
        self.actor_flat, self.critic_flat = FlatParams(self.actor), FlatParams(self.critic)
        self.actor_target_flat, self.critic_target_flat = FlatParams(self.actor_target), FlatParams(self.critic_target)
        self.actor_target_flat.flat.copy_(self.actor_flat.flat)             # theta' <- theta at the start
        self.critic_target_flat.flat.copy_(self.critic_flat.flat)
        self.actor_target.requires_grad_(False)
        self.critic_target.requires_grad_(False)
        self.actor_optimizer = FlatAdam(self.actor_flat, lr)
        self.critic_optimizer = FlatAdam(self.critic_flat, lr if critic_lr is None else critic_lr)

    def act(self, x: np.ndarray) -> np.ndarray:
        """Greedy action mu(x) in [-1, 1]^d for one flat float32 input: numpy on the live weights, no autograd."""
        return np.tanh(self.actor_flat.forward_np(x))

    @torch.no_grad()
    def q_values(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self.critic(torch.cat([torch.as_tensor(x), torch.as_tensor(a)], dim=-1)).numpy()

    @torch.no_grad()
    def update(self, batch: Batch) -> np.ndarray:
        obs, action, next_obs = as_tensor(batch.obs), as_tensor(batch.action), as_tensor(batch.next_obs)
        reward, done, weights = as_tensor(batch.reward), as_tensor(batch.done), as_tensor(batch.weights)
        action = action.view(-1, self.action_dim)
        n = obs.shape[0]

        # critic: y = r + gamma (1 - d) Q'(s', mu'(s'))
        next_action = torch.tanh(self.actor_target_flat.forward(next_obs))
        next_q = self.critic_target_flat.forward(torch.cat([next_obs, next_action], dim=1)).view(-1)
        y = reward + self.gamma * (1.0 - done) * next_q
        q, critic_inputs = self.critic_flat.forward_train(torch.cat([obs, action], dim=1))
        td = q.view(-1) - y
        # L_Q = (1/B) sum_i w_i delta_i^2  ->  dL_Q/dQ_i = 2 w_i delta_i / B
        self.critic_flat.backward(critic_inputs, (weights * td).mul_(2.0 / n).view(-1, 1))
        self.critic_optimizer.step()

        # actor: L_mu = -(1/B) sum_i Q(s_i, mu(s_i)); dL/dmu = -(1/B) dQ/da; through tanh: * (1 - mu^2)
        pre, actor_inputs = self.actor_flat.forward_train(obs)
        mu = torch.tanh(pre)
        _, q_inputs = self.critic_flat.forward_train(torch.cat([obs, mu], dim=1))
        d_sa = self.critic_flat.backward(q_inputs, torch.full((n, 1), -1.0 / n), params=False, input_grad=True)
        d_pre = d_sa[:, self.input_dim:].mul_(1.0 - mu.square())
        self.actor_flat.backward(actor_inputs, d_pre)
        self.actor_optimizer.step()

        # theta' <- tau theta + (1 - tau) theta'
        self.actor_target_flat.flat.lerp_(self.actor_flat.flat, self.tau)
        self.critic_target_flat.flat.lerp_(self.critic_flat.flat, self.tau)
        return td.abs_().numpy()

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        tensors: dict[str, torch.Tensor] = {}
        for name in ("actor", "critic", "actor_target", "critic_target"):
            tensors.update({f"{name}.{k}": v.detach().clone() for k, v in getattr(self, name).state_dict().items()})
        a_t, a_m = self.actor_optimizer.state("actor_opt")
        c_t, c_m = self.critic_optimizer.state("critic_opt")
        tensors.update(a_t)
        tensors.update(c_t)
        return tensors, {"actor_opt": a_m, "critic_opt": c_m}

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target"):
            head = f"{name}."
            getattr(self, name).load_state_dict({k[len(head):]: v for k, v in tensors.items() if k.startswith(head)})
        self.actor_optimizer.load_state("actor_opt", tensors, meta["actor_opt"])
        self.critic_optimizer.load_state("critic_opt", tensors, meta["critic_opt"])
