"""MuJoCo as the world and the referee of object fetching (PGP slides 2, 17, 20-22; docs/fetching.md): physics, CPU ray casting, no OpenGL.

``MujocoWorld(model, s)`` builds a MuJoCo scene (an MJCF string) of the same shelf, back plate, goal
platform, floor and objects as the analytic state ``s`` (:mod:`selflearn.envs.fetch.scene`):
every object is a free body (box, vertical cylinder, or an L-shape of two boxes) with its origin at its
centre of mass. The analytic model is *not* consulted while executing:

* ``observe(rng)``: the camera's depth and segmentation from ``mj_multiRay`` (one call for all rays from
  the eye; the geom hit gives the object id, an occluded object gets no pixel) plus N(0, 0.1 mm) depth
  noise, and the grasp flag; the same layout as the analytic observation.
* ``execute(a, rng)``: PICK casts a ray straight down at (x, y); the action is feasible when the first
  geom hit belongs to an object and faces up (normal z > 0.9). The object is then driven kinematically
  (its free joint set along the path at 0.5 m/s, its mass and inertia ``DRAG_HEAVY`` times its own so that
  it pushes what it meets instead of sinking into it, the rest simulated) 1 cm up and out along -x until it
  clears the shelf front, then lifted away (parked out of the scene), and the scene settles for 0.6 s.
  PLACE puts the held object at (x, y) with its yaw turned by dyaw, 3 mm above the surface under its
  centre; it is infeasible when it then penetrates another object or the back plate by more than
  2 mm, else the scene settles for 0.6 s. An object whose centre of mass ends below z = 0.2 has fallen.
* ``state()``: the analytic state read back from MuJoCo (poses, fallen flags, held object, status and
  failure kind by the reference's rules), so the episode continues from what physics did. A held
  object is reported at the pose it had when picked (its last placement, if any) and a fallen one at
  its pose before the action that knocked it, as the analytic state keeps them.

``check_agreement(domain, pairs, seed)`` is the referee: ``sample_pairs`` draws (state, action) pairs
(states reached by the domain's random policy from sampled problems; actions of ``PAIR_KINDS``: the
random policy's, PICKs on the target's top face, PICKs near a top face's edge, PLACEs next to another
object), each is stepped by the analytic model and by MuJoCo, and the model is scored per outcome
class (``CLASSES``, ``classes_of``: precision, recall and false-positive rate, ``confusion_scores``),
on the agreement of all classes and of (feasible, fell, success), and on the share of MuJoCo images
that the model's predicted state explains with a likelihood below ``UNEXPLAINED``.
``mj_multiRay`` takes a ``normal`` argument in mujoco 4 and none in 3.x: :func:`multi_ray` wraps the call.
"""

from __future__ import annotations

import inspect
import math
from contextlib import contextmanager
from typing import Any

import numpy as np

from selflearn.core.errors import UserError
from selflearn.envs.fetch.camera import DEPTH_NOISE, EYE, MAX_DEPTH, ray_directions
from selflearn.envs.fetch.geometry import half_width, local_parts, world_parts
from selflearn.envs.fetch.guide import policy_action
from selflearn.envs.fetch.scene import (BACK_THICK, BACK_TOP, DYAW_HALF, FAILURE, FAIL_FELL, FAIL_INFEASIBLE,
                                        FAIL_NONTARGET_GOAL, FAIL_RASH, FALLEN, FALL_Z, GOAL_C, GOAL_HALF, GOAL_TOP,
                                        LIFT, P3, PICK, PLACE, RUNNING, R_FAILURE, R_STEP, R_SUCCESS, SHELF_TOP, SHELF_X0,
                                        SHELF_X1, SHELF_Y, SUCCESS, X, Y, YAW, base_z, global_fields, in_goal,
                                        objects, support_of, wrap)
from selflearn.envs.fetch.transition import transition

TIMESTEP = 0.002
DRAG_SPEED = 0.5
SETTLE_SECONDS = 0.6
PLACE_CLEARANCE = 0.003
PENETRATION = 0.002
FRICTION = 0.6
PARK = (-2.0, 0.0, 0.2)
DRAG_HEAVY = 1000.0   # a dragged object's mass and inertia are this many times its own while driven (_heavy)


