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
    if density:
        sph.density_cpu(f.host("x"), cell_start, grid_f, grid_i, world.material, rho, p)
    sph.forces_cpu(f.host("x"), f.host("v"), rho, p, cell_start, grid_f, grid_i,
                   world.material, integrate.step_constants(world, 0.0), a)
    return rho, a


def test_neighbour_list_matches_cell_scan_and_widens():
    world = scenes.make("dam-break", resolution=8, depth_cells=4)
    for _ in range(3):
        world.step()
    world.resources["sph.neighbours"] = sph.NeighbourList()
    world.resources["sph.neighbours"].ensure(len(world.fluid), width=4)  # too narrow: widens
    world.scheduler.systems[0].impl("cpu")(world, 0.0)       # sort
    sph.density_system_cpu(world, 0.0)
    sph.forces_system_cpu(world, 0.0)
    nl = world.resources["sph.neighbours"]
    assert nl.nbr.shape[1] >= nl.count.max() > 4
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
    f01 = np.array(sph.pair_at(0, 1, x, v, p, rho, mat))
    f10 = np.array(sph.pair_at(1, 0, x, v, p, rho, mat))
    assert f01[1] > 0 and f01[0] == 0 and f01[2] == 0
    np.testing.assert_array_equal(f01, -f10)
    assert sph.pair_at(0, 0, x, v, p, rho, mat) == (0, 0, 0)


WALL_MOMENT_ATOL = 2e-3  # closed-form face moments vs a midpoint-rule integral


@pytest.mark.parametrize("u", [0.0, 0.3, 0.7, -0.4])
def test_wall_moments_match_the_integral(u):
    """alpha, beta of sph.wall_moments against int_beyond C (h - r)^2 r_a r_b / r dV."""
    h = 1.0
    n = 120
    g = (np.arange(n) + 0.5) / n * 2 - 1  # cell centres of [-1, 1]^3
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    w = np.where((r < h) & (z > u * h), 45 / np.pi * (h - r) ** 2 / np.maximum(r, 1e-12), 0)
    dv = (2 / n) ** 3
    alpha, beta = (w * z * z).sum() * dv, (w * x * x).sum() * dv
    a, b = sph.build(lambda f: f)[-1](np.float32(u * h), np.float32(h))
    assert a == pytest.approx(alpha, abs=WALL_MOMENT_ATOL)
    assert b == pytest.approx(beta, abs=WALL_MOMENT_ATOL)
