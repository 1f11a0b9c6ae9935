"""The analytic transition of object fetching: what PICK and PLACE do, rewards, termination (docs/fetching.md).

PICK(x, y): top-down suction at the world point (x, y) (delta yaw ignored). It is feasible when the
hand is empty and the point lies on the top face of an object; the object is then dragged out of the
cabinet along -x, ``LIFT`` above the shelf, before it is lifted clear: an object on the shelf whose
footprint meets the swept footprint is knocked; it is carried off the shelf and falls when its centre
of mass lies in the swept corridor (the dragged footprint's y extent, narrowed by ``-PUSH_MARGIN`` =
2 cm a side: a glancing hit turns the object aside, as MuJoCo's physics shows; the margin was
calibrated on MuJoCo pairs, see :mod:`.mujoco_world`). A fall while the target is dragged is a *rash
fetch*.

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

import numpy as np

from selflearn.envs.fetch.geometry import half_width, objects_meet, point_on_top, world_parts
from selflearn.envs.fetch.scene import (FAIL_FELL, FAIL_INFEASIBLE, FAIL_NONTARGET_GOAL, FAIL_RASH, FAILURE, FALLEN,
                                        PUSH_MARGIN, R_FAILURE, R_STEP, R_SUCCESS, RUNNING, SHELF_X1, SHELF_Y, SUCCESS,
                                        X, Y, YAW, global_fields, in_goal, objects, support_of, wrap)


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
            hits = objects_meet(Pk, parts, sweep=2.0) & present & (idx != k[:, None])
            # a glancing hit pushes an object aside; it is carried off the shelf (and falls) when its
            # centre of mass lies in the corridor the dragged object sweeps (narrowed by -PUSH_MARGIN a side)
            ylo = np.where(Pk["valid"], Pk["cy"] - half_width(Pk, np.zeros(1), np.ones(1))[..., 0], np.inf).min(-1)
            yhi = np.where(Pk["valid"], Pk["cy"] + half_width(Pk, np.zeros(1), np.ones(1))[..., 0], -np.inf).max(-1)
            hits &= (O[..., Y] >= ylo - PUSH_MARGIN) & (O[..., Y] <= yhi + PUSH_MARGIN)
            hits &= (sup_all == 0) & drag[:, None]
            O[..., FALLEN] = np.where(hits, 1.0, O[..., FALLEN])
            knocked = hits.any(1)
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