def _mujoco():
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise UserError("the MuJoCo world needs the 'mujoco' package (pip install 'mujoco>=4.0.1,<5')") from exc
    return mujoco


def multi_ray(m, d, pnt: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distances (n,), geom ids (n,)) of rays from ``pnt`` along unit rows of ``vec``; -1 / -1 on a miss.

    One wrapper for the binding's two signatures (mujoco >= 4 takes a ``normal`` output before ``nray``).
    """
    mujoco = _mujoco()
    n = len(vec)
    geomid = np.zeros(n, dtype=np.int32)
    dist = np.zeros(n, dtype=np.float64)
    flat = np.ascontiguousarray(vec, dtype=np.float64).reshape(-1)
    p = np.asarray(pnt, dtype=np.float64)
    if _has_normal():
        mujoco.mj_multiRay(m, d, p, flat, None, 1, -1, geomid, dist, None, n, MAX_DEPTH)
    else:  # mujoco 3.x
        mujoco.mj_multiRay(m, d, p, flat, None, 1, -1, geomid, dist, n, MAX_DEPTH)
    return dist, geomid


_NORMAL: list[bool] = []


def _has_normal() -> bool:
    if not _NORMAL:
        doc = _mujoco().mj_multiRay.__doc__ or ""
        try:
            names = list(inspect.signature(_mujoco().mj_multiRay).parameters)
        except (TypeError, ValueError):
            names = []
        _NORMAL.append("normal" in names or "normal:" in doc)
    return _NORMAL[0]


def scene_xml(s: np.ndarray) -> str:
    """The MJCF of a fetch state: static shelf, back plate, goal platform, floor; one free body per object."""
    s = np.asarray(s, dtype=float)
    O, G = objects(s), global_fields(s)
    held = int(G[0])
    cx = (SHELF_X0 + SHELF_X1) / 2
    hx = (SHELF_X1 - SHELF_X0) / 2
    parts = local_parts(O[None])[0]
    bodies = []
    for k in range(len(O)):
        o = O[k]
        hz = o[P3]
        if k == held:
            pos = (PARK[0], PARK[1] + 0.5 * k, PARK[2])
        else:
            zb = float(base_z(np.array(o[X]), np.array(o[Y])))
            pos = (o[X], o[Y], zb + hz if o[FALLEN] < 0.5 else hz)
        if o[FALLEN] > 0.5 and k != held:
            pos = (PARK[0] + 1.0, PARK[1] + 0.5 * k, hz)
        geoms = []
        for j in range(2):
            lx, ly, phx, phy, cyl, valid = parts[k, j]
            if valid < 0.5:
                continue
            if cyl > 0.5:
                geoms.append(f'<geom name="obj{k}_{j}" type="cylinder" size="{phx:.5f} {hz:.5f}" pos="{lx:.5f} {ly:.5f} 0"/>')
            else:
                geoms.append(f'<geom name="obj{k}_{j}" type="box" size="{phx:.5f} {phy:.5f} {hz:.5f}" pos="{lx:.5f} {ly:.5f} 0"/>')
        yaw = o[YAW]
        bodies.append(f'<body name="obj{k}" pos="{pos[0]:.5f} {pos[1]:.5f} {pos[2]:.5f}" euler="0 0 {yaw:.6f}">'
                      f'<freejoint name="free{k}"/>{"".join(geoms)}</body>')
    gx, gy = GOAL_C
    return f"""<mujoco model="fetch">
  <option timestep="{TIMESTEP}" gravity="0 0 -9.81"/>
  <compiler angle="radian"/>
  <default><geom friction="{FRICTION} 0.005 0.0001" density="500" condim="3"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1"/>
    <geom name="shelf" type="box" size="{hx:.5f} {SHELF_Y:.5f} {SHELF_TOP / 2:.5f}" pos="{cx:.5f} 0 {SHELF_TOP / 2:.5f}"/>
    <geom name="back" type="box" size="{BACK_THICK / 2:.5f} {SHELF_Y:.5f} {BACK_TOP / 2:.5f}"
          pos="{SHELF_X1 + BACK_THICK / 2:.5f} 0 {BACK_TOP / 2:.5f}"/>
    <geom name="goal" type="box" size="{GOAL_HALF:.5f} {GOAL_HALF:.5f} {GOAL_TOP / 2:.5f}" pos="{gx} {gy} {GOAL_TOP / 2:.5f}"/>
    {''.join(bodies)}
  </worldbody>
