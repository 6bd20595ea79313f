"""Per-body force and torque (paper section 5.5): a segmented reduction over each body's
contiguous particle range in rigid_particle.

The paper runs a backward inclusive segmented scan (CUDPP) and reads each segment's sum from
its first element. Here each segment (body) is summed by one thread, in particle order, in
parallel over bodies: the same sums, in a fixed order, so the result is deterministic (no
float atomics, no unordered accumulation). Only flagged bodies have contact forces; the rest
get zero force and torque.

    F_b = sum_p f_p,   tau_b = sum_p (x_p - x_b) x f_p
"""
import numpy as np
from numba import prange

from .jit import CPU_KERNEL, CPU_SERIAL, for_target
from .rigid import SERIAL_BELOW


def build(jit):
    zero = np.float32(0.0)

    @jit
    def body_sums_at(b, lane, stride, flags, first, count, bx, px, pforce):
        """Force and torque (6 values) of particles first + lane, first + lane + stride, ...
        of body b's segment, summed in order; zero for an unflagged body."""
        fx = zero
        fy = zero
        fz = zero
        tx = zero
        ty = zero
        tz = zero
        if flags[b] != 0:
            bx0, bx1, bx2 = bx[b, 0], bx[b, 1], bx[b, 2]
            for p in range(first[b] + lane, first[b] + count[b], stride):
                gx, gy, gz = pforce[p, 0], pforce[p, 1], pforce[p, 2]
                rx, ry, rz = px[p, 0] - bx0, px[p, 1] - bx1, px[p, 2] - bx2
                fx += gx
                fy += gy
                fz += gz
                tx += ry * gz - rz * gy
                ty += rz * gx - rx * gz
                tz += rx * gy - ry * gx
        return fx, fy, fz, tx, ty, tz

    return (body_sums_at,)


(body_sums_at,) = for_target(build, "cpu")


@CPU_KERNEL
def reduce_bodies_cpu(flags, first, count, bx, px, pforce,
                      # outputs
                      force, torque):
    for b in prange(flags.shape[0]):  # one segment per body, in order
        force[b, 0], force[b, 1], force[b, 2], torque[b, 0], torque[b, 1], torque[b, 2] = \
            body_sums_at(b, 0, 1, flags, first, count, bx, px, pforce)


def segment_sums(values, first, count):
    """Reference (tests): per-segment sums of `values` rows in float64."""
    return np.stack([values[f:f + c].astype(np.float64).sum(0) for f, c in zip(first, count)])


reduce_bodies_serial = CPU_SERIAL(reduce_bodies_cpu.py_func)


def reduce_bodies_system_cpu(world, dt_s):
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    kernel = reduce_bodies_cpu if len(world.tables["active_particle"]) >= SERIAL_BELOW \
        else reduce_bodies_serial
    kernel(b["flags"].host, b["first_particle"].host, b["particle_count"].host,
                      b["x"].host, rp["x"].host, rp["force"].host, b["force"].host,
                      b["torque"].host)


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("reduce_bodies",
                  reads=("body.flags", "body.first_particle", "body.particle_count", "body.x",
                         "active_particle.row", "rigid_particle.x", "rigid_particle.force"),
                  writes=("body.force", "body.torque"), cpu=reduce_bodies_system_cpu,
                  cuda=cuda_path("reduce_cuda", "reduce_bodies_system_cuda"),
                  cuda_unread=("active_particle.row",),  # the CUDA path skips by body flag
                  doc="segmented reduction of particle forces into body force and torque "
                      "(section 5.5)")


REDUCE_BODIES = _system()
