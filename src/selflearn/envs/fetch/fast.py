"""Compiled single-state paths of object fetching: one transition, one render, one likelihood (docs/fetching.md).

POMCPOW steps one state at a time (a tree simulation, a rollout step), where the vectorised numpy of
:mod:`.transition`, :mod:`.camera` and :mod:`.likelihood` pays its per-call overhead a hundred times
over. The kernels here (numba, ``cache=True``) compute the same numbers for one state, operation for
operation, so that the results are bitwise those of the reference numpy paths
(``tests/test_fetch_speed_paths.py`` checks it on random states of both domains):

* ``transition1(s, a) -> (s', r)``: :func:`selflearn.envs.fetch.transition.transition` of one state
  (the same separating-axis tests as :mod:`.geometry`, written out per part pair, each stopping at the
  first separating axis). It mirrors the versions of transition.py listed by the sha256 of their code
  (``code_hash``, blind to docstrings, comments and layout): ``TRANSITION_SOURCES``, mirrored whole (the
  push rule of commit 88b9d14), and ``TRANSITION_FUNCTIONS``, whose ``transition`` hands a drag's hits
  to ``transition._push``: there everything is compiled but a drag that hits an object, which this
  function hands to transition.py itself (so ``_push`` may change freely). ``mirrors_transition()`` says
  whether transition.py is one of them; the model uses this path only then (else the numpy one), so a
  change of the rules there is never hidden here.
* ``render1(s, size) -> (depth (R,), seg (R,))``: :func:`selflearn.envs.fetch.camera.render` of one
  state, the prisms built in the kernel and cast by the camera's own ``_cast``.
* ``pack_clouds(clouds)`` and ``hausdorff1(packed, s, depth, seg, size) -> H``: the Hausdorff distance of
  :func:`selflearn.envs.fetch.likelihood.distances` for one state: observed points to the solid by the
  geometry's ``_sdf_kernel``, rendered points to the cloud by an exact nearest-point search in the cloud
  sorted along x (the same squared distances as the k-d tree, (dx^2 + dy^2) + dz^2, and their square root).

The scene's numbers go into the kernels as an argument (``_SCENE``), never as compiled-in globals, so a
changed constant in scene.py cannot leave a stale cached kernel behind.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import math
from functools import lru_cache

import numpy as np
from numba import njit

from selflearn.envs.fetch import scene as _scene
from selflearn.envs.fetch import transition as _transition_module
from selflearn.envs.fetch.camera import (DEPTH_NOISE, EYE, IMAGE, MAX_DEPTH, _cast, camera_grid, ray_directions,
                                         static_depth)
from selflearn.envs.fetch.geometry import _sdf_kernel
from selflearn.envs.fetch.likelihood import CLOUD_POINTS, H_MISS, RENDER_POINTS, object_clouds
from selflearn.envs.fetch.scene import distinct_rows
from selflearn.envs.fetch.scene import (FAILURE, FAIL_FELL, FAIL_INFEASIBLE, FAIL_NONTARGET_GOAL, FAIL_RASH,
                                        FIELDS_PER_OBJECT, GOAL_C, GOAL_HALF, GOAL_TOP, R_FAILURE, R_STEP, R_SUCCESS,
                                        RUNNING, SHELF_TOP, SHELF_X0, SHELF_X1, SHELF_Y, SUCCESS)

#: ``code_hash`` of each transition.py the kernel mirrors whole -> its rule number: 2 = ``transition._push``
#: of commit 88b9d14 compiled too (its first-contact normals by transition.py's own ``_normals_kernel``):
#: hit objects fall by depth, shift and contact angle, else are pushed back, aside and turned
TRANSITION_SOURCES = {"e4ecd834d0361016a551642bf1152d285bbbf5792fd91f297ac803ee6cbc95cf": 2}
#: ``transition_function_hash`` of each ``transition.transition`` whose drag hands its hits to
#: ``transition._push`` -> rule 1 (``DELEGATE_HITS``): everything compiled except a drag that hits an
#: object, which goes to transition.py itself (exact whatever ``_push`` does)
TRANSITION_FUNCTIONS = {"250b1f3db65b9362f9c0c13bdeba5abdc22cf798b769e35ff7494b671bf04be0": 1}
DELEGATE_HITS = 1

# the scene's numbers by index (slot 8 unused: the corridor margin of a drag rule no longer mirrored)
_SCENE = np.array([SHELF_X0, SHELF_X1, SHELF_Y, GOAL_C[0], GOAL_C[1], GOAL_HALF, GOAL_TOP, SHELF_TOP,
                   math.nan, R_SUCCESS, R_FAILURE, R_STEP, RUNNING, SUCCESS, FAILURE,
                   FAIL_INFEASIBLE, FAIL_RASH, FAIL_FELL, FAIL_NONTARGET_GOAL, FIELDS_PER_OBJECT]
                  + [getattr(_scene, name, math.nan) for name in ("PUSH_INSIDE", "PUSH_CLEAR", "PUSH_AWAY",
                                                                  "PUSH_REACH", "PUSH_ROUND", "PUSH_X", "PUSH_X0",
                                                                  "PUSH_Y", "PUSH_TURN")],
                  dtype=float)

# the first-contact normals of rule 2 are transition.py's own kernel (a stand-in where it has none: rule 2 is
# used only with the transition.py it was written for, ``TRANSITION_SOURCES``)
_normals_kernel = getattr(_transition_module, "_normals_kernel", None)
if _normals_kernel is None:
    @njit(cache=True)
    def _normals_kernel(a, q, out):  # pragma: no cover  (never run: a stand-in for the type)
        out[:] = 0.0
_CYL_AX = np.array([1.0, math.sqrt(0.5), 0.0, -math.sqrt(0.5)])
_CYL_AY = np.array([0.0, math.sqrt(0.5), 1.0, math.sqrt(0.5)])


def code_hash(source: str) -> str:
    """sha256 of a module's code: its syntax tree without docstrings, comments, layout or line numbers (so
    that editing the prose of transition.py does not call for a new port, and any change of code does)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree, include_attributes=False).encode()).hexdigest()


