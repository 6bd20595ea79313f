"""Neighbour traversal written once: gathers over the fluid grid and the rigid hash grids,
parametrised by the pair term (as SPlisHSPlasH's `forall_fluid_neighbors`
and Warp's `hash_grid_query`).

Each factory takes the `jit` of a `build(jit)` (jit.py) and a pair term compiled with it,

    pair(acc, j, env) -> acc

(`acc` the running sum: a float32, a tuple of them, or whatever the pair carries; `j` the
neighbour's row in the gridded arrays; `env` one tuple of what the pair reads: the query
particle's values, the neighbour columns, constants), and returns the per-particle loop

    gather(acc, <query>, <grid>, env, lane, lanes) -> acc

that folds `pair` over every candidate of the query's cells in order. `lane` of `lanes`
takes cell rows lane, lane + lanes, ... (coop_cuda's group of threads per particle; 0 of 1:
all of them), so the CPU `prange` kernels and the cooperative CUDA kernels run the same loop.
The factory closes over `pair`, and jit.py's device functions are inlined (numba IR
inlining on both targets), so each gather compiles to the hand-written loop it replaces.
"""
import numpy as np

from . import grid, rigidgrid


def fluid_gather(jit, pair):
    """gather(acc, px, py, pz, start, grid_f, grid_i, env, lane, lanes) over the fluid grid
    (grid.py: cells of h, numbered x-fastest, sorted): the 27 cells around the point's cell
    as 9 rows of contiguous sorted particles (row r: dy = r % 3 - 1, dz = r // 3 - 1; rows
    outside the grid are empty), the SPH neighbour query."""
    _, cell_coords, _, row_range, _, _ = grid.build(jit)

    @jit
    def gather(acc, px, py, pz, start, grid_f, grid_i, env, lane, lanes):
        ix, iy, iz = cell_coords(px, py, pz, grid_f, grid_i)
        for r in range(lane, 9, lanes):
            j0, j1 = row_range(start, grid_i, ix, iy + r % 3 - 1, iz + r // 3 - 1)
            for j in range(j0, j1):
                acc = pair(acc, j, env)
        return acc

    return gather


def fluid_reach_gather(jit, pair):
    """gather(acc, px, py, pz, reach_m, start, grid_f, grid_i, env, lane, lanes) over the
    fluid grid: every cell within reach_m of the point's cell (grid.reach_cells cells),
    clamped to the grid, as rows of contiguous sorted particles (grid.grid_rows): a rigid
    particle's query, whose reach need not be h."""
    _, _, _, _, grid_rows, reach_cells = grid.build(jit)

    @jit
    def gather(acc, px, py, pz, reach_m, start, grid_f, grid_i, env, lane, lanes):
        x0, x1, y0, ny, z0, rows = grid_rows(px, py, pz, reach_cells(reach_m, grid_f), grid_f,
                                             grid_i)
        for r in range(lane, rows, lanes):
            base = grid_i[0] * (y0 + r % ny + grid_i[1] * (z0 + r // ny))
            for j in range(start[base + x0], start[base + x1 + 1]):
                acc = pair(acc, j, env)
        return acc

    return gather


def list_gather(jit, neg_pair, pos_pair):
    """gather(acc, row, count, neg_env, pos_env) over the first `count` entries of a signed
    list (boundary.list_set's: -(j + 1) for row j of one set, j + 1 for row j of the other):
    neg_pair(acc, j, neg_env) or pos_pair(acc, j, pos_env) for each, in list order. The CPU
    list form of the boundary passes and of dem_fluid (systems/boundary_list.py)."""
    @jit
    def gather(acc, row, count, neg_env, pos_env):
        for k in range(count):
            e = row[k]
            if e < 0:
                acc = neg_pair(acc, -e - 1, neg_env)
            else:
                acc = pos_pair(acc, e - 1, pos_env)
        return acc

    return gather


def first_of_two(jit, pair):
    """A 3-vector pair over the first half of an accumulator (ux, uy, uz, tx, ty, tz):
    list_gather's neg_pair where the two kinds of neighbour sum apart (flat, not a pair of
    tuples: numba's parfor array analysis fails on nested tuples in a prange body)."""
    @jit
    def into_first(acc, j, env):
        u = pair((acc[0], acc[1], acc[2]), j, env)
        return u[0], u[1], u[2], acc[3], acc[4], acc[5]
    return into_first


def second_of_two(jit, pair):
    """A 3-vector pair over the second half of an accumulator (ux, uy, uz, tx, ty, tz)."""
    @jit
    def into_second(acc, j, env):
        t = pair((acc[3], acc[4], acc[5]), j, env)
        return acc[0], acc[1], acc[2], t[0], t[1], t[2]
    return into_second


def accept_all(jit):
    @jit
    def accept(j, env):
        return True
    return accept


H_DYNAMIC, H_STATIC = 0, 2  # the two rigid hash grids in pack_hash_grids' array
H_STATIC_MARKS = 4  # ... and the static marks' table (rigidgrid.near_static_marks)


def pack_hash_grids(dyn_f, dyn_i, static_f, static_i, marks_f, marks_i):
    """One float32 kernel argument for the rigid hash tables (rigidgrid.pack_hash's
    [1/cell], [mask] pairs): [1/cell, buckets] of the dynamic grid at H_DYNAMIC, of the
    static grid at H_STATIC, of the static marks at H_STATIC_MARKS. The bucket counts are
    powers of two: exact in float32."""
    return np.array([dyn_f[0], dyn_i[0] + 1, static_f[0], static_i[0] + 1, marks_f[0],
                     marks_i[0] + 1], np.float32)


def hash_grids(world):
    """pack_hash_grids of the world's dynamic and static rigid grids and static marks."""
    r = world.rigid
    return pack_hash_grids(r.dyn_hash_f, r.dyn_hash_i, r.static_hash_f, r.static_hash_i,
                           r.static_marks_f, r.static_marks_i)


def skip_none(jit):
    @jit
    def skip(lo, hi, env):
        return False
    return skip


def hash_gather(jit, pair, accept=None, skip=None):
    """gather(acc, px, py, pz, reach_m, gx, start, hashes, grid, env, lane, lanes) over a
    rigid hash grid (rigidgrid.py: buckets of cell (ix, iy, iz), bucket rows start[b] ..
    start[b + 1] of the gridded positions gx; hashes[grid], hashes[grid + 1] its 1/cell and
    bucket count: pack_hash_grids): every cell a sphere of reach_m about the point
    can touch; a bucket of rows lo .. hi - 1 is passed over if `skip(lo, hi, env)` (it
    must then hold no candidate that `accept` takes); a candidate j counts if
    `accept(j, env)` (read first: e.g. its body's flag) and it lies in the visited cell
    itself (two cells sharing a bucket never count it twice)."""
    _, hash_cell, same_cell, hash_rows, _ = rigidgrid.build(jit)
    accept = accept or accept_all(jit)
    skip = skip or skip_none(jit)

    @jit
    def gather(acc, px, py, pz, reach_m, gx, start, hashes, grid, env, lane, lanes):
        inv, mask = hashes[grid], int(hashes[grid + 1]) - 1
        x0, x1, y0, ny, z0, rows = hash_rows(px, py, pz, reach_m, inv)
        for r in range(lane, rows, lanes):
            cy, cz = y0 + r % ny, z0 + r // ny
            for cx in range(x0, x1 + 1):
                h = hash_cell(cx, cy, cz, mask)
                lo, hi = start[h], start[h + 1]
                if skip(lo, hi, env):
                    continue
                for j in range(lo, hi):
                    if accept(j, env) and same_cell(gx[j, 0], gx[j, 1], gx[j, 2], inv, cx,
                                                    cy, cz):
                        acc = pair(acc, j, env)
        return acc

    return gather
