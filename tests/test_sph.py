"""The CPU neighbour-list passes equal the cell-scan passes (the CUDA path's), including when
a particle has more neighbours than the list holds (the list widens, nothing is dropped)."""
import numpy as np
import pytest

from hetflow import scenes
from hetflow.systems import integrate, sph

LIST_VS_SCAN_REL_TOL = 1e-5  # float32, different summation order
# p = k (rho - rho0) turns density round-off of 1e-7 into pressure differences ~1e-4
ACCEL_TOL_OF_MAX = 2e-4


def scan_reference(world, density=True):
    f = world.fluid
    cell_start, grid_f, grid_i = sph._grid_args(world)
    rho, p, a = f.host("rho").copy(), f.host("p").copy(), np.empty_like(f.host("a"))
    moment, ps = f.host("moment").copy(), f.host("ps").copy()
    if density:
        sph.density_cpu(f.host("x"), cell_start, grid_f, grid_i, world.material, rho, p,
                        moment, ps)
    sph.forces_cpu(f.host("x"), f.host("v"), rho, ps, moment, cell_start, grid_f, grid_i,
                   world.material, integrate.step_constants(world, 0.0), a)
    return rho, a


@pytest.mark.parametrize("width", [4, "widest"])
def test_neighbour_list_matches_cell_scan_and_widens(width):
    """Too narrow a list widens, down to the edge: the list holds its width less one
    (sph.list_within's last place takes the writes past it), so a particle with exactly
    `width` neighbours widens it too."""
    world = scenes.make("dam-break", resolution=8, depth_cells=4)
    for _ in range(3):
        world.step()
    world.scheduler.systems[0].impl("cpu")(world, 0.0)       # sort
    sph.density_system_cpu(world, 0.0)
    widest = int(world.resources["sph.neighbours"].count.max())
    world.resources["sph.neighbours"] = sph.NeighbourList()
    world.resources["sph.neighbours"].ensure(len(world.fluid),
                                             width=widest if width == "widest" else width)
    sph.density_system_cpu(world, 0.0)
    sph.forces_system_cpu(world, 0.0)
    nl = world.resources["sph.neighbours"]
    assert nl.nbr.shape[1] > nl.count.max() == widest > 4
    rho, a = scan_reference(world)
    np.testing.assert_allclose(world.fluid.host("rho"), rho, rtol=LIST_VS_SCAN_REL_TOL)
    scale = np.abs(a).max()
    np.testing.assert_allclose(world.fluid.host("a"), a, rtol=0, atol=ACCEL_TOL_OF_MAX * scale)


def test_forces_without_a_fresh_list_scan_the_cells():
    world = scenes.make("dam-break", resolution=6, depth_cells=3)
    world.step()
    world.fluid["x"].written("cpu")  # positions written since the list was built (e.g. the
    # density pass ran on the GPU this substep, after the CPU one of the last): not reused
    sph.forces_system_cpu(world, 0.0)
    _, a = scan_reference(world, density=False)
    np.testing.assert_array_equal(world.fluid.host("a"), a)


def test_coincident_fluid_particles_push_apart_oppositely():
    """A neighbour at r = 0 gets the spiky gradient's limit along +y (i < j) / -y (i > j):
    equal and opposite, so two coincident fluid particles separate (issue 14)."""
    world = scenes.make("dam-break", resolution=6, depth_cells=3)
    mat = world.material
    x = np.array([[0.1, 0.1, 0.05], [0.1, 0.1, 0.05]], np.float32)
    v = np.zeros_like(x)
    p = np.array([50.0, 50.0], np.float32)
    rho = np.array([1000.0, 1000.0], np.float32)
    moment = np.zeros(2, np.float32)  # no neighbour at r > 0: the lattice's gradient sum
    ps = np.array([sph.scaled_pressure(p[k], rho[k], moment[k], mat) for k in range(2)],
                  np.float32)
    f01 = np.array(sph.pair_at(0, 1, x, v, ps[0], ps, rho, mat))
    f10 = np.array(sph.pair_at(1, 0, x, v, ps[1], ps, rho, mat))
    assert f01[1] > 0 and f01[0] == 0 and f01[2] == 0
    np.testing.assert_array_equal(f01, -f10)
    assert sph.pair_at(0, 0, x, v, ps[0], ps, rho, mat) == (0, 0, 0)
    # the CPU list's form of the pair (no r < h test) gives the same forces
    np.testing.assert_array_equal(sph.listed_pair(0, 1, x, v, ps[0], ps, rho, mat), f01)
    np.testing.assert_array_equal(sph.listed_pair(1, 0, x, v, ps[1], ps, rho, mat), f10)