def transition_source_hash() -> str:
    return code_hash(inspect.getsource(_transition_module))


def transition_function_hash() -> str:
    """``code_hash`` of transition.py's ``transition`` function with the module's top-level assignments of
    the names it reads, without the other functions (``_push`` and its helpers, which rule 1 leaves to
    transition.py)."""
    tree = ast.parse(inspect.getsource(_transition_module))
    (fn,) = [node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "transition"]
    used = {node.id for node in ast.walk(fn) if isinstance(node, ast.Name)}
    keep = [node for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
            and {t.id for t in ast.walk(node) if isinstance(t, ast.Name) and isinstance(t.ctx, ast.Store)} & used]
    return code_hash(ast.unparse(ast.Module(body=keep + [fn], type_ignores=[])))


@lru_cache(maxsize=1)
def transition_rule() -> int | None:
    """The drag rule that transition.py's present code follows (``TRANSITION_SOURCES``, else
    ``TRANSITION_FUNCTIONS``), None when ``transition1`` does not mirror it (checked once per process)."""
    rule = TRANSITION_SOURCES.get(transition_source_hash())
    return rule if rule is not None else TRANSITION_FUNCTIONS.get(transition_function_hash())


#: ``code_hash`` of the compiled functions of other modules that the kernels here call. numba's cache keys a
#: kernel on its own file only, so a changed callee would stay compiled in; a change here disables the fast
#: render and likelihood (``kernels_current``) until these are updated, which also recompiles fast.py
CALLEES = {("camera", "_cast"): "d3d0aca668b866378c06f03af23f9aa6071d9556365486bd586c32f2ffc4fb94",
           ("geometry", "_sdf_kernel"): "b7bc4e34536b394a7d432c0b6e16d63b5f8aa6c98653c57b575a80df6952f008"}


def callee_hashes() -> dict:
    import importlib

    return {key: code_hash(inspect.getsource(getattr(importlib.import_module(f"selflearn.envs.fetch.{key[0]}"),
                                                     key[1]).py_func)) for key in CALLEES}


@lru_cache(maxsize=1)
def kernels_current() -> bool:
    """Whether the camera's and the geometry's kernels that render1 and the distances call are the code
    they were compiled against (``CALLEES``; checked once per process)."""
    return callee_hashes() == CALLEES


def mirrors_transition() -> bool:
    """Whether ``transition1`` mirrors transition.py as it is (else the model steps with transition.py)."""
    return transition_rule() is not None


