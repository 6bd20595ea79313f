"""Integrate system (paper section 5.5): semi-implicit Euler for fluid particles,
v += dt (a + g + a_wall); x += dt v, inside an axis-aligned box with penalty walls.

Per-step constants travel as one float32 array (`pack_step`), indexed by the S_* names.
"""
import numpy as np

from .jit import for_target, item_kernels

S_DT, S_GX, S_GY, S_GZ, S_LO, S_HI, S_KWALL, S_CWALL, S_MARGIN = 0, 1, 2, 3, 4, 7, 10, 11, 12
STEP_SIZE = 13


def pack_step(dt_s, gravity_m_s2, container, margin_m) -> np.ndarray:
    return np.array([dt_s, *gravity_m_s2, *container.min_m, *container.max_m,
                     container.wall_stiffness_1_s2, container.wall_damping_1_s, margin_m],
                    np.float32)


def build(jit):
    zero = np.float32(0.0)

    @jit
    def wall_accel(x, v, lo, hi, k, c, margin):
        """Penalty wall along one axis: spring on the depth inside the wall zone, dashpot on v."""
        d = lo + margin - x
        if d > zero:
            return k * d - c * v
        d = x - (hi - margin)
        if d > zero:
            return -k * d - c * v
        return zero

    @jit
    def euler_axis(x, v, a, s, axis):
        """One axis of semi-implicit Euler with gravity and walls; returns (x, v)."""
        acc = a + s[S_GX + axis] + wall_accel(x, v, s[S_LO + axis], s[S_HI + axis],
                                              s[S_KWALL], s[S_CWALL], s[S_MARGIN])
        v = v + s[S_DT] * acc
        return x + s[S_DT] * v, v

    @jit
    def integrate_at(i, x, v, a, s):
        """Particle i, all three axes, in place (x and v are inputs and outputs)."""
        for d in range(3):
            x[i, d], v[i, d] = euler_axis(x[i, d], v[i, d], a[i, d], s, d)

    return wall_accel, euler_axis, integrate_at


wall_accel, euler_axis, _ = for_target(build, "cpu")
# Both targets' loops generated from the argument names (jit.item_kernels); the CUDA one
# without fastmath, as the CPU kernel rounds (memory-bound either way).
INTEGRATE = item_kernels(build, "integrate_at", ("x", "v", "a", "s"), kernel="integrate")
integrate_cpu = INTEGRATE.cpu


def step_constants(world, dt_s):
    return pack_step(dt_s, world.gravity_m_s2(), world.params.container,
                     0.5 * world.params.fluid.particle_spacing_m)


def integrate_system_cpu(world, dt_s):
    f = world.fluid
    integrate_cpu(f["x"].host, f["v"].host, f["a"].host, step_constants(world, dt_s))


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("integrate_fluid", reads=("fluid.x", "fluid.v", "fluid.a"),
                  writes=("fluid.x", "fluid.v"), cpu=integrate_system_cpu,
                  cuda=cuda_path("integrate_cuda", "integrate_system_cuda"),
                  doc="semi-implicit Euler with gravity and penalty walls (section 5.5)",
                  model=("params",))


INTEGRATE_FLUID = _system()
