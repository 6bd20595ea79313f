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

from .jit import CPU_KERNEL, CPU_SERIAL, cuda_kernel, for_target


MAX_CELLS = 1 << 24  # 64 MiB of cell_start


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
    return System("sort_fluid", reads=("fluid.x",),
                  writes=("fluid.x", "fluid.v", "fluid.id", "fluid.entity",
                          "fluid_grid.cell_start"),
                  cpu=sort_fluid_cpu, cuda=sort_fluid_cuda,
                  checks=(),  # it only permutes rows: nothing new to check
                  # the CUDA sort gathers into the spare buffers and swaps them in, so the
                  # broad phase may still read the unsorted x while it runs
                  renames=("fluid.x", "fluid.v", "fluid.id", "fluid.entity"),
                  doc="counting sort of fluid particles by cell (section 4)",
                  model=("fluid_grid_spec",))


# --- CUDA ------------------------------------------------------------------------------
# Counting sort in four or five launches, all with fixed shapes (capturable in a CUDA graph):
#   count_cells   cell of each particle; rank = atomic slot in its cell's count
#   tile_sums     sum of each SCAN_TILE cells of the count (only above DIRECT_SCAN_TILES
#                 tiles; below, scan_cells sums the earlier cells itself)
#   scan_cells    per tile: offset = sum of earlier tiles, scan the tile -> cell_start
#   scatter       order[cell_start[c] + rank] = i          (unstable inside a cell);
#                 zeroes the count for the next step
#   gather_stable stable rank inside the cell (count members with a smaller old row), then
#                 write every reordered column at that row: the same order as the CPU sort
SCAN_THREADS = 256
SCAN_ITEMS = 8
SCAN_TILE = SCAN_THREADS * SCAN_ITEMS
DIRECT_SCAN_TILES = 64  # up to this many tiles (131,072 cells) the scan is one launch
_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    _, cell_coords_d, linear_cell_d, _, _, _ = for_target(build, "cuda")

    @cuda_kernel(fastmath=True)
    def count_cells_cuda(x, grid_f, grid_i, cell_of, rank, count):
        i = cuda.grid(1)
        if i < x.shape[0]:
            ix, iy, iz = cell_coords_d(x[i, 0], x[i, 1], x[i, 2], grid_f, grid_i)
            c = linear_cell_d(ix, iy, iz, grid_i)
            cell_of[i] = c
            rank[i] = cuda.atomic.add(count, c, 1)

    @cuda.jit(device=True)
    def block_sum(sh, t, value):
        """Sum of `value` over the block's SCAN_THREADS threads (all must call it)."""
        sh[t] = value
        cuda.syncthreads()
        step = SCAN_THREADS // 2
        while step > 0:
            if t < step:
                sh[t] += sh[t + step]
            cuda.syncthreads()
            step //= 2
        total = sh[0]
        cuda.syncthreads()
        return total

    @cuda_kernel
    def tile_sums_cuda(count, sums):
        sh = cuda.shared.array(SCAN_THREADS, np.int32)
        t = cuda.threadIdx.x
        base = cuda.blockIdx.x * SCAN_TILE
        s = 0
        for k in range(SCAN_ITEMS):
            c = base + k * SCAN_THREADS + t
            if c < count.shape[0]:
                s += count[c]
        total = block_sum(sh, t, s)
        if t == 0:
            sums[cuda.blockIdx.x] = total

    @cuda_kernel
    def scan_cells_cuda(count, sums, direct, cell_start):
        """cell_start[c + 1] = sum of count[0..c]; cell_start[0] = 0. The tile's
        offset is the sum of the earlier tiles' `sums`, or with `direct` (few tiles: no
        tile_sums launch) of the earlier cells' counts."""
        sh = cuda.shared.array(SCAN_THREADS, np.int32)
        t = cuda.threadIdx.x
        b = cuda.blockIdx.x
        s = 0
        if direct:
            k = t
            while k < b * SCAN_TILE:
                s += count[k]
                k += SCAN_THREADS
        else:
            k = t
            while k < b:
                s += sums[k]
                k += SCAN_THREADS
        offset = block_sum(sh, t, s)
        # this thread's SCAN_ITEMS contiguous cells
        first = b * SCAN_TILE + t * SCAN_ITEMS
        local = 0
        for k in range(SCAN_ITEMS):
            c = first + k
            if c < count.shape[0]:
                local += count[c]
        sh[t] = local
        cuda.syncthreads()
        step = 1
        while step < SCAN_THREADS:  # Hillis-Steele inclusive scan of the thread sums
            v = 0
            if t >= step:
                v = sh[t - step]
            cuda.syncthreads()
            sh[t] += v
            cuda.syncthreads()
            step *= 2
        run = offset + sh[t] - local
        for k in range(SCAN_ITEMS):
            c = first + k
            if c < count.shape[0]:
                run += count[c]
                cell_start[c + 1] = run
        if b == 0 and t == 0:
            cell_start[0] = 0

    @cuda_kernel
    def scatter_cuda(cell_of, rank, cell_start, order, count):
        """order[cell_start[c] + rank] = i; count := 0 for the next sort (every member of a
        cell writes its zero; empty cells are zero already)."""
        i = cuda.grid(1)
        if i < cell_of.shape[0]:
            c = cell_of[i]
            order[cell_start[c] + rank[i]] = i
            count[c] = 0

    @cuda.jit(device=True)
    def stable_row(order, cell_of, cell_start, k):
        """(old row i, sorted row) of slot k: rank among the cell's members by old row."""
        i = order[k]
        c = cell_of[i]
        s0 = cell_start[c]
        r = s0
        for m in range(s0, cell_start[c + 1]):
            if order[m] < i:
                r += 1
        return i, r

    @cuda_kernel
    def gather_stable_cuda(order, cell_of, cell_start, perm):
        k = cuda.grid(1)
        if k < order.shape[0]:
            i, r = stable_row(order, cell_of, cell_start, k)
            perm[r] = i

    @cuda_kernel
    def gather_fluid_cuda(order, cell_of, cell_start, x, v, pid, ent, x2, v2, pid2, ent2):
        """Fused stable gather of the fluid's carried columns (x, v, id, entity)."""
        k = cuda.grid(1)
        if k < order.shape[0]:
            i, r = stable_row(order, cell_of, cell_start, k)
            for d in range(3):
                x2[r, d] = x[i, d]
                v2[r, d] = v[i, d]
            pid2[r] = pid[i]
            ent2[r] = ent[i]

    @cuda_kernel
    def gather_rows_cuda(perm, src, dst):
        k = cuda.grid(1)
        if k < perm.shape[0]:
            dst[k] = src[perm[k]]

    @cuda_kernel
    def gather_rows3_cuda(perm, src, dst):
        k = cuda.grid(1)
        if k < perm.shape[0]:
            for d in range(src.shape[1]):
                dst[k, d] = src[perm[k], d]

    _cuda.update(stable_row=stable_row, block_sum=block_sum, count=count_cells_cuda,
                 tile_sums=tile_sums_cuda,
                 scan=scan_cells_cuda,
                 scatter=scatter_cuda, gather_stable=gather_stable_cuda,
                 gather_fluid=gather_fluid_cuda, gather_rows=gather_rows_cuda,
                 gather_rows3=gather_rows3_cuda)
    return _cuda


