"""Double DQN (van Hasselt et al. 2016) with a soft-updated target network (paper section 5.2).

The online network *selects* the next action, the target network *evaluates* it:

    a*  = argmax_a' Q_online(s', a')
    y   = r + gamma * (1 - done) * Q_target(s', a*)
    L   = mean_i  w_i * (Q_online(s_i, a_i) - y_i)^2
    theta_target <- tau * theta_online + (1 - tau) * theta_target      (tau = 0.001, after every update)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from selflearn.rl.methods.dqn import DQN
from selflearn.rl.methods.networks import FlatParams, mlp
from selflearn.rl.methods.registry import METHODS, MethodParams


@METHODS.register("ddqn", params=MethodParams, actions="discrete", default_explore="eg",
                  description="Double DQN: online network selects, soft-updated target network evaluates")
class DDQN(DQN):
    name = "ddqn"

    def __init__(self, input_dim: int, n_actions: int, hidden: Sequence[int] = (64, 64), lr: float = 1e-3,
                 gamma: float = 0.98, tau: float = 1e-3, backward: str = "manual"):
        super().__init__(input_dim, n_actions, hidden, lr, gamma, tau, backward)
        self.q_target = mlp(self.input_dim, self.n_actions, hidden)
        self.q_target_flat = FlatParams(self.q_target)
        self.q_target_flat.flat.copy_(self.q_flat.flat)                     # theta' <- theta at the start
        self.q_target.requires_grad_(False)

    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        a_star = self.q_flat.forward(next_obs).argmax(dim=1, keepdim=True)         # online network selects
        q_next = self.q_target_flat.forward(next_obs).gather(1, a_star).view(-1)   # target network evaluates
        return reward + self.gamma * (1.0 - done) * q_next                 # y = r + gamma (1-d) Q'(s', a*)

    def after_step(self) -> None:
        self.q_target_flat.flat.lerp_(self.q_flat.flat, self.tau)           # theta' <- tau theta + (1-tau) theta'

    def state_dict(self):
        tensors, meta = super().state_dict()
        tensors.update({f"q_target.{k}": v.detach().clone() for k, v in self.q_target.state_dict().items()})
        return tensors, meta

    def load_state_dict(self, tensors, meta) -> None:
        super().load_state_dict(tensors, meta)
        self.q_target.load_state_dict({k[9:]: v for k, v in tensors.items() if k.startswith("q_target.")})
