"""Rigid-body systems (paper sections 5.3 and 5.5).

transform_bodies: for the flagged bodies only (the broad phase's compacted list), each
particle's world position x = x_com + R(q) offset and velocity v = v_com + w x (R offset).

integrate_bodies: semi-implicit Euler for every body, flagged or not:
    F = F_contact + F_ext, tau = tau_contact + tau_ext  (ext: the host's apply_force/torque)
    v += dt (F / m + g);  x += dt v
    L = I_w w + dt tau                 with I_w = R I_body R^T
    q += dt/2 (0, I_w^-1 L) q;  q /= |q|
    w = I_w'^-1 L                      with the new orientation: a torque-free body keeps L
                                       exactly and precesses
A kinematic body (body.kinematic = 1, host-driven) keeps its v and w: x += dt v and q
steps by w; forces and gravity do not act on it.
Per-step constants travel as one float32 array [dt, gx, gy, gz].
"""
import math

import numpy as np
from numba import prange

from .integrate import S_DT, S_GX, S_GY, S_GZ, step_constants
from .jit import CPU_KERNEL, CPU_SERIAL, for_target

# Below this much work a prange launch (thread wake-up) costs more than the loop itself,
# above all on a small or busy machine: the same kernel source runs compiled serially.
SERIAL_BELOW = 4096


def build(jit):
    one, two, half = np.float32(1.0), np.float32(2.0), np.float32(0.5)

    @jit
    def quat_rotate(q0, q1, q2, q3, x, y, z):
        """R(q) (x, y, z) for a unit quaternion (w=q0, x=q1, y=q2, z=q3)."""
        # t = 2 (qv x v); v' = v + w t + qv x t
        tx = two * (q2 * z - q3 * y)
        ty = two * (q3 * x - q1 * z)
        tz = two * (q1 * y - q2 * x)
        return (x + q0 * tx + (q2 * tz - q3 * ty),
                y + q0 * ty + (q3 * tx - q1 * tz),
                z + q0 * tz + (q1 * ty - q2 * tx))

    @jit
    def quat_unrotate(q0, q1, q2, q3, x, y, z):
        """R(q)^T (x, y, z)."""
        return quat_rotate(q0, -q1, -q2, -q3, x, y, z)

    @jit
    def mat3_vec(m, b, x, y, z):
        """m[b] (3x3) times (x, y, z)."""
        return (m[b, 0, 0] * x + m[b, 0, 1] * y + m[b, 0, 2] * z,
                m[b, 1, 0] * x + m[b, 1, 1] * y + m[b, 1, 2] * z,
                m[b, 2, 0] * x + m[b, 2, 1] * y + m[b, 2, 2] * z)

    @jit
    def quat_step(q0, q1, q2, q3, wx, wy, wz, dt):
        """q + dt/2 (0, w) q, renormalised."""
        h = half * dt
        n0 = q0 + h * (-wx * q1 - wy * q2 - wz * q3)
        n1 = q1 + h * (wx * q0 + wy * q3 - wz * q2)
        n2 = q2 + h * (wy * q0 + wz * q1 - wx * q3)
        n3 = q3 + h * (wz * q0 + wx * q2 - wy * q1)
        inv = one / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
        return n0 * inv, n1 * inv, n2 * inv, n3 * inv

    @jit
    def transform_at(p, b, bx, bq, bv, bw, offset):
        """World position and velocity of particle p of body b (6 values)."""
        q0, q1, q2, q3 = bq[b, 0], bq[b, 1], bq[b, 2], bq[b, 3]
        wx, wy, wz = bw[b, 0], bw[b, 1], bw[b, 2]
        rx, ry, rz = quat_rotate(q0, q1, q2, q3, offset[p, 0], offset[p, 1], offset[p, 2])
        return (bx[b, 0] + rx, bx[b, 1] + ry, bx[b, 2] + rz,
                bv[b, 0] + (wy * rz - wz * ry), bv[b, 1] + (wz * rx - wx * rz),
                bv[b, 2] + (wx * ry - wy * rx))

    @jit
    def integrate_body_at(b, x, q, v, w, mass, inertia, inv_inertia, force, torque, ext,
                          kinematic, s):
        """Body b one step on: new x (3), q (4), v (3), w (3) as 13 values. ext[b] holds
        the external force (0:3) and torque (3:6) of the frame."""
        dt = s[S_DT]  # s: the step constants (integrate.pack_step)
        q0, q1, q2, q3 = q[b, 0], q[b, 1], q[b, 2], q[b, 3]
        if kinematic[b] != 0:  # host-driven: its own v and w, no force, no gravity
            q0, q1, q2, q3 = quat_step(q0, q1, q2, q3, w[b, 0], w[b, 1], w[b, 2], dt)
            return (x[b, 0] + dt * v[b, 0], x[b, 1] + dt * v[b, 1], x[b, 2] + dt * v[b, 2],
                    q0, q1, q2, q3, v[b, 0], v[b, 1], v[b, 2], w[b, 0], w[b, 1], w[b, 2])
        inv_m = one / mass[b]
        v0 = v[b, 0] + dt * ((force[b, 0] + ext[b, 0]) * inv_m + s[S_GX])
        v1 = v[b, 1] + dt * ((force[b, 1] + ext[b, 1]) * inv_m + s[S_GY])
        v2 = v[b, 2] + dt * ((force[b, 2] + ext[b, 2]) * inv_m + s[S_GZ])
        x0, x1, x2 = x[b, 0] + dt * v0, x[b, 1] + dt * v1, x[b, 2] + dt * v2
        # angular momentum, body frame of the old orientation: R^T L = I R^T w + dt R^T tau
        ax, ay, az = quat_unrotate(q0, q1, q2, q3, w[b, 0], w[b, 1], w[b, 2])
        lx, ly, lz = mat3_vec(inertia, b, ax, ay, az)
        tx, ty, tz = quat_unrotate(q0, q1, q2, q3, torque[b, 0] + ext[b, 3],
                                   torque[b, 1] + ext[b, 4], torque[b, 2] + ext[b, 5])
        lx, ly, lz = quat_rotate(q0, q1, q2, q3, lx + dt * tx, ly + dt * ty, lz + dt * tz)
        # w from L at the old orientation drives the quaternion step
        ax, ay, az = quat_unrotate(q0, q1, q2, q3, lx, ly, lz)
        ax, ay, az = mat3_vec(inv_inertia, b, ax, ay, az)
        wx, wy, wz = quat_rotate(q0, q1, q2, q3, ax, ay, az)
        q0, q1, q2, q3 = quat_step(q0, q1, q2, q3, wx, wy, wz, dt)
        # and the stored w is L seen through the new orientation (L kept: precession)
        ax, ay, az = quat_unrotate(q0, q1, q2, q3, lx, ly, lz)
        ax, ay, az = mat3_vec(inv_inertia, b, ax, ay, az)
        wx, wy, wz = quat_rotate(q0, q1, q2, q3, ax, ay, az)
        return x0, x1, x2, q0, q1, q2, q3, v0, v1, v2, wx, wy, wz

    return quat_rotate, quat_unrotate, mat3_vec, quat_step, transform_at, integrate_body_at