# ---- geometry of one state -----------------------------------------------------------------------
@njit(cache=True)
def _parts(s, k, x, y, yaw, W, row):  # pragma: no cover  (compiled)
    """W[row, j] = (cx, cy, c, s, hx, hy, cyl, valid) of part j of object k of state s placed at (x, y, yaw):
    geometry.local_parts and world_parts, the same operations."""
    b = k * 9
    fam, p1, p2, p4 = s[b + 3], s[b + 4], s[b + 5], s[b + 7]
    is_l = fam == 2.0
    cyl = fam == 1.0
    w = p4 if is_l else 0.0
    ax, ay, ahx, ahy = p1 / 2, w / 2, p1 / 2, w / 2
    bx, by, bhx, bhy = w / 2, (w + p2) / 2, w / 2, max(p2 - w, 0.0) / 2
    area_a, area_b = 4 * ahx * ahy, 4 * bhx * bhy
    tot = max(area_a + area_b, 1e-12)
    comx, comy = (ax * area_a + bx * area_b) / tot, (ay * area_a + by * area_b) / tot
    c, sn = math.cos(yaw), math.sin(yaw)
    if is_l:
        l0x, l0y, h0x, h0y = ax - comx, ay - comy, ahx, ahy
        l1x, l1y, h1x, h1y = bx - comx, by - comy, bhx, bhy
    else:
        l0x, l0y, h0x, h0y = 0.0, 0.0, p1, (p1 if cyl else p2)
        l1x, l1y, h1x, h1y = 0.0, 0.0, 0.0, 0.0
    W[row, 0, 0], W[row, 0, 1] = x + c * l0x - sn * l0y, y + sn * l0x + c * l0y
    W[row, 1, 0], W[row, 1, 1] = x + c * l1x - sn * l1y, y + sn * l1x + c * l1y
    for j in range(2):
        W[row, j, 2], W[row, j, 3] = c, sn
    W[row, 0, 4], W[row, 0, 5], W[row, 1, 4], W[row, 1, 5] = h0x, h0y, h1x, h1y
    W[row, 0, 6] = 1.0 if cyl else 0.0
    W[row, 1, 6] = 0.0
    W[row, 0, 7] = 1.0
    W[row, 1, 7] = 1.0 if is_l else 0.0


@njit(cache=True)
def _half_width(P, nx, ny):  # pragma: no cover  (compiled)
    """geometry.half_width of one part row P (cx, cy, c, s, hx, hy, cyl, valid) along (nx, ny)."""
    if P[6] > 0.5:
        return P[4]
    c, s = P[2], P[3]
    return P[4] * abs(nx * c + ny * s) + P[5] * abs(ny * c - nx * s)


@njit(cache=True)
def _axis(P, i):  # pragma: no cover  (compiled)
    if P[6] > 0.5:
        return _CYL_AX[i], _CYL_AY[i]
    if i % 2 == 0:
        return P[2], P[3]
    return -P[3], P[2]


@njit(cache=True)
def _separated(P, Q, dcx, dcy, nx, ny, sweep, margin):  # pragma: no cover  (compiled)
    d = dcx * nx + dcy * ny
    rp, rq = _half_width(P, nx, ny), _half_width(Q, nx, ny)
    shift = -sweep * nx
    hi = rp + max(0.0, shift) + rq + margin
    lo = -rp + min(0.0, shift) - rq - margin
    return not (d <= hi and d >= lo)


@njit(cache=True)
def _parts_meet(P, Q, sweep, margin):  # pragma: no cover  (compiled)
    """geometry.parts_meet of two part rows: no separating axis among P's, Q's, y and the centre line."""
    dcx, dcy = Q[0] - P[0], Q[1] - P[1]
    for i in range(4):
        nx, ny = _axis(P, i)
        if _separated(P, Q, dcx, dcy, nx, ny, sweep, margin):
            return False
    for i in range(4):
        nx, ny = _axis(Q, i)
        if _separated(P, Q, dcx, dcy, nx, ny, sweep, margin):
            return False
    if _separated(P, Q, dcx, dcy, 0.0, 1.0, sweep, margin):
        return False
    dn = max(math.hypot(dcx, dcy), 1e-12)
    return not _separated(P, Q, dcx, dcy, dcx / dn, dcy / dn, sweep, margin)


@njit(cache=True)
def _objects_meet(A, B, sweep, margin):  # pragma: no cover  (compiled)
    """geometry.objects_meet of two objects' part rows (2, 8): some valid pair meets."""
    for i in range(2):
        if A[i, 7] < 0.5:
            continue
        for j in range(2):
            if B[j, 7] > 0.5 and _parts_meet(A[i], B[j], sweep, margin):
                return True
    return False


@njit(cache=True)
def _in_goal(x, y, C):  # pragma: no cover  (compiled)
    return abs(x - C[3]) <= C[5] and abs(y - C[4]) <= C[5]


@njit(cache=True)
def _support(x, y, C):  # pragma: no cover  (compiled)
    """scene.support_of: 0 shelf, 1 goal square, -1 nothing."""
    if x >= C[0] and x <= C[1] and abs(y) <= C[2]:
        return 0
    return 1 if _in_goal(x, y, C) else -1


