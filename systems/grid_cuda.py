"""The fluid grid's counting sort on CUDA (paper section 4): the twin of systems/grid.py's
`sort_by_cell`, the same stable order, with the cell arithmetic of grid.py's `build` factory.
"""
import functools

import numpy as np

from . import grid
from .grid import GridSpec
from .jit import cuda_kernel, for_target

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


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    _, cell_coords_d, linear_cell_d, _, _, _ = for_target(grid.build, "cuda")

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

    return dict(stable_row=stable_row, block_sum=block_sum, count=count_cells_cuda,
                tile_sums=tile_sums_cuda,
                scan=scan_cells_cuda,
                scatter=scatter_cuda, gather_stable=gather_stable_cuda,
                gather_fluid=gather_fluid_cuda, gather_rows=gather_rows_cuda,
                gather_rows3=gather_rows3_cuda)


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