MIRROR_RHO_RTOL = 1e-5     # float32 sums vs float64 brute force
MIRROR_ACC_TOL_OF_MAX = 2e-4
# fluid.ps = p / S against p over the float64 reference's S (S's sums to ~1e-5, p's own
# round-off relative to its largest value as for ACCEL_TOL_OF_MAX)
SCALED_P_RTOL = 2e-4


def ghost_reference(world):
    """rho, the gradient moment and a of every particle from explicit ghost particles
    (float64): each particle mirrored across every container face and every pair and triple
    of faces on different axes, with its density, pressure p_j + rho_j g . (x_ghost - x_j)
    (tension scaled below zero), gradient sum S_j and velocity -v_j; eq. 4, the moment
    sum_j m (x_j - x_i) . grad W / 3 and S_i = moment (1 - rho_self / rho0) / (rho_i -
    rho_self), eq. 7 with p / S, 8, 10 over particles and ghosts within h."""
    f, mat = world.fluid, world.material.astype(np.float64)
    x, v = f.host("x").astype(np.float64), f.host("v").astype(np.float64)
    rho, p = f.host("rho").astype(np.float64), f.host("p").astype(np.float64)
    g = np.asarray(world.gravity_m_s2(), np.float64)
    lo, hi = mat[sph.M_WALL_LO:sph.M_WALL_LO + 3], mat[sph.M_WALL_HI:sph.M_WALL_HI + 3]
    h, m = mat[sph.M_H], mat[sph.M_MASS]
    images = []  # (positions, velocities, pressures, viscosity) of the particles, the ghosts
    for c in np.ndindex(3, 3, 3):
        xg = x.copy()
        for axis, side in enumerate(c):
            if side:
                xg[:, axis] = 2 * (lo if side == 1 else hi)[axis] - x[:, axis]
        if any(c):
            pg = p + rho * ((xg - x) @ g)
            pg = np.where(pg < 0, pg * mat[sph.M_TENSION], pg)
            images.append((xg, -v, pg, mat[sph.M_WALL_MU]))
        else:
            images.append((x, v, p, mat[sph.M_MU]))
    n = len(x)
    rho_ref, moment_ref, a_ref = np.zeros(n), np.zeros(n), np.zeros((n, 3))
    for xg, _, _, _ in images:
        d = x[:, None, :] - xg[None, :, :]
        r2 = (d * d).sum(2)
        near = r2 < h * h
        rho_ref += m * mat[sph.M_POLY6] * np.where(near, (h * h - r2) ** 3, 0).sum(1)
        r = np.sqrt(np.where(near, r2, 0.0))
        moment_ref += m * mat[sph.M_SPIKY] / 3 * np.where(near, r * (h - r) ** 2, 0).sum(1)
    rho_self, rho0 = m * mat[sph.M_POLY6] * h ** 6, world.params.fluid.rest_density_kg_m3
    grad_sum = moment_ref * (1 - rho_self / rho0) / (rho - rho_self)
    for xg, vg, pg, mu in images:
        d = x[:, None, :] - xg[None, :, :]
        r2 = (d * d).sum(2)
        near = (r2 < h * h) & (r2 > 0)
        r = np.sqrt(np.where(near, r2, 1.0))
        q = np.where(near, h - r, 0.0)
        fp = (m / rho[None]) * 0.5 * (p[:, None] / grad_sum[:, None] + pg[None] / grad_sum[None]) \
            * mat[sph.M_SPIKY] * mat[sph.M_PGRAD] * q * q / r
        fv = mu * (m / rho[None]) * mat[sph.M_VISC] * q
        a_ref += (fp[:, :, None] * d + fv[:, :, None] * (vg[None] - v[:, None])).sum(1)
    return rho_ref, moment_ref, a_ref / rho[:, None]