@njit(cache=True)
def _wrap(a):  # pragma: no cover  (compiled)
    return (a + math.pi) % (2 * math.pi) - math.pi


# ---- the transition ------------------------------------------------------------------------------
@njit(cache=True)
def _on_top(Wm, px, py):  # pragma: no cover  (compiled)
    """Whether (px, py) lies on the top face of a valid part of one object's parts Wm (2, 8)."""
    for j in range(2):
        P = Wm[j]
        dx, dy = px - P[0], py - P[1]
        lx, ly = dx * P[2] + dy * P[3], -dx * P[3] + dy * P[2]
        if P[6] > 0.5:
            inside = lx * lx + ly * ly <= P[4] * P[4]
        else:
            inside = abs(lx) <= P[4] and abs(ly) <= P[5]
        if inside and P[7] > 0.5:
            return True
    return False


@njit(cache=True)
def _place_blocked(Ph, W, s, h, y, C):  # pragma: no cover  (compiled)
    """Whether the held object h's footprint Ph (2, 8), placed at world y, meets a present object (parts W)
    or the back plate: the PLACE rule of transition.py."""
    n = W.shape[0]
    for m in range(n):
        if s[9 * m + 8] < 0.5 and m != h and _objects_meet(Ph, W[m], 0.0, 0.0):
            return True
    xmax = -np.inf
    for j in range(2):
        if Ph[j, 7] > 0.5:
            xmax = max(xmax, Ph[j, 0] + _half_width(Ph[j], 1.0, 0.0))
    return xmax > C[1] and abs(y) <= C[2]


@njit(cache=True)
def _transition_kernel(s, a, C, rule, sp):  # pragma: no cover  (compiled)
    """transition.transition of one state s and action a into sp, with the drag rule ``rule``
    (``TRANSITION_SOURCES``); returns the reward (the rules: transition.py), NaN when the rule hands
    the step to transition.py (``DELEGATE_HITS``: a drag that hits an object)."""
    for i in range(s.shape[0]):
        sp[i] = s[i]
    n = (s.shape[0] - 3) // 9
    gi = 9 * n
    held = int(s[gi])
    running = s[gi + 1] == C[12]
    holding = held >= 0
    place = a[0] >= 0.5
    present = np.empty(n, dtype=np.bool_)
    sup = np.empty(n, dtype=np.int64)
    W = np.empty((n, 2, 8))
    for k in range(n):
        present[k] = s[9 * k + 8] < 0.5 and k != held
        sup[k] = _support(s[9 * k], s[9 * k + 1], C)
        _parts(s, k, s[9 * k], s[9 * k + 1], s[9 * k + 2], W, k)
    infeasible = running and (place != holding)
    fell, rash = False, False
    if running and not place and not holding:                    # PICK
        px, py = a[1], a[2]
        k = -1
        for m in range(n):
            if present[m] and _on_top(W[m], px, py):
                k = m
                break
        got = k >= 0
        if not got:
            infeasible = True
        elif sup[k] == 0:                                        # dragged out along -x
            ylo, yhi = np.inf, -np.inf
            for j in range(2):
                if W[k, j, 7] > 0.5:
                    hw = _half_width(W[k, j], 0.0, 1.0)
                    ylo = min(ylo, W[k, j, 1] - hw)
                    yhi = max(yhi, W[k, j, 1] + hw)
            knocked = False
            for m in range(n):
                if m == k or not present[m] or sup[m] != 0:
                    continue
                ym = s[9 * m + 1]
                if rule == 1:                                    # hits go to transition.py
                    if _objects_meet(W[k], W[m], 2.0, 0.0):
                        return np.nan
                    continue
                if rule == 2:                                    # transition._push of one hit object
                    if not _objects_meet(W[k], W[m], 2.0, 0.0):
                        continue
                    blo, bhi = np.inf, -np.inf
                    for j in range(2):
                        if W[m, j, 7] > 0.5:
                            hb = _half_width(W[m, j], 0.0, 1.0)
                            blo = min(blo, W[m, j, 1] - hb)
                            bhi = max(bhi, W[m, j, 1] + hb)
                    xm, yaw = s[9 * m], s[9 * m + 2]
                    side = 1.0 if ym >= 0.5 * (ylo + yhi) else -1.0
                    inside = min(ym - ylo, yhi - ym)
                    clear = yhi - blo if side > 0 else bhi - ylo
                    slope = np.empty(1)
                    _normals_kernel(W[k:k + 1], W[m:m + 1], slope)
                    away = math.atan(-slope[0] * side)
                    reach = (C[20] * inside + C[21] * clear - C[22] * away + C[23]
                             - C[24] * (1.0 if s[9 * m + 3] == 1.0 else 0.0))
                    nx = xm - max(C[25] * clear - C[26], 0.0)
                    ny = ym + side * C[27] * clear
                    if reach >= xm - C[0] or _support(nx, ny, C) != 0:
                        sp[9 * m + 8] = 1.0
                        knocked = True
                    else:
                        sp[9 * m], sp[9 * m + 1], sp[9 * m + 2] = nx, ny, _wrap(yaw - side * C[28] * clear)
                    continue
            fell = fell or knocked
            rash = rash or (knocked and k == 0)
        if got:
            sp[gi] = k
    if running and place and holding:                            # PLACE
        h = held
        newx, newy = a[1], a[2]
        newyaw = _wrap(s[9 * h + 2] + a[3])
        Ph = np.empty((1, 2, 8))
        _parts(s, h, newx, newy, newyaw, Ph, 0)
        if _place_blocked(Ph[0], W, s, h, newy, C):
            infeasible = True
        else:
            sp[9 * h], sp[9 * h + 1], sp[9 * h + 2] = newx, newy, newyaw
            if _support(newx, newy, C) < 0:
                sp[9 * h + 8] = 1.0
                fell = True
            sp[gi] = -1.0
    # outcome
    held2 = int(sp[gi])
    target_goal = sp[gi] != 0 and sp[8] < 0.5 and _in_goal(sp[0], sp[1], C)
    others_goal = False
    for m in range(1, n):
        if sp[9 * m + 8] < 0.5 and m != held2 and _in_goal(sp[9 * m], sp[9 * m + 1], C):
            others_goal = True
    fail = running and (infeasible or fell or others_goal)
    success = running and not fail and target_goal
    if fail:
        sp[gi + 1] = C[14]
        sp[gi + 2] = C[15] if infeasible else (C[16] if rash else (C[17] if fell else C[18]))
        return C[10]
    if success:
        sp[gi + 1] = C[13]
        return C[9]
    return C[11] if running else 0.0


