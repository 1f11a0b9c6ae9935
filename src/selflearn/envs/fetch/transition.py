"""The analytic transition of object fetching: what PICK and PLACE do, rewards, termination (docs/fetching.md).

PICK(x, y): top-down suction at the world point (x, y) (delta yaw ignored). It is feasible when the
hand is empty and the point lies on the top face of an object; the object is then dragged out of the
cabinet along -x, ``LIFT`` above the shelf, before it is lifted clear. An object on the shelf whose
footprint meets the swept footprint is pushed (``_push``, the rule fitted on MuJoCo's drag, see
docs/fetching.md): it falls (is carried or shoved off the shelf front) when its centre of mass is
nearer the front edge than ``PUSH_INSIDE`` x its depth inside the dragged corridor + ``PUSH_CLEAR`` x
the lateral shift that takes its footprint out of the corridor - ``PUSH_AWAY`` x the angle by which
the first contact's normal turns it away from the corridor + ``PUSH_REACH`` (- ``PUSH_ROUND`` for a
cylinder); otherwise a glancing hit turns it aside: it moves along -x by ``PUSH_X`` x that shift -
``PUSH_X0``, aside (on the side of its centre) by ``PUSH_Y`` x it, and its yaw turns away from the
corridor by ``PUSH_TURN`` rad per metre of it. A fall while the target is dragged is a *rash fetch*.
A held object keeps the pose it had when picked (PLACE turns it from there).

PLACE(x, y, dyaw): the held object's centre goes to (x, y), its yaw turns by dyaw, set down from
above. Infeasible if its footprint overlaps another object or the back plate; it falls when its centre
of mass is over neither the shelf nor the goal square.

A kind that does not match the hand (PLACE with an empty hand, PICK while holding) is infeasible.
Which kind applies follows from the grasp flag of the last observation, so a guide can tell.

Rewards and termination (reference): +100 when the target is in the goal square (success, episode
ends); -100 on a failure (infeasible action, any object fallen, a non-target in the goal square;
episode ends); -1 for every other PICK or PLACE; discount 1; at most 8 actions. Vectorised numpy over
a batch of states; a terminal state stays as it is (reward 0).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from selflearn.envs.fetch.geometry import half_width, objects_meet, point_on_top, world_parts
from selflearn.envs.fetch.scene import (CYLINDER, FAIL_FELL, FAIL_INFEASIBLE, FAIL_NONTARGET_GOAL, FAIL_RASH, FAILURE, FALLEN, FAM,
                                        PUSH_AWAY, PUSH_CLEAR, PUSH_INSIDE, PUSH_REACH, PUSH_ROUND, PUSH_TURN, PUSH_X, PUSH_X0, PUSH_Y,
                                        R_FAILURE, R_STEP, R_SUCCESS, RUNNING, SHELF_X0, SHELF_X1, SHELF_Y, SUCCESS,
                                        X, Y, YAW, global_fields, in_goal, objects, support_of, wrap)


@njit(cache=True)
def _hw(c, s, hx, hy, cyl, nx, ny):  # pragma: no cover  (compiled)
    """Support half-width of one part along the unit direction (nx, ny) (geometry.half_width)."""
    if cyl:
        return hx
    return hx * abs(nx * c + ny * s) + hy * abs(ny * c - nx * s)


@njit(cache=True)
def _normals_kernel(a, q, out):  # pragma: no cover  (compiled)
    """out[h] = slope n_y / n_x of the first-contact normal of pair h (see ``_contact_normals``); a, q:
    (H, 2, 8) parts (cx, cy, c, s, hx, hy, cyl, valid) of the swept and the hit object."""
    for h in range(a.shape[0]):
        best_t, best_slope = np.inf, 0.0
        for i in range(2):
            if a[h, i, 7] < 0.5:
                continue
            for k in range(2):
                if q[h, k, 7] < 0.5:
                    continue
                dcx, dcy = a[h, i, 0] - q[h, k, 0], a[h, i, 1] - q[h, k, 1]
                wy = (_hw(a[h, i, 2], a[h, i, 3], a[h, i, 4], a[h, i, 5], a[h, i, 6] > 0.5, 0.0, 1.0)
                      + _hw(q[h, k, 2], q[h, k, 3], q[h, k, 4], q[h, k, 5], q[h, k, 6] > 0.5, 0.0, 1.0))
                if abs(dcy) > wy:
                    continue                      # this pair of an L-shape's parts does not meet
                tmax, slope = -np.inf, 0.0
                for m in range(24):
                    if m < 8:                     # a box part's axes, turned to n_x > 0
                        P = a[h, i] if m < 4 else q[h, k]
                        if P[6] > 0.5:
                            continue
                        if m % 4 < 2:
                            nx, ny = P[2], P[3]
                        else:
                            nx, ny = -P[3], P[2]
                        if m % 2 == 1:
                            continue
                        if nx < 0:
                            nx, ny = -nx, -ny
                    else:                         # a cylinder's rim against a corner or the other rim
                        u, v = (m - 8) // 4, (m - 8) % 4
                        pa, pb = a[h, i], q[h, k]
                        if pa[6] < 0.5 and pb[6] < 0.5:
                            break
                        ax, ay, ar = _rim_point(pa, u)
                        bx, by, br = _rim_point(pb, v)
                        rr, dy = ar + br, ay - by
                        if rr < 1e-9 or abs(dy) >= rr:
                            continue
                        nx, ny = math.sqrt(rr * rr - dy * dy) / rr, dy / rr
                    if nx <= 1e-3:
                        continue
                    tn = (nx * dcx + ny * dcy - _hw(a[h, i, 2], a[h, i, 3], a[h, i, 4], a[h, i, 5], a[h, i, 6] > 0.5, nx, ny)
                          - _hw(q[h, k, 2], q[h, k, 3], q[h, k, 4], q[h, k, 5], q[h, k, 6] > 0.5, nx, ny)) / nx
                    if tn > tmax:
                        tmax, slope = tn, ny / nx
                if tmax < best_t:
                    best_t, best_slope = tmax, slope
        out[h] = best_slope


@njit(cache=True)
def _rim_point(P, u):  # pragma: no cover  (compiled)
    """(x, y, radius): a cylinder part's centre and radius, or corner u of a box part (radius 0)."""
    if P[6] > 0.5:
        return P[0], P[1], P[4]
    sx = 1.0 if u == 0 or u == 3 else -1.0
    sy = 1.0 if u < 2 else -1.0
    lx, ly = P[4] * sx, P[5] * sy
    return P[0] + P[2] * lx - P[3] * ly, P[1] + P[3] * lx + P[2] * ly, 0.0


