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
* fetch-unknown, each object the image shows (``SHAPE_MOVES``, the fit mixture left out: its fits
  explain the image worse than the particles do, 3-6 % of its proposals were accepted):

  - a family switch, (family, sizes) drawn from the prior but the height hz kept (every family of an
    object has the same hz range; the prior density of hz, the same, enters the ratio), and, in half of
    the switches (a mixture of two kernels), the yaw drawn too: yaw' ~ q(. | family'), the image's face
    directions q_o (``sample_face_yaw``) for a box or an L, uniform for a cylinder (whose yaw changes
    nothing, so pi leaves it uniform); the centre is moved along its view ray from the camera so that
    the object's extent towards the camera stays where it was (the observed front surface stays put).
    In polar coordinates (rho, phi) about the eye the centre map is rho' = rho + e(new) - e(old) (phi
    fixed), whose Jacobian in x, y is rho' / rho, so r = Z(o | s') C(s') rho' q(yaw | fam) /
    (Z(o | s) C(s) rho q(yaw' | fam')) (the prior of the drawn sizes cancels with the proposal);
  - a pivot turn (``pivot_turn``): the object turned by a random-walk angle about one of its observed
    points (a rigid motion that keeps that point of its surface where the image saw it);
  - a face turn (``face_turn``, boxes and L-shapes): yaw' ~ q_o about an observed point, an
    independence proposal in yaw: r = pi(s') q_o(yaw) / (pi(s) q_o(yaw'));
  - an anchored size move (``anchored_size``): one size changed (a random walk, or with probability
    ``ANCHOR_PRIOR`` a draw from the prior), the pose shifted so that the faces towards the camera stay
    (the size the image does not see, a box's depth or an L's arm behind, is what moves);
  - for L-shapes a mirror (``l_mirror``): across an arm's perpendicular bisector or its diagonal, arms
    swapped, the footprint's mirror image (an arm stays, the other goes to its other end).

  Where the camera sees only the front of an object, the likelihood is flat over a range of yaws and
  sizes (an L whose inner corner is hidden, a box's depth); these moves walk along such ranges, which
  the plain random walk (that turns the object about its centre and moves its front surface) crossed
  rarely: the shape belief was under-dispersed (benchmarks/belief_calibration.py, docs/benchmarks.md
  "Belief calibration (issue 27)"). Each is a proposal whose inverse is as likely (or whose density is
  in the ratio) with unit Jacobian unless stated, so each is a valid MH step for pi_t (tested on toy
  targets in tests/test_fetch_belief.py).

Each move is a valid MH step for pi_t; their cycle (``SWEEPS`` times, ``SHAPE_SWEEPS`` with unknown shapes)
leaves pi_t invariant.
"""

from __future__ import annotations

import numpy as np

from selflearn.envs.fetch.camera import EYE
from selflearn.envs.fetch.geometry import half_width, local_parts, objects_meet, world_parts
from selflearn.envs.fetch.likelihood import points, split_observation
from selflearn.envs.fetch.proposal import fit_object
from selflearn.envs.fetch.scene import (BOX, CYLINDER, FALLEN, FAM, LSHAPE, P1, P2, P3, P4, TARGET_REGION, X, Y, YAW,
                                        YAW_HALF, global_fields, objects, support_of, wrap)

SWEEPS = 2                        # cycles of all moves per rejuvenation (known shapes) ...
SHAPE_SWEEPS = 5                  # ... and with unknown shapes (more to explore: benchmarks/belief_calibration.py)
POSE_STEP = (0.01, 0.01, 0.12)    # random-walk scale of x, y (m) and yaw (rad) ...
SCALES = (0.3, 1.0, 3.0)          # ... times one of these, drawn per particle and step
SIZE_STEP = 0.05                  # random-walk scale of a size parameter, as a share of its prior range
KERNEL = (0.008, 0.008, 0.1)      # kernel widths of the fit mixture: x, y (m), yaw (rad) ...
KERNEL_SIZE = 0.08                # ... and sizes (share of the prior range)
SEEN_MOVES = ("fit", "pose_walk")                                                   # per seen object and sweep
SHAPE_MOVES = ("pose_walk", "family_switch", "pivot_turn", "anchored_size", "l_mirror", "face_turn")  # unknown shapes
SWITCH_KEEPS_HEIGHT = True        # family switches keep the height hz
SWITCH_FACE_YAW = 0.5             # share of family switches whose new yaw is drawn from q(. | family')
FACE_GAP = 0.02                   # face directions: neighbouring pixels at most this far apart in depth (m)
FACE_ANGLES = 64                  # ... at most this many directions per object
FACE_WIDTH = 0.08                 # ... each a Gaussian this wide (rad) in q_o(yaw)
FACE_UNIFORM = 0.2                # ... and this share of q_o uniform
TURN_STEP = 0.3                   # pivot turns: scale of delta (rad) ...
TURN_SCALES = (0.3, 1.0, 3.0)     # ... times one of these
ANCHOR_PRIOR = 0.3                # share of anchored size moves that draw the new size from the prior
ANCHOR_STEP = 0.2                 # anchored size moves: scale of eps, a share of the parameter's prior range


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
        depth, seg, _ = split_observation(o, model.image)
        self.seen = np.array([(seg == k + 1).any() for k in range(model.n_objects)])
        xy = points(depth, model.image)[:, :2]
        self.seen_xy = {k: xy[seg == k + 1] for k in range(model.n_objects) if self.seen[k]}   # pivots of turns
        self.faces = {k: face_angles(depth, seg, k, model.image) for k in self.seen_xy}

    def log_target(self, S: np.ndarray, only: int | None = None, where: np.ndarray | None = None) -> np.ndarray:
        """log pi_t(s) = log Z(o_t | s) + log C(s) (up to a constant); ``only=k``: of a state reached by
        moving object k from one with C > 0 (only the constraints on k can have changed). ``where``:
        the states that matter (-inf elsewhere); the likelihood is computed only where C(s) > 0 there."""
        ok = constraints(S, self.support, only)
        if where is not None:
            ok &= where
        out = np.full(len(S), -np.inf)
        if ok.any():
            out[ok] = self.model.obs_loglik(self.o, S[ok], None, S[ok])
        return out

    def mh(self, S: np.ndarray, logp: np.ndarray, k: int, rows: np.ndarray, prop: np.ndarray,
           log_extra: np.ndarray | float = 0.0, keep: np.ndarray | None = None) -> None:
        """One MH step, in place, for the particles ``rows`` (indices) with proposals ``prop``:
        accept with probability min(1, pi(s') / pi(s) * exp(log_extra)) (log_extra: the proposal and
        Jacobian terms); proposals where ``keep`` is False are refused (a region they must not leave, or a
        move whose rule would not map s' back to s).
        A particle outside the support (C(s) = 0, which only a recovery's union can bring) takes any
        proposal inside it."""
        if len(rows) == 0:
            return
        keep = np.ones(len(rows), dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
        with np.errstate(invalid="ignore"):
            keep = keep & ~np.isneginf(np.broadcast_to(log_extra, keep.shape))
        lp = self.log_target(prop, k, where=keep)
        lost = np.isneginf(logp[rows])                     # C(s) = 0: check every constraint of s'
        if lost.any():
            lp[lost] = self.log_target(prop[lost], where=keep[lost])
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
        rows, prop, Ok, _ = self._proposal(S, k)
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
        rows, prop, Ok, _ = self._proposal(S, k)
        m = len(rows)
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

    @staticmethod
    def _proposal(S: np.ndarray, k: int, keep: np.ndarray | None = None):
        """What every move of object k starts from: the rows of S where k is present (and ``keep``), their
        copies to propose on, k's fields in those copies (a view to write the proposal into) and k's fields
        as they were."""
        mask = present(S)[:, k] if keep is None else present(S)[:, k] & keep
        rows = np.flatnonzero(mask)
        prop = S[rows].copy()
        return rows, prop, objects(prop)[:, k], objects(S[rows])[:, k]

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
        rows, prop, Ok, old = self._proposal(S, k)
        vx, vy = old[:, X] - EYE[0], old[:, Y] - EYE[1]
        rho = np.hypot(vx, vy)
        ux, uy = vx / rho, vy / rho
        Ok[:, FAM:P4 + 1] = self.model.shapes_fn(self.rng, len(rows), k)
        log_h = 0.0
        if SWITCH_KEEPS_HEIGHT:
            Ok[:, P3] = old[:, P3]
            steps = self.model.shapes_fn.size_steps
            log_h = np.log(steps(old[:, FAM], k)[:, 2]) - np.log(steps(Ok[:, FAM], k)[:, 2])
        if SWITCH_FACE_YAW and k in self.faces:
            # the other kernel of the mixture: yaw' ~ q(. | fam'), the image's faces q_o for a box or an L,
            # uniform for a cylinder (whose yaw pi leaves uniform: it changes nothing)
            redraw = self.rng.random(len(rows)) < SWITCH_FACE_YAW
            f = self.faces[k]
            cyl_new = np.round(Ok[:, FAM]) == CYLINDER
            Ok[redraw, YAW] = np.where(cyl_new[redraw], self.rng.uniform(-np.pi, np.pi, int(redraw.sum())),
                                       sample_face_yaw(f, int(redraw.sum()), self.rng))
            log_q = lambda O: np.where(np.round(O[:, FAM]) == CYLINDER, -np.log(2 * np.pi),  # noqa: E731
                                       log_face_yaw(f, O[:, YAW]))
            log_h = log_h + np.where(redraw, log_q(old) - log_q(Ok), 0.0)
        rho_new = rho + self._extent(Ok, ux, uy) - self._extent(old, ux, uy)
        Ok[:, X] = EYE[0] + ux * rho_new
        Ok[:, Y] = EYE[1] + uy * rho_new
        ok = rho_new > 0
        log_jac = np.log(np.where(ok, rho_new, 1.0) / rho) + log_h
        self.mh(S, logp, k, rows, prop, log_jac, keep=ok & (self.region_kept(S, rows, prop) if k == 0 else True))

    def pivot_turn(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """Object k turned by delta about a pivot p, one of its observed points (x, y) drawn uniformly
        (from o only): c' = p + R(delta) (c - p), yaw' = yaw + delta, delta = scale * TURN_STEP * N(0, 1).
        The point of the object at p stays where the image saw it, so turns the image allows little
        about the centre (a long object's far end swings) are proposed about the visible surface. For
        each (p, delta) the map is a rigid motion whose inverse is (p, -delta), as likely: r = pi(s') / pi(s)."""
        rows, prop, Ok, _ = self._proposal(S, k)
        if len(rows) == 0:
            return
        m = len(rows)
        pts = self.seen_xy[k]
        p = pts[self.rng.integers(len(pts), size=m)]
        scale = np.asarray(TURN_SCALES)[self.rng.integers(len(TURN_SCALES), size=m)]
        d = scale * TURN_STEP * self.rng.standard_normal(m)
        c, s_ = np.cos(d), np.sin(d)
        dx, dy = Ok[:, X] - p[:, 0], Ok[:, Y] - p[:, 1]
        Ok[:, X] = p[:, 0] + c * dx - s_ * dy
        Ok[:, Y] = p[:, 1] + s_ * dx + c * dy
        Ok[:, YAW] = wrap(Ok[:, YAW] + d)
        self.mh(S, logp, k, rows, prop, keep=self.region_kept(S, rows, prop) if k == 0 else None)

    def face_turn(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """Object k (a box or an L) turned to a yaw drawn from the image's face directions: yaw' ~ q_o
        (``sample_face_yaw``, from o only), about a pivot p among its observed points (as ``pivot_turn``):
        c' = p + R(yaw' - yaw) (c - p). An independence proposal in yaw; for given (p, yaw') the map of the
        centre is a rotation: r = pi(s') q_o(yaw) / (pi(s) q_o(yaw'))."""
        rows, prop, Ok, _ = self._proposal(S, k, np.round(objects(S)[:, k, FAM]) != CYLINDER)
        if len(rows) == 0 or k not in self.faces:
            return
        m = len(rows)
        old_yaw = Ok[:, YAW].copy()
        Ok[:, YAW] = sample_face_yaw(self.faces[k], m, self.rng)
        d = Ok[:, YAW] - old_yaw
        pts = self.seen_xy[k]
        p = pts[self.rng.integers(len(pts), size=m)]
        c, s_ = np.cos(d), np.sin(d)
        dx, dy = Ok[:, X] - p[:, 0], Ok[:, Y] - p[:, 1]
        Ok[:, X] = p[:, 0] + c * dx - s_ * dy
        Ok[:, Y] = p[:, 1] + s_ * dx + c * dy
        log_q = log_face_yaw(self.faces[k], old_yaw) - log_face_yaw(self.faces[k], Ok[:, YAW])
        self.mh(S, logp, k, rows, prop, log_q, keep=self.region_kept(S, rows, prop) if k == 0 else None)

    def anchored_size(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """One size parameter of object k (drawn uniformly among those its family uses) changed by
        eps = scale * ANCHOR_STEP * (its prior range) * N(0, 1), the pose moved so that the side of the
        object that faces the camera stays (the image constrains what it sees, not the far side):

        * box half extent hx (hy): the face of that axis nearer the eye stays: c' = c - sigma eps e_x,
          sigma = sign((eye - c) . e_x);
        * cylinder radius: the point nearest the eye stays: rho' = rho + eps along the ray from the eye
          (polar coordinates about the eye, Jacobian rho' / rho in x, y, as ``family_switch``);
        * L arm length Lx (Ly): the outer corner stays, or the arm's tip when the eye is beyond the arm's
          middle (its coordinate along the arm, from the corner, > Lx / 2); thickness w: the corner
          stays, shifted by -eps along x (y) where the eye lies past w / 2 along x (y), so that the
          inner faces it may see stay; the centre follows the corner and the centre of mass;
        * height hz: the base stays (nothing moves).

        Given the rule's choice (sigma, tip or corner, the shifts) the map is a translation of the pose
        by a function of the sizes, its inverse the same choice with -eps; a proposal whose rule would
        choose otherwise in s' is refused (so each accepted pair has the same choice both ways):
        r = pi(s') / pi(s), times rho' / rho for the cylinder."""
        rows, prop, Ok, old = self._proposal(S, k)
        if len(rows) == 0:
            return
        m = len(rows)
        fam = np.round(old[:, FAM]).astype(int)
        widths = self.model.shapes_fn.size_steps(old[:, FAM], k)              # (m, 4), 0 where unused
        used = widths > 0
        used[fam == CYLINDER, 1] = False                                      # a cylinder's p2 is tied to p1
        pick = np.argmax(self.rng.random((m, 4)) * used, 1)                   # one used parameter, uniformly
        scale = np.asarray(SCALES)[self.rng.integers(len(SCALES), size=m)]
        eps = scale * ANCHOR_STEP * widths[np.arange(m), pick] * self.rng.standard_normal(m)
        fresh = self.rng.random(m) < ANCHOR_PRIOR                            # the other kernel: from the prior
        if fresh.any():
            f = np.flatnonzero(fresh)
            drawn = self._prior_sizes(fam[f], k)                             # (len(f), 4) p1..p4
            eps[f] = np.nan_to_num(drawn[np.arange(len(f)), pick[f]] - old[f, P1 + pick[f]])
        Ok[np.arange(m), P1 + pick] += eps
        self.model.shapes_fn.tie(Ok[:, FAM:P4 + 1])
        choice_old, log_jac = self._anchor(old, Ok, pick, eps, fam)
        choice_new = self._anchor_rule(Ok, pick, fam)
        keep = np.all(choice_old == choice_new, 1)
        if k == 0:
            keep &= self.region_kept(S, rows, prop)
        self.mh(S, logp, k, rows, prop, log_jac, keep=keep)

    def _prior_sizes(self, fam: np.ndarray, k: int, rounds: int = 20) -> np.ndarray:
        """(m, 4) sizes p1..p4 of object k drawn from the prior given the families ``fam`` (m,): prior
        draws of the shape, each row taking the first of its family (the prior's sizes given the family)."""
        out = np.full((len(fam), 4), np.nan)
        todo = np.arange(len(fam))
        for _ in range(rounds):
            if len(todo) == 0:
                break
            D = self.model.shapes_fn(self.rng, 4 * len(todo), k).reshape(len(todo), 4, 5)
            hit = np.round(D[..., 0]) == fam[todo][:, None]
            got = hit.any(1)
            first = np.argmax(hit, 1)
            out[todo[got]] = D[np.flatnonzero(got), first[got], 1:]
            todo = todo[~got]
        if len(todo):                                   # a family the prior (almost) never draws: no move
            out[todo] = np.nan
        return out

    @staticmethod
    def _corner_frame(O: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(corner x, y, the eye's coordinates a, b in the frame of the L's outer corner) of objects (m, 9)
        (for boxes the corner is the (-hx, -hy) one)."""
        L = local_parts(O[:, None, :])[:, 0]                  # (m, 2, 6): arm A's centre is (Lx/2, w/2) - com
        fam = np.round(O[:, FAM])
        ox = np.where(fam == LSHAPE, L[:, 0, 0] - L[:, 0, 2], -O[:, P1])      # the corner in the object frame
        oy = np.where(fam == LSHAPE, L[:, 0, 1] - L[:, 0, 3], -O[:, P2])
        c, s = np.cos(O[:, YAW]), np.sin(O[:, YAW])
        cx, cy = O[:, X] + c * ox - s * oy, O[:, Y] + s * ox + c * oy
        ex, ey = EYE[0] - cx, EYE[1] - cy
        return cx, cy, c * ex + s * ey, -s * ex + c * ey

    def _anchor_rule(self, O: np.ndarray, pick: np.ndarray, fam: np.ndarray) -> np.ndarray:
        """(m, 2) the discrete choice of ``anchored_size``'s rule in the objects O (see there)."""
        _, _, a, b = self._corner_frame(O)
        out = np.zeros((len(O), 2))
        box, lsh = fam == BOX, fam == LSHAPE
        # box: the eye's side of the centre along the changed axis (a - hx, b - hy)
        out[:, 0] = np.where(box & (pick == 0), np.sign(a - O[:, P1]), out[:, 0])
        out[:, 0] = np.where(box & (pick == 1), np.sign(b - O[:, P2]), out[:, 0])
        # L: tip or corner of the changed arm; thickness: the eye past w / 2 along x, along y
        out[:, 0] = np.where(lsh & (pick == 0), a > 0.5 * O[:, P1], out[:, 0])
        out[:, 0] = np.where(lsh & (pick == 1), b > 0.5 * O[:, P2], out[:, 0])
        out[:, 0] = np.where(lsh & (pick == 3), a > 0.5 * O[:, P4], out[:, 0])
        out[:, 1] = np.where(lsh & (pick == 3), b > 0.5 * O[:, P4], out[:, 1])
        return out

    def _anchor(self, old: np.ndarray, new: np.ndarray, pick: np.ndarray, eps: np.ndarray,
                fam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Moves the pose of the objects ``new`` (in place; their sizes already changed) by ``anchored_size``'s
        rule chosen in ``old``; returns (the choice, log Jacobian)."""
        choice = self._anchor_rule(old, pick, fam)
        c, s = np.cos(old[:, YAW]), np.sin(old[:, YAW])
        log_jac = np.zeros(len(old))
        box = fam == BOX
        # box: the face nearer the eye stays: the centre moves by -sigma eps along the axis
        sx = np.where(box & (pick == 0), -choice[:, 0] * eps, 0.0)
        sy = np.where(box & (pick == 1), -choice[:, 0] * eps, 0.0)
        new[:, X] += np.where(box, c * sx - s * sy, 0.0)
        new[:, Y] += np.where(box, s * sx + c * sy, 0.0)
        # cylinder radius: along the ray from the eye
        cyl = (fam == CYLINDER) & (pick == 0)
        if cyl.any():
            vx, vy = old[cyl, X] - EYE[0], old[cyl, Y] - EYE[1]
            rho = np.hypot(vx, vy)
            rho_new = rho + eps[cyl]
            new[cyl, X] = EYE[0] + vx / rho * rho_new
            new[cyl, Y] = EYE[1] + vy / rho * rho_new
            with np.errstate(divide="ignore", invalid="ignore"):
                log_jac[cyl] = np.where(rho_new > 0, np.log(np.maximum(rho_new, 1e-12) / rho), -np.inf)
        # L: the corner (shifted by the tip / inner-face rule) stays; the centre follows it
        lsh = fam == LSHAPE
        if lsh.any():
            cx, cy, _, _ = self._corner_frame(old[lsh])
            px = np.where((pick[lsh] == 0) & (choice[lsh, 0] > 0.5), -eps[lsh], 0.0)
            py = np.where((pick[lsh] == 1) & (choice[lsh, 0] > 0.5), -eps[lsh], 0.0)
            px = np.where((pick[lsh] == 3) & (choice[lsh, 0] > 0.5), -eps[lsh], px)
            py = np.where((pick[lsh] == 3) & (choice[lsh, 1] > 0.5), -eps[lsh], py)
            cl, sl = c[lsh], s[lsh]
            cx, cy = cx + cl * px - sl * py, cy + sl * px + cl * py            # the new corner
            ncx, ncy, _, _ = self._corner_frame(new[lsh])                      # where the new sizes put it
            new[lsh, X] += cx - ncx
            new[lsh, Y] += cy - ncy
        return choice, log_jac

    def l_mirror(self, S: np.ndarray, logp: np.ndarray, k: int) -> None:
        """An L-shaped object k mirrored, its arms swapped (Lx <-> Ly): across the perpendicular bisector
        of arm A (the corner moves to A's tip, yaw + pi/2) or of arm B (the corner moves to B's tip,
        yaw - pi/2), each with probability 1/3, or across its diagonal (the corner stays, yaw kept), 1/3.
        The mirrored L covers the mirror image of the footprint: arm A (B) stays where it was and the
        other arm goes to its other end, which the camera often cannot tell apart. The A-mirror's inverse
        is the B-mirror of the image state (and the diagonal its own), as likely; the maps keep volume
        (a shift of the centre by a function of yaw and sizes, a turn, a swap): r = pi(s') / pi(s)."""
        rows, prop, Ok, old = self._proposal(S, k, np.round(objects(S)[:, k, FAM]) == LSHAPE)
        if len(rows) == 0:
            return
        m = len(rows)
        kind = self.rng.integers(3, size=m)                                 # 0: A, 1: B, 2: diagonal
        cx, cy, _, _ = self._corner_frame(old)
        c, s = np.cos(old[:, YAW]), np.sin(old[:, YAW])
        ax = np.where(kind == 0, old[:, P1], 0.0)                          # the new corner, in the old frame
        ay = np.where(kind == 1, old[:, P2], 0.0)
        cx, cy = cx + c * ax - s * ay, cy + s * ax + c * ay
        Ok[:, YAW] = wrap(old[:, YAW] + np.where(kind == 0, 0.5 * np.pi, np.where(kind == 1, -0.5 * np.pi, 0.0)))
        Ok[:, P1], Ok[:, P2] = old[:, P2], old[:, P1]
        ncx, ncy, _, _ = self._corner_frame(Ok)
        Ok[:, X] += cx - ncx
        Ok[:, Y] += cy - ncy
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
        sweeps = SWEEPS if self.support is None else SHAPE_SWEEPS
        moves = SEEN_MOVES if self.support is None else SHAPE_MOVES
        fits = {}                 # the fits of each seen object, drawn when a fit move first needs them
        for _ in range(sweeps):
            for k in np.flatnonzero(self.seen[:n]):   # an unseen occluder: only the prior constraints hold it
                for move in moves:
                    if move == "fit":
                        if k not in fits:
                            fits[k] = fit_object(self.o, k, len(S), self.rng, self.model.shapes_fn, self.model.image)
                        self.fit_draw(S, logp, k, fits[k])
                    else:
                        getattr(self, move)(S, logp, k)
            if not self.seen[0]:
                self.hidden_target_draw(S, logp)
                self.pose_walk(S, logp, 0)
        return S


def face_angles(depth: np.ndarray, seg: np.ndarray, k: int, image: int) -> np.ndarray:
    """Directions (rad, modulo pi/2) of object k's surface in the image: for each pair of horizontally
    adjacent pixels of k whose depths differ by less than ``FACE_GAP``, the direction of the segment
    between their points in the x, y plane (a flat face gives its own direction; the faces of boxes and
    L-shapes run along yaw and yaw + pi/2). At most ``FACE_ANGLES`` of them (evenly spaced ranks)."""
    d = depth.reshape(image, image)
    here = (seg == k + 1).reshape(image, image)
    xy = points(depth, image)[:, :2].reshape(image, image, 2)
    pair = here[:, :-1] & here[:, 1:] & (np.abs(d[:, 1:] - d[:, :-1]) < FACE_GAP)
    v = (xy[:, 1:] - xy[:, :-1])[pair]
    a = np.arctan2(v[:, 1], v[:, 0]) % (0.5 * np.pi)
    if len(a) > FACE_ANGLES:
        a = np.sort(a)[np.linspace(0, len(a) - 1, FACE_ANGLES).round().astype(int)]
    return a


def sample_face_yaw(faces: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """m draws of q_o(yaw): with probability 1 - FACE_UNIFORM, a face direction (uniformly among ``faces``)
    + FACE_WIDTH * N(0, 1) + a uniform multiple of pi/2; else uniform in [-pi, pi)."""
    if len(faces) == 0:
        return rng.uniform(-np.pi, np.pi, m)
    yaw = faces[rng.integers(len(faces), size=m)] + FACE_WIDTH * rng.standard_normal(m) \
        + 0.5 * np.pi * rng.integers(4, size=m)
    flat = rng.random(m) < FACE_UNIFORM
    yaw[flat] = rng.uniform(-np.pi, np.pi, int(flat.sum()))
    return wrap(yaw)


def log_face_yaw(faces: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """log q_o(yaw) of ``sample_face_yaw`` (the Gaussian wrapped on the circle of period pi/2, to 3 turns)."""
    if len(faces) == 0:
        return np.full(len(yaw), -np.log(2 * np.pi))
    q = 0.5 * np.pi
    d = (np.asarray(yaw)[:, None] - faces[None, :]) % q
    dens = sum(np.exp(-0.5 * ((d + j * q) / FACE_WIDTH) ** 2) for j in (-2, -1, 0, 1))
    f = dens.mean(1) / (FACE_WIDTH * np.sqrt(2 * np.pi))               # density of yaw modulo pi/2
    return np.log((1 - FACE_UNIFORM) * f / 4 + FACE_UNIFORM / (2 * np.pi))


def rejuvenate(model, particles: np.ndarray, o: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Particles moved by cycles of MH moves that leave pi_t(s) ∝ C(s) Z(o_t | s) invariant (module docstring)."""
    return Rejuvenator(model, o, rng).run(particles)