def transition1(s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, float]:
    """(s', r) of one state s (D,) and action a (4,): ``transition(s[None], a[None])`` row 0, bitwise."""
    rule = transition_rule()
    if rule is None:
        raise RuntimeError("fast.transition1 does not mirror transition.py as it is (fast.TRANSITION_SOURCES): "
                           "port the change of transition.py into fast._transition_kernel")
    sp = np.empty(s.shape[0])
    r = _transition_kernel(s, a, _SCENE, rule, sp)
    if r != r:                                                   # NaN: a drag that hits, transition.py's
        SP, R = _transition_module.transition(s[None], a[None])
        return SP[0], float(R[0])
    return sp, r


# ---- the guide's feasibility tests (for guide.py to wire in) ---------------------------------------
@njit(cache=True)
def _place_ok_kernel(s, A, C, out):  # pragma: no cover  (compiled)
    """out[i] = whether PLACE A[i] is feasible in s (the PLACE rule of transition.py): the held object's
    footprint at (x, y, yaw + dyaw) meets no present object and not the back plate; False without a held object."""
    n = (s.shape[0] - 3) // 9
    h = int(s[9 * n])
    if h < 0:
        for i in range(A.shape[0]):
            out[i] = False
        return
    W = np.empty((n, 2, 8))
    for k in range(n):
        _parts(s, k, s[9 * k], s[9 * k + 1], s[9 * k + 2], W, k)
    Ph = np.empty((1, 2, 8))
    for i in range(A.shape[0]):
        x, y = A[i, 1], A[i, 2]
        _parts(s, h, x, y, _wrap(s[9 * h + 2] + A[i, 3]), Ph, 0)
        out[i] = not _place_blocked(Ph[0], W, s, h, y, C)


def place_feasible(s: np.ndarray, A: np.ndarray) -> np.ndarray:
    """(m,) whether each PLACE of A (m, 4) is feasible in state s: the PLACE rule of transition.py
    (``guide.place_feasible``'s definition, the same numbers), compiled."""
    A = np.ascontiguousarray(np.asarray(A, dtype=float).reshape(-1, 4))
    out = np.empty(len(A), dtype=np.bool_)
    _place_ok_kernel(np.ascontiguousarray(s, dtype=float), A, _SCENE, out)
    return out


