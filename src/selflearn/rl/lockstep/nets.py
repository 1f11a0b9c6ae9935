"""K networks of one shape as one stacked buffer: batched forward, written-out backward and fused Adam
for K independent DQN / DDQN / DDPG agents trained in lockstep (``selflearn.rl.lockstep.group``).

Each agent's network is the single-agent MLP of ``methods/networks.py`` (ReLU hidden layers, paper
section 5.2); here the K flat parameter buffers are the rows of one ``(K, P)`` tensor, so that

* a forward pass is one ``torch.baddbmm`` per layer over the K parameter sets (``h_{l+1} = h_l W_l^T + b_l``
  for every agent at once),
* the backward pass is the same chain rule as ``FlatParams.backward``, with ``torch.bmm`` in place of
  ``torch.mm`` (``dL/dW_l = d_l^T h_l``, ``dL/db_l = sum_i d_l``, ``d_{l-1} = (d_l W_l) * 1[h_l > 0]``),
* Adam is one fused kernel over the whole ``(K, P)`` stack (all agents of a group take their updates on the
  same env steps, so they share the step counter), and the soft target update one ``lerp_``,
* greedy acting is one stacked numpy matmul per layer over the K agents' weights (row by row, the same
  vector-matrix products as ``FlatParams.forward_np``, on copies in its layout refreshed after an update).

The updates are the single-agent methods' updates line by line (``methods/dqn.py``, ``ddqn.py``,
``ddpg.py``; their equations are repeated beside the code), batched over a leading agent axis. A group
of one runs the single agent's own 2-D kernels, so it is bitwise the single-agent run. With K > 1 the
batched kernels may round an agent's update differently in the last bits (on our MKL build a small DQN's
update often comes out bitwise equal, DDPG's not; one cause is found: the fused Adam kernel's scalar tail,
see ``StackedParams._to_stack``), so ``tests/test_lockstep.py`` checks agreement to float
tolerance, and bitwise equality of K = 1 with the single-agent trainer.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from selflearn.rl.methods.ddpg import DDPG
from selflearn.rl.methods.ddqn import DDQN
from selflearn.rl.methods.dqn import DQN
from selflearn.rl.methods.networks import FlatAdam, FlatParams


def _layout(module: nn.Module, params: FlatParams) -> tuple[list[tuple[int, int, int, int]], bool]:
    """(weight offset, bias offset, out, in) of every linear layer inside the flat buffer, and whether the
    network ends with a Tanh (DDPG's actor)."""
    base = params.flat.storage_offset()
    out = []
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            w, b = layer.weight, layer.bias
            out.append((w.storage_offset() - base, b.storage_offset() - base, int(w.shape[0]), int(w.shape[1])))
    children = list(module.children())
    return out, bool(children) and isinstance(children[-1], nn.Tanh)


_relu_backward = torch.ops.aten.threshold_backward  # grad * 1[x > threshold]


class StackedParams:
    """The flat parameter buffers of K same-shaped MLPs as the rows of one ``(K, P)`` tensor, with
    per-layer batched views ``W (K, out, in)``, ``b (K, out)`` and their gradients, and numpy views for acting.
    ``nets`` are (module, its FlatParams) pairs of the single-agent methods."""

    def __init__(self, nets: list[tuple[nn.Module, FlatParams]]):
        layouts = [_layout(m, f) for m, f in nets]
        self.layout, self.tanh_out = layouts[0]
        if len({tuple(f.flat.shape) for _, f in nets}) != 1 or any(l != layouts[0] for l in layouts):
            raise ValueError("lockstep agents must have networks of the same shape")
        # a group of one keeps the single agent's layout (its kernels then read the same memory the same way)
        self.transposed = len(nets) > 1
        self.flat = torch.stack([self._to_stack(f.flat) for _, f in nets]).contiguous()
        self.grad = torch.zeros_like(self.flat)
        self._views()

    # With K > 1 each weight block is stored transposed, W^T (in, out) row-major, inside an agent's row: the
    # batched matmuls then read it without a strided transpose (about twice as fast for [64, 64] layers).
    # Some BLAS builds give the same bits for either layout (MKL on the Intel VM of docs/benchmarks.md),
    # others do not (the same torch wheel on an AMD EPYC VM): so a group of one keeps the single agent's
    # (out, in) layout and kernels, and is bitwise the single-agent run on either. Adam is elementwise, but torch's fused CPU
    # kernel runs the last (numel mod vector width) elements of its buffer on a scalar path that rounds
    # v = b2 v + (1 - b2) g^2 differently from the vectorised body (about 1 element in 4 differs in its
    # last bit): so which parameters end the stacked (K, P) buffer (this layout, the group size, an agent's
    # row) can change an agent's last bits against its run alone, where its own last P mod width elements
    # take the scalar path. This is the "round differently in the last bits" of the module docstring; it
    # is deterministic (a rerun of a group gives the same bits). Handing the fused kernel the K rows as a
    # tensor list would give every agent the tail of its run alone, at the price of changing stored cells.
    def _to_stack(self, single: torch.Tensor) -> torch.Tensor:
        """A copy of a single agent's flat buffer (parameters or Adam moments) in the stacked layout."""
        return self._relayout(single, to_stack=True)

    def _from_stack(self, row: torch.Tensor) -> torch.Tensor:
        """A copy of an agent's stacked row in the single agent's layout."""
        return self._relayout(row, to_stack=False)

    def _relayout(self, flat: torch.Tensor, to_stack: bool) -> torch.Tensor:
        """A copy of ``flat`` with every weight block transposed, W (out, in) -> W^T (in, out) (``to_stack``)
        or back; an unchanged copy where the group keeps the single agent's layout."""
        out = flat.clone()
        if not self.transposed:
            return out
        for w_off, _, n_out, n_in in self.layout:
            block = slice(w_off, w_off + n_out * n_in)
            out[block] = flat[block].view((n_out, n_in) if to_stack else (n_in, n_out)).t().reshape(-1)
        return out

    def _views(self) -> None:
        k = self.flat.shape[0]
        flat_np = self.flat.numpy()
        self.w, self.w_t, self.b, self.b3, self.gw_t, self.gb, self.b_np = ([] for _ in range(7))
        for w_off, b_off, n_out, n_in in self.layout:
            block = slice(w_off, w_off + n_out * n_in)
            if self.transposed:          # W^T (in, out), rows contiguous
                w_t, gw_t = self.flat[:, block].view(k, n_in, n_out), self.grad[:, block].view(k, n_in, n_out)
            else:                        # the single agent's W (out, in)
                w_t = self.flat[:, block].view(k, n_out, n_in).transpose(1, 2)
                gw_t = self.grad[:, block].view(k, n_out, n_in).transpose(1, 2)
            b = self.flat[:, b_off:b_off + n_out]
            self.w_t.append(w_t)
            self.w.append(w_t.transpose(1, 2))
            self.b.append(b)
            self.b3.append(b.unsqueeze(1))
            self.gw_t.append(gw_t)
            self.gb.append(self.grad[:, b_off:b_off + n_out])
            self.b_np.append(flat_np[:, b_off:b_off + n_out][:, None, :])  # (K, 1, out), live
        # acting reads W in the single agent's (out, in) layout through a transposed view, as
        # ``FlatParams.forward_np`` does (numpy's matmul rounds differently for the other layout): copies,
        # refreshed (one torch copy per layer) the first time acting needs them after an optimizer step
        self._act_t = [torch.empty((k, n_out, n_in)) for _, _, n_out, n_in in self.layout]
        self._act_w = [w.numpy().transpose(0, 2, 1) for w in self._act_t]        # (K, in, out) views
        self._act_stale = True
        self.last = len(self.layout) - 1
        self.single = k == 1
        if self.single:      # the one agent's 2-D views, for the single agent's kernels
            self.w_t1, self.w1, self.b1 = [w[0] for w in self.w_t], [w[0] for w in self.w], [b[0] for b in self.b]
            self.gw1, self.gb1 = [g[0].t() for g in self.gw_t], [g[0] for g in self.gb]   # dL/dW (out, in)

    def changed(self) -> None:
        """The parameters were updated (an optimizer step): acting's weight copies are stale."""
        self._act_stale = True

    def _acting_weights(self) -> list[np.ndarray]:
        if self._act_stale:
            for w_act, w in zip(self._act_t, self.w):
                w_act.copy_(w)
            self._act_stale = False
        return self._act_w

    @property
    def k(self) -> int:
        return int(self.flat.shape[0])

    def keep(self, rows: torch.Tensor) -> None:
        """Keep only the agents ``rows`` (an agent that finished leaves the group)."""
        self.flat = self.flat.index_select(0, rows).contiguous()
        self.grad = torch.zeros_like(self.flat)
        self._views()

    def forward_np(self, x: np.ndarray) -> np.ndarray:
        """Greedy pass on the live weights: ``x (K, M, in)`` float32 -> ``(K, M, out)``; every row is the
        vector-matrix product ``x_i W^T + b`` of ``FlatParams.forward_np`` (ReLU between layers, a final
        tanh where the network has one)."""
        one_row = x.shape[1] == 1
        h = x if one_row else x[:, :, None, :]   # M = 1: (K, 1, in) @ (K, in, out), else one row at a time
        for i, (w_t, b) in enumerate(zip(self._acting_weights(), self.b_np)):
            h = h @ w_t + b if one_row else h @ w_t[:, None] + b[:, None]
            if i < self.last:
                np.maximum(h, 0.0, out=h)
        h = h if one_row else h[:, :, 0, :]
        return np.tanh(h) if self.tanh_out else h

    def forward(self, x: torch.Tensor, keep: list[torch.Tensor] | None = None) -> torch.Tensor:
        """``x (K, B, in)`` -> ``(K, B, out)``: h_{l+1} = relu(h_l W_l^T + b_l) for every agent at once
        (the last layer without ReLU, tanh where the network ends with one); ``keep=[]`` collects every
        layer's input (and the tanh output) for ``backward``. A group of one runs the single agent's
        kernels on its 2-D tensors (``FlatParams.forward``), so that it is bitwise the single-agent run."""
        if self.single:  # 2-D tensors and addmm, as FlatParams.forward
            return self._layers(x[0], self.w_t1, self.b1, torch.addmm, keep).unsqueeze(0)
        return self._layers(x, self.w_t, self.b3, torch.baddbmm, keep)

    def _layers(self, x: torch.Tensor, weights, biases, affine, keep: list[torch.Tensor] | None) -> torch.Tensor:
        """The layers of ``forward``; ``affine(b, x, w_t)`` is addmm (one agent) or baddbmm (K agents)."""
        for i, (w_t, b) in enumerate(zip(weights, biases)):
            if keep is not None:
                keep.append(x)
            x = affine(b, x, w_t)
            if i < self.last:
                x = x.relu_()
        if self.tanh_out:
            x = torch.tanh(x)
            if keep is not None:
                keep.append(x)
        return x

    def backward(self, keep: list[torch.Tensor], d_out: torch.Tensor, params: bool = True,
                 input_grad: bool = False) -> torch.Tensor | None:
        """``FlatParams.backward`` batched over agents:
            (final Tanh:  d <- d * (1 - y^2))
            dL/dW_l = d_l^T h_l,   dL/db_l = sum_i d_l,   d_{l-1} = (d_l W_l) * 1[h_l > 0]"""
        if self.single:
            g = self._backward_one(keep, d_out[0], params, input_grad)
            return None if g is None else g.unsqueeze(0)
        d = d_out * (1.0 - keep[-1].square()) if self.tanh_out else d_out
        for i in range(self.last, -1, -1):
            h = keep[i]
            if params:
                self.gw_t[i].copy_(torch.bmm(h.transpose(1, 2), d))   # (dL/dW)^T = h^T d, in the stacked layout
                torch.sum(d, 1, out=self.gb[i])                         # dL/db = sum_i d_i
            if i > 0:
                # ReLU'(z) = 1[relu(z) > 0]: one kernel (the single-agent d * sign(h) up to the sign of zeros)
                d = _relu_backward(torch.bmm(d, self.w[i]), h, 0.0)
            elif input_grad:
                return torch.bmm(d, self.w[i])
        return None

    def _backward_one(self, keep, d, params, input_grad):
        """``backward`` of a group of one on 2-D tensors: ``FlatParams.backward``'s kernels, op for op."""
        d = d * (1.0 - keep[-1].square()) if self.tanh_out else d
        for i in range(self.last, -1, -1):
            h = keep[i]
            if params:
                torch.mm(d.t(), h, out=self.gw1[i])
                torch.sum(d, 0, out=self.gb1[i])
            if i > 0:
                d = torch.mm(d, self.w1[i]).mul_(h.sign())
            elif input_grad:
                return torch.mm(d, self.w1[i])
        return None

    def write_back(self, row: int, single: FlatParams) -> None:
        single.flat.copy_(self._from_stack(self.flat[row]))


class StackedAdam:
    """``FlatAdam`` over a ``StackedParams``: the same arithmetic (torch's fused Adam kernel, else the
    five whole-buffer ops), one step counter for the group."""

    def __init__(self, params: StackedParams, singles: list[FlatAdam]):
        first = singles[0]
        if any((s.lr, s.betas, s.eps, int(s.t)) != (first.lr, first.betas, first.eps, int(first.t)) for s in singles):
            raise ValueError("lockstep agents must share the optimizer settings (lr, betas, eps) and step")
        self.params, self.lr, self.betas, self.eps, self.t = params, first.lr, first.betas, first.eps, int(first.t)
        self.m = torch.stack([params._to_stack(s.m) for s in singles]).contiguous()   # the parameters' layout
        self.v = torch.stack([params._to_stack(s.v) for s in singles]).contiguous()
        self._step = torch.full((), float(self.t), dtype=torch.float32)  # the kernel increments it

    def keep(self, rows: torch.Tensor) -> None:
        self.m = self.m.index_select(0, rows).contiguous()
        self.v = self.v.index_select(0, rows).contiguous()

    def step(self) -> None:
        """One Adam step of every agent: what ``torch.optim.adam.adam(fused=True)`` does for ``FlatAdam``
        (increment the step, one fused kernel), on the whole stacked buffer."""
        b1, b2 = self.betas
        self.t += 1
        self._step.add_(1)
        self.params.changed()
        torch._fused_adam_([self.params.flat], [self.params.grad], [self.m], [self.v], [], [self._step],
                           lr=self.lr, beta1=b1, beta2=b2, weight_decay=0.0, eps=self.eps, amsgrad=False,
                           maximize=False)

    def write_back(self, row: int, single: FlatAdam) -> None:
        single.m.copy_(self.params._from_stack(self.m[row]))
        single.v.copy_(self.params._from_stack(self.v[row]))
        single._step.fill_(self.t)        # FlatAdam's step counter (its ``t``)


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x))


