"""Sort system: the uniform grid (paper section 4).

Cell size is h for the fluid grid. A particle's cell is floor((x - origin) / cell) clamped
into the grid's box, so particles outside the nominal box land in the border cells; clamping
keeps neighbouring cells neighbours, so queries stay exact. Cells are numbered
ix + nx*(iy + ny*iz): the three cells ix-1..ix+1 of a row are contiguous after sorting, and a
neighbour query reads 9 contiguous runs instead of 27 cells.

Each step the particles are counting-sorted by cell (count, exclusive scan, scatter; stable,
so the order is deterministic) and every per-particle column is reordered, so neighbour loops
read memory in order. cell_start has ncells + 1 entries: cell c holds sorted rows
cell_start[c] .. cell_start[c+1].
"""
from dataclasses import dataclass

import math

import numpy as np
from numba import prange

from .jit import CPU_KERNEL, CPU_SERIAL, for_target


# 256 MiB of cell_start (int32): room for the 16M-particle block of `bench gpu` (1.72e7
# cells of h over its tank twice as wide), a bound on what a mistyped size allocates
MAX_CELLS = 1 << 26


@dataclass(frozen=True)
class GridSpec:
    origin_m: tuple
    cell_m: float
    dims: tuple

    @classmethod
    def covering(cls, lo_m, hi_m, cell_m, margin_cells=1, max_cells=MAX_CELLS):
        """The grid of cell_m cells over the box lo_m..hi_m plus a margin. Raises
        ParameterError, before allocating, if that is more than max_cells cells."""
        lo = np.asarray(lo_m, np.float64) - margin_cells * cell_m
        hi = np.asarray(hi_m, np.float64) + margin_cells * cell_m
        cells = np.maximum(np.ceil((hi - lo) / cell_m), 1)
        if float(np.prod(cells)) > max_cells:
            from hetflow.errors import ParameterError
            raise ParameterError(
                f"a grid of {cell_m:g} m cells over {lo.round(4).tolist()}..{hi.round(4).tolist()}"
                f" needs {float(np.prod(cells)):.3g} cells, more than {max_cells:.3g}; use a "
                "smaller container or a larger cell (smoothing length)")
        return cls(tuple(float(c) for c in lo), float(cell_m), tuple(int(d) for d in cells))

    @property
    def ncells(self):
        return self.dims[0] * self.dims[1] * self.dims[2]

    def packed(self):
        """(grid_f, grid_i) kernel arguments: [ox, oy, oz, 1/cell] and [nx, ny, nz]."""
        return (np.array([*self.origin_m, 1.0 / self.cell_m], np.float32),
                np.array(self.dims, np.int32))


def build(jit):
    zero = np.float32(0.0)

    @jit
    def clamp_cell(q, n):
        """Cell coordinate of q = (x - origin)/cell, clamped to 0..n-1 (NaN goes to 0).
        The bounds are compared as float32 (exact for n < 2^24): comparing a float32 with an
        int would promote both to float64, on the GPU too."""
        c = 0
        if q >= np.float32(n - 1):
            c = n - 1
        elif q > zero:
            c = int(q)
        return c

    @jit
    def cell_coords(px, py, pz, grid_f, grid_i):
        inv = grid_f[3]
        ix = clamp_cell((px - grid_f[0]) * inv, grid_i[0])
        iy = clamp_cell((py - grid_f[1]) * inv, grid_i[1])
        iz = clamp_cell((pz - grid_f[2]) * inv, grid_i[2])
        return ix, iy, iz

    @jit
    def linear_cell(ix, iy, iz, grid_i):
        return ix + grid_i[0] * (iy + grid_i[1] * iz)

    @jit
    def row_range(cell_start, grid_i, ix, iy, iz):
        """Sorted rows of cells (ix-1..ix+1, iy, iz); empty if the row is outside the grid."""
        if iy < 0 or iy >= grid_i[1] or iz < 0 or iz >= grid_i[2]:
            return 0, 0
        x0 = ix - 1 if ix > 0 else 0
        x1 = ix + 1 if ix < grid_i[0] - 1 else grid_i[0] - 1
        base = grid_i[0] * (iy + grid_i[1] * iz)
        return cell_start[base + x0], cell_start[base + x1 + 1]

    @jit
    def grid_rows(px, py, pz, n, grid_f, grid_i):
        """The cells within n cells of a point's cell, clamped to the grid, as
        rows along x: (x0, x1, y0, ny, z0, rows); row r (0 <= r < rows) is cy = y0 + r % ny,
        cz = z0 + r // ny, cells x0..x1 (contiguous sorted rows). n = 1: the 27
        cells around it, 9 rows (z outer, y inner). Threads sharing one query take every
        lanes-th row (gather.fluid_reach_gather)."""
        ix, iy, iz = cell_coords(px, py, pz, grid_f, grid_i)
        y0, z0 = max(iy - n, 0), max(iz - n, 0)
        ny = min(iy + n, grid_i[1] - 1) - y0 + 1
        rows = ny * (min(iz + n, grid_i[2] - 1) - z0 + 1)
        return max(ix - n, 0), min(ix + n, grid_i[0] - 1), y0, ny, z0, rows

    @jit
    def reach_cells(reach_m, grid_f):
        """Cells of the grid a reach in metres spans (the n of grid_rows)."""
        return int(math.ceil(reach_m * grid_f[3]))

    return clamp_cell, cell_coords, linear_cell, row_range, grid_rows, reach_cells