@njit(cache=True)
def _covered_kernel(s, k, x, y, C):  # pragma: no cover  (compiled)
    n = (s.shape[0] - 3) // 9
    h = int(s[9 * n])
    W = np.empty((1, 2, 8))
    tk = (C[6] if _support(s[9 * k], s[9 * k + 1], C) == 1 else C[7]) + 2 * s[9 * k + 6]
    for m in range(n):
        if m == k or m == h or not s[9 * m + 8] < 0.5:
            continue
        _parts(s, m, s[9 * m], s[9 * m + 1], s[9 * m + 2], W, 0)
        if _on_top(W[0], x, y):
            tm = (C[6] if _support(s[9 * m], s[9 * m + 1], C) == 1 else C[7]) + 2 * s[9 * m + 6]
            if tm >= tk:
                return True
    return False


def covered(s: np.ndarray, k: int, x: float, y: float) -> bool:
    """Whether another present object's top face holds (x, y) at or above object k's top
    (``guide.covered``'s definition, the same numbers), compiled."""
    return bool(_covered_kernel(np.ascontiguousarray(s, dtype=float), int(k), float(x), float(y), _SCENE))


# ---- the render ----------------------------------------------------------------------------------
@njit(cache=True)
def _render_kernel(s, C, yy, izz, norm, eye, static, depth, seg):  # pragma: no cover  (compiled)
    """camera.render of one state: the prisms of camera._prisms (two parts per object; an invalid part is
    skipped by the caster, so the ties and the labels are those of any layout) cast by camera._cast."""
    n = (s.shape[0] - 3) // 9
    held = int(s[9 * n])
    W = np.empty((n, 2, 8))
    cx, cy = np.empty((1, 2 * n)), np.empty((1, 2 * n))
    c, sn = np.empty((1, 2 * n)), np.empty((1, 2 * n))
    hx, hy = np.empty((1, 2 * n)), np.empty((1, 2 * n))
    cyl, valid = np.empty((1, 2 * n), dtype=np.bool_), np.empty((1, 2 * n), dtype=np.bool_)
    zb, z1 = np.empty((1, 2 * n)), np.empty((1, 2 * n))
    for k in range(n):
        b = 9 * k
        _parts(s, k, s[b], s[b + 1], s[b + 2], W, k)
        shown = s[b + 8] < 0.5 and k != held
        z0 = C[6] if _support(s[b], s[b + 1], C) == 1 else C[7]
        for j in range(2):
            p = 2 * k + j
            cx[0, p], cy[0, p], c[0, p], sn[0, p] = W[k, j, 0], W[k, j, 1], W[k, j, 2], W[k, j, 3]
            hx[0, p], hy[0, p] = W[k, j, 4], W[k, j, 5]
            cyl[0, p] = W[k, j, 6] > 0.5
            valid[0, p] = W[k, j, 7] > 0.5 and shown
            zb[0, p] = z0
            z1[0, p] = z0 + 2 * s[b + 6]
    size = yy.shape[0]
    tmin = np.empty((1, size, size))
    part = np.empty((1, size, size), dtype=np.intp)
    for i in range(size):
        for j in range(size):
            tmin[0, i, j] = static[i * size + j]
            part[0, i, j] = -2
    _cast(cx, cy, c, sn, hx, hy, cyl, valid, zb, z1, yy, izz, norm, eye, np.empty((0, 0)), tmin, part)
    for i in range(size):
        for j in range(size):
            depth[i * size + j] = tmin[0, i, j]
            seg[i * size + j] = part[0, i, j] // 2 + 1


@lru_cache(maxsize=4)
def _grid(size: int):
    yy, zz, norm = camera_grid(size)
    return yy, 1.0 / zz, norm, static_depth(size)


def render1(s: np.ndarray, size: int = IMAGE) -> tuple[np.ndarray, np.ndarray]:
    """(depth (size*size,), seg (size*size,)) of one state s (D,): ``render(s[None], size)`` row 0, bitwise."""
    yy, izz, norm, static = _grid(size)
    depth, seg = np.empty(size * size), np.empty(size * size)
    _render_kernel(s, _SCENE, yy, izz, norm, EYE, static, depth, seg)
    return depth, seg


@njit(cache=True)
def _noisy_kernel(noise, depth, seg, flag, sigma, max_depth, out):  # pragma: no cover  (compiled)
    """model._observe's observation row: min(depth + sigma * noise, max_depth), seg, the grasp flag."""
    R = depth.shape[0]
    for r in range(R):
        out[r] = min(noise[r] * sigma + depth[r], max_depth)
        out[R + r] = seg[r]
    out[2 * R] = flag


