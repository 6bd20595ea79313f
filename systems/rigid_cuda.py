"""Rigid-body systems on CUDA (paper sections 5.3, 5.5): thin kernels over systems/rigid.py's
`build` factory (transform_at, integrate_body_at), the same physics as the CPU path.

transform: one thread per rigid particle; particles of unflagged bodies are skipped (their
x, v are only current for flagged bodies, as on the CPU). integrate_bodies: one thread per
body (external force/torque body.ext and the kinematic flag as on the CPU); dt and
gravity are the first four entries of ctx.step (integrate.pack_step's layout:
[dt, gx, gy, gz, ...]), so the launch is the same every substep.
"""
import functools

from . import rigid
from .jit import cuda_kernel, for_target


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    transform_at, integrate_body_at = for_target(rigid.build, "cuda")[4:6]

    @cuda_kernel(fastmath=True)
    def transform_cuda(pbody, flags, bx, bq, bv, bw, offset,
                       # outputs
                       px, pv):
        p = cuda.grid(1)
        if p >= pbody.shape[0] or flags[pbody[p]] == 0:
            return
        px[p, 0], px[p, 1], px[p, 2], pv[p, 0], pv[p, 1], pv[p, 2] = transform_at(
            p, pbody[p], bx, bq, bv, bw, offset)

    @cuda_kernel  # no fastmath: as the CPU kernel rounds
    def integrate_bodies_cuda(x, q, v, w, mass, inertia, inv_inertia, force, torque, ext,
                              kinematic, s):
        b = cuda.grid(1)
        if b >= x.shape[0]:
            return
        (x[b, 0], x[b, 1], x[b, 2], q[b, 0], q[b, 1], q[b, 2], q[b, 3], v[b, 0], v[b, 1],
         v[b, 2], w[b, 0], w[b, 1], w[b, 2]) = integrate_body_at(
            b, x, q, v, w, mass, inertia, inv_inertia, force, torque, ext, kinematic, s)

    return dict(transform=transform_cuda, integrate_bodies=integrate_bodies_cuda)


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
                      b["torque"].on("cuda"), b["ext"].on("cuda"), b["kinematic"].on("cuda"),
                      world.cuda.step, block=128)