</mujoco>"""


def load_scene(xml: str):
    """(MjModel, MjData) of an MJCF string; a scene that fails to load is one UserError line."""
    mujoco = _mujoco()
    try:
        m = mujoco.MjModel.from_xml_string(xml)
    except Exception as exc:  # noqa: BLE001 - MuJoCo raises ValueError with a multi-line message
        first = str(exc).strip().splitlines()
        raise UserError(f"the MuJoCo scene failed to load: {' '.join(first[:2])}") from None
    return m, mujoco.MjData(m)


class MujocoWorld:
    """The executed world of one fetch episode (see the module docstring)."""

    def __init__(self, model: Any, s: np.ndarray):
        self.model = model
        self.n = model.n_objects
        s = np.asarray(s, dtype=float)
        self.template = s.copy()
        self.m, self.d = load_scene(scene_xml(s))
        mujoco = _mujoco()
        mujoco.mj_forward(self.m, self.d)
        self.body = [mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, f"obj{k}") for k in range(self.n)]
        self.qadr = [int(self.m.jnt_qposadr[self.m.body_jntadr[b]]) for b in self.body]
        self.vadr = [int(self.m.jnt_dofadr[self.m.body_jntadr[b]]) for b in self.body]
        self.geom_obj = np.full(self.m.ngeom, -1)
        for g in range(self.m.ngeom):
            b = int(self.m.geom_bodyid[g])
            if b in self.body:
                self.geom_obj[g] = self.body.index(b)
        self.back_geom = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_GEOM, "back")
        self.held = int(global_fields(s)[0])
        self.status, self.failure = int(global_fields(s)[1]), int(global_fields(s)[2])
        self.fallen = objects(s)[:, FALLEN] > 0.5
        # (x, y, yaw) of every object as the analytic state keeps it for one not on a support: a held
        # object's pose when picked (or last placed), a fallen one's when last on a support
        self.last = objects(s)[:, [X, Y, YAW]].copy()
        self.rays = ray_directions(model.image)

    # ---- sensing ------------------------------------------------------------------------------------
    def observe(self, rng: np.random.Generator | None) -> np.ndarray:
        dist, geom = multi_ray(self.m, self.d, EYE, self.rays)
        depth = np.where(dist < 0, MAX_DEPTH, np.minimum(dist, MAX_DEPTH))
        obj = np.where(geom >= 0, self.geom_obj[np.maximum(geom, 0)], -1)
        seg = np.where((obj >= 0) & (dist >= 0), obj + 1, 0).astype(float)
        if rng is not None:
            depth = np.minimum(depth + DEPTH_NOISE * rng.standard_normal(depth.shape), MAX_DEPTH)
        return np.concatenate([depth, seg, [1.0 if self.held >= 0 else 0.0]])

    # ---- poses --------------------------------------------------------------------------------------
    def _pose(self, k: int) -> tuple[np.ndarray, float]:
        q = self.d.qpos[self.qadr[k]:self.qadr[k] + 7]
        w, x, y, z = q[3:]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return q[:3].copy(), yaw

    def _set_pose(self, k: int, pos, yaw: float, vel=(0.0, 0.0, 0.0)) -> None:
        a, v = self.qadr[k], self.vadr[k]
        self.d.qpos[a:a + 3] = pos
        self.d.qpos[a + 3:a + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self.d.qvel[v:v + 6] = (*vel, 0.0, 0.0, 0.0)

    def _settle(self, seconds: float, hold: int | None = None) -> None:
        mujoco = _mujoco()
        steps = int(round(seconds / TIMESTEP))
        parked = [k for k in range(self.n) if k == self.held or self.fallen[k]]
        if not parked:
            mujoco.mj_step(self.m, self.d, steps)
            return
        keep = {k: self.d.qpos[self.qadr[k]:self.qadr[k] + 7].copy() for k in parked}
        for _ in range(steps // 10):
            mujoco.mj_step(self.m, self.d, 10)
            for k, q in keep.items():             # parked objects stay where they are
                self.d.qpos[self.qadr[k]:self.qadr[k] + 7] = q
                self.d.qvel[self.vadr[k]:self.vadr[k] + 6] = 0.0

    def _update_fallen(self, placed: int | None = None) -> None:
        """An object has fallen when its centre of mass is below z = 0.2, or when it left the shelf
        without being placed (pushed off the front, it may land on the goal platform)."""
        for k in range(self.n):
            if k != self.held and not self.fallen[k]:
                pos = self._pose(k)[0]
                if pos[2] < FALL_Z:
                    self.fallen[k] = True
                elif k != placed and self._support[k] == 0 and int(support_of(np.array(pos[0]), np.array(pos[1]))) != 0:
                    self.fallen[k] = True

    def _penetrates(self, k: int) -> bool:
        mujoco = _mujoco()
        mujoco.mj_forward(self.m, self.d)
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            a, b = self.geom_obj[c.geom1], self.geom_obj[c.geom2]
            if k not in (a, b) or c.dist > -PENETRATION:
                continue
            other = b if a == k else a
            if other >= 0 or self.back_geom in (c.geom1, c.geom2):
                return True
        return False

    # ---- acting -------------------------------------------------------------------------------------
    def execute(self, a: np.ndarray, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """Apply action a with physics -> (state read back, observation, reward, terminal)."""
        a = np.asarray(a, dtype=float)
        if self.status != RUNNING:
            return self.state(), self.observe(rng), 0.0, True
        before = self.fallen.copy()
        for k in range(self.n):
            if k != self.held and not self.fallen[k]:
                pos, yaw = self._pose(k)
                self.last[k] = (pos[0], pos[1], yaw)
        self._support = [int(support_of(np.array(self._pose(k)[0][0]), np.array(self._pose(k)[0][1])))
                         if k != self.held else -2 for k in range(self.n)]
        placed = self.held if a[0] >= 0.5 else None
        infeasible = False
        rash = False
        place = a[0] >= 0.5
        if place != (self.held >= 0):
            infeasible = True
        elif not place:
            k = self._suction_target(float(a[1]), float(a[2]))
            if k is None:
                infeasible = True
            else:
                self._drag_out(k)
                rash = k == 0
        else:
            infeasible = not self._place(float(a[1]), float(a[2]), float(a[3]))
        self._update_fallen(placed)
        fell = bool((self.fallen & ~before).any())
        O = objects(self.state())
        goal = [k for k in range(self.n) if k != self.held and not self.fallen[k]
                and bool(in_goal(np.array(O[k, X]), np.array(O[k, Y])))]
        others_goal = any(k != 0 for k in goal)
        if infeasible or fell or others_goal:
            self.status = FAILURE
            self.failure = (FAIL_INFEASIBLE if infeasible else FAIL_RASH if (fell and rash)
                            else FAIL_FELL if fell else FAIL_NONTARGET_GOAL)
            r = R_FAILURE
        elif 0 in goal:
            self.status, r = SUCCESS, R_SUCCESS
        else:
            r = R_STEP
        return self.state(), self.observe(rng), float(r), self.status != RUNNING

    def _suction_target(self, x: float, y: float) -> int | None:
        mujoco = _mujoco()
        gid = np.zeros(1, dtype=np.int32)
        normal = np.zeros(3)
        dist = mujoco.mj_ray(self.m, self.d, np.array([x, y, 1.5]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid, normal)
        if dist < 0 or gid[0] < 0:
            return None
        k = int(self.geom_obj[gid[0]])
        if k < 0 or normal[2] < 0.9:
            return None
        return k

    def _drag_out(self, k: int) -> None:
        """Drive object k kinematically: up by LIFT, then along -x until its footprint clears the shelf
        front (objects on the goal platform are lifted straight away); then park it and settle."""
        mujoco = _mujoco()
        pos, yaw = self._pose(k)
        on_shelf = pos[0] >= SHELF_X0
        if on_shelf:
            reach = float(np.max(np.abs(local_parts(objects(self.template)[k][None, None])[0, 0, :, :2]).sum(-1)
                                 + local_parts(objects(self.template)[k][None, None])[0, 0, :, 2:4].max(-1)))
            end_x = SHELF_X0 - reach - 0.02
            z = pos[2] + LIFT
            step = DRAG_SPEED * TIMESTEP
            n_lift = max(int(LIFT / step), 1)
            path = [np.array([pos[0], pos[1], pos[2] + LIFT * (i + 1) / n_lift]) for i in range(n_lift)]
            n_pull = max(int((pos[0] - end_x) / step), 1)
            path += [np.array([pos[0] - (pos[0] - end_x) * (i + 1) / n_pull, pos[1], z]) for i in range(n_pull)]
            vel = (-DRAG_SPEED, 0.0, 0.0)
            with self._heavy(k):
                for p in path:
                    self._set_pose(k, p, yaw, vel)
                    mujoco.mj_step(self.m, self.d, 1)
        self.held = k
        self._set_pose(k, (PARK[0], PARK[1] + 0.5 * k, PARK[2]), yaw)
        self._settle(SETTLE_SECONDS)

    @contextmanager
    def _heavy(self, k: int):
        """Object k weighs ``DRAG_HEAVY`` times its mass and inertia while it is driven: the contact solver
        moves a free body's pose as its inertia allows, so a dragged object of its own (small) mass pushed
        with a force of a few newtons and sank up to 7 cm into a heavier one before it moved (a small
        cylinder passed through a large one); driven, it must push whatever it meets (penetration then
        stays within about 3 mm). The model's derived constants follow (``mj_setConst``, on scratch data)."""
        mujoco = _mujoco()
        b = self.body[k]
        mass, inertia = float(self.m.body_mass[b]), self.m.body_inertia[b].copy()
        scratch = mujoco.MjData(self.m)
        self.m.body_mass[b], self.m.body_inertia[b] = mass * DRAG_HEAVY, inertia * DRAG_HEAVY
        mujoco.mj_setConst(self.m, scratch)
        try:
            yield
        finally:
            self.m.body_mass[b], self.m.body_inertia[b] = mass, inertia
            mujoco.mj_setConst(self.m, scratch)

    def _place(self, x: float, y: float, dyaw: float) -> bool:
        k = self.held
        _, yaw = self._pose(k)
        yaw = float(wrap(np.array(yaw + dyaw)))
        hz = objects(self.template)[k, P3]
        zb = float(base_z(np.array(x), np.array(y)))
        saved_q, saved_v = self.d.qpos.copy(), self.d.qvel.copy()
        self._set_pose(k, (x, y, zb + hz + PLACE_CLEARANCE), yaw)
        if self._penetrates(k):
            self.d.qpos[:], self.d.qvel[:] = saved_q, saved_v
            _mujoco().mj_forward(self.m, self.d)
            return False
        self.held = -1
        self.last[k] = (x, y, yaw)
        self._settle(SETTLE_SECONDS)
        return True

    # ---- the analytic view --------------------------------------------------------------------------
    def state(self) -> np.ndarray:
        s = self.template.copy()
        O, G = objects(s), global_fields(s)
        for k in range(self.n):
            if k == self.held or self.fallen[k]:
                O[k, X], O[k, Y], O[k, YAW] = self.last[k]
                continue
            pos, yaw = self._pose(k)
            O[k, X], O[k, Y], O[k, YAW] = pos[0], pos[1], yaw
        O[:, FALLEN] = self.fallen.astype(float)
        G[:] = (self.held, self.status, self.failure)
        return s