def noisy_observation(noise: np.ndarray, depth: np.ndarray, seg: np.ndarray, holding: bool) -> np.ndarray:
    """(2 R + 1,) ``[min(depth + DEPTH_NOISE * noise, MAX_DEPTH), seg, holding]``: model._observe's row."""
    out = np.empty(2 * len(depth) + 1)
    _noisy_kernel(noise, depth, seg, 1.0 if holding else 0.0, DEPTH_NOISE, MAX_DEPTH, out)
    return out


# ---- the likelihood's distance -------------------------------------------------------------------
def pack_clouds(clouds: list) -> tuple[np.ndarray, np.ndarray]:
    """(points (M, 3), offsets (n + 1,)) of an observation's object clouds (likelihood.object_clouds; None
    = not seen = no points), each object's points sorted by x for the nearest-point search."""
    parts, off = [], [0]
    for a in clouds:
        if a is not None:
            a = np.asarray(a, dtype=float)
            parts.append(a[np.argsort(a[:, 0], kind="stable")])
            off.append(off[-1] + len(a))
        else:
            off.append(off[-1])
    pts = np.ascontiguousarray(np.concatenate(parts)) if parts else np.zeros((0, 3))
    return pts, np.asarray(off, dtype=np.int64)


@njit(cache=True)
def _gather_clouds(depth, seg, dirs, eye, n, limit, pts, off):  # pragma: no cover  (compiled)
    """The object clouds of one image into pts, offsets off (n + 1): each object's points (eye + depth * ray,
    as likelihood.points) sorted by x; False (nothing written) when an object has more than ``limit``
    points (likelihood.thin then keeps evenly spaced ranks: the caller's numpy path)."""
    R = seg.shape[0]
    cnt = np.zeros(n, dtype=np.int64)
    for r in range(R):
        k = int(seg[r]) - 1
        if k >= 0 and k < n and seg[r] == k + 1.0:
            cnt[k] += 1
    off[0] = 0
    for k in range(n):
        if cnt[k] > limit:
            return False
        off[k + 1] = off[k] + cnt[k]
    cur = off[:n].copy()
    for r in range(R):
        k = int(seg[r]) - 1
        if k >= 0 and k < n and seg[r] == k + 1.0:
            d = depth[r]
            m = cur[k]
            pts[m, 0], pts[m, 1], pts[m, 2] = eye[0] + d * dirs[r, 0], eye[1] + d * dirs[r, 1], eye[2] + d * dirs[r, 2]
            cur[k] += 1
    for k in range(n):
        lo, hi = off[k], off[k + 1]
        if hi - lo > 1:
            order = np.argsort(pts[lo:hi, 0])
            pts[lo:hi] = pts[lo:hi][order]
    return True


def pack_observation(o: np.ndarray, n: int, size: int = IMAGE) -> tuple[np.ndarray, np.ndarray]:
    """``pack_clouds(object_clouds(o, n, size))`` (the same point sets), in one compiled pass over the image."""
    r = size * size
    pts, off = np.empty((r, 3)), np.empty(n + 1, dtype=np.int64)
    o = np.ascontiguousarray(o, dtype=float)
    if _gather_clouds(o[:r], o[r:2 * r], ray_directions(size), EYE, n, CLOUD_POINTS, pts, off):
        return pts[:off[-1]], off
    return pack_clouds(object_clouds(o, n, size))


@njit(cache=True)
def _nearest_sq(pts, lo, hi, qx, qy, qz):  # pragma: no cover  (compiled)
    """The least squared distance (dx^2 + dy^2) + dz^2 from q to pts[lo:hi] (sorted by x): a binary search
    for q's x, then outwards while dx^2 alone could still beat the best (exact: the sum of the
    non-negative terms is never below dx^2)."""
    a, b = lo, hi
    while a < b:
        m = (a + b) // 2
        if pts[m, 0] < qx:
            a = m + 1
        else:
            b = m
    best = np.inf
    for m in range(a, hi):
        dx = qx - pts[m, 0]
        if dx * dx > best:
            break
        dy, dz = qy - pts[m, 1], qz - pts[m, 2]
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best = d
    for m in range(a - 1, lo - 1, -1):
        dx = qx - pts[m, 0]
        if dx * dx > best:
            break
        dy, dz = qy - pts[m, 1], qz - pts[m, 2]
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best = d
    return best


