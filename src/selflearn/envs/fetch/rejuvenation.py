"""Rejuvenation of the fetching belief after resampling: resample-move (docs/fetching.md, issue 27).

Resampling copies particles; the analytic transition is deterministic, so copies would stay copies and
the belief would hold a handful of distinct states. After every resampling, the particle filter
(``BootstrapFilter``) calls ``FetchModel.rejuvenate``, which moves each particle with Metropolis-Hastings
steps (the *resample-move* algorithm, Gilks & Berzuini 2001, J. R. Stat. Soc. B 63(1)). The kernel
leaves invariant the target density

    pi_t(s) ∝ C(s) * Z(o_t | s)

with Z the model's likelihood of the current image (``FetchModel.obs_loglik``) and C(s) the prior's
constraints: every present object (neither held nor fallen) over the shelf or the goal square, no two
present objects overlapping, shapes inside the prior's ranges (fetch-unknown; fixed on fetch-known), and
the target inside its prior region (x, y in ``TARGET_REGION``, |yaw| <= pi/2) for the particles whose
target is still there (a placed target is not confined to it). Positions are flat under C (the prior is
uniform), so pi_t is the posterior of the *current image alone* under the prior: an approximation of the
filtering posterior p(s_t | o_0..o_t), which also remembers what earlier images showed (for instance a
pocket behind an occluder that was seen empty before the occluder moved there). The particles the kernel
starts from are the resampled filter particles, so what the earlier images told the filter survives
where the moves do not undo it; nothing of the true state is used.

Moves, each a Metropolis-Hastings step for all particles at once (one rendering and one likelihood of
the proposed states per step), accepted with probability min(1, r):

* fit mixture (each object the image shows): x'_k ~ q(x) = (1/n) sum_j [fam(x) = fam(F_j)]
  prod_d N(x_d; F_jd, h_d^2), a kernel mixture around n fits F of the object to the image
  (``proposal.fit_object``: drawn from o and the prior only, so q does not depend on the particle),
  over x, y, yaw and the sizes its family uses; an independence proposal:
  r = pi(s') q(x_k) / (pi(s) q(x'_k));
* random walk of one object's x, y, yaw (and, with unknown shapes, of its sizes), Gaussian, its scale
  drawn from ``SCALES`` (a symmetric mixture): r = pi(s') / pi(s);
* the target when it is not seen: an independence proposal from its prior (pose uniform in the region,
  shape from the prior): r = Z(o | s') C(s') / (Z(o | s) C(s)) since q is the (flat) prior; it moves the
  target between the pockets the occluders leave, on its own factor, whatever the occluders' fits;
* fetch-unknown, each object the image shows: a family switch, (family, sizes) drawn from the prior and
  the centre moved along its view ray from the camera so that the object's extent towards the camera
  stays where it was (the observed front surface stays put). The move is its own inverse given the two
  shapes; in polar coordinates (rho, phi) about the eye the centre map is rho' = rho + delta (phi
  fixed), whose Jacobian in x, y is rho' / rho, so r = Z(o | s') C(s') rho' / (Z(o | s) C(s) rho) (the
  prior of the shapes cancels with the proposal); and for L-shapes a quarter or half turn, the arms
  swapped with probability 1/2 (each such map's inverse is as likely, volume kept): r = pi(s') / pi(s).

Each move is a valid MH step for pi_t; their cycle (``SWEEPS`` times, ``SHAPE_SWEEPS`` with unknown shapes)
leaves pi_t invariant.
"""

from __future__ import annotations

import numpy as np

from selflearn.envs.fetch.camera import EYE
from selflearn.envs.fetch.geometry import half_width, objects_meet, world_parts
from selflearn.envs.fetch.likelihood import split_observation
from selflearn.envs.fetch.proposal import fit_object
from selflearn.envs.fetch.scene import (FALLEN, FAM, LSHAPE, P1, P2, P4, TARGET_REGION, X, Y, YAW, YAW_HALF,
                                        global_fields, objects, support_of, wrap)

SWEEPS = 2                        # cycles of all moves per rejuvenation (known shapes) ...
SHAPE_SWEEPS = 4                  # ... and with unknown shapes (more to explore: benchmarks/belief_calibration.py)
POSE_STEP = (0.01, 0.01, 0.12)    # random-walk scale of x, y (m) and yaw (rad) ...
SCALES = (0.3, 1.0, 3.0)          # ... times one of these, drawn per particle and step
SIZE_STEP = 0.05                  # random-walk scale of a size parameter, as a share of its prior range
KERNEL = (0.008, 0.008, 0.1)      # kernel widths of the fit mixture: x, y (m), yaw (rad) ...
KERNEL_SIZE = 0.08                # ... and sizes (share of the prior range)


