"""SPH system (paper section 3.1, after Müller et al. 2003).

Two passes over the sorted fluid: density (eq. 4 with the poly6 kernel), pressure (eq. 9),
the gradient moment (gradient_sum) and p / S (scaled_pressure, stored once per particle),
then the symmetric pressure force (eq. 7, spiky gradient, each pressure over its particle's
gradient sum), the viscosity force (eq. 8, viscosity Laplacian) and the acceleration
a = f / rho (eq. 10). With
F_i = (m_i / rho_i) f_i the pair forces are equal and opposite, so the internal forces
conserve linear momentum.

The container's faces are mirror planes (ghost particles, Takeda et al. 1994; Morris et al.
1997): a particle within h of a face sees the mirror images of its own neighbours (itself
included) across it, at the neighbour's density, the pressure carried hydrostatically across
the face (Adami et al. 2012) and the reversed velocity (no slip), so a particle at a wall has
the neighbourhood it would have inside the fluid, a free surface's included. The penalty
walls of the integrate system only back this up.

Material constants travel as one float32 array (`pack_material`), indexed by the M_* names.
"""
import math
from collections import namedtuple

import numpy as np
from numba import prange

from . import gather, grid, integrate
from .integrate import S_GX, S_GY, S_GZ
from .jit import CPU_DEVICE, CPU_KERNEL, for_target

M_H, M_H2, M_MASS, M_RHO0, M_K, M_MU, M_POLY6, M_SPIKY, M_VISC, M_TENSION = range(10)
M_WALL_LO, M_WALL_HI, M_WALL_MU = 10, 13, 16  # container faces (mirror planes)
M_PGRAD = 17  # PRESSURE_GRADIENT_SCALE
M_SLAT = 18   # lattice_gradient_sum: S of a particle without neighbours
M_RHO_SELF = 19  # m W_poly6(0): a particle's own share of its density
M_SELF_SCALE = 20  # 1 - M_RHO_SELF / rho0 (gradient_sum)
MATERIAL_SIZE = 21
NO_WALL_M = 1.0e30
# Eq. 7 as printed, sum_j m (p_i + p_j) / (2 rho_j) grad W, tends to (p_i grad 1 + grad p) / 2
# = grad p / 2 inside the fluid: it applies half the pressure gradient, and a column at rest
# then holds itself up at twice the hydrostatic pressure. Scaling eq. 7 by 2 keeps it
# symmetric (momentum-conserving) and makes the pressure of eq. 9 the mechanical pressure,
# with sound speed sqrt(k) as the CFL bound assumes (validation.md, hydrostatic column).
# Each particle's pressure is also divided by its own gradient sum S_i (gradient_sum: the SPH
# gradient of a linear field over the true one, 0.947 on the seeded lattice, ~0.93 on the
# packing a column settles into), so eq. 7 gives the gradient on whatever packing the
# particles have (docs/physics.md, section 1).
PRESSURE_GRADIENT_SCALE = 2.0
COINCIDENT_R = 1.0e-4  # pair_at: a coincident neighbour is taken this many h apart