def _contact_normals(P: dict[str, np.ndarray], Q: dict[str, np.ndarray]) -> np.ndarray:
    """(H,) the slope n_y / n_x of the contact normal where parts P (H, 2) sweeping along -x first
    touch parts Q (H, 2) (n points from Q towards P, n_x > 0).

    A part sweeping along -x first touches another at t* = max_n (n.(c_P - c_Q) - w_P(n) - w_Q(n)) / n_x
    over directions n with n_x > 0 (w: the support half-widths), and the maximising n is the normal of
    the face hit. The candidates, which make it exact: each box part's two axes turned to n_x > 0 (a
    face hit) and the radial directions of a cylinder's rim meeting a corner or another rim (any
    direction bounds t* from below, so the candidates that do not apply are harmless). Of an L-shape's
    part pairs whose y extents overlap, the one with the earliest t* touches first. One compiled loop."""
    keys = ("cx", "cy", "c", "s", "hx", "hy", "cyl", "valid")
    a = np.stack([np.asarray(P[k], dtype=float) for k in keys], -1)
    q = np.stack([np.asarray(Q[k], dtype=float) for k in keys], -1)
    out = np.empty(len(a))
    _normals_kernel(np.ascontiguousarray(a), np.ascontiguousarray(q), out)
    return out


