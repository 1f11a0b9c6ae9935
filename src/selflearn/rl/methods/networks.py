"""Small building blocks shared by DQN, DDQN and DDPG: an MLP on one flat parameter buffer, its
written-out backward pass, and Adam on that buffer.

Paper defaults (section 5.2): ReLU hidden layers, Adam (Kingma 2014) with learning rate 0.001, soft
target update tau = 0.001.

Why a flat buffer and a written-out backward: these networks are tiny (e.g. [64, 64]) and are trained
on one mini-batch per env step, so the cost is per-op overhead, not arithmetic. With every parameter a
view of one tensor, Adam is one fused kernel, the soft target update is one ``lerp_``, acting is three
numpy mat-vecs on live views of the weights (no torch dispatch, no autograd), and the backward pass is
the chain rule as a dozen whole-matrix ops instead of an autograd graph. The modules stay ordinary
``nn.Sequential`` networks (their ``state_dict`` is what checkpoints save); tests check that the
written-out gradients equal autograd's and that ``FlatAdam`` equals ``torch.optim.Adam``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int], out_activation: type[nn.Module] | None = None) -> nn.Sequential:
    """Feed-forward network ``in -> hidden... -> out`` with ReLU hidden layers (paper section 5.2)."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, int(width)), nn.ReLU()]
        last = int(width)
    layers.append(nn.Linear(last, out_dim))
    if out_activation is not None:
        layers.append(out_activation())
    return nn.Sequential(*layers)


_relu_backward = torch.ops.aten.threshold_backward  # grad * 1[x > threshold], one kernel


class FlatParams:
    """Make a module's parameters views of one flat tensor (and their ``.grad`` views of one flat gradient
    tensor), so that Adam, zeroing and the soft target update are each a handful of whole-buffer ops, and
    keep numpy views of every layer's weight and bias for acting without torch dispatch or autograd.

    ``load_state_dict`` on the module copies in place, so the views stay valid."""

    def __init__(self, module: nn.Module):
        params = list(module.parameters())
        self.flat = torch.cat([p.detach().reshape(-1) for p in params])
        self.grad = torch.zeros_like(self.flat)
        offset = 0
        for p in params:
            n = p.numel()
            p.data = self.flat[offset:offset + n].view_as(p)
            p.grad = self.grad[offset:offset + n].view_as(p)   # backward accumulates in place into these views
            offset += n
        flat_np = self.flat.numpy()
        self.layers: list[tuple[torch.Tensor, torch.Tensor]] = []          # (W, b) torch views
        self.layers_t: list[torch.Tensor] = []                              # W^T views
        self.grad_layers: list[tuple[torch.Tensor, torch.Tensor]] = []     # (dL/dW, dL/db) views
        self.layers_np: list[tuple[np.ndarray, np.ndarray]] = []           # (W^T, b) numpy views
        for layer in module:
            if isinstance(layer, nn.Linear):
                w, b = layer.weight, layer.bias
                self.layers.append((w.data, b.data))
                self.layers_t.append(w.data.t())
                self.grad_layers.append((w.grad, b.grad))
                w_off = w.storage_offset() - self.flat.storage_offset()
                b_off = b.storage_offset() - self.flat.storage_offset()
                self.layers_np.append((flat_np[w_off:w_off + w.numel()].reshape(w.shape).T,
                                       flat_np[b_off:b_off + b.numel()]))
        self.last = len(self.layers) - 1

    def forward_np(self, x: np.ndarray) -> np.ndarray:
        """The MLP in numpy on the live weights (ReLU between layers, no output activation)."""
        for i, (w_t, b) in enumerate(self.layers_np):
            x = x @ w_t + b
            if i < self.last:
                np.maximum(x, 0.0, out=x)
        return x

    # The batch passes below are called inside the methods' ``update`` (under ``torch.no_grad()``).
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The MLP on a batch (targets)."""
        for i, (w_t, (_, b)) in enumerate(zip(self.layers_t, self.layers)):
            x = torch.addmm(b, x, w_t)                                    # h_{l+1} = h_l W^T + b
            if i < self.last:
                x = x.relu_()
        return x

    def forward_train(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Forward pass that also returns every layer's input, for ``backward``."""
        inputs = []
        for i, (w_t, (_, b)) in enumerate(zip(self.layers_t, self.layers)):
            inputs.append(x)
            x = torch.addmm(b, x, w_t)
            if i < self.last:
                x = x.relu_()
        return x, inputs

    def backward(self, inputs: list[torch.Tensor], d_out: torch.Tensor, params: bool = True,
                 input_grad: bool = False) -> torch.Tensor | None:
        """Back-propagate dL/d(output) through the MLP, the chain rule written out (no autograd graph):

            dL/dW_l = d_l^T h_l,   dL/db_l = sum_i d_l,   d_{l-1} = (d_l W_l) * 1[h_l > 0]

        writing dL/dW, dL/db into the flat gradient (``params``) and returning dL/d(input) (``input_grad``)."""
        d = d_out
        for i in range(self.last, -1, -1):
            w, _ = self.layers[i]
            h = inputs[i]
            if params:
                gw, gb = self.grad_layers[i]
                torch.mm(d.t(), h, out=gw)
                torch.sum(d, 0, out=gb)
            if i > 0:
                d = _relu_backward(torch.mm(d, w), h, 0.0)                # (d W) * 1[h > 0]: ReLU'(z) = 1[relu(z) > 0]
            elif input_grad:
                return torch.mm(d, w)
        return None


