"""SPH system (paper section 3.1, after Müller et al. 2003).

Two passes over the sorted fluid: density (eq. 4 with the poly6 kernel) and pressure
(eq. 9), then the symmetric pressure force (eq. 7, spiky gradient), the viscosity force
(eq. 8, viscosity Laplacian) and the acceleration a = f / rho (eq. 10). With
F_i = (m_i / rho_i) f_i the pair forces are equal and opposite, so the internal forces
conserve linear momentum.

The container's faces act as fluid at rest density beyond them (their share of the kernel
is added to the density, their pressure and no-slip viscosity to the force), so particles at
a wall are not short of neighbours; the penalty walls of the integrate system only back
this up.

Material constants travel as one float32 array (`pack_material`), indexed by the M_* names.
"""
import math
from collections import namedtuple

import numpy as np
from numba import prange

from . import coop_cuda, gather, grid, integrate
from .integrate import S_GX, S_GY, S_GZ
from .jit import CPU_KERNEL, cuda_kernel, for_target

M_H, M_H2, M_MASS, M_RHO0, M_K, M_MU, M_POLY6, M_SPIKY, M_VISC, M_TENSION = range(10)
M_WALL_LO, M_WALL_HI, M_WALL_SHIFT, M_WALL_MU = 10, 13, 16, 17  # container faces
M_PGRAD = 18  # PRESSURE_GRADIENT_SCALE / lattice gradient normalisation
MATERIAL_SIZE = 19
NO_WALL_M = 1.0e30
# Eq. 7 as printed, sum_j m (p_i + p_j) / (2 rho_j) grad W, tends to (p_i grad 1 + grad p) / 2
# = grad p / 2 inside the fluid: it applies half the pressure gradient, and a column at rest
# then holds itself up at twice the hydrostatic pressure. Scaling eq. 7 by 2 keeps it
# symmetric (momentum-conserving) and makes the pressure of eq. 9 the mechanical pressure,
# with sound speed sqrt(k) as the CFL bound assumes (validation.md, hydrostatic column).
PRESSURE_GRADIENT_SCALE = 2.0
COINCIDENT_R = 1.0e-4  # pair_at: a coincident neighbour is taken this many h apart


def pack_material(material, container=None) -> np.ndarray:
    """float32 kernel constants of a FluidMaterial (Müller 2003 kernel normalisations) and
    the faces of the container box (none: faces at +-1e30 m, never reached)."""
    h = material.smoothing_length_m
    lo = container.min_m if container is not None else (-NO_WALL_M,) * 3
    hi = container.max_m if container is not None else (NO_WALL_M,) * 3
    return np.array([
        h, h * h, material.particle_mass_kg, material.rest_density_kg_m3,
        material.stiffness_m2_s2, material.viscosity_pa_s,
        315.0 / (64.0 * math.pi * h ** 9),   # poly6: W = C (h^2 - r^2)^3
        45.0 / (math.pi * h ** 6),           # spiky: |grad W| = C (h - r)^2
        45.0 / (math.pi * h ** 6),           # viscosity: lap W = C (h - r)
        material.tension_scale, *lo, *hi,
        wall_shift_m(material.particle_spacing_m, h),
        material.viscosity_pa_s if container is None or container.wall_viscosity_pa_s is None
        else container.wall_viscosity_pa_s,
        PRESSURE_GRADIENT_SCALE / lattice_gradient_sum(material.particle_spacing_m, h),
    ], np.float32)


def _lattice(spacing_m, h_m):
    n = int(math.ceil(h_m / spacing_m)) + 1
    r = np.arange(-n, n + 1) * spacing_m
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)


def lattice_gradient_sum(spacing_m, h_m):
    """S = sum_j V_j (y_j - y_i) d/dy_i W_spiky(x_i - x_j) on the seeded cubic lattice, with
    V_j = m / rho0: the SPH gradient of a linear field is S times the true one (S ~ 0.947 at
    h = 2 spacing). Dividing the pressure force by S makes it exact there."""
    x = _lattice(spacing_m, h_m)
    r = np.sqrt((x * x).sum(1))
    volume = 1.0 / np.where(r < h_m, 315 / (64 * math.pi * h_m ** 9) * (h_m ** 2 - r * r) ** 3,
                            0).sum()
    inside = (r > 0) & (r < h_m)
    dw = 45 / (math.pi * h_m ** 6) * (h_m - r[inside]) ** 2  # |dW/dr|, pointing to j
    return float((volume * x[inside, 1] * dw * x[inside, 1] / r[inside]).sum())


