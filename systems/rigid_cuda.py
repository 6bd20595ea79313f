"""Rigid-body systems on CUDA (paper sections 5.3, 5.5), from systems/rigid.py's `build`
factory (quat_rotate, quat_unrotate, mat3_vec, quat_step).

transform: one thread per rigid particle; particles of unflagged bodies are skipped (their
x, v are only current for flagged bodies, as on the CPU). integrate_bodies: one thread per
body; dt and gravity are the first four entries of ctx.step (integrate.pack_step's layout:
[dt, gx, gy, gz, ...]), so the launch is the same every substep.
"""
import dataclasses

import numpy as np

from . import rigid
from .jit import for_target

_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    quat_rotate, quat_unrotate, mat3_vec, quat_step = for_target(rigid.build, "cuda")

    @cuda.jit(fastmath=True)
    def transform_cuda(pbody, flags, bx, bq, bv, bw, offset,
                       # outputs
                       px, pv):
        p = cuda.grid(1)
        if p >= pbody.shape[0]:
            return
        b = pbody[p]
        if flags[b] == 0:
            return
        q0, q1, q2, q3 = bq[b, 0], bq[b, 1], bq[b, 2], bq[b, 3]
        wx, wy, wz = bw[b, 0], bw[b, 1], bw[b, 2]
        rx, ry, rz = quat_rotate(q0, q1, q2, q3, offset[p, 0], offset[p, 1], offset[p, 2])
        px[p, 0] = bx[b, 0] + rx
        px[p, 1] = bx[b, 1] + ry
        px[p, 2] = bx[b, 2] + rz
        pv[p, 0] = bv[b, 0] + (wy * rz - wz * ry)
        pv[p, 1] = bv[b, 1] + (wz * rx - wx * rz)
        pv[p, 2] = bv[b, 2] + (wx * ry - wy * rx)

    @cuda.jit(fastmath=True)
    def integrate_bodies_cuda(x, q, v, w, mass, inertia, inv_inertia, force, torque, s):
        b = cuda.grid(1)
        if b >= x.shape[0]:
            return
        dt = s[0]
        inv_m = np.float32(1.0) / mass[b]
        for d in range(3):
            v[b, d] += dt * (force[b, d] * inv_m + s[1 + d])
            x[b, d] += dt * v[b, d]
        q0, q1, q2, q3 = q[b, 0], q[b, 1], q[b, 2], q[b, 3]
        ax, ay, az = quat_unrotate(q0, q1, q2, q3, w[b, 0], w[b, 1], w[b, 2])
        lx, ly, lz = mat3_vec(inertia, b, ax, ay, az)
        tx, ty, tz = quat_unrotate(q0, q1, q2, q3, torque[b, 0], torque[b, 1], torque[b, 2])
        ax, ay, az = mat3_vec(inv_inertia, b, lx + dt * tx, ly + dt * ty, lz + dt * tz)
        wx, wy, wz = quat_rotate(q0, q1, q2, q3, ax, ay, az)
        w[b, 0], w[b, 1], w[b, 2] = wx, wy, wz
        q[b, 0], q[b, 1], q[b, 2], q[b, 3] = quat_step(q0, q1, q2, q3, wx, wy, wz, dt)

    _cuda.update(transform=transform_cuda, integrate_bodies=integrate_bodies_cuda)
    return _cuda


def transform_bodies_cuda(world, dt_s):
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    if len(rp) == 0:
        return
    world.cuda.launch(cuda_kernels()["transform"], len(rp), rp["body"].on("cuda"),
                      b["flags"].on("cuda"), b["x"].on("cuda"), b["q"].on("cuda"),
                      b["v"].on("cuda"), b["w"].on("cuda"), rp["offset"].on("cuda"),
                      rp["x"].on("cuda"), rp["v"].on("cuda"))


def integrate_bodies_system_cuda(world, dt_s):
    b = world.tables["body"]
    if len(b) == 0:
        return
    world.cuda.launch(cuda_kernels()["integrate_bodies"], len(b), b["x"].on("cuda"),
                      b["q"].on("cuda"), b["v"].on("cuda"), b["w"].on("cuda"),
                      b["mass_kg"].on("cuda"), b["inertia_body"].on("cuda"),
                      b["inv_inertia_body"].on("cuda"), b["force"].on("cuda"),
                      b["torque"].on("cuda"), world.cuda.step, block=128)


def systems():
    t, i = rigid.TRANSFORM_BODIES, rigid.INTEGRATE_BODIES
    return (dataclasses.replace(t, cuda=transform_bodies_cuda, checks=(),
                                reads=t.reads + ("body.flags", "rigid_particle.body")),
            dataclasses.replace(i, cuda=integrate_bodies_system_cuda, checks=("body.v",),
                                reads=i.reads + ("body.inertia_body",
                                                 "body.inv_inertia_body")))