class FlatAdam:
    """Adam (Kingma and Ba 2014) on one flat parameter buffer, the same arithmetic as ``torch.optim.Adam``:

        m <- b1 m + (1 - b1) g;   v <- b2 v + (1 - b2) g^2
        theta <- theta - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
    """

    def __init__(self, params: FlatParams, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps = params, float(lr), betas, float(eps)
        self.m = torch.zeros_like(params.flat)
        self.v = torch.zeros_like(params.flat)
        self.t = 0
        self._step = torch.zeros(())  # the fused kernel's step counter
        self._lists = ([params.flat], [params.grad], [self.m], [self.v], [], [self._step])
        self._fused = hasattr(torch, "_fused_adam_")

    def zero_grad(self) -> None:
        self.params.grad.zero_()

    def step(self) -> None:
        """One Adam step (call under ``torch.no_grad()``): torch's fused kernel where present, else the
        same formula as five whole-buffer ops."""
        b1, b2 = self.betas
        self.t += 1
        if self._fused:
            self._step.fill_(self.t)  # the kernel reads the (already incremented) step for its bias correction
            torch._fused_adam_(*self._lists, lr=self.lr, beta1=b1, beta2=b2, weight_decay=0.0, eps=self.eps,
                               amsgrad=False, maximize=False)
            return
        g = self.params.grad
        self.m.lerp_(g, 1.0 - b1)                                   # m <- b1 m + (1 - b1) g
        self.v.mul_(b2).addcmul_(g, g, value=1.0 - b2)              # v <- b2 v + (1 - b2) g^2
        denom = self.v.sqrt().div_(math.sqrt(1.0 - b2 ** self.t)).add_(self.eps)
        self.params.flat.addcdiv_(self.m, denom, value=-self.lr / (1.0 - b1 ** self.t))

    def state(self, prefix: str) -> tuple[dict[str, torch.Tensor], dict]:
        return {f"{prefix}.m": self.m.clone(), f"{prefix}.v": self.v.clone()}, {"t": self.t, "lr": self.lr}

    def load_state(self, prefix: str, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.m.copy_(tensors[f"{prefix}.m"])
        self.v.copy_(tensors[f"{prefix}.v"])
        self.t = int(meta["t"])
        self._step.fill_(self.t)


def as_tensor(x: np.ndarray) -> torch.Tensor:
    """Zero-copy view of a numpy array (float32 / int64 arrays from the replay memory)."""
    return torch.from_numpy(np.ascontiguousarray(x))
