"""The API a game embeds (issue 15): read bodies in batches, interpolate for rendering,
drive kinematic bodies, push bodies with forces and impulses, remove entities at run time.

World mixes this in (`World(GameMixin)`), so every method is a world method:

    ids, x, q = world.body_poses()               # all bodies, row order (ids ascending)
    ids, x, q = world.interpolated_poses(alpha)  # between the last two frames
    world.apply_impulse(teapot, (0, 2e-3, 0))     # momentum += impulse, now
    world.apply_force(teapot, (0, 0.5, 0), point_m=(...))  # during the next frame only
    world.set_kinematic(paddle); world.move_kinematic(paddle, target_m)
    world.despawn(teapot)

Frame hooks (engine/loop.py calls them): `before_frame` keeps the previous poses and turns
kinematic targets into velocities; `after_frame` puts kinematic bodies exactly on their
targets and clears the external force/torque accumulators (body.ext (force, torque),
consumed by the body integrator, systems/rigid.py).
"""
import math

import numpy as np

from .errors import ParameterError
from .rigid import check_quaternion, check_vec3, quat_matrix
from .table import CPU


def before_frame(world):
    """Previous state for interpolation, kinematic targets -> velocities for this frame."""
    body = world.tables["body"]
    g = world.game
    if len(body) == 0:
        g.prev = None
        return
    g.prev = (body.host("entity").copy(), body.host("x").copy(), body.host("q").copy())
    if g.growing:
        grow_step(world)
    if g.targets:
        frame_dt = world.params.solver.frame_dt_s
        x, q, v, w = (_edit(body, k) for k in ("x", "q", "v", "w"))
        for eid, (tx, tq) in g.targets.items():
            row = world.entities[eid].start
            v[row] = (tx - x[row].astype(np.float64)) / frame_dt
            if tq is not None:
                w[row] = quat_angular_velocity(q[row].astype(np.float64), tq, frame_dt)


def after_frame(world):
    g = world.game
    body = world.tables["body"]
    if g.targets:
        x, q = _edit(body, "x"), _edit(body, "q")
        for eid, (tx, tq) in g.targets.items():
            row = world.entities[eid].start
            x[row] = tx
            if tq is not None:
                q[row] = tq
        g.targets.clear()
    if g.forces_dirty:
        _edit(body, "ext")[:] = 0.0
        g.forces_dirty = False


def grow_step(world):
    """Growing bodies (grow_body): frame k of N has the radius (k / N) R of the shape."""
    g, body = world.game, world.tables["body"]
    radius = _edit(body, "radius_m")
    for eid in list(g.growing):
        done, total = g.growing[eid]
        done += 1
        row = world.entities[eid].start
        full = world.shapes[int(body.host("shape")[row])].radius_m
        radius[row] = full * done / total
        if done >= total:
            del g.growing[eid]
        else:
            g.growing[eid] = (done, total)