# ---- the referee --------------------------------------------------------------------------------------
#: the outcome classes the referee scores the model on (one yes/no each per (state, action) pair)
CLASSES = ("feasible", "fell", "rash fetch", "success", "non-target in goal", "bystander moved",
           "bystander moved by a PICK")
#: what counts as a moved bystander (metres of centre displacement)
MOVED = 0.01
#: the kinds of sampled pairs and their shares: the random policy's (as the planner's rollouts), PICKs
#: on the target's top face, PICKs near a top face's edge, PLACEs with the held object next to another
PAIR_KINDS = {"policy": 0.4, "target pick": 0.2, "edge pick": 0.2, "place next to": 0.2}
#: the likelihood below which an image counts as unexplained by the model's prediction
UNEXPLAINED = 1e-5


def outcome_of(s: np.ndarray) -> tuple[bool, bool, bool]:
    """(feasible, fell, success) of a state after one action."""
    G = global_fields(s)
    fail = int(G[2])
    return fail != FAIL_INFEASIBLE, fail in (FAIL_FELL, FAIL_RASH), int(G[1]) == SUCCESS


def classes_of(s: np.ndarray, a: np.ndarray, sp: np.ndarray) -> dict[str, bool]:
    """The outcome classes (``CLASSES``) of one step s -a-> sp. A bystander is an object other than the
    one picked or placed that is on a support before and after; it moved when its centre did by more
    than ``MOVED``. "bystander moved by a PICK" is the same class on PICK pairs only (a dragged object
    pushing what it meets, the displacement the issue scores), PLACE pairs counting as no."""
    G, Gp = global_fields(s), global_fields(sp)
    O, Op = objects(s), objects(sp)
    fail = int(Gp[2]) if int(Gp[1]) == FAILURE else 0
    actor = int(Gp[0]) if a[0] < 0.5 else int(G[0])
    idx = np.arange(len(O))
    by = (idx != actor) & (idx != int(G[0])) & (idx != int(Gp[0])) & (O[:, FALLEN] < 0.5) & (Op[:, FALLEN] < 0.5)
    d = np.hypot(Op[:, X] - O[:, X], Op[:, Y] - O[:, Y])
    feasible = fail != FAIL_INFEASIBLE
    return {"feasible": feasible, "fell": fail in (FAIL_FELL, FAIL_RASH), "rash fetch": fail == FAIL_RASH,
            "success": int(Gp[1]) == SUCCESS, "non-target in goal": fail == FAIL_NONTARGET_GOAL,
            "bystander moved": bool(feasible and (by & (d > MOVED)).any()),
            "bystander moved by a PICK": bool(a[0] < 0.5 and feasible and (by & (d > MOVED)).any())}