@njit(cache=True)
def _hausdorff_kernel(s, depth, seg, pts, off, q, dirs, eye, C, h_miss):  # pragma: no cover  (compiled)
    """likelihood.distances of one state (the definitions there)."""
    n = (s.shape[0] - 3) // 9
    cnt = np.zeros((1, n), dtype=np.int64)
    idx = np.zeros((1, n, q.shape[0]), dtype=np.intp)
    _ranked_pixels_one(seg, q, cnt, idx)
    W = np.empty((1, 2, 8))
    H = 0.0
    for k in range(n):
        seen = cnt[0, k] > 0
        lo, hi = off[k], off[k + 1]
        if hi == lo:
            if seen:
                H = max(H, h_miss)
            continue
        if not seen:
            H = max(H, h_miss)
            continue
        b = 9 * k
        _parts(s, k, s[b], s[b + 1], s[b + 2], W, 0)
        z0 = np.empty(1)
        hz = np.empty(1)
        z0[0] = C[6] if _support(s[b], s[b + 1], C) == 1 else C[7]
        hz[0] = s[b + 6]
        sdf = np.empty((1, hi - lo))
        _sdf_kernel(W[:, :, 0].copy(), W[:, :, 1].copy(), W[:, :, 2].copy(), W[:, :, 3].copy(), W[:, :, 4].copy(),
                    W[:, :, 5].copy(), W[:, :, 6] > 0.5, W[:, :, 7] > 0.5, z0, hz, pts[lo:hi], sdf)
        h1 = 0.0
        for m in range(hi - lo):
            h1 = max(h1, abs(sdf[0, m]))
        best = 0.0
        for m in range(q.shape[0]):
            r = idx[0, k, m]
            d = depth[r]
            bs = _nearest_sq(pts, lo, hi, eye[0] + d * dirs[r, 0], eye[1] + d * dirs[r, 1], eye[2] + d * dirs[r, 2])
            best = max(best, bs)
        H = max(H, max(h1, math.sqrt(best)))
    return H


@njit(cache=True)
def _ranked_pixels_one(seg, q, cnt, idx):  # pragma: no cover  (compiled)
    """likelihood._ranked_pixels of one segmentation (R,)."""
    R = seg.shape[0]
    for r in range(R):
        k = int(seg[r]) - 1
        if k >= 0:
            cnt[0, k] += 1
    for k in range(cnt.shape[1]):
        idx[0, k, :] = R - 1
    seen = np.zeros(cnt.shape[1], dtype=np.int64)
    nxt = np.zeros(cnt.shape[1], dtype=np.int64)
    for r in range(R):
        k = int(seg[r]) - 1
        if k < 0:
            continue
        seen[k] += 1
        while nxt[k] < q.shape[0] and int(math.floor(q[nxt[k]] * (cnt[0, k] - 1))) + 1 == seen[k]:
            idx[0, k, nxt[k]] = r
            nxt[k] += 1


@njit(cache=True)
def _hausdorff_batch_kernel(S, depth, seg, pts, off, q, dirs, eye, C, h_miss, out):  # pragma: no cover  (compiled)
    for b in range(S.shape[0]):
        out[b] = _hausdorff_kernel(S[b], depth[b], seg[b], pts, off, q, dirs, eye, C, h_miss)


_RANKS = np.linspace(0.0, 1.0, RENDER_POINTS)


def hausdorff1(packed: tuple[np.ndarray, np.ndarray], s: np.ndarray, depth: np.ndarray, seg: np.ndarray,
               size: int = IMAGE) -> float:
    """H of ``distances(clouds, s[None], depth[None], seg[None], size)[0]``, bitwise, from ``pack_clouds(clouds)``."""
    pts, off = packed
    return _hausdorff_kernel(s, depth, seg, pts, off, _RANKS, ray_directions(size), EYE, _SCENE, H_MISS)


def hausdorff_batch(packed: tuple[np.ndarray, np.ndarray], S: np.ndarray, depth: np.ndarray, seg: np.ndarray,
                    size: int = IMAGE) -> np.ndarray:
    """H (B,) of ``distances(clouds, S, depth, seg, size)``, bitwise: ``hausdorff1`` of every row in one
    compiled loop (each distinct row once)."""
    S, depth, seg = (np.ascontiguousarray(v, dtype=float) for v in (S, depth, seg))
    rep = distinct_rows(S)
    if rep is not None:
        return hausdorff_batch(packed, S[rep[0]], depth[rep[0]], seg[rep[0]], size)[rep[1]]
    pts, off = packed
    out = np.empty(len(S))
    _hausdorff_batch_kernel(S, depth, seg, pts, off, _RANKS, ray_directions(size), EYE, _SCENE, H_MISS, out)
    return out
