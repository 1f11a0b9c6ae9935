"""Small building blocks shared by DQN, DDQN and DDPG: an MLP on one flat parameter buffer, its
written-out backward pass, and Adam on that buffer.

Paper defaults (section 5.2): ReLU hidden layers, Adam (Kingma 2014) with learning rate 0.001, soft
target update tau = 0.001.

Why a flat buffer and a written-out backward: these networks are tiny (e.g. [64, 64]) and are trained
on one mini-batch per env step, so the cost is per-op overhead, not arithmetic. With every parameter a
view of one tensor, Adam is one fused kernel, the soft target update is one ``lerp_``, acting is three
numpy mat-vecs on live views of the weights (no torch dispatch, no autograd), and the backward pass is
the chain rule as a dozen whole-matrix ops instead of an autograd graph. The modules stay ordinary
``nn.Sequential`` networks (their ``state_dict`` is what checkpoints save, and autograd through them is
the ``backward="autograd"`` path of every method); ``tests/test_methods.py`` checks that both paths give
the same parameters after the same updates and that ``FlatAdam`` equals ``torch.optim.Adam``.

``FlatParams`` supports exactly what ``mlp`` builds: ``Linear (ReLU Linear)* [Tanh]``; any other module
is refused with a ``TypeError`` naming it (a layer it skipped would silently be a different network).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn
from torch.optim.adam import adam as adam_step

BACKWARDS = ("manual", "autograd")  # the written-out chain rule (fast path) or torch's autograd (reference)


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


def _check_layout(module: nn.Module) -> bool:
    """Refuse anything but ``Linear (ReLU Linear)* [Tanh]``; returns whether a final Tanh is present."""
    layers = list(module.children()) if isinstance(module, nn.Sequential) else [module]
    for i, layer in enumerate(layers):
        after_linear = i > 0 and isinstance(layers[i - 1], nn.Linear)
        last = i == len(layers) - 1
        ok = (isinstance(layer, nn.Linear) and not after_linear and layer.bias is not None) or \
             (isinstance(layer, nn.ReLU) and after_linear and not last) or \
             (isinstance(layer, nn.Tanh) and after_linear and last)
        if not ok:
            raise TypeError(f"FlatParams supports Linear (with bias), ReLU between Linear layers and a final Tanh; "
                            f"layer {i} is {layer!r}; use backward='autograd' with a plain nn.Module instead")
    if not layers or not isinstance(layers[-1], (nn.Linear, nn.Tanh)):
        raise TypeError("FlatParams needs a network that ends with a Linear layer (optionally followed by Tanh)")
    return isinstance(layers[-1], nn.Tanh)


def _np_affine(x, w_t, b):
    return x @ w_t + b


def _torch_affine(x, w_t, b):
    return torch.addmm(b, x, w_t)


def _np_relu(x):
    return np.maximum(x, 0.0, out=x)


def _torch_relu(x):
    return x.relu_()


class FlatParams:
    """Make a module's parameters views of one flat tensor (and their ``.grad`` views of one flat gradient
    tensor), so that Adam, zeroing and the soft target update are each a handful of whole-buffer ops, and
    keep numpy views of every layer's weight and bias for acting without torch dispatch or autograd.

    ``load_state_dict`` on the module copies in place, so the views stay valid."""

    def __init__(self, module: nn.Module):
        self.tanh_out = _check_layout(module)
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
        linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
        self.weights = [layer.weight.data for layer in linears]                          # W (for backward)
        self.layers_torch = [(layer.weight.data.t(), layer.bias.data) for layer in linears]  # (W^T, b)
        self.grad_layers = [(layer.weight.grad, layer.bias.grad) for layer in linears]   # (dL/dW, dL/db) views
        self.layers_np = []                                                              # (W^T, b) numpy views
        for layer in linears:
            w, b = layer.weight, layer.bias
            w_off = w.storage_offset() - self.flat.storage_offset()
            b_off = b.storage_offset() - self.flat.storage_offset()
            self.layers_np.append((flat_np[w_off:w_off + w.numel()].reshape(w.shape).T, flat_np[b_off:b_off + b.numel()]))
        self.last = len(linears) - 1

    def _forward(self, x, layers, affine, relu, tanh, keep: list | None):
        """The one forward pass: h_{l+1} = relu(h_l W_l^T + b_l), the last layer without ReLU (tanh if the
        network ends with Tanh). ``keep`` collects every layer's input for ``backward``."""
        for i, (w_t, b) in enumerate(layers):
            if keep is not None:
                keep.append(x)
            x = affine(x, w_t, b)
            if i < self.last:
                x = relu(x)
        return tanh(x) if self.tanh_out else x

    def forward_np(self, x: np.ndarray) -> np.ndarray:
        """The network in numpy on the live weights, for acting on one input."""
        return self._forward(x, self.layers_np, _np_affine, _np_relu, np.tanh, None)

    def forward(self, x: torch.Tensor, keep: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The network on a batch (call under ``torch.no_grad()``); pass ``keep=[]`` to back-propagate later."""
        out = self._forward(x, self.layers_torch, _torch_affine, _torch_relu, torch.tanh, keep)
        if keep is not None and self.tanh_out:
            keep.append(out)                                   # tanh'(z) = 1 - tanh(z)^2 needs the output
        return out

    def backward(self, keep: list[torch.Tensor], d_out: torch.Tensor, params: bool = True,
                 input_grad: bool = False) -> torch.Tensor | None:
        """Back-propagate dL/d(output) through the network, the chain rule written out (no autograd graph):

            (final Tanh:  d <- d * (1 - y^2))
            dL/dW_l = d_l^T h_l,   dL/db_l = sum_i d_l,   d_{l-1} = (d_l W_l) * 1[h_l > 0]

        writing dL/dW, dL/db into the flat gradient (``params``) and returning dL/d(input) (``input_grad``).
        ``keep`` is what ``forward(x, keep=[])`` collected."""
        d = d_out * (1.0 - keep[-1].square()) if self.tanh_out else d_out
        for i in range(self.last, -1, -1):
            h = keep[i]
            if params:
                gw, gb = self.grad_layers[i]
                torch.mm(d.t(), h, out=gw)
                torch.sum(d, 0, out=gb)
            if i > 0:
                d = torch.mm(d, self.weights[i]).mul_(h.sign())   # ReLU'(z) = 1[relu(z) > 0] = sign(h), h >= 0
            elif input_grad:
                return torch.mm(d, self.weights[i])
        return None


# The fused Adam kernel itself, when this torch has it: ``torch.optim.adam.adam(fused=True)`` (public) calls
# exactly this kernel, after about 20 us of Python per call (grouping tensors by device, scalar checks),
# which adds 15 to 25% to a DQN or DDPG update on our small networks (docs/benchmarks.md;
# benchmarks/flat_update.py measures it). Without the private name the public function runs: the same
# numbers (tests/test_methods.py checks both).
_FUSED_ADAM_KERNEL = getattr(torch, "_fused_adam_", None)


class FlatAdam:
    """Adam (Kingma and Ba 2014) on one flat parameter buffer, the same arithmetic as ``torch.optim.Adam``:

        m <- b1 m + (1 - b1) g;   v <- b2 v + (1 - b2) g^2
        theta <- theta - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)

    One fused kernel per step (see ``_FUSED_ADAM_KERNEL``)."""

    def __init__(self, params: FlatParams, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params, self.lr, self.betas, self.eps = params, float(lr), betas, float(eps)
        self.m = torch.zeros_like(params.flat)
        self.v = torch.zeros_like(params.flat)
        self._step = torch.zeros((), dtype=torch.float32)  # the step counter t
        self._lists = ([params.flat], [params.grad], [self.m], [self.v], [], [self._step])

    @property
    def t(self) -> int:
        return int(self._step.item())

    def step(self) -> None:
        """One Adam step on the flat gradient (call under ``torch.no_grad()``)."""
        b1, b2 = self.betas
        if _FUSED_ADAM_KERNEL is None:
            adam_step(*self._lists, fused=True, amsgrad=False, beta1=b1, beta2=b2, lr=self.lr, weight_decay=0.0,
                      eps=self.eps, maximize=False)   # increments t, then the kernel
            return
        self._step.add_(1.0)                            # the kernel reads the incremented t for its bias correction
        _FUSED_ADAM_KERNEL(*self._lists, lr=self.lr, beta1=b1, beta2=b2, weight_decay=0.0, eps=self.eps,
                           amsgrad=False, maximize=False)

    def state(self, prefix: str) -> tuple[dict[str, torch.Tensor], dict]:
        return {f"{prefix}.m": self.m.clone(), f"{prefix}.v": self.v.clone()}, {"t": self.t, "lr": self.lr}

    def load_state(self, prefix: str, tensors: dict[str, torch.Tensor], meta: dict) -> None:
        self.m.copy_(tensors[f"{prefix}.m"])
        self.v.copy_(tensors[f"{prefix}.v"])
        self._step.fill_(int(meta["t"]))


def check_backward(backward: str) -> str:
    if backward not in BACKWARDS:
        raise ValueError(f"backward must be one of {', '.join(BACKWARDS)}, got {backward!r}")
    return backward


def as_tensor(x: np.ndarray) -> torch.Tensor:
    """Zero-copy view of a numpy array (float32 / int64 arrays from the replay memory)."""
    return torch.from_numpy(np.ascontiguousarray(x))