def _wall_volume(u):
    """Share of the poly6 kernel beyond a face at distance u*h (the V of wall_face)."""
    q = lambda t: t - 4 * t ** 3 / 3 + 6 * t ** 5 / 5 - 4 * t ** 7 / 7 + t ** 9 / 9
    u = min(max(u, -1.0), 1.0)
    return 315.0 / 256.0 * (q(1.0) - q(u))


def wall_shift_m(spacing_m, h_m):
    """How far outward the faces' virtual fluid must move so that a particle seeded at
    spacing/2 from a face gets exactly the density share its missing mirror lattice would
    give (the continuum half-space otherwise adds ~2.6% too much at h = 2 spacing)."""
    x = _lattice(spacing_m, h_m)
    r2 = (x * x).sum(1)
    w = np.where(r2 < h_m * h_m, (h_m * h_m - r2) ** 3, 0.0)
    missing = w[x[:, 1] + 0.5 * spacing_m < 0].sum() / w.sum()
    lo, hi = -1.0, 1.0  # bisection on u: _wall_volume falls from 1 to 0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _wall_volume(mid) > missing else (lo, mid)
    return 0.5 * (lo + hi) * h_m - 0.5 * spacing_m


def build(jit):
    """Per-particle SPH physics: the pair terms and the gathers folding them over the fluid
    grid (gather.py) or the CPU neighbour list; the CPU and CUDA kernels only choose i,
    finish the sum (density_from_sum, accel_from_sum) and store the result."""
    zero, one, half = np.float32(0.0), np.float32(1.0), np.float32(0.5)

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
        # eq. 7: -m (p_i + p_j) / (2 rho_j) grad W_spiky, grad W = -C (h - r)^2 r_vec / r,
        # times M_PGRAD (PRESSURE_GRADIENT_SCALE / lattice_gradient_sum)
        fp = m_over_rho * half * (p_i + p_j) * (mat[M_SPIKY] * mat[M_PGRAD]) * q * q / r
        # eq. 8: mu m (v_j - v_i) / rho_j lap W_visc, lap W = C (h - r)
        fv = mat[M_MU] * m_over_rho * mat[M_VISC] * q
        return fp * dx + fv * dvx, fp * dy + fv * dvy, fp * dz + fv * dvz

    @jit
    def wall_face(d, h):
        """A container face at distance d (> 0 inside) seen as a half-space of fluid at rest
        density (the continuum limit of mirrored particles; see docs/physics.md):
        (V, G, L) = (fraction of the poly6 kernel beyond the face, flux of the spiky kernel
        through it in 1/m, integral of the viscosity Laplacian beyond it in 1/m^2)."""
        if d >= h:
            return zero, zero, zero
        u = d / h
        if u < -one:
            u = -one
        u2 = u * u
        # V = (315/256) (Q(1) - Q(u)), Q(u) = u - 4u^3/3 + 6u^5/5 - 4u^7/7 + u^9/9
        q_u = u * (one + u2 * (np.float32(-4.0 / 3.0) + u2 * (np.float32(6.0 / 5.0) + u2 * (
            np.float32(-4.0 / 7.0) + u2 * np.float32(1.0 / 9.0)))))
        vol = np.float32(315.0 / 256.0) * (np.float32(0.40634921) - q_u)
        w = one - abs(u)  # G(d) = G(|d|): the flux through a plane is even in d
        flux = np.float32(30.0) / h * w * w * w * w * (np.float32(0.25) - np.float32(0.2) * w)
        ul = u if u > zero else zero
        w = one - ul
        lap = np.float32(7.5) / (h * h) * w * w * w * (one + ul)
        return vol, flux, lap

    @jit
    def wall_moments(d, h):
        """(alpha, beta): the normal and tangential parts of the tensor
        T = int_beyond C (h - r)^2 r (x) r / r dV of the spiky gradient (the SPH gradient of
        a linear field, I over all space) over the half-space beyond a face at distance d:
        T = alpha n n + beta (I - n n). A face's virtual fluid at the hydrostatic pressure
        p_k = p_i + rho_i g . (x_k - x_i) (as boundary.boundary_pressure) pushes with the
        extra force density -rho_i T g; alpha = 30 A(u), beta = 45 B(u), u = d / h."""
        u = d / h
        flip = u < zero  # beyond the face: T(d) = I - T(-d)
        if flip:
            u = -u
        if u >= one:
            a = zero
            b = zero
        else:
            w = one - u
            u3 = u * u * u
            # P(r) = r^4/4 - 2 r^5/5 + r^6/6, Q(r) = r^3/3 - r^4/2 + r^5/5 (P(1) = 1/60,
            # Q(1) = 1/30): A = P(1) - P(u) - u^3 w^3 / 3,
            # B = 2/3 (P(1) - P(u)) - u (Q(1) - Q(u)) + u^3 w^3 / 9
            pu = u3 * u * (np.float32(0.25) + u * (np.float32(-0.4) + u * np.float32(1.0 / 6.0)))
            qu = u3 * (np.float32(1.0 / 3.0) + u * (np.float32(-0.5) + u * np.float32(0.2)))
            dp = np.float32(1.0 / 60.0) - pu
            uw3 = u3 * w * w * w
            a = np.float32(30.0) * (dp - uw3 * np.float32(1.0 / 3.0))
            b = np.float32(45.0) * (np.float32(2.0 / 3.0) * dp - u * (np.float32(1.0 / 30.0) - qu)
                                    + uw3 * np.float32(1.0 / 9.0))
        if flip:
            a = one - a
            b = one - b
        return a, b

    @jit
    def wall_terms(px, py, pz, mat):
        """Sum of wall_face over the six container faces: (V, G_x, G_y, G_z, L), with G as a
        vector pointing into the fluid, and the diagonal of the faces' summed gradient
        tensor T (wall_moments: T_xx, T_yy, T_zz)."""
        h = mat[M_H]
        vol = gx = gy = gz = lap = zero
        txx = tyy = tzz = zero
        for axis in range(3):
            c = px if axis == 0 else (py if axis == 1 else pz)
            for side in range(2):
                d = c - mat[M_WALL_LO + axis] if side == 0 else mat[M_WALL_HI + axis] - c
                fv, fg, fl = wall_face(d + mat[M_WALL_SHIFT], h)
                ta, tb = wall_moments(d + mat[M_WALL_SHIFT], h)
                vol += fv
                lap += fl
                if side == 1:
                    fg = -fg
                if axis == 0:
                    gx += fg
                    txx, tyy, tzz = txx + ta, tyy + tb, tzz + tb
                elif axis == 1:
                    gy += fg
                    txx, tyy, tzz = txx + tb, tyy + ta, tzz + tb
                else:
                    gz += fg
                    txx, tyy, tzz = txx + tb, tyy + tb, tzz + ta
        return vol, gx, gy, gz, lap, txx, tyy, tzz

    @jit
    def density_from_sum(poly6_sum, xi, yi, zi, mat):
        """eq. 4 from sum_j (h^2 - r^2)^3, plus the container faces' share; eq. 9."""
        vol = wall_terms(xi, yi, zi, mat)[0]
        rho = mat[M_MASS] * mat[M_POLY6] * poly6_sum + mat[M_RHO0] * vol
        return rho, pressure(rho, mat)

    @jit
    def accel_from_sum(fx, fy, fz, xi, yi, zi, vxi, vyi, vzi, p_i, rho_i, mat, step):
        """Add the container faces to the pair force density sum, then eq. 10. The faces are
        fluid at rest beyond them, at the particle's own pressure carried along the
        hydrostatic gradient (eq. 7 with p_j = p_i + rho_i g . (x_j - x_i), integrated over
        the half-space: p_i G and -rho_i T g, wall_moments) and velocity zero (eq. 8 with the
        wall's viscosity: no slip). g is step[S_G*] (integrate.pack_step: the ramped
        gravity)."""
        _, gx, gy, gz, lap, txx, tyy, tzz = wall_terms(xi, yi, zi, mat)
        visc = -mat[M_WALL_MU] * lap
        pw = p_i * mat[M_PGRAD]
        inv_rho = one / rho_i
        return ((fx + pw * gx + visc * vxi) * inv_rho - txx * step[S_GX],
                (fy + pw * gy + visc * vyi) * inv_rho - tyy * step[S_GY],
                (fz + pw * gz + visc * vzi) * inv_rho - tzz * step[S_GZ])

    @jit
    def pair_at(i, j, x, v, p, rho, mat):
        """pair_force_density of neighbour j on i from the columns (zero for j = i).
        A neighbour at r = 0 (coincident) is taken at r = COINCIDENT_R * h along +y if
        i < j, -y if i > j (the spiky gradient's limit, C h^2, in a defined direction): the
        two rows compute opposite forces, so coincident particles separate."""
        rx, ry, rz = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1], x[i, 2] - x[j, 2]
        r2 = rx * rx + ry * ry + rz * rz
        if r2 <= zero:
            if i == j:
                return zero, zero, zero
            ry = mat[M_H] * np.float32(COINCIDENT_R)
            if i > j:
                ry = -ry
            r2 = ry * ry
        if r2 < mat[M_H2]:
            return pair_force_density(rx, ry, rz, r2, v[j, 0] - v[i, 0], v[j, 1] - v[i, 1],
                                      v[j, 2] - v[i, 2], p[i], p[j], rho[j], mat)
        return zero, zero, zero

    @jit
    def poly6_pair(s, j, env):
        """s + (h^2 - r^2)^3 of neighbour j (the sum of eq. 4); env = (xi, yi, zi, x, h2)."""
        xi, yi, zi, x, h2 = env
        rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
        return s + poly6_sum_term(rx * rx + ry * ry + rz * rz, h2)

    @jit
    def force_pair(f, j, env):
        """f + pair_at(i, j) (eq. 7, 8); env = (i, x, v, p, rho, mat)."""
        i, x, v, p, rho, mat = env
        gx, gy, gz = pair_at(i, j, x, v, p, rho, mat)
        return f[0] + gx, f[1] + gy, f[2] + gz

    poly6_gather = gather.fluid_gather(jit, poly6_pair)
    force_gather = gather.fluid_gather(jit, force_pair)

    @jit
    def poly6_sum_at(i, x, cell_start, grid_f, grid_i, mat, lane, lanes):
        """sum_j (h^2 - r^2)^3 over the 27 neighbouring cells of particle i (their 9 rows,
        rows lane, lane + lanes, ...)."""
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        return poly6_gather(zero, xi, yi, zi, cell_start, grid_f, grid_i,
                            (xi, yi, zi, x, mat[M_H2]), lane, lanes)

    @jit
    def force_sum_at(i, x, v, rho, p, cell_start, grid_f, grid_i, mat, lane, lanes):
        """sum_j of pair_force_density on particle i over the 9 rows of its 27 neighbouring
        cells (rows lane, lane + lanes, ...)."""
        return force_gather((zero, zero, zero), x[i, 0], x[i, 1], x[i, 2], cell_start, grid_f,
                            grid_i, (i, x, v, p, rho, mat), lane, lanes)

    return SphFunctions(poly6_sum_term, pressure, pair_force_density, wall_face,
                        density_from_sum, accel_from_sum, pair_at, poly6_sum_at, force_sum_at,
                        wall_moments)


