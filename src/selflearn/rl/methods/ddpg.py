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

The gradients of L_Q and L_mu are written out with ``backward="manual"`` (the default) or left to torch's
autograd with ``backward="autograd"``; either way each network is one flat buffer (see ``networks``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from selflearn.rl.memory.base import Batch
from selflearn.rl.methods.networks import FlatAdam, FlatParams, as_tensor, check_backward, mlp
from selflearn.rl.methods.registry import METHODS, MethodParams


@METHODS.register("ddpg", params=MethodParams, actions="continuous", default_explore="ou",
                  description="DDPG: deterministic actor and critic, both with soft-updated target networks")
class DDPG:
    """Actor-critic for the normalised box [-1, 1]^d (a constructor shaped like DQN's: two different method classes)."""

    name = "ddpg"

    def __init__(self, input_dim: int, action_dim: int, hidden: Sequence[int] = (64, 64), lr: float = 1e-3,
                 gamma: float = 0.98, tau: float = 1e-3, critic_lr: float | None = None, backward: str = "manual"):
        self.input_dim, self.action_dim = int(input_dim), int(action_dim)
        self.gamma, self.tau = float(gamma), float(tau)
        self.backward = check_backward(backward)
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
        return self.actor_flat.forward_np(x)

    @torch.no_grad()
    def q_values(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self.critic(torch.cat([torch.as_tensor(x), torch.as_tensor(a)], dim=-1)).numpy()

    @torch.no_grad()
    def update(self, batch: Batch) -> np.ndarray:
        obs, action, next_obs = as_tensor(batch.obs), as_tensor(batch.action), as_tensor(batch.next_obs)
        reward, done, weights = as_tensor(batch.reward), as_tensor(batch.done), as_tensor(batch.weights)
        action = action.view(-1, self.action_dim)
        manual = self.backward == "manual"

        # critic: y = r + gamma (1 - d) Q'(s', mu'(s'))
        next_action = self.actor_target_flat.forward(next_obs)
        y = reward + self.gamma * (1.0 - done) * self.critic_target_flat.forward(torch.cat([next_obs, next_action], 1)).view(-1)
        td = self._critic_gradient(obs, action, weights, y) if manual else self._critic_gradient_autograd(obs, action, weights, y)
        self.critic_optimizer.step()

        # actor: L_mu = -(1/B) sum_i Q(s_i, mu(s_i)), through the critic just updated
        self._actor_gradient(obs) if manual else self._actor_gradient_autograd(obs)
        self.actor_optimizer.step()

        # theta' <- tau theta + (1 - tau) theta'
        self.actor_target_flat.flat.lerp_(self.actor_flat.flat, self.tau)
        self.critic_target_flat.flat.lerp_(self.critic_flat.flat, self.tau)
        return td.abs_().numpy()

    # -- the written-out gradients (fast path) ---------------------------------------------------------
    def _critic_gradient(self, obs, action, weights, y) -> torch.Tensor:
        keep: list[torch.Tensor] = []
        td = self.critic_flat.forward(torch.cat([obs, action], dim=1), keep).view(-1) - y
        # L_Q = (1/B) sum_i w_i delta_i^2  ->  dL_Q/dQ_i = 2 w_i delta_i / B
        self.critic_flat.backward(keep, (weights * td).mul_(2.0 / td.shape[0]).view(-1, 1))
        return td

    def _actor_gradient(self, obs) -> None:
        n = obs.shape[0]
        actor_keep: list[torch.Tensor] = []
        mu = self.actor_flat.forward(obs, actor_keep)
        critic_keep: list[torch.Tensor] = []
        self.critic_flat.forward(torch.cat([obs, mu], dim=1), critic_keep)
        # dL_mu/dmu = -(1/B) dQ/da (the critic's input gradient, its parameters untouched); tanh inside backward
        d_sa = self.critic_flat.backward(critic_keep, torch.full((n, 1), -1.0 / n), params=False, input_grad=True)
        self.actor_flat.backward(actor_keep, d_sa[:, self.input_dim:])

    # -- the same gradients by autograd (reference path, ``backward="autograd"``) -------------------------
    def _critic_gradient_autograd(self, obs, action, weights, y) -> torch.Tensor:
        with torch.enable_grad():
            td = self.critic(torch.cat([obs, action], dim=1)).view(-1) - y
            self.critic_flat.grad.zero_()
            (weights * td.square()).mean().backward()
        return td.detach()

    def _actor_gradient_autograd(self, obs) -> None:
        with torch.enable_grad():
            loss = -self.critic(torch.cat([obs, self.actor(obs)], dim=1)).mean()
            self.actor_flat.grad.zero_()
            loss.backward(inputs=list(self.actor.parameters()))  # the critic's gradient stays as it was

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