def counting_sort_cuda(ctx, x_dev, spec: GridSpec, cell_start_dev, tag):
    """Launch count, tile sums and scan, scatter; returns (order, cell_of) device scratch
    (order unstable within a cell: the gather makes it stable). `tag` names the scratch."""
    k = cuda_kernels()
    n = x_dev.shape[0]
    grid_f, grid_i = spec.packed()
    gf, gi = ctx.const(f"{tag}.grid_f", grid_f), ctx.const(f"{tag}.grid_i", grid_i)
    cell_of = ctx.scratch_array(f"{tag}.cell_of", n, np.int32)
    rank = ctx.scratch_array(f"{tag}.rank", n, np.int32)
    order = ctx.scratch_array(f"{tag}.order", n, np.int32)
    zeroed_counts(ctx, spec.ncells, tag)
    count = ctx.scratch[f"{tag}.count"]
    ctx.launch(k["count"], n, x_dev, gf, gi, cell_of, rank, count)
    scan_scatter_cuda(ctx, count, cell_of, rank, cell_start_dev, order, tag)
    return order, cell_of


def zeroed_counts(ctx, ncells, tag):
    """The per-cell count scratch; zeroed once here, then kept zero by scatter."""
    name = f"{tag}.count"
    if name not in ctx.scratch or ctx.scratch[name].shape != (ncells,):
        ctx.scratch_array(name, ncells, np.int32).copy_to_device(np.zeros(ncells, np.int32))
    return ctx.scratch[name]