SphFunctions = namedtuple("SphFunctions", (
    "poly6_sum_term", "pressure", "pair_force_density", "wall_face", "density_from_sum",
    "accel_from_sum", "pair_at", "poly6_sum_at", "force_sum_at", "wall_moments"))
(poly6_sum_term, pressure, pair_force_density, wall_face, density_from_sum, accel_from_sum,
 pair_at, poly6_sum_at, force_sum_at, wall_moments) = for_target(build, "cpu")


# One density pass on both devices: the fluid-grid gather of poly6_pair, then eq. 4 and 9
# (density_from_sum). On the CPU it also lists each particle's neighbours (r < h), so the
# force pass visits ~30 neighbours instead of the ~200 candidates of 27 cells (3-4x faster
# there; the GPU scans the cells again instead of writing and reading a list). A particle
# with more than the list's width gets a count above it: the launcher then widens the list
# and runs the pass again, nothing is dropped. density_cpu / forces_cpu are the CUDA path's
# cell scans on the CPU (forces_cpu where the density ran on the GPU).
#
# The CPU's list passes are the gathers not folded through gather.py: numba's parfors
# drop the stores made through an array held in a tuple built inside the prange body (numba
# 0.68; the listing pair's env would hold nbr), and a chunked non-inlined call around the
# gather ran 3x slower (measured; likely the reference counting of the env's arrays, which
# made the list force pass ~35% slower as a gather too). The traversal is fluid_gather's 9
# rows, the pair terms poly6_sum_term and pair_at.
#
# Why the two forms stay (issue 13 asks one algorithm per system where it is fastest
# overall): the cell-scan form (density_cpu + forces_cpu, the CUDA kernels' gathers) on the
# CPU took 6.6-6.7x the list form's time for density + forces at 65,536 particles (2,881
# vs 436 ms and 987 vs 148 ms, medians of alternating runs on the loaded 2-core machine;
# `hetflow bench forms --sph 65536`), far past the 10% the CPU may lose; on the GPU the
# list would add a 48-wide int32 write and read per particle to passes that are
# memory-bound there, and the CUDA form is the one measured at 1M particles
# (docs/results.md). Same physics either way
# (pair terms and traversal order shared): rho agrees to 4e-7 relative between the forms.
@CPU_KERNEL
def density_list_cpu(x, cell_start, grid_f, grid_i, mat,
                     # outputs
                     rho, p, nbr, nbr_count):
    h2 = mat[M_H2]
    width = nbr.shape[1]
    for i in prange(x.shape[0]):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        ix, iy, iz = grid.cell_coords(xi, yi, zi, grid_f, grid_i)
        s = np.float32(0.0)
        c = 0
        for r in range(9):  # the 9 rows of gather.fluid_gather
            j0, j1 = grid.row_range(cell_start, grid_i, ix, iy + r % 3 - 1, iz + r // 3 - 1)
            for j in range(j0, j1):
                rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
                term = poly6_sum_term(rx * rx + ry * ry + rz * rz, h2)
                if term > np.float32(0.0):
                    s += term
                    if j != i:
                        if c < width:
                            nbr[i, c] = j
                        c += 1
        nbr_count[i] = c
        rho[i], p[i] = density_from_sum(s, xi, yi, zi, mat)


@CPU_KERNEL
def forces_list_cpu(x, v, rho, p, nbr, nbr_count, mat, step,
                    # outputs
                    a):
    """forces_cpu over the neighbour list (density_list_cpu); the loop over the list is
    written here, not by a gather, for the same reason as there (~35% slower as a gather)."""
    for i in prange(x.shape[0]):
        fx = fy = fz = np.float32(0.0)
        for k in range(nbr_count[i]):
            gx, gy, gz = pair_at(i, nbr[i, k], x, v, p, rho, mat)
            fx += gx
            fy += gy
            fz += gz
        a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(fx, fy, fz, x[i, 0], x[i, 1], x[i, 2],
                                                   v[i, 0], v[i, 1], v[i, 2], p[i], rho[i], mat,
                                                   step)


@CPU_KERNEL
def density_cpu(x, cell_start, grid_f, grid_i, mat, rho, p):
    for i in prange(x.shape[0]):
        s = poly6_sum_at(i, x, cell_start, grid_f, grid_i, mat, 0, 1)
        rho[i], p[i] = density_from_sum(s, x[i, 0], x[i, 1], x[i, 2], mat)


@CPU_KERNEL
def forces_cpu(x, v, rho, p, cell_start, grid_f, grid_i, mat, step, a):
    for i in prange(x.shape[0]):
        fx, fy, fz = force_sum_at(i, x, v, rho, p, cell_start, grid_f, grid_i, mat, 0, 1)
        a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(fx, fy, fz, x[i, 0], x[i, 1], x[i, 2],
                                                   v[i, 0], v[i, 1], v[i, 2], p[i], rho[i], mat,
                                                   step)


class NeighbourList:
    """The CPU density pass's neighbour list (world.resources["sph.neighbours"]), which the
    CPU force pass of the same substep reuses: `built_from` is the fluid.x column's version
    and row count it was built for, so a list from an earlier substep (or from before a
    density pass that ran on CUDA) is never read."""
    def __init__(self):
        self.nbr = np.zeros((0, 48), np.int32)
        self.count = np.zeros(0, np.int32)
        self.built_from = None

    def ensure(self, n, width=None):
        width = width or self.nbr.shape[1]
        if self.nbr.shape != (n, width):
            self.nbr = np.empty((n, width), np.int32)
            self.count = np.empty(n, np.int32)


def _grid_args(world):
    grid_f, grid_i = world.fluid_grid_spec.packed()
    return world.tables["fluid_grid"]["cell_start"].host, grid_f, grid_i


def density_system_cpu(world, dt_s):
    f = world.fluid
    cell_start, grid_f, grid_i = _grid_args(world)
    x, rho, p = f["x"].host, f["rho"].host, f["p"].host
    nl = world.resources["sph.neighbours"]
    nl.ensure(len(x))
    density_list_cpu(x, cell_start, grid_f, grid_i, world.material, rho, p, nl.nbr, nl.count)
    widest = int(nl.count.max()) if len(x) else 0
    if widest > nl.nbr.shape[1]:  # some particle has more neighbours than the list holds
        nl.ensure(len(x), width=1 << (widest - 1).bit_length())
        density_list_cpu(x, cell_start, grid_f, grid_i, world.material, rho, p, nl.nbr,
                         nl.count)
    nl.built_from = (f["x"].version, len(x))


def forces_system_cpu(world, dt_s):
    f = world.fluid
    x, v, rho, p, a = f["x"].host, f["v"].host, f["rho"].host, f["p"].host, f["a"].host
    nl = world.resources["sph.neighbours"]
    step = integrate.step_constants(world, dt_s)
    if nl.built_from == (f["x"].version, len(x)):  # the density pass ran on these positions
        forces_list_cpu(x, v, rho, p, nl.nbr, nl.count, world.material, step, a)
    else:
        cell_start, grid_f, grid_i = _grid_args(world)
        forces_cpu(x, v, rho, p, cell_start, grid_f, grid_i, world.material, step, a)


# --- CUDA ------------------------------------------------------------------------------
# coop_cuda.group_for(n, 9) threads per sorted particle, each taking every group-th of the 9
# cell rows; the same physics functions, compiled by cuda.jit.
_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    d = for_target(build, "cuda")
    density_from_sum, accel_from_sum = d.density_from_sum, d.accel_from_sum
    poly6_sum_at, force_sum_at = d.poly6_sum_at, d.force_sum_at
    group_sum, group_thread, put, BLOCK = coop_cuda.group_tools()

    @cuda_kernel(fastmath=True)
    def density_cuda(x, cell_start, grid_f, grid_i, mat, rho, p, group):
        sh = cuda.shared.array((1, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 1, group, x.shape[0])
        if live:
            sh[0, t] = poly6_sum_at(i, x, cell_start, grid_f, grid_i, mat, lane, group)
        group_sum(sh, 1, t, group)
        if live and lane == 0:
            rho[i], p[i] = density_from_sum(sh[0, t], x[i, 0], x[i, 1], x[i, 2], mat)

    @cuda_kernel(fastmath=True)
    def forces_cuda(x, v, rho, p, cell_start, grid_f, grid_i, mat, step, a, group):
        sh = cuda.shared.array((3, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 3, group, x.shape[0])
        if live:
            sh[0, t], sh[1, t], sh[2, t] = force_sum_at(i, x, v, rho, p, cell_start, grid_f,
                                                        grid_i, mat, lane, group)
        group_sum(sh, 3, t, group)
        if live and lane == 0:
            a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(
                sh[0, t], sh[1, t], sh[2, t], x[i, 0], x[i, 1], x[i, 2], v[i, 0], v[i, 1],
                v[i, 2], p[i], rho[i], mat, step)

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
    coop_cuda.launch(world.cuda, cuda_kernels()["density"], n, x, *_grid_args_cuda(world),
                     f["rho"].device_out((n,)), f["p"].device_out((n,)),
                     rows=coop_cuda.FLUID_GRID_ROWS)


def forces_system_cuda(world, dt_s):
    f = world.fluid
    x = f["x"].on("cuda")
    n = x.shape[0]
    coop_cuda.launch(world.cuda, cuda_kernels()["forces"], n, x, f["v"].on("cuda"),
                     f["rho"].on("cuda"), f["p"].on("cuda"), *_grid_args_cuda(world),
                     world.cuda.step, f["a"].device_out((n, 3)), rows=coop_cuda.FLUID_GRID_ROWS)


def _systems():
    from hetflow.scheduler import System
    grid_cols = ("fluid_grid.cell_start",)
    return (System("sph_density", reads=("fluid.x",) + grid_cols, writes=("fluid.rho", "fluid.p"),
                   cpu=density_system_cpu, cuda=density_system_cuda,
                   checks=("fluid.rho",), model=("fluid_grid_spec", "material"),
                   resources=("sph.neighbours",),
                   doc="eq. 4 density, eq. 9 pressure"),
            System("sph_forces", reads=("fluid.x", "fluid.v", "fluid.rho", "fluid.p") + grid_cols,
                   writes=("fluid.a",), cpu=forces_system_cpu, cuda=forces_system_cuda,
                   checks=("fluid.a",), model=("fluid_grid_spec", "material", "params"),
                   resources=("sph.neighbours",),
                   doc="eq. 7, 8, 10"))


DENSITY, FORCES = _systems()