class _StackedMethod:
    """What the stacked methods share: the single-agent methods (``singles``) and ``parts``, each stacked
    buffer (a ``StackedParams`` or ``StackedAdam`` attribute, None where a method has none) named with the
    attribute of the single-agent method it stacks."""

    parts: tuple[tuple[str, str], ...] = ()
    singles: list

    def _parts(self) -> list[tuple[StackedParams | StackedAdam, str]]:
        return [(getattr(self, mine), theirs) for mine, theirs in self.parts if getattr(self, mine) is not None]

    def keep(self, rows: list[int]) -> None:
        """Keep only the agents ``rows`` (an agent that finished leaves the group)."""
        idx = torch.as_tensor(rows, dtype=torch.long)
        for part, _ in self._parts():
            part.keep(idx)
        self.singles = [self.singles[i] for i in rows]

    def write_back(self, row: int) -> None:
        """Copy agent ``row``'s weights and optimizer state into its single-agent method object."""
        single = self.singles[row]
        for part, theirs in self._parts():
            part.write_back(row, getattr(single, theirs))


class StackedQ(_StackedMethod):
    """K DQN agents, or K DDQN agents (``double``), trained in lockstep (see ``methods/dqn.py``, ``ddqn.py``)."""

    discrete = True
    parts = (("q", "q_flat"), ("optimizer", "optimizer"), ("q_target", "q_target_flat"))

    def __init__(self, methods: list[DQN]):
        kinds = {type(m) for m in methods}
        if len(kinds) != 1 or not issubclass(kinds.pop(), DQN):
            raise ValueError("a lockstep group holds agents of one method")
        first = methods[0]
        if any((m.gamma, m.tau, m.n_actions) != (first.gamma, first.tau, first.n_actions) for m in methods):
            raise ValueError("lockstep agents must share gamma, tau and the action count")
        self.gamma, self.tau, self.n_actions = first.gamma, first.tau, first.n_actions
        self.double = isinstance(first, DDQN)
        self.singles = list(methods)
        self.q = StackedParams([(m.q, m.q_flat) for m in methods])
        self.optimizer = StackedAdam(self.q, [m.optimizer for m in methods])
        self.q_target = StackedParams([(m.q_target, m.q_target_flat) for m in methods]) if self.double else None

    def act(self, x: np.ndarray) -> np.ndarray:
        """Greedy actions argmax_a Q(x_k, a) for ``x (K, M, in)`` -> ``(K, M)`` int64."""
        return self.q.forward_np(x).argmax(axis=-1)

    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        if self.double:
            a_star = self.q.forward(next_obs).argmax(dim=2, keepdim=True)            # online network selects
            q_next = self.q_target.forward(next_obs).gather(2, a_star).squeeze(2)     # target network evaluates
            return reward + self.gamma * (1.0 - done) * q_next                        # y = r + gamma (1-d) Q'(s', a*)
        # y = r + gamma * (1 - done) * max_a' Q(s', a')        (DQN: the same network bootstraps)
        return reward + self.gamma * (1.0 - done) * self.q.forward(next_obs).amax(dim=2)

    @torch.no_grad()
    def update(self, obs, action, reward, next_obs, done, weights) -> np.ndarray:
        """One update of every agent on its own batch (arrays with a leading agent axis); returns |TD| (K, B)."""
        obs, action = _t(obs), _t(action).unsqueeze(2)
        weights = _t(weights)
        y = self.target(_t(reward), _t(next_obs), _t(done))
        keep: list[torch.Tensor] = []
        q_all = self.q.forward(obs, keep)
        td = q_all.gather(2, action).squeeze(2) - y             # TD error delta_i = Q(s_i, a_i) - y_i
        # L = (1/B) sum_i w_i delta_i^2  ->  dL/dQ(s_i, a_i) = 2 w_i delta_i / B, zero for the other actions
        d_q = torch.zeros_like(q_all).scatter_(2, action, (weights * td).mul_(2.0 / td.shape[1]).unsqueeze(2))
        self.q.backward(keep, d_q)
        self.optimizer.step()
        if self.double:
            self.q_target.flat.lerp_(self.q.flat, self.tau)    # theta' <- tau theta + (1-tau) theta'
        return td.abs_().numpy()