def present(S: np.ndarray) -> np.ndarray:
    """(B, n) objects neither held nor fallen."""
    O = objects(S)
    held = global_fields(S)[:, 0]
    return (O[..., FALLEN] < 0.5) & (held[:, None] != np.arange(O.shape[1])[None, :])


def in_target_region(S: np.ndarray) -> np.ndarray:
    """(B,) the target (object 0) inside its prior region: x, y in ``TARGET_REGION``, |yaw| <= pi/2."""
    O = objects(S)
    (xc, xh), (yc, yh) = TARGET_REGION
    return (np.abs(O[:, 0, X] - xc) <= xh) & (np.abs(O[:, 0, Y] - yc) <= yh) & (np.abs(O[:, 0, YAW]) <= YAW_HALF)


def constraints(S: np.ndarray, shape_support, only: int | None = None) -> np.ndarray:
    """(B,) C(s) > 0: present objects over the shelf or the goal, pairwise apart, shapes in the prior.
    ``only=k``: the terms that involve object k alone (enough after a move of k from a state with C > 0)."""
    O = objects(S)
    on = present(S)
    n = O.shape[1]
    mine = np.arange(n) if only is None else np.array([only])
    ok = ((support_of(O[:, mine, X], O[:, mine, Y]) >= 0) | ~on[:, mine]).all(1)
    P = world_parts(O)
    for i in range(n):
        for j in range(i + 1, n):
            if only is not None and only not in (i, j):
                continue
            both = on[:, i] & on[:, j]
            if both.any():
                Pi = {k: v[both, i] for k, v in P.items()}
                Pj = {k: v[both, j] for k, v in P.items()}
                ok[both] &= ~objects_meet(Pi, Pj)
    if shape_support is not None:
        for k in mine:
            ok &= shape_support(O[:, k, FAM:P4 + 1], k)
    return ok


