"""SPH system (paper section 3.1, after Müller et al. 2003).

Two passes over the sorted fluid: density (eq. 4 with the poly6 kernel) and pressure
(eq. 9), then the symmetric pressure force (eq. 7, spiky gradient), the viscosity force
(eq. 8, viscosity Laplacian) and the acceleration a = f / rho (eq. 10). With
F_i = (m_i / rho_i) f_i the pair forces are equal and opposite, so the internal forces
conserve linear momentum.

Material constants travel as one float32 array (`pack_material`), indexed by the M_* names.
"""
import math

import numpy as np
from numba import prange

from . import grid
from .jit import CPU_KERNEL, for_target

M_H, M_H2, M_MASS, M_RHO0, M_K, M_MU, M_POLY6, M_SPIKY, M_VISC, M_TENSION = range(10)
MATERIAL_SIZE = 10


def pack_material(material) -> np.ndarray:
    """float32 kernel constants of a FluidMaterial (Müller 2003 kernel normalisations)."""
    h = material.smoothing_length_m
    return np.array([
        h, h * h, material.particle_mass_kg, material.rest_density_kg_m3,
        material.stiffness_m2_s2, material.viscosity_pa_s,
        315.0 / (64.0 * math.pi * h ** 9),   # poly6: W = C (h^2 - r^2)^3
        45.0 / (math.pi * h ** 6),           # spiky: |grad W| = C (h - r)^2
        45.0 / (math.pi * h ** 6),           # viscosity: lap W = C (h - r)
        material.tension_scale,
    ], np.float32)


def build(jit):
    zero = np.float32(0.0)
    half = np.float32(0.5)

    @jit
    def poly6_sum_term(r2, h2):
        """(h^2 - r^2)^3 inside the support, else 0; times M_POLY6 gives W (eq. 4)."""
        d = h2 - r2
        if d > zero:
            return d * d * d
        return zero

    @jit
    def pressure(rho, mat):
        """eq. 9, p = k (rho - rho0); tension (rho < rho0) scaled by M_TENSION."""
        p = mat[M_K] * (rho - mat[M_RHO0])
        if p < zero:
            p = p * mat[M_TENSION]
        return p

    @jit
    def pair_force_density(dx, dy, dz, r2, dvx, dvy, dvz, p_i, p_j, rho_j, mat):
        """Force density on i from j: eq. 7 (pressure) + eq. 8 (viscosity).
        (dx, dy, dz) = x_i - x_j, (dvx, dvy, dvz) = v_j - v_i, 0 < r < h."""
        r = math.sqrt(r2)
        q = mat[M_H] - r
        m_over_rho = mat[M_MASS] / rho_j
        # eq. 7: -m (p_i + p_j) / (2 rho_j) grad W_spiky, grad W = -C (h - r)^2 r_vec / r
        fp = m_over_rho * half * (p_i + p_j) * mat[M_SPIKY] * q * q / r
        # eq. 8: mu m (v_j - v_i) / rho_j lap W_visc, lap W = C (h - r)
        fv = mat[M_MU] * m_over_rho * mat[M_VISC] * q
        return fp * dx + fv * dvx, fp * dy + fv * dvy, fp * dz + fv * dvz

    return poly6_sum_term, pressure, pair_force_density


poly6_sum_term, pressure, pair_force_density = for_target(build, "cpu")
cell_coords, row_range = grid.cell_coords, grid.row_range


@CPU_KERNEL
def density_cpu(x, cell_start, grid_f, grid_i, mat, rho, p):
    h2 = mat[M_H2]
    for i in prange(x.shape[0]):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        ix, iy, iz = cell_coords(xi, yi, zi, grid_f, grid_i)
        s = np.float32(0.0)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                j0, j1 = row_range(cell_start, grid_i, ix, iy + dy, iz + dz)
                for j in range(j0, j1):
                    rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
                    s += poly6_sum_term(rx * rx + ry * ry + rz * rz, h2)
        rho_i = mat[M_MASS] * mat[M_POLY6] * s  # eq. 4
        rho[i] = rho_i
        p[i] = pressure(rho_i, mat)


@CPU_KERNEL
def forces_cpu(x, v, rho, p, cell_start, grid_f, grid_i, mat, a):
    h2 = mat[M_H2]
    for i in prange(x.shape[0]):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        vxi, vyi, vzi = v[i, 0], v[i, 1], v[i, 2]
        p_i = p[i]
        ix, iy, iz = cell_coords(xi, yi, zi, grid_f, grid_i)
        fx = fy = fz = np.float32(0.0)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                j0, j1 = row_range(cell_start, grid_i, ix, iy + dy, iz + dz)
                for j in range(j0, j1):
                    rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
                    r2 = rx * rx + ry * ry + rz * rz
                    if r2 < h2 and j != i and r2 > np.float32(0.0):
                        gx, gy, gz = pair_force_density(
                            rx, ry, rz, r2, v[j, 0] - vxi, v[j, 1] - vyi, v[j, 2] - vzi,
                            p_i, p[j], rho[j], mat)
                        fx += gx
                        fy += gy
                        fz += gz
        inv_rho = np.float32(1.0) / rho[i]  # eq. 10
        a[i, 0] = fx * inv_rho
        a[i, 1] = fy * inv_rho
        a[i, 2] = fz * inv_rho