def quat_angular_velocity(q0, q1, dt_s):
    """The world-frame angular velocity that turns unit quaternion q0 into q1 in dt_s."""
    w0, v0 = q0[0], -q0[1:]
    a0, b = q1[0], q1[1:]
    dq = np.array([a0 * w0 - b @ v0, *(a0 * v0 + w0 * b + np.cross(b, v0))])  # q1 conj(q0)
    if dq[0] < 0:
        dq = -dq  # the short way round
    s = float(np.linalg.norm(dq[1:]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, float(dq[0]))
    return dq[1:] / s * angle / dt_s


def _edit(table, key):
    """The host array of a column, for the host to write (the device copy goes stale)."""
    col = table[key]
    arr = col.on(CPU)
    col.written(CPU)
    return arr


class GameState:
    """What the game API keeps between frames (not physics state: a snapshot leaves out
    prev, keeps targets and forces through the body columns)."""

    def __init__(self):
        self.prev = None          # (entity, x, q) at the start of the last frame
        self.targets = {}         # kinematic body entity -> (x target, q target or None)
        self.forces_dirty = False
        self.growing = {}         # body entity -> (frames done, frames in all): grow_body


class GameMixin:
    # --- lookup -------------------------------------------------------------------------
    def _body_row(self, entity):
        e = self.entities.get(entity) if isinstance(entity, (int, np.integer)) else None
        if e is None:
            raise ParameterError(f"entity {entity!r} does not exist (despawned, or never "
                                 f"made); live entities: {sorted(self.entities)[:20]}")
        if e.kind != "body":
            raise ParameterError(f"entity {entity} is a {e.kind}, not a body")
        return e.start

    # --- read ---------------------------------------------------------------------------
    def body_poses(self):
        """(entity ids, x (n,3), q (n,4)) of every body in row order, float32 copies."""
        b = self.tables["body"]
        return b.host("entity").copy(), b.host("x").copy(), b.host("q").copy()

    def body_velocities(self):
        """(entity ids, v (n,3) m/s, w (n,3) rad/s) of every body, float32 copies."""
        b = self.tables["body"]
        return b.host("entity").copy(), b.host("v").copy(), b.host("w").copy()

    def interpolated_poses(self, alpha):
        """Poses between the start and the end of the last frame, for rendering with the
        alpha tick returned: x = x0 + alpha (x1 - x0), q = normalised lerp (short way).
        Bodies spawned since (no previous pose) are at their current pose."""
        if not (isinstance(alpha, (int, float, np.floating)) and 0.0 <= alpha <= 1.0):
            raise ParameterError(f"alpha must be a number in [0, 1], got {alpha!r}")
        ids, x1, q1 = self.body_poses()
        prev = self.game.prev
        x, q = x1.astype(np.float64), q1.astype(np.float64)
        if prev is None or len(ids) == 0:
            return ids, x1, q1
        pid, px, pq = prev
        rows = np.searchsorted(pid, ids)
        rows = np.minimum(rows, len(pid) - 1)
        had = pid[rows] == ids if len(pid) else np.zeros(len(ids), bool)
        x0, q0 = px[rows].astype(np.float64), pq[rows].astype(np.float64)
        q0 = np.where(((q0 * q).sum(1) < 0)[:, None], -q0, q0)
        xi = x0 + alpha * (x - x0)
        qi = q0 + alpha * (q - q0)
        qi /= np.linalg.norm(qi, axis=1, keepdims=True)
        return ids, np.where(had[:, None], xi, x).astype(np.float32), \
            np.where(had[:, None], qi, q).astype(np.float32)

    def fluid_view(self):
        """The fluid table's host arrays in row order, without a sort or a copy:
        {"x", "v", "id", "entity", "rho"}. Rows are re-sorted by grid cell every substep,
        so a view is valid until the next step; id is the persistent particle id. On CUDA
        the host copies are refreshed first (one transfer per column). Do not write to it."""
        f = self.fluid
        return {k: f.host(k) for k in ("x", "v", "id", "entity", "rho")}

    def body_contacts(self):
        """Per-body broad-phase state of the last substep: {entity: flags} with
        schema.BODY_F (touches the fluid's box), BODY_R (a body's), BODY_S (static)."""
        b = self.tables["body"]
        return dict(zip(b.host("entity").tolist(), b.host("flags").tolist()))

    # --- control ------------------------------------------------------------------------
    def set_body_pose(self, entity, position_m=None, orientation=None):
        """Put a body at position_m (its centre of mass) and/or orientation (unit quaternion
        w, x, y, z), now. Its velocity is kept."""
        row = self._body_row(entity)
        b = self.tables["body"]
        if position_m is not None:
            _edit(b, "x")[row] = check_vec3("position_m", position_m)
        if orientation is not None:
            _edit(b, "q")[row] = check_quaternion(orientation)

    def set_body_velocity(self, entity, velocity_m_s=None, angular_velocity_rad_s=None):
        row = self._body_row(entity)
        b = self.tables["body"]
        if velocity_m_s is not None:
            _edit(b, "v")[row] = check_vec3("velocity_m_s", velocity_m_s)
        if angular_velocity_rad_s is not None:
            _edit(b, "w")[row] = check_vec3("angular_velocity_rad_s", angular_velocity_rad_s)

    def grow_body(self, entity, frames):
        """Grow the body's particle contact radius (DEM and boundary share) from 1/frames
        of its shape's to all of it over the next `frames` frames: a body spawned inside
        fluid or overlapping another body then pushes it aside gently instead of at once
        (the overlap, and with it the spring force, rises frame by frame)."""
        from .params import check_int
        row = self._body_row(entity)
        frames = check_int("grow_frames", frames, 1, 10_000)
        full = self.shapes[int(self.tables["body"].host("shape")[row])].radius_m
        _edit(self.tables["body"], "radius_m")[row] = full / frames
        self.game.growing[entity] = (0, frames)

    def set_kinematic(self, entity, kinematic=True):
        """A kinematic body is driven by the host: the integrator moves it by its own v and
        w (x += dt v, q by w) and ignores forces and gravity; it pushes bodies and fluid by
        its DEM contacts but nothing pushes it. Drive it by set_body_velocity, or by
        move_kinematic (a target pose reached exactly at the end of the next frame)."""
        if not isinstance(kinematic, (bool, np.bool_)):
            raise ParameterError(f"kinematic must be True or False, got {kinematic!r}")
        row = self._body_row(entity)
        _edit(self.tables["body"], "kinematic")[row] = int(kinematic)
        if not kinematic:
            self.game.targets.pop(entity, None)

    def move_kinematic(self, entity, position_m, orientation=None):
        """Target pose of a kinematic body for the end of the next frame: during the frame
        it moves at v = (target - x) / frame_dt_s (w likewise), at its end it is put
        exactly on the target (float32 of it). Its velocity then stays until changed."""
        row = self._body_row(entity)
        if not self.tables["body"].host("kinematic")[row]:
            raise ParameterError(f"body {entity} is not kinematic; call "
                                 "world.set_kinematic(entity) first")
        tq = None if orientation is None else check_quaternion(orientation)
        self.game.targets[entity] = (check_vec3("position_m", position_m), tq)

    def apply_force(self, entity, force_n, point_m=None):
        """Add force_n (N, world frame) at point_m (world; default: the centre of mass) to
        the body's external accumulator: it acts on every substep of the next frame (with
        the torque (point - x) x force), then is cleared."""
        row = self._body_row(entity)
        f = check_vec3("force_n", force_n)
        b = self.tables["body"]
        ext = _edit(b, "ext")
        ext[row, :3] += f
        if point_m is not None:
            arm = check_vec3("point_m", point_m) - b.host("x")[row].astype(np.float64)
            ext[row, 3:] += np.cross(arm, f)
        self.game.forces_dirty = True

    def apply_torque(self, entity, torque_n_m):
        """Add a torque (N m, world frame) for the next frame (cleared after it)."""
        row = self._body_row(entity)
        _edit(self.tables["body"], "ext")[row, 3:] += check_vec3("torque_n_m", torque_n_m)
        self.game.forces_dirty = True

    def apply_impulse(self, entity, impulse_n_s, point_m=None):
        """Change the body's momentum by impulse_n_s (N s, world frame) now: v += J / m,
        and at point_m its angular momentum by (point - x) x J: w += I_w^-1 (r x J)."""
        row = self._body_row(entity)
        j = check_vec3("impulse_n_s", impulse_n_s)
        b = self.tables["body"]
        if b.host("kinematic")[row]:
            raise ParameterError(f"body {entity} is kinematic: impulses do not move it; "
                                 "set its velocity instead")
        m = float(b.host("mass_kg")[row])
        v = _edit(b, "v")
        v[row] = v[row].astype(np.float64) + j / m
        if point_m is not None:
            arm = check_vec3("point_m", point_m) - b.host("x")[row].astype(np.float64)
            self._angular_impulse(row, np.cross(arm, j))

    def apply_angular_impulse(self, entity, angular_impulse_n_m_s):
        """Change the body's angular momentum by angular_impulse (N m s, world frame) now."""
        row = self._body_row(entity)
        self._angular_impulse(row, check_vec3("angular_impulse_n_m_s", angular_impulse_n_m_s))

    def _angular_impulse(self, row, dl):
        b = self.tables["body"]
        rot = quat_matrix(b.host("q")[row])
        inv_world = rot @ b.host("inv_inertia_body")[row].astype(np.float64) @ rot.T
        w = _edit(b, "w")
        w[row] = w[row].astype(np.float64) + inv_world @ dl