class Rejuvenator:
    """The MH moves of one rejuvenation (module docstring) for one image o of a ``FetchModel``."""

    def __init__(self, model, o: np.ndarray, rng: np.random.Generator):
        self.model, self.o, self.rng = model, o, rng
        self.support = getattr(model.shapes_fn, "in_support", None)   # None: shapes known (fixed)
        _, seg, _ = split_observation(o, model.image)
        self.seen = np.array([(seg == k + 1).any() for k in range(model.n_objects)])

    def log_target(self, S: np.ndarray, only: int | None = None) -> np.ndarray:
        """log pi_t(s) = log Z(o_t | s) + log C(s) (up to a constant); ``only=k``: of a state reached by
        moving object k from one with C > 0 (only the constraints on k can have changed)."""
        ll = self.model.obs_loglik(self.o, S, None, S)
        return np.where(constraints(S, self.support, only), ll, -np.inf)

    def mh(self, S: np.ndarray, logp: np.ndarray, k: int, rows: np.ndarray, prop: np.ndarray,
           log_extra: np.ndarray | float = 0.0, keep: np.ndarray | None = None) -> None:
        """One MH step, in place, for the particles ``rows`` (indices) with proposals ``prop``:
        accept with probability min(1, pi(s') / pi(s) * exp(log_extra)) (log_extra: the proposal and
        Jacobian terms); proposals where ``keep`` is False are refused (a region they must not leave).
        A particle outside the support (C(s) = 0, which only a recovery's union can bring) takes any
        proposal inside it."""
        if len(rows) == 0:
            return
        lp = self.log_target(prop, k)
        lost = np.isneginf(logp[rows])                     # C(s) = 0: check every constraint of s'
        if lost.any():
            lp[lost] = self.log_target(prop[lost])
        if keep is not None:
            lp = np.where(keep, lp, -np.inf)
        with np.errstate(invalid="ignore"):
            log_a = lp - logp[rows] + log_extra
        log_a = np.where(np.isneginf(logp[rows]), np.where(np.isfinite(lp), 0.0, -np.inf), log_a)
        acc = np.log(self.rng.random(len(rows))) < log_a
        S[rows[acc]] = prop[acc]
        logp[rows[acc]] = lp[acc]

    def region_kept(self, S: np.ndarray, rows: np.ndarray, prop: np.ndarray) -> np.ndarray:
        """Proposals that keep a target which was in its prior region inside it."""
        return ~in_target_region(S[rows]) | in_target_region(prop)

    def pose_walk(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """Random walk of object k's (x, y, yaw): s' = s + scale * N(0, diag(POSE_STEP^2)), and with
        unknown shapes of its sizes too (SIZE_STEP times the prior range of each size the family uses)."""
        rows = np.flatnonzero(present(S)[:, k])
        prop = S[rows].copy()
        Ok = objects(prop)[:, k]
        scale = np.asarray(SCALES)[self.rng.integers(len(SCALES), size=len(rows))]
        for f, step in zip((X, Y, YAW), POSE_STEP):
            Ok[:, f] += scale * step * self.rng.standard_normal(len(rows))
        Ok[:, YAW] = wrap(Ok[:, YAW])
        if self.support is not None:
            steps = self.model.shapes_fn.size_steps(Ok[:, FAM], k)        # (m, 4) range widths, 0 where unused
            Ok[:, P1:P4 + 1] += scale[:, None] * SIZE_STEP * steps * self.rng.standard_normal(steps.shape)
            self.model.shapes_fn.tie(Ok[:, FAM:P4 + 1])                    # a cylinder's p2 = p1
        self.mh(S, logp, k, rows, prop, keep=self.region_kept(S, rows, prop) if k == 0 else None)

    def hidden_target_draw(self, S: np.ndarray, logp: np.ndarray) -> None:
        """Independence move of the unseen target from its prior: s'_0 ~ U(region) x U(yaw) x shape prior."""
        rows = np.flatnonzero(present(S)[:, 0] & in_target_region(S))
        prop = S[rows].copy()
        O0 = objects(prop)[:, 0]
        (xc, xh), (yc, yh) = TARGET_REGION
        m = len(rows)
        O0[:, X] = xc + xh * self.rng.uniform(-1, 1, m)
        O0[:, Y] = yc + yh * self.rng.uniform(-1, 1, m)
        O0[:, YAW] = self.rng.uniform(-YAW_HALF, YAW_HALF, m)
        if self.support is not None:
            O0[:, FAM:P4 + 1] = self.model.shapes_fn(self.rng, m, 0)
        self.mh(S, logp, 0, rows, prop)

    def fit_draw(self, S: np.ndarray, logp: np.ndarray, k: int, F: np.ndarray) -> None:
        """Independence move of seen object k from a kernel mixture around n fits F of it to the image
        (``proposal.fit_object``, drawn from o and the prior only, so q does not depend on the state):
        q(x) = (1/n) sum_j [fam(x) = fam_j] prod_d N(x_d; F_jd, h_d^2) over x, y, yaw (wrapped) and the
        sizes the family uses; ratio pi(s') q(x_k) / (pi(s) q(x'_k))."""
        rows = np.flatnonzero(present(S)[:, k])
        m = len(rows)
        prop = S[rows].copy()
        Ok = objects(prop)[:, k]
        Ok[:, :FALLEN] = F[self.rng.integers(len(F), size=m), :FALLEN]
        h = self._bandwidths(Ok[:, FAM], k)
        Ok[:, X:YAW + 1] += h[:, :3] * self.rng.standard_normal((m, 3))
        Ok[:, YAW] = wrap(Ok[:, YAW])
        if self.support is not None:
            Ok[:, P1:P4 + 1] += h[:, 3:] * self.rng.standard_normal((m, 4))
            self.model.shapes_fn.tie(Ok[:, FAM:P4 + 1])
        log_q = lambda x: self._log_kde(x, F, k)  # noqa: E731
        self.mh(S, logp, k, rows, prop, log_q(objects(S[rows])[:, k]) - log_q(Ok),   # r = pi' q(x) / (pi q(x'))
                keep=self.region_kept(S, rows, prop) if k == 0 else None)

    def _bandwidths(self, fam: np.ndarray, k: int) -> np.ndarray:
        """(m, 7) kernel widths of x, y, yaw, p1..p4 (0 for the sizes a family does not use)."""
        h = np.zeros((len(fam), 7))
        h[:, :3] = KERNEL
        if self.support is not None:
            h[:, 3:] = KERNEL_SIZE * self.model.shapes_fn.size_steps(fam, k)
        return h

    def _log_kde(self, x: np.ndarray, F: np.ndarray, k: int) -> np.ndarray:
        """log q(x) of the kernel mixture around the fits F (see ``fit_draw``), for objects x (m, 9)."""
        h = self._bandwidths(x[:, FAM], k)                                 # the family decides the widths
        d = np.concatenate([x[:, None, X:YAW + 1] - F[None, :, X:YAW + 1],
                            x[:, None, P1:P4 + 1] - F[None, :, P1:P4 + 1]], 2)
        d[..., 2] = wrap(d[..., 2])
        used = h > 0
        z = np.where(used[:, None, :], d / np.where(used, h, 1.0)[:, None, :], 0.0)
        log_k = -0.5 * (z ** 2).sum(2) - np.where(used, np.log(np.where(used, h, 1.0)), 0.0).sum(1)[:, None]
        same = np.round(x[:, None, FAM]) == np.round(F[None, :, FAM])
        log_k = np.where(same, log_k, -np.inf)
        top = log_k.max(1)
        with np.errstate(invalid="ignore"):
            out = top + np.log(np.exp(log_k - top[:, None]).sum(1)) - np.log(len(F))
        return np.where(np.isfinite(top), out, -np.inf)

    def family_switch(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """(family, sizes) of object k from the prior, its centre moved along the view ray so that its
        extent towards the camera stays: rho' = rho + w(new) - w(old), ratio x rho' / rho."""
        rows = np.flatnonzero(present(S)[:, k])
        prop = S[rows].copy()
        Ok = objects(prop)[:, k]
        old = objects(S[rows])[:, k]
        vx, vy = old[:, X] - EYE[0], old[:, Y] - EYE[1]
        rho = np.hypot(vx, vy)
        ux, uy = vx / rho, vy / rho
        Ok[:, FAM:P4 + 1] = self.model.shapes_fn(self.rng, len(rows), k)
        rho_new = rho + self._extent(Ok, ux, uy) - self._extent(old, ux, uy)
        Ok[:, X] = EYE[0] + ux * rho_new
        Ok[:, Y] = EYE[1] + uy * rho_new
        ok = rho_new > 0
        log_jac = np.log(np.where(ok, rho_new, 1.0) / rho)
        self.mh(S, logp, k, rows, prop, log_jac, keep=ok & (self.region_kept(S, rows, prop) if k == 0 else True))

    def l_turn(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """An L-shaped object k turned by a quarter or a half (yaw + delta, delta uniform in {+-pi/2, pi}),
        its arms swapped (Lx <-> Ly) with probability 1/2: from the camera an L and its turned or mirrored
        twin can look alike. Each move's inverse is as likely and the map keeps volume: r = pi(s') / pi(s)."""
        rows = np.flatnonzero(present(S)[:, k] & (np.round(objects(S)[:, k, FAM]) == LSHAPE))
        prop = S[rows].copy()
        Ok = objects(prop)[:, k]
        m = len(rows)
        Ok[:, YAW] = wrap(Ok[:, YAW] + np.array([0.5 * np.pi, -0.5 * np.pi, np.pi])[self.rng.integers(3, size=m)])
        swap = self.rng.random(m) < 0.5
        Ok[swap, P1], Ok[swap, P2] = Ok[swap, P2].copy(), Ok[swap, P1].copy()
        self.mh(S, logp, k, rows, prop, keep=self.region_kept(S, rows, prop) if k == 0 else None)

    @staticmethod
    def _extent(O: np.ndarray, ux: np.ndarray, uy: np.ndarray) -> np.ndarray:
        """How far each object (m, 9) reaches from its centre towards the camera (direction -u)."""
        P = world_parts(O[:, None, :])
        P = {key: v[:, 0] for key, v in P.items()}
        w = half_width(P, -ux[:, None, None], -uy[:, None, None])[..., 0]   # (m, parts) support along -u
        off = (P["cx"] - O[:, None, X]) * -ux[:, None] + (P["cy"] - O[:, None, Y]) * -uy[:, None]
        return np.where(P["valid"], w + off, -np.inf).max(1)

    def run(self, S: np.ndarray) -> np.ndarray:
        S = np.array(S, dtype=float, copy=True)
        logp = self.log_target(S)
        n = self.model.n_objects
        fits = {k: fit_object(self.o, k, len(S), self.rng, self.model.shapes_fn, self.model.image)
                for k in range(n) if self.seen[k]}
        for _ in range(SWEEPS if self.support is None else SHAPE_SWEEPS):
            for k in fits:            # an unseen occluder: only the prior constraints hold it (left as it is)
                self.fit_draw(S, logp, k, fits[k])
                self.pose_walk(S, logp, k)
                if self.support is not None:
                    self.family_switch(S, logp, k)
                    self.l_turn(S, logp, k)
            if not self.seen[0]:
                self.hidden_target_draw(S, logp)
                self.pose_walk(S, logp, 0)
        return S


def rejuvenate(model, particles: np.ndarray, o: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Particles moved by cycles of MH moves that leave pi_t(s) ∝ C(s) Z(o_t | s) invariant (module docstring)."""
    return Rejuvenator(model, o, rng).run(particles)

