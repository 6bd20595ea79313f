"""The static grids of the fluid's boundary queries (rigidgrid.bin_static_by_fluid_cell): the
static particles near the fluid binned by fluid-grid cell. Against brute force over every
static particle: the compact set keeps exactly those within h of the fluid grid's box, the
wide set those within h of the box of the grid and the world's bounds, each in its cell's
rows, and the boundary density share every fluid particle gets is the brute-force share, a
fluid particle outside the grid (clamped into a border cell, reading the wide set)
included. The CUDA path reads the same arrays (tests/test_cuda_rigid.py's parity runs)."""
import numpy as np

import hetflow
from hetflow.scenes.fluid import lattice_block
from hetflow.scenes.rigid import plate, tank
from hetflow.systems import boundary, grid
from hetflow.systems.rigidgrid import COMPACT_MARGIN
from hetflow.systems.sph import M_H2

SPACING_M = 0.02
SHARE_RTOL = 1e-5  # float32 sums in another order


def world_with_far_static():
    """A tank of fluid; a floor patch 0.3-0.5 m beyond the container, across the enlarged
    world bounds (x = 0.6), with one fluid particle above it by that bound, outside the
    fluid grid; and a second patch further out, which no fluid inside the world reaches."""
    mat = hetflow.FluidMaterial.water(SPACING_M, 0.12)
    box = hetflow.BoxContainer((0, 0, 0), (0.2, 0.3, 0.2), world_min_m=(-0.1, -0.1, -0.1),
                               world_max_m=(0.6, 0.4, 0.3))
    w = hetflow.World(hetflow.WorldParams(mat, box))
    w.add_fluid_block(lattice_block((0.0, 0.0, 0.0), (10, 5, 10), SPACING_M))
    w.add_fluid_block(np.array([[0.59, 0.015, 0.1]]))  # over the near patch, off the grid
    w.add_static(tank((-0.01, -0.01, -0.01), (0.21, 0.2, 0.21), SPACING_M), 0.5 * SPACING_M)
    w.add_static(plate((0.5, 0.05), (0.7, 0.15), SPACING_M, 0.0), 0.5 * SPACING_M)
    w.add_static(plate((1.0, 0.05), (1.1, 0.15), SPACING_M, 0.0), 0.5 * SPACING_M)
    w.substep(w.loop.stable_dt(0.0))  # the static grids are made before the first substep
    x = w.fluid.host("x")
    x[x[:, 0] > 0.4] = (0.59, 0.015, 0.1)  # back where it was (the walls pushed it in)
    return w


def axis_distance_to_box(x, lo, hi):
    """The largest per-axis distance of each point from the box (0 inside)."""
    return np.maximum(np.maximum(lo - x, x - hi), 0.0).max(axis=1)


def check_binned(start, kept, near, spec):
    """The binned set holds exactly `near`, each row in its fluid-grid cell's range."""
    assert sorted(map(tuple, kept.astype(np.float64))) == sorted(map(tuple, near))
    assert start[0] == 0 and start[-1] == len(kept) and np.all(np.diff(start) >= 0)
    grid_f, grid_i = spec.packed()
    for row, p in enumerate(kept):
        c = grid.linear_cell(*grid.cell_coords(p[0], p[1], p[2], grid_f, grid_i), grid_i)
        assert start[c] <= row < start[c + 1]


def test_keeps_the_static_particles_within_h_of_the_fluid_each_in_its_cell():
    """The compact set: those within h of the fluid grid's box (for fluid inside it); the
    wide set: those within h of the box of the grid and the world's bounds (for fluid off
    the grid)."""
    w = world_with_far_static()
    r, spec = w.rigid, w.fluid_grid_spec
    h = w.params.fluid.smoothing_length_m
    grid_lo = np.asarray(spec.origin_m)
    grid_hi = grid_lo + np.asarray(spec.dims) * spec.cell_m
    lo = np.minimum(grid_lo, w.params.container.world_min_m)
    hi = np.maximum(grid_hi, w.params.container.world_max_m)
    every = w.tables["static_particle"].host("x").astype(np.float64)
    near_world = every[axis_distance_to_box(every, lo, hi) <= h]  # the box grown by h
    assert 0 < len(near_world) < len(every)  # the far patch is left out
    w_start, wx, _ = r.fluid_static_wide
    check_binned(w_start, wx, near_world, spec)
    near_grid = every[axis_distance_to_box(every, grid_lo, grid_hi) <= h * COMPACT_MARGIN]
    assert 0 < len(near_grid) < len(near_world)  # the near patch is off the grid
    check_binned(r.fluid_static_start, r.fluid_static_x, near_grid, spec)


def test_boundary_density_share_is_the_brute_force_share_of_every_static_particle():
    w = world_with_far_static()
    c = boundary._common(w)
    box, bx, brad, b_start, stx, strad, st_start, wx, wrad, w_start, near_h, grid_f, grid_i, \
        mat = c
    st = w.tables["static_particle"]
    every, radius = st.host("x").astype(np.float64), st.host("radius_m")
    fx = w.fluid.host("x")
    h2 = float(mat[M_H2])
    psi = np.array([boundary.boundary_psi(r, mat) for r in radius], np.float64)
    outside = np.flatnonzero(fx[:, 0] > 0.4)
    assert len(outside) == 1  # the particle off the grid, clamped into a border cell
    checked = []
    for i in range(len(fx)):
        r2 = ((every - fx[i]) ** 2).sum(1)
        want = float((psi * np.maximum(h2 - r2, 0.0) ** 3).sum())
        _, gate = boundary.near_gates(fx, i, box, near_h, grid_f, grid_i)
        if want == 0.0:
            continue
        assert gate == (2 if i in outside else 1), i  # every particle with a share, its set
        got = boundary.fluid_density_share(i, False, gate, fx, bx, brad, b_start, stx, strad,
                                           st_start, wx, wrad, w_start, grid_f, grid_i, mat,
                                           0, 1)[0]
        np.testing.assert_allclose(got, want, rtol=SHARE_RTOL, err_msg=f"fluid row {i}")
        checked.append(i)
    assert len(checked) > 50 and outside[0] in checked  # the clamped particle has its share