def confusion_scores(pred: np.ndarray, true: np.ndarray) -> dict[str, Any]:
    """Counts and scores of yes/no predictions against the referee's answers: tp, fp, fn, tn, precision
    tp / (tp + fp), recall tp / (tp + fn), false-positive rate fp / (fp + tn) (None where undefined)."""
    pred, true = np.asarray(pred, dtype=bool), np.asarray(true, dtype=bool)
    tp, fp = int((pred & true).sum()), int((pred & ~true).sum())
    fn, tn = int((~pred & true).sum()), int((~pred & ~true).sum())
    div = lambda a, b: a / b if b else None  # noqa: E731
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn, "precision": div(tp, tp + fp), "recall": div(tp, tp + fn),
            "false_positive_rate": div(fp, fp + tn)}


def _support(P: dict[str, np.ndarray], nx: float, ny: float) -> float:
    """Support function of one object's parts (arrays (2,)) about its centre of mass along (nx, ny)."""
    hw = half_width(P, np.array([nx]), np.array([ny]))[..., 0]
    return float(np.where(P["valid"], P["cx"] * nx + P["cy"] * ny + hw, -np.inf).max())


def _face_pick(s: np.ndarray, k: int, rng: np.random.Generator, edge: bool = False) -> np.ndarray:
    """PICK at a uniform point of object k's top face (by area), or (``edge``) at a point within a few
    millimetres of an edge of it (from 8 mm inside to 4 mm outside)."""
    P = world_parts(objects(s)[k][None, None])
    parts = [j for j in range(2) if P["valid"][0, 0, j]]
    area = np.array([(math.pi if P["cyl"][0, 0, j] else 4.0) * P["hx"][0, 0, j] * P["hy"][0, 0, j] for j in parts])
    j = parts[int(rng.choice(len(parts), p=area / area.sum()))]
    hx, hy = P["hx"][0, 0, j], P["hy"][0, 0, j]
    d = rng.uniform(-0.008, 0.004)
    if P["cyl"][0, 0, j]:
        th = rng.uniform(-math.pi, math.pi)
        r = hx + d if edge else hx * math.sqrt(rng.random())
        lx, ly = r * math.cos(th), r * math.sin(th)
    elif not edge:
        lx, ly = hx * rng.uniform(-1, 1), hy * rng.uniform(-1, 1)
    elif rng.random() < 0.5:
        lx, ly = rng.choice((-1, 1)) * (hx + d), hy * rng.uniform(-1, 1)
    else:
        lx, ly = hx * rng.uniform(-1, 1), rng.choice((-1, 1)) * (hy + d)
    c, sn = P["c"][0, 0, j], P["s"][0, 0, j]
    return np.array([PICK, P["cx"][0, 0, j] + c * lx - sn * ly, P["cy"][0, 0, j] + sn * lx + c * ly, 0.0])