def _push(O: np.ndarray, parts: dict[str, np.ndarray], Pk: dict[str, np.ndarray], hits: np.ndarray) -> np.ndarray:
    """Move the objects (B, n) that the dragged footprint Pk (B, 1, 2) sweeps (``hits``) as MuJoCo's
    drag does, in place in O; return which of them fall (B, n).

    The dragged object's corridor is its footprint's y extent [ylo, yhi]; for a hit object, ``inside``
    is how deep its centre of mass lies in the corridor (negative outside), ``clear`` the lateral
    shift, towards the side of its centre, that takes its footprint out of the corridor, and ``away``
    the angle by which the normal of the first contact (``_contact_normals``) turns it away from the
    corridor (negative: into it). It falls when ``PUSH_INSIDE inside + PUSH_CLEAR clear - PUSH_AWAY
    away + PUSH_REACH`` (``PUSH_ROUND`` less for a cylinder) reaches its centre's distance to the shelf
    front; else it moves along -x by ``PUSH_X clear - PUSH_X0`` (at least 0), aside by ``PUSH_Y
    clear``, turned away from the corridor by ``PUSH_TURN clear`` radians, and falls if that leaves its
    centre of mass off the shelf. (The rule and its constants: fitted on MuJoCo pairs of seeds 1-8 by
    benchmarks/fetch_push_fit.py, see docs/fetching.md; an object that the swept footprint does not meet
    stays where it is: chains of pushes are not modelled.)"""
    r, j = np.nonzero(hits)
    A = {key: v[r, 0] for key, v in Pk.items()}                                     # (H, 2): the dragged parts
    Q = {key: v[r, j] for key, v in parts.items()}                                  # (H, 2): the hit ones
    zero, one = np.zeros(1), np.ones(1)
    ha, hq = half_width(A, zero, one)[..., 0], half_width(Q, zero, one)[..., 0]
    ylo = np.where(A["valid"], A["cy"] - ha, np.inf).min(-1)
    yhi = np.where(A["valid"], A["cy"] + ha, -np.inf).max(-1)
    blo = np.where(Q["valid"], Q["cy"] - hq, np.inf).min(-1)
    bhi = np.where(Q["valid"], Q["cy"] + hq, -np.inf).max(-1)
    x, y, yaw = O[r, j, X], O[r, j, Y], O[r, j, YAW]
    side = np.where(y >= 0.5 * (ylo + yhi), 1.0, -1.0)
    inside = np.minimum(y - ylo, yhi - y)
    clear = np.where(side > 0, yhi - blo, bhi - ylo)
    away = np.arctan(-_contact_normals(A, Q) * side)
    reach = (PUSH_INSIDE * inside + PUSH_CLEAR * clear - PUSH_AWAY * away + PUSH_REACH
             - PUSH_ROUND * (O[r, j, FAM] == CYLINDER))
    nx = x - np.maximum(PUSH_X * clear - PUSH_X0, 0.0)
    ny = y + side * PUSH_Y * clear
    fall = (reach >= x - SHELF_X0) | (support_of(nx, ny) != 0)
    O[r, j, X] = np.where(fall, x, nx)
    O[r, j, Y] = np.where(fall, y, ny)
    O[r, j, YAW] = np.where(fall, yaw, wrap(yaw - side * PUSH_TURN * clear))
    falls = np.zeros(hits.shape, dtype=bool)
    falls[r, j] = fall
    return falls