_, cell_coords, linear_cell, row_range, grid_rows, reach_cells = for_target(build, "cpu")


@CPU_KERNEL
def cell_index_cpu(x, grid_f, grid_i, cell_of):
    for i in prange(x.shape[0]):
        ix, iy, iz = cell_coords(x[i, 0], x[i, 1], x[i, 2], grid_f, grid_i)
        cell_of[i] = linear_cell(ix, iy, iz, grid_i)


@CPU_SERIAL
def counting_sort_cpu(cell_of, cell_start, order):
    """Stable counting sort: count per cell, exclusive scan into cell_start, scatter."""
    ncells = cell_start.shape[0] - 1
    cell_start[:] = 0
    for i in range(cell_of.shape[0]):
        cell_start[cell_of[i] + 1] += 1
    for c in range(ncells):
        cell_start[c + 1] += cell_start[c]
    cursor = cell_start[:ncells].copy()
    for i in range(cell_of.shape[0]):
        c = cell_of[i]
        order[cursor[c]] = i
        cursor[c] += 1


@CPU_KERNEL
def gather_rows_cpu(order, src, dst):
    for k in prange(order.shape[0]):
        dst[k] = src[order[k]]


def sort_by_cell(table, spec: GridSpec, grid_table, position_key="x"):
    """Sort `table`'s rows by grid cell and reorder its non-derived columns; fills grid_table
    (cell_start) and returns the permutation `order` (sorted row k was old row order[k])."""
    x = table.host(position_key)
    n = len(x)
    grid_f, grid_i = spec.packed()
    cell_of = np.empty(n, np.int32)
    cell_index_cpu(x, grid_f, grid_i, cell_of)
    grid_table.resize(spec.ncells + 1)
    cell_start = grid_table["cell_start"].host
    order = np.empty(n, np.int32)
    counting_sort_cpu(cell_of, cell_start, order)
    grid_table["cell_start"].written("cpu")
    for col in table.columns.values():
        if col.spec.derived:
            continue
        src = col.on("cpu")
        dst = np.empty_like(src)
        gather_rows_cpu(order, src, dst)
        col.replace(dst)
    return order


def sort_fluid_cpu(world, dt_s):
    sort_by_cell(world.fluid, world.fluid_grid_spec, world.tables["fluid_grid"])


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("sort_fluid", reads=("fluid.x",),
                  writes=("fluid.x", "fluid.v", "fluid.id", "fluid.entity",
                          "fluid_grid.cell_start"),
                  cpu=sort_fluid_cpu, cuda=cuda_path("grid_cuda", "sort_fluid_cuda"),
                  checks=(),  # it only permutes rows: nothing new to check
                  # the CUDA sort gathers into the spare buffers and swaps them in, so the
                  # broad phase may still read the unsorted x while it runs
                  renames=("fluid.x", "fluid.v", "fluid.id", "fluid.entity"),
                  doc="counting sort of fluid particles by cell (section 4)",
                  model=("fluid_grid_spec",))


SORT_FLUID = _system()