def _place_next_to(s: np.ndarray, b: int, rng: np.random.Generator) -> np.ndarray:
    """PLACE of the held object with a random turn so that its footprint comes within -5 .. +20 mm
    (along a random direction) of object b's."""
    O = objects(s)
    h = int(global_fields(s)[0])
    dyaw = rng.uniform(-DYAW_HALF, DYAW_HALF)
    zero = np.zeros((1, 1))
    Pb = {key: v[0, 0] for key, v in world_parts(O[b][None, None], zero, zero).items()}
    Ph = {key: v[0, 0] for key, v in world_parts(O[h][None, None], zero, zero,
                                                  np.array([[O[h, YAW] + dyaw]])).items()}
    th = rng.uniform(-math.pi, math.pi)
    nx, ny = math.cos(th), math.sin(th)
    dist = _support(Pb, nx, ny) + _support(Ph, -nx, -ny) + rng.uniform(-0.005, 0.02)
    return np.array([PLACE, O[b, X] + dist * nx, O[b, Y] + dist * ny, dyaw])


def _walk(domain: Any, rng: np.random.Generator) -> tuple[Any, np.ndarray]:
    """A sampled problem and a running state 0-3 random policy steps from it."""
    model, s = domain.sample_problem(rng)
    for _ in range(int(rng.integers(0, 4))):
        a = policy_action(s, rng)
        sp, _ = transition(s[None], a[None])
        if global_fields(sp[0])[1] != RUNNING:
            break
        s = sp[0]
    return model, s