class StackedDDPG(_StackedMethod):
    """K DDPG agents trained in lockstep (see ``methods/ddpg.py``)."""

    discrete = False
    parts = (("actor", "actor_flat"), ("critic", "critic_flat"), ("actor_target", "actor_target_flat"),
             ("critic_target", "critic_target_flat"), ("actor_optimizer", "actor_optimizer"),
             ("critic_optimizer", "critic_optimizer"))

    def __init__(self, methods: list[DDPG]):
        if any(type(m) is not DDPG for m in methods):
            raise ValueError("a lockstep group holds agents of one method")
        first = methods[0]
        if any((m.gamma, m.tau, m.action_dim, m.input_dim) != (first.gamma, first.tau, first.action_dim, first.input_dim)
               for m in methods):
            raise ValueError("lockstep agents must share gamma, tau and the action and input sizes")
        self.gamma, self.tau = first.gamma, first.tau
        self.input_dim, self.action_dim = first.input_dim, first.action_dim
        self.singles = list(methods)
        self.actor = StackedParams([(m.actor, m.actor_flat) for m in methods])
        self.critic = StackedParams([(m.critic, m.critic_flat) for m in methods])
        self.actor_target = StackedParams([(m.actor_target, m.actor_target_flat) for m in methods])
        self.critic_target = StackedParams([(m.critic_target, m.critic_target_flat) for m in methods])
        self.actor_optimizer = StackedAdam(self.actor, [m.actor_optimizer for m in methods])
        self.critic_optimizer = StackedAdam(self.critic, [m.critic_optimizer for m in methods])

    def act(self, x: np.ndarray) -> np.ndarray:
        """Greedy actions mu(x) in [-1, 1]^d for ``x (K, M, in)`` -> ``(K, M, d)`` float32 (tanh in the actor)."""
        return self.actor.forward_np(x)

    @torch.no_grad()
    def update(self, obs, action, reward, next_obs, done, weights) -> np.ndarray:
        obs, action, next_obs = _t(obs), _t(action), _t(next_obs)
        reward, done, weights = _t(reward), _t(done), _t(weights)
        k, n = obs.shape[0], obs.shape[1]
        action = action.view(k, n, self.action_dim)

        # critic: y = r + gamma (1 - d) Q'(s', mu'(s'))
        next_action = self.actor_target.forward(next_obs)
        y = reward + self.gamma * (1.0 - done) * self.critic_target.forward(torch.cat([next_obs, next_action], 2)).squeeze(2)
        keep: list[torch.Tensor] = []
        td = self.critic.forward(torch.cat([obs, action], dim=2), keep).squeeze(2) - y
        # L_Q = (1/B) sum_i w_i delta_i^2  ->  dL_Q/dQ_i = 2 w_i delta_i / B
        self.critic.backward(keep, (weights * td).mul_(2.0 / td.shape[1]).unsqueeze(2))
        self.critic_optimizer.step()

        # actor: L_mu = -(1/B) sum_i Q(s_i, mu(s_i)), through the critic just updated
        actor_keep: list[torch.Tensor] = []
        mu = self.actor.forward(obs, actor_keep)
        critic_keep: list[torch.Tensor] = []
        self.critic.forward(torch.cat([obs, mu], dim=2), critic_keep)
        # dL_mu/dmu = -(1/B) dQ/da (the critic's input gradient, its parameters untouched); tanh inside backward
        d_sa = self.critic.backward(critic_keep, torch.full((k, n, 1), -1.0 / n), params=False, input_grad=True)
        self.actor.backward(actor_keep, d_sa[:, :, self.input_dim:])
        self.actor_optimizer.step()

        # theta' <- tau theta + (1 - tau) theta'
        self.actor_target.flat.lerp_(self.actor.flat, self.tau)
        self.critic_target.flat.lerp_(self.critic.flat, self.tau)
        return td.abs_().numpy()


def stack_methods(methods: list) -> StackedQ | StackedDDPG:
    """The stacked form of K single-agent methods of one kind and shape (written-out backward only)."""
    if any(getattr(m, "backward", "manual") != "manual" for m in methods):
        raise ValueError("lockstep groups use the written-out backward; backward='autograd' runs alone")
    if all(type(m) is DDPG for m in methods):
        return StackedDDPG(methods)
    return StackedQ(methods)


__all__ = ["StackedParams", "StackedAdam", "StackedQ", "StackedDDPG", "stack_methods"]
