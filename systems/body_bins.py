"""The F bodies' particles binned by fluid-grid cell each substep, for the fluid's boundary
queries (systems/boundary.py) and its DEM contacts with bodies (dem.py's fluid side): the
dynamic twin of the static particles near the fluid (rigidgrid.bin_static_by_fluid_cell,
Model).

Every sorted rigid slot gets a key (`bin_key`): the fluid-grid cell (cell = h, clamped into
the border cells as in grid.py) of its particle if its body is F, else the sentinel ncells,
which no query visits. A counting sort by key (count, scan, stable scatter: the slot order
inside a cell, on both devices) puts the F particles first, as body_bin rows 0 ..
body_bin_grid.cell_start[ncells] - 1, with their x, v, radius and body row; cell_start has
ncells + 2 entries (the sentinel bucket last). A fluid particle then reads its boundary
neighbours from the 9 rows of contiguous cells around it (gather.fluid_reach_gather, as its
fluid and static queries) instead of a sphere of h over the dynamic hash grid, whose cells
are a body particle's diameter (S4 settled: ~80 hash buckets per query for ~5
neighbours). A fluid particle with no F particle in its 27 cells reads 9 empty rows: no
separate gate is needed. Clamping keeps a particle within h of a fluid particle in its 27
cells, inside the grid or out.

The key and the gather are per-slot functions of `build`; the CPU sorts the rigid sort's
flagged prefix serially (stable counting sort of grid.py; the culled tail belongs to the
sentinel bucket), CUDA every slot with body_bins_cuda.py's atomic ranks and stable rows.
The table keeps one row per sorted slot so the CUDA launch shapes are fixed; rows past the
F prefix are never read.
"""
import numpy as np
from numba import prange

from hetflow.schema import BODY_F

from . import grid
from .grid import counting_sort_cpu
from .jit import CPU_KERNEL, for_target, item_kernels
from .rigidgrid import flagged_rows


def build(jit):
    _, cell_coords, linear_cell, _, _, _ = grid.build(jit)

    @jit
    def sentinel_key(grid_i):
        """The key of a slot no query reads (not an F body's): ncells, past every cell."""
        return grid_i[0] * grid_i[1] * grid_i[2]

    @jit
    def bin_key(k, sx, sbody, bflags, grid_f, grid_i,
                # outputs
                key):
        """key[k] = the fluid-grid cell of sorted rigid particle k if its body is F, else
        sentinel_key."""
        if (bflags[sbody[k]] & BODY_F) != 0:
            ix, iy, iz = cell_coords(sx[k, 0], sx[k, 1], sx[k, 2], grid_f, grid_i)
            key[k] = linear_cell(ix, iy, iz, grid_i)
        else:
            key[k] = sentinel_key(grid_i)

    @jit
    def put_bin_row(r, k, sx, sv, sbody, bradius, bx, bv, brad, bbody):
        """body_bin row r := sorted rigid slot k (x, v, its body's particle radius, its
        body)."""
        for d in range(3):
            bx[r, d] = sx[k, d]
            bv[r, d] = sv[k, d]
        b = sbody[k]
        brad[r] = bradius[b]
        bbody[r] = b

    return sentinel_key, bin_key, put_bin_row


KEY = item_kernels(build, "bin_key", ("sx", "sbody", "bflags", "grid_f", "grid_i", "key"))
put_bin_row = for_target(build, "cpu")[2]


@CPU_KERNEL
def gather_bins_cpu(order, rows, sx, sv, sbody, bradius,
                    # outputs
                    bx, bv, brad, bbody):
    """body_bin rows 0 .. rows - 1 from the sorted slots order[0 .. rows - 1]."""
    for r in prange(rows):
        put_bin_row(r, order[r], sx, sv, sbody, bradius, bx, bv, brad, bbody)


def bin_body_particles_cpu(world, dt_s):
    srt, body = world.tables["rigid_sorted"], world.tables["body"]
    spec = world.fluid_grid_spec
    grid_f, grid_i = spec.packed()
    n, ncells = len(srt), spec.ncells
    # the F ones are among the flagged prefix; the culled tail joins the sentinel bucket
    flagged = flagged_rows(world.tables["rigid_grid"]["cell_start"].host)
    key = np.empty(flagged, np.int32)
    KEY.cpu(srt["x"].host[:flagged], srt["body"].host[:flagged], body["flags"].host, grid_f,
            grid_i, key)
    bins, cells = world.tables["body_bin"], world.tables["body_bin_grid"]
    cells.resize(ncells + 2)
    order = np.empty(flagged, np.int32)
    start = cells["cell_start"].host
    counting_sort_cpu(key, start, order)
    start[ncells + 1] = n
    cells["cell_start"].written("cpu")
    bins.resize(n)
    gather_bins_cpu(order, int(start[ncells]), srt["x"].host,
                    srt["v"].host, srt["body"].host, body["radius_m"].host, bins["x"].host,
                    bins["v"].host, bins["radius_m"].host, bins["body"].host)


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("bin_body_particles",
                  reads=("rigid_sorted.x", "rigid_sorted.v", "rigid_sorted.body",
                         "rigid_grid.cell_start", "body.flags", "body.radius_m"),
                  writes=("body_bin.x", "body_bin.v", "body_bin.radius_m", "body_bin.body",
                          "body_bin_grid.cell_start"),
                  cpu=bin_body_particles_cpu,
                  cuda=cuda_path("body_bins_cuda", "bin_body_particles_cuda"),
                  cuda_unread=("rigid_grid.cell_start",),  # CUDA: every slot, by body flag
                  checks=(),  # copies of checked rows
                  model=("fluid_grid_spec",),
                  doc="the F bodies' particles by fluid-grid cell (counting sort), the "
                      "boundary queries' dynamic neighbours")


BIN_BODY_PARTICLES = _system()