def _grid_args(world):
    grid_f, grid_i = world.fluid_grid_spec.packed()
    return world.tables["fluid_grid"]["cell_start"].host, grid_f, grid_i


def density_system_cpu(world, dt_s):
    f = world.fluid
    cell_start, grid_f, grid_i = _grid_args(world)
    density_cpu(f["x"].host, cell_start, grid_f, grid_i, world.material,
                f["rho"].host, f["p"].host)


def forces_system_cpu(world, dt_s):
    f = world.fluid
    cell_start, grid_f, grid_i = _grid_args(world)
    forces_cpu(f["x"].host, f["v"].host, f["rho"].host, f["p"].host, cell_start, grid_f, grid_i,
               world.material, f["a"].host)


# --- CUDA ------------------------------------------------------------------------------
# One thread per sorted particle; the same physics functions, compiled by cuda.jit.
_cuda = {}
CUDA_BLOCK = 128


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    poly6_d, pressure_d, pair_d = for_target(build, "cuda")
    _, cell_coords_d, _, row_range_d = for_target(grid.build, "cuda")

    @cuda.jit(fastmath=True)
    def density_cuda(x, cell_start, grid_f, grid_i, mat, rho, p):
        i = cuda.grid(1)
        if i >= x.shape[0]:
            return
        h2 = mat[M_H2]
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        ix, iy, iz = cell_coords_d(xi, yi, zi, grid_f, grid_i)
        s = np.float32(0.0)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                j0, j1 = row_range_d(cell_start, grid_i, ix, iy + dy, iz + dz)
                for j in range(j0, j1):
                    rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
                    s += poly6_d(rx * rx + ry * ry + rz * rz, h2)
        rho_i = mat[M_MASS] * mat[M_POLY6] * s  # eq. 4
        rho[i] = rho_i
        p[i] = pressure_d(rho_i, mat)  # eq. 9

    @cuda.jit(fastmath=True)
    def forces_cuda(x, v, rho, p, cell_start, grid_f, grid_i, mat, a):
        i = cuda.grid(1)
        if i >= x.shape[0]:
            return
        h2 = mat[M_H2]
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        vxi, vyi, vzi = v[i, 0], v[i, 1], v[i, 2]
        p_i = p[i]
        ix, iy, iz = cell_coords_d(xi, yi, zi, grid_f, grid_i)
        fx = np.float32(0.0)
        fy = np.float32(0.0)
        fz = np.float32(0.0)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                j0, j1 = row_range_d(cell_start, grid_i, ix, iy + dy, iz + dz)
                for j in range(j0, j1):
                    rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
                    r2 = rx * rx + ry * ry + rz * rz
                    if r2 < h2 and j != i and r2 > np.float32(0.0):
                        gx, gy, gz = pair_d(rx, ry, rz, r2, v[j, 0] - vxi, v[j, 1] - vyi,
                                            v[j, 2] - vzi, p_i, p[j], rho[j], mat)  # eq. 7, 8
                        fx += gx
                        fy += gy
                        fz += gz
        inv_rho = np.float32(1.0) / rho[i]  # eq. 10
        a[i, 0] = fx * inv_rho
        a[i, 1] = fy * inv_rho
        a[i, 2] = fz * inv_rho

    _cuda.update(density=density_cuda, forces=forces_cuda)
    return _cuda


def _grid_args_cuda(world):
    ctx = world.cuda
    grid_f, grid_i = world.fluid_grid_spec.packed()
    return (world.tables["fluid_grid"]["cell_start"].on("cuda"),
            ctx.const("fluid.grid_f", grid_f), ctx.const("fluid.grid_i", grid_i),
            ctx.const("fluid.material", world.material))


def density_system_cuda(world, dt_s):
    f = world.fluid
    x = f["x"].on("cuda")
    n = x.shape[0]
    world.cuda.launch(cuda_kernels()["density"], n, x, *_grid_args_cuda(world),
                      f["rho"].device_out((n,)), f["p"].device_out((n,)), block=CUDA_BLOCK)


def forces_system_cuda(world, dt_s):
    f = world.fluid
    x = f["x"].on("cuda")
    n = x.shape[0]
    world.cuda.launch(cuda_kernels()["forces"], n, x, f["v"].on("cuda"), f["rho"].on("cuda"),
                      f["p"].on("cuda"), *_grid_args_cuda(world), f["a"].device_out((n, 3)),
                      block=CUDA_BLOCK)


def _systems():
    from hetflow.scheduler import System
    grid_cols = ("fluid_grid.cell_start",)
    return (System("sph_density", reads=("fluid.x",) + grid_cols, writes=("fluid.rho", "fluid.p"),
                   cpu=density_system_cpu, cuda=density_system_cuda,
                   checks=("fluid.rho",),
                   doc="eq. 4 density, eq. 9 pressure"),
            System("sph_forces", reads=("fluid.x", "fluid.v", "fluid.rho", "fluid.p") + grid_cols,
                   writes=("fluid.a",), cpu=forces_system_cpu, cuda=forces_system_cuda,
                   checks=("fluid.a",),
                   doc="eq. 7, 8, 10"))


DENSITY, FORCES = _systems()