def _hand(s: np.ndarray, want_held: bool, rng: np.random.Generator) -> np.ndarray | None:
    """s with the hand emptied (a random PLACE) or filled (a random PICK of a non-target), by the
    analytic model, if that keeps the episode running; else None."""
    for _ in range(20):
        if (global_fields(s)[0] >= 0) == want_held:
            return s
        if want_held:
            O = objects(s)
            choices = np.flatnonzero(O[:, FALLEN] < 0.5)
            choices = choices[choices != 0]
            if not len(choices):
                return None
            a = _face_pick(s, int(choices[int(rng.integers(len(choices)))]), rng)
        else:
            a = policy_action(s, rng)
        sp, _ = transition(s[None], a[None])
        if global_fields(sp[0])[1] == RUNNING:
            return sp[0]
    return None


def sample_pairs(domain: Any, pairs: int, seed: int, kinds: dict[str, float] | None = None
                 ) -> list[tuple[Any, np.ndarray, np.ndarray, str]]:
    """``pairs`` (model, state, action, kind): states reached by 0-3 random policy steps from sampled
    problems (running ones only); the action by ``kind``, drawn with the shares of ``kinds`` (default
    ``PAIR_KINDS``): "policy" the domain's random policy, "target pick" a PICK at a uniform point of the
    target's top face (hand emptied first), "edge pick" a PICK near an edge of a present object's top
    face, "place next to" a PLACE of the held object (a non-target picked first) next to another one."""
    kinds = dict(PAIR_KINDS if kinds is None else kinds)
    names, shares = list(kinds), np.array(list(kinds.values()), dtype=float)
    rng = np.random.default_rng(seed)
    out: list[tuple[Any, np.ndarray, np.ndarray, str]] = []
    while len(out) < pairs:
        kind = names[int(rng.choice(len(names), p=shares / shares.sum()))]
        model, s = _walk(domain, rng)
        if kind == "policy":
            out.append((model, s, policy_action(s, rng), kind))
            continue
        s = _hand(s, kind == "place next to", rng)
        if s is None:
            continue
        O = objects(s)
        present = np.flatnonzero((O[:, FALLEN] < 0.5) & (np.arange(len(O)) != int(global_fields(s)[0])))
        if kind == "target pick":
            if O[0, FALLEN] > 0.5:
                continue
            a = _face_pick(s, 0, rng)
        elif kind == "edge pick":
            if not len(present):
                continue
            a = _face_pick(s, int(present[int(rng.integers(len(present)))]), rng, edge=True)
        else:
            if not len(present):
                continue
            a = _place_next_to(s, int(present[int(rng.integers(len(present)))]), rng)
        out.append((model, s, a, kind))
    return out


