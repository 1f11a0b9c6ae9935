"""DQN (Mnih et al. 2015) as the paper uses it (section 5.2): an MLP Q-network with one output per
discrete action, trained on replayed transitions. The paper's DQN has *no* second network ("DQN
Q-networks do not include a second neural net"), so its bootstrap target comes from the same network:

    y = r + gamma * (1 - done) * max_a' Q(s', a')          (target from the online network, no gradient)
    L = mean_i  w_i * (Q(s_i, a_i) - y_i)^2                 (w_i: importance weights of prioritized replay)

Defaults (paper): Adam, lr = 0.001, gamma = 0.98, ReLU hidden layers. ``update`` returns |TD error| per
sample, which a prioritized memory turns into priorities.

``backward="manual"`` (the default) writes the gradient of L out, ``"autograd"`` is the reference path
(both on one flat parameter buffer: see ``networks``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from selflearn.rl.memory.base import Batch
from selflearn.rl.methods.networks import FlatAdam, FlatParams, as_tensor, check_backward, mlp
from selflearn.rl.methods.registry import METHODS, MethodParams


@METHODS.register("dqn", params=MethodParams, actions="discrete", default_explore="eg",
                  description="DQN: one Q-network, its own max as the target (no target network)")
class DQN:
    """Q-learning with a neural Q-function over a ``Discrete(n_actions)`` action space."""

    name = "dqn"

    def __init__(self, input_dim: int, n_actions: int, hidden: Sequence[int] = (64, 64), lr: float = 1e-3,
                 gamma: float = 0.98, tau: float = 1e-3, backward: str = "manual"):
        self.input_dim, self.n_actions = int(input_dim), int(n_actions)
        self.gamma, self.tau, self.lr = float(gamma), float(tau), float(lr)
        self.backward = check_backward(backward)
        self.q = mlp(self.input_dim, self.n_actions, hidden)
        self.q_flat = FlatParams(self.q)               # one buffer: fast Adam, numpy views for acting
        self.optimizer = FlatAdam(self.q_flat, lr)

    def act(self, x: np.ndarray) -> int:
        """Greedy action argmax_a Q(x, a) for one flat float32 input: numpy on the live weights, no autograd."""
        return int(self.q_flat.forward_np(x).argmax())

    @torch.no_grad()
    def q_values(self, x: np.ndarray) -> np.ndarray:
        return self.q(torch.from_numpy(np.asarray(x, dtype=np.float32))).numpy()

    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """The bootstrap target (call under ``torch.no_grad()``)."""
        # y = r + gamma * (1 - done) * max_a' Q(s', a')        (DQN: the same network bootstraps)
        return reward + self.gamma * (1.0 - done) * self.q_flat.forward(next_obs).amax(dim=1)

    @torch.no_grad()
    def update(self, batch: Batch) -> np.ndarray:
        obs, action = as_tensor(batch.obs), as_tensor(batch.action).view(-1, 1)
        weights = as_tensor(batch.weights)
        y = self.target(as_tensor(batch.reward), as_tensor(batch.next_obs), as_tensor(batch.done))
        if self.backward == "manual":
            td = self._gradient_written_out(obs, action, weights, y)
        else:
            td = self._gradient_autograd(obs, action, weights, y)
        self.optimizer.step()
        self.after_step()
        return td.abs_().numpy()

    def _gradient_written_out(self, obs, action, weights, y) -> torch.Tensor:
        keep: list[torch.Tensor] = []
        q_all = self.q_flat.forward(obs, keep)
        td = q_all.gather(1, action).view(-1) - y               # TD error delta_i = Q(s_i, a_i) - y_i
        # L = (1/B) sum_i w_i delta_i^2  ->  dL/dQ(s_i, a_i) = 2 w_i delta_i / B, zero for the other actions
        d_q = torch.zeros_like(q_all).scatter_(1, action, (weights * td).mul_(2.0 / td.shape[0]).view(-1, 1))
        self.q_flat.backward(keep, d_q)
        return td

    def _gradient_autograd(self, obs, action, weights, y) -> torch.Tensor:
        with torch.enable_grad():
            td = self.q(obs).gather(1, action).view(-1) - y
            loss = (weights * td.square()).mean()               # L = (1/B) sum_i w_i delta_i^2
            self.q_flat.grad.zero_()
            loss.backward()                                     # into the flat gradient's views
        return td.detach()

    def after_step(self) -> None:
        """Hook for DDQN's soft target update; DQN has no target network."""

    # -- checkpoints: tensors for safetensors + JSON metadata, never pickle ------------------------
    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict]:
        tensors = {f"q.{k}": v.detach().clone() for k, v in self.q.state_dict().items()}
        opt_tensors, opt_meta = self.optimizer.state("opt")
        tensors.update(opt_tensors)
        return tensors, {"opt": opt_meta}

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.q.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("q.")})
        self.optimizer.load_state("opt", tensors, meta["opt"])
