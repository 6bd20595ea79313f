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

import numpy as np
from numba import prange

from .jit import CPU_KERNEL, CPU_SERIAL, for_target


@dataclass(frozen=True)
class GridSpec:
    origin_m: tuple
    cell_m: float
    dims: tuple

    @classmethod
    def covering(cls, lo_m, hi_m, cell_m, margin_cells=1):
        lo = np.asarray(lo_m, np.float64) - margin_cells * cell_m
        hi = np.asarray(hi_m, np.float64) + margin_cells * cell_m
        dims = tuple(int(d) for d in np.maximum(np.ceil((hi - lo) / cell_m), 1))
        return cls(tuple(float(c) for c in lo), float(cell_m), dims)

    @property
    def ncells(self):
        return self.dims[0] * self.dims[1] * self.dims[2]

    def packed(self):
        """(grid_f, grid_i) kernel arguments: [ox, oy, oz, 1/cell] and [nx, ny, nz]."""
        return (np.array([*self.origin_m, 1.0 / self.cell_m], np.float32),
                np.array(self.dims, np.int32))


def build(jit):
    @jit
    def clamp_cell(q, n):
        """Cell coordinate of q = (x - origin)/cell, clamped to 0..n-1 (NaN goes to 0)."""
        c = 0
        if q >= n - 1:
            c = n - 1
        elif q > 0:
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

    return clamp_cell, cell_coords, linear_cell, row_range


_, cell_coords, linear_cell, row_range = for_target(build, "cpu")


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
    return System("sort_fluid", reads=("fluid.x",),
                  writes=("fluid.x", "fluid.v", "fluid.id", "fluid.entity",
                          "fluid_grid.cell_start"),
                  cpu=sort_fluid_cpu, doc="counting sort of fluid particles by cell (section 4)")


SORT_FLUID = _system()
