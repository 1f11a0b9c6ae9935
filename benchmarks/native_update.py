"""A native (numba) DDQN update for a lockstep group, as a what-if for ``benchmarks/lockstep_update.py``.

The same arithmetic as ``StackedQ.update`` (``selflearn/rl/lockstep/nets.py``) and ``DDQN.update``, on the
same stacked flat buffers, in one compiled function: no torch op between the 14 matmuls, the ReLU masks, the
TD error, the gradient, Adam and the soft target update. Its matmuls are numpy's BLAS (``np.dot`` inside
numba calls the BLAS sgemm that scipy links); everything else is loops that LLVM vectorises. It is not
used by the trainer (its rounding differs from torch's kernels, so it would change the stored cells); it
measures how much of the group's update time a native update would remove, for one agent and for K.

Per agent k (paper section 5.2; the equations of ``methods/ddqn.py``):

    a*  = argmax_a Q(s', a; theta_k)                   (online network selects)
    y   = r + gamma (1 - done) Q(s', a*; theta_k^-)     (target network evaluates)
    L   = 1/B sum_i w_i (Q(s_i, a_i; theta_k) - y_i)^2,  dL/dQ(s_i, a_i) = 2 w_i delta_i / B
    Adam on dL/dtheta_k;  theta_k^- <- (1 - tau) theta_k^- + tau theta_k
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, error_model="numpy")  # no zero-division checks: the loops vectorise
def _forward(flat, x, layout, transposed, keep, out):
    """Q-values ``out`` (B, A) of the MLP in ``flat`` (one agent's row) at ``x`` (B, in); ``keep[i]`` gets
    layer i's input (the hidden activations after ReLU)."""
    n = layout.shape[0]
    h = x
    for i in range(n):
        w_off, b_off, n_out, n_in = layout[i, 0], layout[i, 1], layout[i, 2], layout[i, 3]
        keep[i][:, :] = h
        if transposed:        # W^T (in, out) row-major
            z = np.dot(h, flat[w_off:w_off + n_in * n_out].reshape(n_in, n_out))
        else:                 # the single agent's W (out, in)
            z = np.dot(h, flat[w_off:w_off + n_in * n_out].reshape(n_out, n_in).T)
        b = flat[b_off:b_off + n_out]
        rows = z.shape[0]
        if i < n - 1:
            for r in range(rows):
                for c in range(n_out):
                    v = z[r, c] + b[c]
                    z[r, c] = v if v > 0.0 else 0.0
            h = z
        else:
            for r in range(rows):
                for c in range(n_out):
                    out[r, c] = z[r, c] + b[c]


@numba.njit(cache=True, error_model="numpy")  # no zero-division checks: the loops vectorise
def ddqn_group_update(flat, target, grad, m, v, t, layout, transposed, obs, action, reward, next_obs, done, weights,
                      gamma, tau, lr, beta1, beta2, eps, td_abs):
    """One DDQN update of every agent of the group (rows of ``flat``), Adam step ``t`` (already incremented),
    and the soft target update; |TD| into ``td_abs`` (K, B)."""
    k_agents, batch = obs.shape[0], obs.shape[1]
    n = layout.shape[0]
    n_act = layout[n - 1, 2]
    keep = [np.empty((batch, layout[i, 3]), np.float32) for i in range(n)]
    scratch = [np.empty((batch, layout[i, 3]), np.float32) for i in range(n)]
    gamma, tau, lr = np.float32(gamma), np.float32(tau), np.float32(lr)
    beta1, beta2, eps = np.float32(beta1), np.float32(beta2), np.float32(eps)
    one = np.float32(1.0)
    q_next = np.empty((batch, n_act), np.float32)
    q_targ = np.empty((batch, n_act), np.float32)
    q = np.empty((batch, n_act), np.float32)
    for k in range(k_agents):
        _forward(flat[k], next_obs[k], layout, transposed, scratch, q_next)
        _forward(target[k], next_obs[k], layout, transposed, scratch, q_targ)
        _forward(flat[k], obs[k], layout, transposed, keep, q)
        d = np.zeros((batch, n_act), np.float32)
        for r in range(batch):
            best = 0
            for c in range(1, n_act):
                if q_next[r, c] > q_next[r, best]:
                    best = c
            y = reward[k, r] + gamma * (one - done[k, r]) * q_targ[r, best]
            delta = q[r, action[k, r]] - y
            td_abs[k, r] = abs(delta)
            d[r, action[k, r]] = weights[k, r] * delta * np.float32(2.0 / batch)
        g = grad[k]
        for i in range(n - 1, -1, -1):
            w_off, b_off, n_out, n_in = layout[i, 0], layout[i, 1], layout[i, 2], layout[i, 3]
            h = keep[i]
            gw = np.dot(h.T, d)                           # dL/dW^T (in, out)
            if transposed:
                g[w_off:w_off + n_in * n_out] = gw.reshape(-1)
            else:
                g[w_off:w_off + n_in * n_out] = np.ascontiguousarray(gw.T).reshape(-1)
            for c in range(n_out):
                s = np.float32(0.0)
                for r in range(batch):
                    s += d[r, c]
                g[b_off + c] = s
            if i > 0:
                w = flat[k, w_off:w_off + n_in * n_out]
                if transposed:
                    d_below = np.dot(d, w.reshape(n_in, n_out).T)
                else:
                    d_below = np.dot(d, w.reshape(n_out, n_in))
                for r in range(batch):
                    for c in range(n_in):
                        if h[r, c] <= 0.0:
                            d_below[r, c] = 0.0
                d = d_below
    adam_and_target(flat, target, grad, m, v, t, lr, beta1, beta2, eps, tau)


def _adam_and_target(flat, target, grad, m, v, t, lr, beta1, beta2, eps, tau):
    """Adam step ``t`` (already incremented) on every row of ``flat`` from ``grad``, then the soft target
    update theta^- <- theta^- + tau (theta - theta^-); float32 scalars."""
    one = np.float32(1.0)
    c1 = one - beta1 ** np.float32(t)
    c2 = np.sqrt(one - beta2 ** np.float32(t))
    step = lr / c1
    for k in range(flat.shape[0]):
        for j in range(flat.shape[1]):
            gj = grad[k, j]
            m[k, j] = beta1 * m[k, j] + (one - beta1) * gj
            v[k, j] = beta2 * v[k, j] + (one - beta2) * gj * gj
            flat[k, j] -= step * m[k, j] / (np.sqrt(v[k, j]) / c2 + eps)
            target[k, j] += tau * (flat[k, j] - target[k, j])


# numba's default error model checks every division for zero, which keeps this loop from vectorising;
# the checked twin is kept only so that lockstep_update.py --native can show what that costs. Not cached:
# numba's on-disk cache keys a function by its source, not by its compile options, so the two twins of
# one function would load each other's machine code.
adam_and_target = numba.njit(error_model="numpy")(_adam_and_target)
adam_and_target_checked = numba.njit()(_adam_and_target)


class GroupCopy:
    """Copies of a lockstep DDQN group's state (``StackedQ``: weights, target network, Adam moments and step;
    all agents, or the ``rows`` given), and the native update on them: ``update(*batch)`` takes the group's
    own batch arrays and returns |TD| (K, B). The group itself is not touched."""

    def __init__(self, group, rows=slice(None)):
        if not group.double:
            raise ValueError("the native update is DDQN's; this group is DQN")
        o = group.optimizer
        self.flat = group.q.flat.numpy()[rows].copy()
        self.target = group.q_target.flat.numpy()[rows].copy()
        self.grad = np.zeros_like(self.flat)
        self.m, self.v, self.t = o.m.numpy()[rows].copy(), o.v.numpy()[rows].copy(), o.t
        self.layout, self.transposed = np.asarray(group.q.layout, np.int64), group.q.transposed
        self.hyper = (group.gamma, group.tau, o.lr, o.betas[0], o.betas[1], o.eps)
        self.td = None

    def update(self, obs, action, reward, next_obs, done, weights) -> np.ndarray:
        self.t += 1
        if self.td is None or self.td.shape != np.shape(reward):
            self.td = np.empty(np.shape(reward), np.float32)
        ddqn_group_update(self.flat, self.target, self.grad, self.m, self.v, self.t, self.layout, self.transposed,
                          obs, action, reward, next_obs, done, weights, *self.hyper, self.td)
        return self.td


__all__ = ["GroupCopy", "adam_and_target", "adam_and_target_checked", "ddqn_group_update"]