def pack_material(material, container=None) -> np.ndarray:
    """float32 kernel constants of a FluidMaterial (Müller 2003 kernel normalisations) and
    the faces of the container box (none: faces at +-1e30 m, never reached)."""
    h = material.smoothing_length_m
    lo = container.min_m if container is not None else (-NO_WALL_M,) * 3
    hi = container.max_m if container is not None else (NO_WALL_M,) * 3
    rho_self = material.particle_mass_kg * 315.0 / (64.0 * math.pi * h ** 3)  # m W(0)
    return np.array([
        h, h * h, material.particle_mass_kg, material.rest_density_kg_m3,
        material.stiffness_m2_s2, material.viscosity_pa_s,
        315.0 / (64.0 * math.pi * h ** 9),   # poly6: W = C (h^2 - r^2)^3
        45.0 / (math.pi * h ** 6),           # spiky: |grad W| = C (h - r)^2
        45.0 / (math.pi * h ** 6),           # viscosity: lap W = C (h - r)
        material.tension_scale, *lo, *hi,
        material.viscosity_pa_s if container is None or container.wall_viscosity_pa_s is None
        else container.wall_viscosity_pa_s,
        PRESSURE_GRADIENT_SCALE, lattice_gradient_sum(material.particle_spacing_m, h),
        rho_self, 1.0 - rho_self / material.rest_density_kg_m3,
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


def build(jit):
    """Per-particle SPH physics: the pair terms and the gathers folding them over the fluid
    grid (gather.py) or the CPU neighbour list; the CPU and CUDA kernels only choose i,
    finish the sum (density_from_sum, accel_from_sum) and store the result."""
    zero, one, half, two = np.float32(0.0), np.float32(1.0), np.float32(0.5), np.float32(2.0)
    third = np.float32(1.0 / 3.0)

    @jit
    def poly6_sum_term(r2, h2):
        """(h^2 - r^2)^3 inside the support, else 0; times M_POLY6 gives W (eq. 4)."""
        d = h2 - r2
        if d > zero:
            return d * d * d
        return zero

    @jit
    def moment_sum_term(r2, mat):
        """r (h - r)^2 for 0 < r < h, else 0; times m M_SPIKY / 3 it is i's share of the
        gradient moment (eq. 7's gradient sum times rho_i, gradient_sum)."""
        if r2 > zero and r2 < mat[M_H2]:
            r = math.sqrt(r2)
            q = mat[M_H] - r
            return r * q * q
        return zero

    @jit
    def gradient_sum(rho, moment, mat):
        """S_i = moment_i (1 - rho_self / rho0) / (rho_i - rho_self): the gradient moment
        sum_j m (x_j - x_i) . grad_i W_spiky / 3 over the neighbours' own density share
        (rho_self = m W(0), M_RHO_SELF; M_SELF_SCALE = 1 - rho_self / rho0), so S is the
        seeded lattice's where the neighbours sit as on the lattice; the lattice's S where
        i has no neighbour within h."""
        rest = rho - mat[M_RHO_SELF]
        if moment > zero and rest > zero:
            return moment * mat[M_SELF_SCALE] / rest
        return mat[M_SLAT]

    @jit
    def scaled_pressure(p, rho, moment, mat):
        """p / S (gradient_sum, one division): the pressure as eq. 7 weighs it, so that the
        pair sum over i's own neighbourhood gives the gradient of a linear p exactly."""
        rest = rho - mat[M_RHO_SELF]
        if moment > zero and rest > zero:
            return p * rest / (moment * mat[M_SELF_SCALE])
        return p / mat[M_SLAT]

    @jit
    def pressure(rho, mat):
        """eq. 9, p = k (rho - rho0); tension (rho < rho0) scaled by M_TENSION."""
        p = mat[M_K] * (rho - mat[M_RHO0])
        if p < zero:
            p = p * mat[M_TENSION]
        return p

    @jit
    def pair_force_mu(dx, dy, dz, r2, dvx, dvy, dvz, p_i, p_j, rho_j, mu, mat):
        """Force density on i from j: eq. 7 (pressure) + eq. 8 (viscosity mu).
        (dx, dy, dz) = x_i - x_j, (dvx, dvy, dvz) = v_j - v_i, 0 < r < h; p_i, p_j are
        the scaled pressures p / S of each (scaled_pressure). q = h - r is clamped at 0,
        so a listed neighbour whose r rounds to h or past it adds nothing (forces_list_cpu
        takes the list's pairs without testing r < h again)."""
        r = math.sqrt(r2)
        q = max(mat[M_H] - r, zero)
        m_over_rho = mat[M_MASS] / rho_j
        # eq. 7: -m (p_i / S_i + p_j / S_j) / (2 rho_j) grad W_spiky, grad W = -C (h - r)^2
        # r_vec / r, times M_PGRAD (PRESSURE_GRADIENT_SCALE)
        fp = m_over_rho * half * (p_i + p_j) * (mat[M_SPIKY] * mat[M_PGRAD]) * q * q / r
        # eq. 8: mu m (v_j - v_i) / rho_j lap W_visc, lap W = C (h - r)
        fv = mu * m_over_rho * mat[M_VISC] * q
        return fp * dx + fv * dvx, fp * dy + fv * dvy, fp * dz + fv * dvz

    @jit
    def pair_force_density(dx, dy, dz, r2, dvx, dvy, dvz, p_i, p_j, rho_j, mat):
        """pair_force_mu between two fluid particles (the fluid's viscosity)."""
        return pair_force_mu(dx, dy, dz, r2, dvx, dvy, dvz, p_i, p_j, rho_j, mat[M_MU], mat)

    @jit
    def face_mask(xi, yi, zi, mat):
        """Bits of the container faces within h of (xi, yi, zi): bit 2a the low face of axis
        a, bit 2a + 1 the high one; 0 away from every face (no mirror images)."""
        h = mat[M_H]
        mask = 0
        if xi - mat[M_WALL_LO] < h:
            mask |= 1
        if mat[M_WALL_HI] - xi < h:
            mask |= 2
        if yi - mat[M_WALL_LO + 1] < h:
            mask |= 4
        if mat[M_WALL_HI + 1] - yi < h:
            mask |= 8
        if zi - mat[M_WALL_LO + 2] < h:
            mask |= 16
        if mat[M_WALL_HI + 2] - zi < h:
            mask |= 32
        return mask

    @jit
    def axis_options(mask, axis):
        """1 + the number of `axis`'s faces in mask: an image's choices on that axis."""
        code = (mask >> (2 * axis)) & 3
        return 1 + (code & 1) + (code >> 1)

    @jit
    def image_coord(c, k, mask, axis, mat):
        """Choice k of `axis` for coordinate c: 0 leaves it, k >= 1 mirrors it across the
        k-th of the axis's faces in mask (the low one first)."""
        if k == 0:
            return c
        if k == 1 and ((mask >> (2 * axis)) & 1) != 0:
            return two * mat[M_WALL_LO + axis] - c
        return two * mat[M_WALL_HI + axis] - c

    @jit
    def image_count(mask):
        """1 + the mirror images of a particle across the faces in mask: every combination
        of at most one face per axis (axis_options), so a corner of three faces gives the 7
        images of a mirrored octant; 1 (the particle alone) away from the faces."""
        return axis_options(mask, 0) * axis_options(mask, 1) * axis_options(mask, 2)

    @jit
    def image_query(xi, yi, zi, k, mask, mat):
        """Query point k of a particle at (xi, yi, zi) (0 <= k < image_count(mask)): k = 0
        the particle itself, k >= 1 its k-th mirror image (k = kx + nx (ky + ny kz), each
        axis's choice as image_coord takes it). A mirror is an isometry and its own inverse,
        so |x_i - image of x_j| = |image of x_i - x_j|: the images of i's neighbours that
        lie within h of i are the particles within h of i's image, a gather at that point
        with the pair terms of the particle itself."""
        nx, ny = axis_options(mask, 0), axis_options(mask, 1)
        return (image_coord(xi, k % nx, mask, 0, mat),
                image_coord(yi, (k // nx) % ny, mask, 1, mat),
                image_coord(zi, k // (nx * ny), mask, 2, mat))

    @jit
    def image_frame(i, k, mask, x, v, ps, mat, step):
        """What image_pair_at takes of particle i's query point k >= 1 (image_query): the
        point; the signs of the mirrored axes (x_i - x_image is q - x_j with those axes'
        signs turned); the step's (ramped) gravity g on the mirrored axes, zero on the
        others, and gw = sum of g_a (q_a + x_i_a), so that g . (x_image - x_j) = gw - 2 g .
        x_j (on a mirrored axis x_image - x_j = 2 w - 2 x_j, and the face is at w = (q +
        x_i) / 2); i's velocity and scaled pressure. Floats only: the CPU list kernel passes
        the columns beside it (an env tuple of arrays built in its prange body ran the
        pass 35% slower)."""
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        qx, qy, qz = image_query(xi, yi, zi, k, mask, mat)
        nx, ny = axis_options(mask, 0), axis_options(mask, 1)
        cx, cy, cz = k % nx, (k // nx) % ny, k // (nx * ny)
        gx = step[S_GX] if cx != 0 else zero
        gy = step[S_GY] if cy != 0 else zero
        gz = step[S_GZ] if cz != 0 else zero
        return (qx, qy, qz, -one if cx != 0 else one, -one if cy != 0 else one,
                -one if cz != 0 else one, gx * (qx + xi) + gy * (qy + yi) + gz * (qz + zi),
                gx, gy, gz, v[i, 0], v[i, 1], v[i, 2], ps[i])

    @jit
    def image_pair_at(f, j, fr, x, v, ps, rho, moment, mat):
        """f + the force density on i (eq. 7, 8) of the mirror image of neighbour j (j = i
        too: a particle's own image) found at i's query point (fr: image_frame). An image
        has j's density, the pressure carried from j along the hydrostatic gradient, p_j +
        rho_j g . (x_image - x_j) (Adami et al. 2012 with the wall at rest; eq. 9's tension
        scaling below zero; a side face's image is at j's height, so p_j), and velocity
        -v_j: the wall, halfway between, at rest (no slip, Morris et al. 1997), with the
        container's viscosity M_WALL_MU. Pressures are scaled (p / S): an image's
        neighbourhood is j's mirrored, so its pressure is scaled by j's S, (p_j + rho_j g .
        d) / S_j = ps_j + rho_j g . d / S_j."""
        qx, qy, qz, sx, sy, sz, gw, gx, gy, gz, vxi, vyi, vzi, ps_i = fr
        dx, dy, dz = qx - x[j, 0], qy - x[j, 1], qz - x[j, 2]
        r2 = dx * dx + dy * dy + dz * dz
        if r2 > zero and r2 < mat[M_H2]:
            rho_j = rho[j]
            pk = ps[j] + rho_j * (gw - two * (gx * x[j, 0] + gy * x[j, 1] + gz * x[j, 2])) \
                / gradient_sum(rho_j, moment[j], mat)
            if pk < zero:
                pk = pk * mat[M_TENSION]
            g = pair_force_mu(sx * dx, sy * dy, sz * dz, r2, -v[j, 0] - vxi, -v[j, 1] - vyi,
                              -v[j, 2] - vzi, ps_i, pk, rho_j, mat[M_WALL_MU], mat)
            return f[0] + g[0], f[1] + g[1], f[2] + g[2]
        return f

    @jit
    def image_pair(f, j, env):
        """image_pair_at as a gather's pair; env = (image_frame, x, v, ps, rho, moment,
        mat)."""
        fr, x, v, ps, rho, moment, mat = env
        return image_pair_at(f, j, fr, x, v, ps, rho, moment, mat)

    @jit
    def density_from_sum(sums, mat):
        """eq. 4 from sum_j (h^2 - r^2)^3, eq. 9, and the gradient moment sum_j m (x_j - x_i)
        . grad_i W_spiky / 3 from sum_j r (h - r)^2 (mirror images included): rho, p, moment
        (gradient_sum) and the scaled pressure p / S that eq. 7 weighs (scaled_pressure,
        once per particle here so that the force pass reads it instead of dividing per
        pair)."""
        rho = mat[M_MASS] * mat[M_POLY6] * sums[0]
        p = pressure(rho, mat)
        moment = mat[M_MASS] * mat[M_SPIKY] * third * sums[1]
        return rho, p, moment, scaled_pressure(p, rho, moment, mat)

    @jit
    def accel_from_sum(fx, fy, fz, rho_i):
        """eq. 10: a = f / rho from the force density sum (mirror images included)."""
        inv_rho = one / rho_i
        return fx * inv_rho, fy * inv_rho, fz * inv_rho

    @jit
    def pair_offset(i, j, x, mat):
        """x_i - x_j and r^2 for neighbour j != i. A neighbour at r = 0 (coincident) is taken
        at r = COINCIDENT_R * h along +y if i < j, -y if i > j (the spiky gradient's limit,
        C h^2, in a defined direction): the two rows compute opposite forces, so coincident
        particles separate."""
        rx, ry, rz = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1], x[i, 2] - x[j, 2]
        r2 = rx * rx + ry * ry + rz * rz
        if r2 <= zero:
            ry = mat[M_H] * np.float32(COINCIDENT_R)
            if i > j:
                ry = -ry
            r2 = ry * ry
        return rx, ry, rz, r2

    @jit
    def listed_pair(i, j, x, v, ps_i, ps, rho, mat):
        """pair_force_density of neighbour j != i found within h by the density pass (the
        CPU list: no test of r < h, pair_force_mu's q >= 0 covers a pair at h); ps: the
        scaled pressures (fluid.ps), ps_i = ps[i]: one read per neighbour, no division."""
        rx, ry, rz, r2 = pair_offset(i, j, x, mat)
        return pair_force_density(rx, ry, rz, r2, v[j, 0] - v[i, 0], v[j, 1] - v[i, 1],
                                  v[j, 2] - v[i, 2], ps_i, ps[j], rho[j], mat)

    @jit
    def pair_at(i, j, x, v, ps_i, ps, rho, mat):
        """pair_force_density of candidate j on i from the columns: zero for j = i and for
        r >= h (listed_pair, pair_offset's coincident rule)."""
        if i == j:
            return zero, zero, zero
        rx, ry, rz, r2 = pair_offset(i, j, x, mat)
        if r2 < mat[M_H2]:
            return pair_force_density(rx, ry, rz, r2, v[j, 0] - v[i, 0], v[j, 1] - v[i, 1],
                                      v[j, 2] - v[i, 2], ps_i, ps[j], rho[j], mat)
        return zero, zero, zero

    @jit
    def poly6_pair(s, j, env):
        """s = (poly6, moment) sums + (h^2 - r^2)^3, r (h - r)^2 of neighbour j of the query
        point (qx, qy, qz) (the sum of eq. 4, the gradient moment; zero past h): the
        particle itself or one of its mirror images (image_query); env = (qx, qy, qz, x,
        mat)."""
        qx, qy, qz, x, mat = env
        rx, ry, rz = qx - x[j, 0], qy - x[j, 1], qz - x[j, 2]
        r2 = rx * rx + ry * ry + rz * rz
        return s[0] + poly6_sum_term(r2, mat[M_H2]), s[1] + moment_sum_term(r2, mat)

    @jit
    def force_pair(f, j, env):
        """f + pair_at(i, j) (eq. 7, 8); env = (i, x, v, ps_i, ps, rho, mat)."""
        i, x, v, ps_i, ps, rho, mat = env
        gx, gy, gz = pair_at(i, j, x, v, ps_i, ps, rho, mat)
        return f[0] + gx, f[1] + gy, f[2] + gz

    poly6_gather = gather.fluid_gather(jit, poly6_pair)
    force_gather = gather.fluid_gather(jit, force_pair)
    image_gather = gather.fluid_gather(jit, image_pair)

    @jit
    def queries(i, x, mat):
        """(face mask, query points) of particle i: image_count of the faces within h."""
        mask = face_mask(x[i, 0], x[i, 1], x[i, 2], mat)
        return mask, image_count(mask)

    @jit
    def poly6_sum_at(i, k0, k1, mask, x, cell_start, grid_f, grid_i, mat, lane, lanes):
        """(sum_j (h^2 - r^2)^3, sum_j r (h - r)^2) over the 27 neighbouring cells (their 9
        rows, rows lane, lane + lanes, ...) of particle i's query points k0 .. k1 - 1
        (image_query; mask: i's faces, queries): 0, 1 the particle alone, 0, image_count
        its whole sum, mirror images included."""
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        s = (zero, zero)
        for k in range(k0, k1):
            qx, qy, qz = image_query(xi, yi, zi, k, mask, mat)
            s = poly6_gather(s, qx, qy, qz, cell_start, grid_f, grid_i, (qx, qy, qz, x, mat),
                             lane, lanes)
        return s

    @jit
    def force_sum_at(i, x, v, rho, ps, cell_start, grid_f, grid_i, mat, lane, lanes):
        """sum_j of pair_force_density on particle i over the 9 rows of its 27 neighbouring
        cells (rows lane, lane + lanes, ...); ps: the scaled pressures (fluid.ps); no mirror
        images (force_images_at)."""
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        return force_gather((zero, zero, zero), xi, yi, zi, cell_start, grid_f, grid_i,
                            (i, x, v, ps[i], ps, rho, mat), lane, lanes)

    @jit
    def force_images_at(f, i, k1, mask, x, v, rho, ps, moment, cell_start, grid_f, grid_i, mat,
                        step, lane, lanes):
        """f + the force density on particle i of its neighbours' mirror images (image_pair)
        at its query points 1 .. k1 - 1 (queries), moment for the images' S_j."""
        for k in range(1, k1):
            fr = image_frame(i, k, mask, x, v, ps, mat, step)
            f = image_gather(f, fr[0], fr[1], fr[2], cell_start, grid_f, grid_i,
                             (fr, x, v, ps, rho, moment, mat), lane, lanes)
        return f

    return SphFunctions(poly6_sum_term, moment_sum_term, gradient_sum, scaled_pressure,
                        pressure, pair_force_density, face_mask, image_count, image_query,
                        image_frame, image_pair_at, image_pair, poly6_pair, density_from_sum,
                        accel_from_sum, listed_pair, pair_at, queries, poly6_sum_at,
                        force_sum_at, force_images_at)


SphFunctions = namedtuple("SphFunctions", (
    "poly6_sum_term", "moment_sum_term", "gradient_sum", "scaled_pressure", "pressure",
    "pair_force_density", "face_mask", "image_count", "image_query", "image_frame",
    "image_pair_at", "image_pair", "poly6_pair", "density_from_sum", "accel_from_sum",
    "listed_pair", "pair_at", "queries", "poly6_sum_at", "force_sum_at", "force_images_at"))
(poly6_sum_term, moment_sum_term, gradient_sum, scaled_pressure, pressure, pair_force_density,
 face_mask, image_count, image_query, image_frame, image_pair_at, image_pair, poly6_pair,
 density_from_sum, accel_from_sum, listed_pair, pair_at, queries, poly6_sum_at, force_sum_at,
 force_images_at) = for_target(build, "cpu")


# One density pass on both devices: the fluid-grid gather of poly6_pair, then eq. 4 and 9
# (density_from_sum). On the CPU it also lists each particle's neighbours (r < h), so the
# force pass visits ~30 neighbours instead of the ~200 candidates of 27 cells (3-4x faster
# there; the GPU scans the cells again instead of writing and reading a list). The list
# holds its width less one (list_within's last place takes the writes past it): a particle
# with as many neighbours or more makes the launcher widen the list and run the pass again,
# nothing is dropped. density_cpu / forces_cpu are the CUDA path's cell scans on the CPU
# (forces_cpu where the density ran on the GPU).
#
# The CPU's list passes are the gathers not folded through gather.py: numba's parfors
# drop the stores made through an array held in a tuple built inside the prange body (numba
# 0.68; the listing pair's env would hold nbr), and a chunked non-inlined call around the
# gather ran 3x slower (measured; likely the reference counting of the env's arrays, which
# made the list force pass ~35% slower as a gather too). The traversal is fluid_gather's 9
# rows, the pair terms poly6_sum_term, moment_sum_term, poly6_pair, image_pair_at and pair_at's
# (listed_pair: pair_at without the r < h test the list has already made).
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
@CPU_DEVICE
def list_neighbours(i, xi, yi, zi, x, cell_start, grid_f, grid_i, h2, nbr):
    """Lists particle i's neighbours j != i with r^2 < h^2 (poly6_sum_term > 0) into nbr[i]
    in fluid_gather's row order; returns how many there are (from nbr's width less one on,
    only the count is right, and the launcher widens the list). No branch on the distance
    test (list_within) and none for j != i (i's row is read as the two runs around i): in a
    disordered fluid the test of each of the ~200 candidates is unpredictable. Measured on
    the 2-core CPU, the same list (docs/results.md): settled S4's density pass 1.66 -> 1.04
    ms, the 65k block's after 400 substeps 12.1 -> 10.3 ms; on the block's seeded lattice,
    where the branch predicts well, 1-7% slower."""
    ix, iy, iz = grid.cell_coords(xi, yi, zi, grid_f, grid_i)
    row = nbr[i]
    last = np.uint64(nbr.shape[1] - 1)
    c = np.uint64(0)
    for r in range(9):  # the 9 rows of gather.fluid_gather
        j0, j1 = grid.row_range(cell_start, grid_i, ix, iy + r % 3 - 1, iz + r // 3 - 1)
        c = list_within(xi, yi, zi, x, j0, min(j1, i), h2, row, last, c)  # i itself left out
        c = list_within(xi, yi, zi, x, max(j0, i + 1), j1, h2, row, last, c)
    return np.int64(c)


@CPU_DEVICE
def list_within(xi, yi, zi, x, j0, j1, h2, row, last, c):
    """Rows j0 .. j1 - 1 within h appended to `row` from its c-th place (c unsigned: no
    index wraparound code): every candidate is written at the next place, which moves on
    only for a neighbour; past `last` the writes go to `last`."""
    if j1 <= j0:
        return c
    if c + np.uint64(j1 - j0) <= last:  # room for every candidate: no clamp of the place
        for j in range(j0, j1):
            rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
            row[c] = j
            c += np.uint64(rx * rx + ry * ry + rz * rz < h2)
        return c
    for j in range(j0, j1):
        rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
        row[min(c, last)] = j
        c += np.uint64(rx * rx + ry * ry + rz * rz < h2)
    return c


@CPU_DEVICE
def listed_sums(i, xi, yi, zi, x, nbr, count, mask, mat):
    """poly6_pair's (poly6, moment) sums of particle i over itself and its `count` listed
    neighbours, then those of its mirror images (image_query; mask: its faces): the
    particles within h of an image are among the list (for particles inside the box a
    mirror image of i is never nearer to j than i is). A loop without branches for the
    moment's square root, apart from the listing's."""
    h2 = mat[M_H2]
    sw = poly6_sum_term(np.float32(0.0), h2)  # i itself; r = 0 adds no moment
    sm = np.float32(0.0)
    for k in range(count):
        j = nbr[i, k]
        rx, ry, rz = xi - x[j, 0], yi - x[j, 1], zi - x[j, 2]
        r2 = rx * rx + ry * ry + rz * rz
        sw += poly6_sum_term(r2, h2)
        sm += moment_sum_term(r2, mat)
    s = (sw, sm)
    for q in range(1, image_count(mask)):
        qx, qy, qz = image_query(xi, yi, zi, q, mask, mat)
        env = (qx, qy, qz, x, mat)
        s = poly6_pair(s, i, env)
        for k in range(count):
            s = poly6_pair(s, nbr[i, k], env)
    return s


@CPU_KERNEL
def density_list_cpu(x, cell_start, grid_f, grid_i, mat,
                     # outputs
                     rho, p, moment, ps, nbr, nbr_count):
    """The density pass over the cells that lists each particle's neighbours, then sums
    the pair terms over the list (list_neighbours, listed_sums): the moment's r = sqrt(r^2)
    is taken for the ~30 neighbours in a loop of its own (measured: 1.2x faster than in
    the branch of the ~200-candidate scan, issue 13; LLVM vectorises that loop). Past the
    list's places the sums are short, and the launcher runs the pass again on a wider list."""
    h2 = mat[M_H2]
    width = nbr.shape[1]
    for i in prange(x.shape[0]):
        xi, yi, zi = x[i, 0], x[i, 1], x[i, 2]
        c = list_neighbours(i, xi, yi, zi, x, cell_start, grid_f, grid_i, h2, nbr)
        s = listed_sums(i, xi, yi, zi, x, nbr, min(c, width - 1), face_mask(xi, yi, zi, mat),
                        mat)
        nbr_count[i] = c
        rho[i], p[i], moment[i], ps[i] = density_from_sum(s, mat)


@CPU_KERNEL
def forces_list_cpu(x, v, rho, ps, moment, nbr, nbr_count, mat, step,
                    # outputs
                    a):
    """forces_cpu over the neighbour list (density_list_cpu); the loop over the list is
    written here, not by a gather, for the same reason as there (~35% slower as a gather).
    The list's pairs (listed_pair) go in a loop without branches, the mirror images of
    particles within h of a face in one of their own after it (measured: 1.35x faster than
    both in one loop, issue 13: LLVM vectorises the pair loop 8 wide, AVX2 gathers)."""
    for i in prange(x.shape[0]):
        fx = fy = fz = np.float32(0.0)
        ps_i = ps[i]
        count = nbr_count[i]
        for k in range(count):
            gx, gy, gz = listed_pair(i, nbr[i, k], x, v, ps_i, ps, rho, mat)
            fx += gx
            fy += gy
            fz += gz
        mask, k1 = queries(i, x, mat)
        for q in range(1, k1):  # the mirror images (listed_sums), the particle's own included
            fr = image_frame(i, q, mask, x, v, ps, mat, step)
            fx, fy, fz = image_pair_at((fx, fy, fz), i, fr, x, v, ps, rho, moment, mat)
            for k in range(count):
                fx, fy, fz = image_pair_at((fx, fy, fz), nbr[i, k], fr, x, v, ps, rho, moment,
                                           mat)
        a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(fx, fy, fz, rho[i])


@CPU_KERNEL
def density_cpu(x, cell_start, grid_f, grid_i, mat, rho, p, moment, ps):
    for i in prange(x.shape[0]):
        mask, k1 = queries(i, x, mat)
        s = poly6_sum_at(i, 0, k1, mask, x, cell_start, grid_f, grid_i, mat, 0, 1)
        rho[i], p[i], moment[i], ps[i] = density_from_sum(s, mat)


@CPU_KERNEL
def forces_cpu(x, v, rho, ps, moment, cell_start, grid_f, grid_i, mat, step, a):
    for i in prange(x.shape[0]):
        f = force_sum_at(i, x, v, rho, ps, cell_start, grid_f, grid_i, mat, 0, 1)
        mask, k1 = queries(i, x, mat)
        fx, fy, fz = force_images_at(f, i, k1, mask, x, v, rho, ps, moment, cell_start, grid_f,
                                     grid_i, mat, step, 0, 1)
        a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(fx, fy, fz, rho[i])


class NeighbourList:
    """The CPU density pass's neighbour list (world.resources["sph.neighbours"]), which the
    CPU force pass of the same substep reuses: `built_from` is the fluid.x column's version
    and row count it was built for, so a list from an earlier substep (or from before a
    density pass that ran on CUDA) is never read."""
    def __init__(self, width=48):
        self.nbr = np.zeros((0, width), np.int32)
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
    x = f["x"].host
    out = f["rho"].host, f["p"].host, f["moment"].host, f["ps"].host
    nl = world.resources["sph.neighbours"]
    nl.ensure(len(x))
    density_list_cpu(x, cell_start, grid_f, grid_i, world.material, *out, nl.nbr, nl.count)
    widest = int(nl.count.max()) if len(x) else 0
    if widest >= nl.nbr.shape[1]:  # the list holds width - 1 (list_within's last place)
        nl.ensure(len(x), width=1 << widest.bit_length())
        density_list_cpu(x, cell_start, grid_f, grid_i, world.material, *out, nl.nbr,
                         nl.count)
    nl.built_from = (f["x"].version, len(x))


def forces_system_cpu(world, dt_s):
    f = world.fluid
    x, v, rho, ps, a = f["x"].host, f["v"].host, f["rho"].host, f["ps"].host, f["a"].host
    moment = f["moment"].host
    nl = world.resources["sph.neighbours"]
    step = integrate.step_constants(world, dt_s)
    if nl.built_from == (f["x"].version, len(x)):  # the density pass ran on these positions
        forces_list_cpu(x, v, rho, ps, moment, nl.nbr, nl.count, world.material, step, a)
    else:
        cell_start, grid_f, grid_i = _grid_args(world)
        forces_cpu(x, v, rho, ps, moment, cell_start, grid_f, grid_i, world.material, step, a)


def _systems():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    grid_cols = ("fluid_grid.cell_start",)
    return (System("sph_density", reads=("fluid.x",) + grid_cols,
                   writes=("fluid.rho", "fluid.p", "fluid.moment", "fluid.ps"),
                   cpu=density_system_cpu, cuda=cuda_path("sph_cuda", "density_system_cuda"),
                   checks=("fluid.rho",), model=("fluid_grid_spec", "material"),
                   resources=("sph.neighbours",),
                   doc="eq. 4 density, eq. 9 pressure, the gradient moment, p / S"),
            System("sph_forces",
                   reads=("fluid.x", "fluid.v", "fluid.rho", "fluid.ps", "fluid.moment")
                   + grid_cols,
                   writes=("fluid.a",), cpu=forces_system_cpu,
                   cuda=cuda_path("sph_cuda", "forces_system_cuda"),
                   checks=("fluid.a",), model=("fluid_grid_spec", "material", "params"),
                   resources=("sph.neighbours",),
                   doc="eq. 7, 8, 10"))


DENSITY, FORCES = _systems()