def check_agreement(domain: Any, pairs: int = 1000, seed: int = 0, progress=None,
                    kinds: dict[str, float] | None = None) -> dict[str, Any]:
    """Analytic model vs MuJoCo on ``pairs`` (state, action) pairs of ``sample_pairs``: per outcome class
    (``CLASSES``) the model's confusion counts, precision and recall against MuJoCo (overall and per
    pair kind), the agreement on all classes at once and on (feasible, fell, success), each
    disagreement of that triple counted, and the share of MuJoCo images whose likelihood under the
    model's predicted state is below ``UNEXPLAINED``."""
    import time

    from selflearn.envs.fetch.likelihood import log_likelihood

    names = ("feasible", "fell", "success")
    counts: dict[str, int] = {}
    triple = 0
    seconds = 0.0
    per_field = dict.fromkeys(names, 0)
    samples = sample_pairs(domain, pairs, seed, kinds)
    obs_rng = np.random.default_rng([seed, 1])
    pred = {c: [] for c in CLASSES}
    true = {c: [] for c in CLASSES}
    kind_of: list[str] = []
    unexplained: list[bool] = []
    for i, (model, s, a, kind) in enumerate(samples):
        sp, _ = transition(s[None], a[None])
        ana = outcome_of(sp[0])
        t0 = time.perf_counter()
        world = MujocoWorld(model, s)
        sm, om, _, _ = world.execute(a, obs_rng)
        seconds += time.perf_counter() - t0
        muj = outcome_of(sm)
        ca, cm = classes_of(s, a, sp[0]), classes_of(s, a, sm)
        for c in CLASSES:
            pred[c].append(ca[c])
            true[c].append(cm[c])
        kind_of.append(kind)
        unexplained.append(bool(log_likelihood(om, sp, model.image)[0] < math.log(UNEXPLAINED)))
        if ana == muj:
            triple += 1
        for name, x, y in zip(names, ana, muj):
            if x == y:
                per_field[name] += 1
            else:
                key = f"{name}: analytic {'yes' if x else 'no'}, mujoco {'yes' if y else 'no'}"
                counts[key] = counts.get(key, 0) + 1
        if progress is not None:
            progress(i + 1)
    P = {c: np.array(v) for c, v in pred.items()}
    T = {c: np.array(v) for c, v in true.items()}
    K = np.array(kind_of)
    all_agree = np.all([P[c] == T[c] for c in CLASSES], axis=0)
    by_kind = {}
    for kind in dict.fromkeys(kind_of):
        m = K == kind
        by_kind[kind] = {"pairs": int(m.sum()), "agreement": float(all_agree[m].mean()),
                         "unexplained_images": float(np.mean(np.array(unexplained)[m])),
                         "classes": {c: confusion_scores(P[c][m], T[c][m]) for c in CLASSES}}
    return {"domain": domain.name, "pairs": pairs, "seed": seed, "agreement": float(all_agree.mean()),
            "agreement_feasible_fell_success": triple / pairs,
            "per_field": {k: v / pairs for k, v in per_field.items()},
            "classes": {c: confusion_scores(P[c], T[c]) for c in CLASSES},
            "unexplained_images": float(np.mean(unexplained)), "by_kind": by_kind,
            "disagreements": dict(sorted(counts.items())), "mujoco_seconds_per_pair": seconds / pairs}


def mujoco_version() -> str:
    return _mujoco().__version__