def test_mirror_faces_equal_explicit_ghost_particles():
    """The container faces' mirror images (face_mask, image_query, image_pair_at: the CPU list
    passes' and the cell scans' pair terms) give the density, gradient moment and
    acceleration of explicit ghost particles across the faces, at a corner (three faces)
    too."""
    world = scenes.make("dam-break", resolution=6, depth_cells=3, gravity_ramp_s=0.0)
    rng = np.random.default_rng(11)
    f = world.fluid
    f.host("x")[:] += rng.uniform(-0.2, 0.2, f.host("x").shape).astype(np.float32) * \
        world.scene_info["spacing_m"]
    f.host("v")[:] = rng.normal(0, 0.1, f.host("v").shape).astype(np.float32)
    for key in ("x", "v"):
        f[key].written("cpu")
    world.scheduler.systems[0].impl("cpu")(world, 0.0)  # sort
    sph.density_system_cpu(world, 0.0)
    rho_want, moment_want, _ = ghost_reference(world)
    np.testing.assert_allclose(f.host("rho"), rho_want, rtol=MIRROR_RHO_RTOL)
    np.testing.assert_allclose(f.host("moment"), moment_want, rtol=MIRROR_RHO_RTOL)
    m, h, rho0 = world.material[sph.M_MASS], world.material[sph.M_H], world.material[sph.M_RHO0]
    rho_self = m * world.material[sph.M_POLY6] * float(h) ** 6
    s_want = moment_want * (1 - rho_self / rho0) / (rho_want - rho_self)
    np.testing.assert_allclose(f.host("ps"), f.host("p") / s_want, rtol=SCALED_P_RTOL,
                               atol=SCALED_P_RTOL * np.abs(f.host("p")).max())
    sph.forces_system_cpu(world, 0.0)
    _, _, a_want = ghost_reference(world)
    atol = MIRROR_ACC_TOL_OF_MAX * np.abs(a_want).max()
    np.testing.assert_allclose(f.host("a"), a_want, rtol=0, atol=atol)
    _, a_scan = scan_reference(world, density=False)
    np.testing.assert_allclose(a_scan, a_want, rtol=0, atol=atol)


FROZEN_UNIFORM_TOL = 1e-4  # rho / rho0 and a_y / g: a face's particles vs the interior's


def test_a_particle_at_a_face_has_the_interior_s_neighbourhood():
    """On the seeded lattice (particles spacing/2 from the faces) the faces' images continue
    the lattice: every particle has the interior's density (the free surface layer too: the
    same deficit at a face as in the middle, issue 14), and frozen at the hydrostatic
    pressure each particle of a layer gets the same vertical acceleration, at a face, in a
    corner or in the middle."""
    world = scenes.make("column", gravity_ramp_s=0.0)
    f = world.fluid
    world.scheduler.systems[0].impl("cpu")(world, 0.0)
    sph.density_system_cpu(world, 0.0)
    x = f.host("x").astype(np.float64)
    s, height = world.scene_info["spacing_m"], world.scene_info["height_m"]
    layer = np.round(x[:, 1] / s - 0.5).astype(int)
    rho0, k = world.params.fluid.rest_density_kg_m3, world.params.fluid.stiffness_m2_s2
    rho = f.host("rho").astype(np.float64)
    p = rho0 * 9.81 * (height - x[:, 1])
    f.host("p")[:] = p
    f.host("rho")[:] = rho0 + p / k
    f.host("ps")[:] = [sph.scaled_pressure(pk, rk, mk, world.material) for pk, rk, mk in
                       zip(f.host("p"), f.host("rho"), f.host("moment"))]  # the new p / S
    world.resources["sph.neighbours"].built_from = (f["x"].version, len(x))
    sph.forces_system_cpu(world, 0.0)
    ay = f.host("a")[:, 1].astype(np.float64) / 9.81
    for lay in np.unique(layer):
        m = layer == lay
        assert np.ptp(rho[m]) / rho0 < FROZEN_UNIFORM_TOL, lay
        assert np.ptp(ay[m]) < FROZEN_UNIFORM_TOL, lay
    assert np.all(np.abs(rho[layer < layer.max()] / rho0 - 1) < FROZEN_UNIFORM_TOL)