(quat_rotate, quat_unrotate, mat3_vec, quat_step, transform_at,
 integrate_body_at) = for_target(build, "cpu")


@CPU_KERNEL
def transform_cpu(active_body, bx, bq, bv, bw, first, count, offset,
                  # outputs
                  px, pv):
    for k in prange(active_body.shape[0]):
        b = active_body[k]
        for p in range(first[b], first[b] + count[b]):
            px[p, 0], px[p, 1], px[p, 2], pv[p, 0], pv[p, 1], pv[p, 2] = transform_at(
                p, b, bx, bq, bv, bw, offset)


@CPU_KERNEL
def integrate_bodies_cpu(x, q, v, w, mass, inertia, inv_inertia, force, torque, ext,
                         kinematic, s):
    for b in prange(x.shape[0]):
        (x[b, 0], x[b, 1], x[b, 2], q[b, 0], q[b, 1], q[b, 2], q[b, 3], v[b, 0], v[b, 1],
         v[b, 2], w[b, 0], w[b, 1], w[b, 2]) = integrate_body_at(
            b, x, q, v, w, mass, inertia, inv_inertia, force, torque, ext, kinematic, s)


transform_serial = CPU_SERIAL(transform_cpu.py_func)
integrate_bodies_serial = CPU_SERIAL(integrate_bodies_cpu.py_func)


def transform_bodies_cpu(world, dt_s):
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    kernel = transform_cpu if len(world.tables["active_particle"]) >= SERIAL_BELOW \
        else transform_serial
    kernel(world.tables["active_body"]["body"].host, b["x"].host, b["q"].host,
                  b["v"].host, b["w"].host, b["first_particle"].host, b["particle_count"].host,
                  rp["offset"].host, rp["x"].host, rp["v"].host)


def integrate_bodies_system_cpu(world, dt_s):
    b = world.tables["body"]
    s = step_constants(world, dt_s)
    kernel = integrate_bodies_cpu if 16 * len(b) >= SERIAL_BELOW else integrate_bodies_serial
    kernel(b["x"].host, b["q"].host, b["v"].host, b["w"].host, b["mass_kg"].host,
           b["inertia_body"].host, b["inv_inertia_body"].host, b["force"].host,
           b["torque"].host, b["ext"].host, b["kinematic"].host, s)


def _systems():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    pose = ("body.x", "body.q", "body.v", "body.w")
    return (System("transform_bodies",
                   reads=pose + ("active_body.body", "active_particle.row",
                                 "body.first_particle", "body.particle_count",
                                 "rigid_particle.offset", "body.flags", "rigid_particle.body"),
                   writes=("rigid_particle.x", "rigid_particle.v"), cpu=transform_bodies_cpu,
                   cuda=cuda_path("rigid_cuda", "transform_bodies_cuda"),
                   # the CPU walks the broad phase's compacted lists, CUDA every particle,
                   # skipping unflagged bodies; on CUDA the rows of culled bodies are not
                   # written, so there is nothing new to check there
                   cpu_unread=("body.flags", "rigid_particle.body"),
                   cuda_unread=("active_body.body", "active_particle.row"), checks=(),
                   doc="body space to world space for flagged bodies (section 5.3)"),
            System("integrate_bodies",
                   reads=pose + ("body.force", "body.torque", "body.mass_kg",
                                 "body.inertia_body", "body.inv_inertia_body", "body.ext",
                                 "body.kinematic"),
                   writes=pose, cpu=integrate_bodies_system_cpu,
                   cuda=cuda_path("rigid_cuda", "integrate_bodies_system_cuda"),
                   model=("params",),
                   doc="semi-implicit Euler, quaternion update + renormalisation (5.5)"))


TRANSFORM_BODIES, INTEGRATE_BODIES = _systems()