def transition(S: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Analytic next states and rewards for states (B, D) and actions (B, 4) (the rules: the module docstring)."""
    S = np.asarray(S, dtype=float)
    A = np.broadcast_to(np.asarray(A, dtype=float), (len(S), 4))
    SP = S.copy()
    O, G = objects(SP), global_fields(SP)
    n = O.shape[-2]
    B = len(S)
    rows = np.arange(B)
    held = G[:, 0].astype(int)
    running = G[:, 1] == RUNNING
    holding = held >= 0
    place = A[:, 0] >= 0.5
    idx = np.arange(n)[None, :]
    present = (O[..., FALLEN] < 0.5) & (idx != held[:, None])            # on a support, not in the hand
    sup_all = support_of(O[..., X], O[..., Y])
    infeasible = running & (place != holding)
    fell = np.zeros(B, dtype=bool)
    rash = np.zeros(B, dtype=bool)
    parts = world_parts(O)
    # PICK: the object whose top face holds the suction point, dragged out along -x
    pick = running & ~place & ~holding
    if pick.any():
        on_top = point_on_top(parts, A[:, 1:2], A[:, 2:3]) & present   # (B, n)
        got = pick & on_top.any(1)
        infeasible |= pick & ~got
        k = on_top.argmax(1)
        on_shelf = sup_all[rows, k] == 0
        drag = got & on_shelf
        if drag.any():
            Pk = {key: v[rows, k][:, None, :] for key, v in parts.items()}          # (B, 1, 2)
            hits = objects_meet(Pk, parts, sweep=2.0) & present & (idx != k[:, None]) & (sup_all == 0) & drag[:, None]
            if hits.any():
                knocked = _push(O, parts, Pk, hits)
                O[..., FALLEN] = np.where(knocked, 1.0, O[..., FALLEN])
                knocked = knocked.any(1)
                fell |= knocked
                rash |= knocked & (k == 0)
        G[:, 0] = np.where(got, k, G[:, 0])
    # PLACE: the held object's centre to (x, y), yaw + dyaw, set down from above
    put = running & place & holding
    if put.any():
        h = np.maximum(held, 0)
        newx, newy = A[:, 1], A[:, 2]
        newyaw = wrap(O[rows, h, YAW] + A[:, 3])
        Oh = O[rows, h][:, None, :]                                                   # (B, 1, FIELDS_PER_OBJECT)
        Ph = world_parts(Oh, newx[:, None], newy[:, None], newyaw[:, None])
        overlap = (objects_meet(Ph, parts) & present).any(1)
        back = (np.max(np.where(Ph["valid"], Ph["cx"] + half_width(Ph, np.ones(1), np.zeros(1))[..., 0], -np.inf), axis=(-1, -2))
                > SHELF_X1) & (np.abs(newy) <= SHELF_Y)
        bad = put & (overlap | back)
        infeasible |= bad
        ok = put & ~bad
        sup = support_of(newx, newy)
        O[rows, h, X] = np.where(ok, newx, O[rows, h, X])
        O[rows, h, Y] = np.where(ok, newy, O[rows, h, Y])
        O[rows, h, YAW] = np.where(ok, newyaw, O[rows, h, YAW])
        drop = ok & (sup < 0)
        O[rows, h, FALLEN] = np.where(drop, 1.0, O[rows, h, FALLEN])
        fell |= drop
        G[:, 0] = np.where(ok, -1.0, G[:, 0])
    # outcome
    target_goal = (G[:, 0] != 0) & (O[:, 0, FALLEN] < 0.5) & in_goal(O[:, 0, X], O[:, 0, Y])
    held2 = G[:, 0].astype(int)
    others_goal = ((O[:, 1:, FALLEN] < 0.5) & (idx[:, 1:] != held2[:, None]) & in_goal(O[:, 1:, X], O[:, 1:, Y])).any(1)
    fail = running & (infeasible | fell | others_goal)
    success = running & ~fail & target_goal
    kind = np.where(infeasible, FAIL_INFEASIBLE, np.where(rash, FAIL_RASH, np.where(fell, FAIL_FELL, FAIL_NONTARGET_GOAL)))
    G[:, 1] = np.where(fail, FAILURE, np.where(success, SUCCESS, G[:, 1]))
    G[:, 2] = np.where(fail, kind, G[:, 2])
    R = np.where(fail, R_FAILURE, np.where(success, R_SUCCESS, np.where(running, R_STEP, 0.0)))
    return SP, R