def scan_scatter_cuda(ctx, count, key, rank, cell_start_dev, order, tag):
    """Given per-cell counts and each row's (key, rank in its cell): exclusive scan into
    cell_start (zeroing count) and the unstable scatter order[cell_start[key] + rank] = row."""
    k = cuda_kernels()
    ncells = count.shape[0]
    tiles = (ncells + SCAN_TILE - 1) // SCAN_TILE
    if tiles <= DIRECT_SCAN_TILES:  # each block sums the earlier counts itself: one launch
        ctx.launch_blocks(k["scan"], tiles, SCAN_THREADS, count, count, True, cell_start_dev)
    else:
        sums = ctx.scratch_array(f"{tag}.tile_sums", tiles, np.int32)
        ctx.launch_blocks(k["tile_sums"], tiles, SCAN_THREADS, count, sums)
        ctx.launch_blocks(k["scan"], tiles, SCAN_THREADS, count, sums, False, cell_start_dev)
    ctx.launch(k["scatter"], key.shape[0], key, rank, cell_start_dev, order, count)


def sort_by_cell_cuda(ctx, table, spec: GridSpec, grid_table, position_key="x", tag=None):
    """CUDA twin of `sort_by_cell`: the same stable order, reordering every non-derived column
    into its spare device buffer and swapping it in (host copies untouched, now stale).
    Returns the permutation (device scratch: sorted row k was old row perm[k])."""
    tag = tag or table.name
    k = cuda_kernels()
    x = table[position_key].on("cuda")
    n = x.shape[0]
    cell_start = grid_table["cell_start"].device_out((spec.ncells + 1,))
    order, cell_of = counting_sort_cuda(ctx, x, spec, cell_start, tag)
    grid_table["cell_start"].written("cuda")
    carried = [c for c in table.columns.values() if not c.spec.derived]
    keys = [c.name.split(".")[-1] for c in carried]
    if keys == ["x", "v", "id", "entity"]:
        srcs = [c.on("cuda") for c in carried]
        dsts = [c.spare_device() for c in carried]
        ctx.launch(k["gather_fluid"], n, order, cell_of, cell_start, *srcs, *dsts)
        perm = None
    else:
        perm = ctx.scratch_array(f"{tag}.perm", n, np.int32)
        ctx.launch(k["gather_stable"], n, order, cell_of, cell_start, perm)
        dsts = []
        for c in carried:
            src, dst = c.on("cuda"), c.spare_device()
            ctx.launch(k["gather_rows3"] if src.ndim == 2 else k["gather_rows"], n, perm, src, dst)
            dsts.append(dst)
    for c, dst in zip(carried, dsts):
        c.replace_device(dst)
    return perm


def sort_fluid_cuda(world, dt_s):
    sort_by_cell_cuda(world.cuda, world.fluid, world.fluid_grid_spec,
                      world.tables["fluid_grid"], tag="fluid")


SORT_FLUID = _system()
