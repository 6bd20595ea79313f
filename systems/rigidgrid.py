"""Rigid grids (paper section 4): the static grid (built once, rebuilt only when static bodies
change) and the dynamic grid of the flagged bodies' particles (rebuilt every step).

Both are unbounded hash grids: cell (ix, iy, iz) = floor(x / cell) hashes into a power-of-two
bucket table (at least twice the particle count), and particles are counting-sorted by bucket
(count, exclusive scan, stable scatter: deterministic). A query visits every cell that a
sphere of the contact distance d can touch, so the cell size (the dynamic grid's: two rigid
particle diameters, engine/rigid.py DYNAMIC_CELL_DIAMETERS) is independent of h and of the
querying particle's radius; a candidate is accepted only if its own cell is the visited
cell, so two cells sharing a bucket never count a particle twice.
The boundary passes read the static particles near the fluid from a third, dense form made
with the static grid: binned by fluid-grid cell (bin_static_by_fluid_cell).

Hash parameters travel as grid_f = [1/cell] (float32) and grid_i = [mask] (int64); both
grids' are Model (refresh_model, between substeps): bucket_count of all rigid particles for
the dynamic grid on both devices, of the static particles for the static grid.

One algorithm on both devices (issue 13): every rigid particle is keyed (`sort_key`), so
the sizes never depend on the broad phase: a particle of a flagged body gets its bucket, one
of an unflagged body the sentinel bucket mask + 1 after the last, which no query visits.
rigid_sorted holds every particle, flagged ones first by bucket, in row order inside a
bucket; cell_start has buckets + 2 entries. The CPU's counting sort is stable (the culled
particles stay in row order); the CUDA one (rigidgrid_cuda.py) is stable inside each real
bucket and leaves the culled ones in scatter order (no query reads them). Measured against
sorting only the broad phase's compacted particles (the CPU form before): see
docs/architecture.md ("Rigid sort").

The flagged prefix: rigid_sorted rows 0 .. flagged_rows(cell_start) - 1 (the start of the
sentinel bucket) are the flagged bodies' particles; the rest, the culled tail, only get
their forces zeroed. The CPU loops stop at the prefix (dem_rigid's contacts,
boundary_pressure_rigid), and the CPU sort gathers only `particle` and `body` into the tail:
its x and v are left as they were, since nothing on either device reads them (no query
visits the sentinel bucket; the per-slot kernels, rigid_contacts_at and
boundary_pressure_rigid on CUDA, read the slot's body flag first and return for an unflagged
body; contact_impulse reads only flagged bodies' slots). `particle` and `body` stay whole,
so a CUDA kernel of fixed launch shape after a CPU sort reads a right body (unflagged) and
zeroes the right particle. Before / after: docs/results.md ("The flagged prefix").
"""
import math

import numpy as np
from numba import prange

from hetflow.bounds import world_bounds_m

from .grid import cell_coords, cell_index_cpu, counting_sort_cpu, gather_rows_cpu
from .jit import CPU_DEVICE, CPU_KERNEL, CPU_SERIAL, for_target

HASH_MIN_BUCKETS = 64


def build(jit):
    @jit
    def cell_of(x, inv):
        return int(math.floor(x * inv))

    @jit
    def hash_cell(ix, iy, iz, mask):
        return ((ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)) & mask

    @jit
    def same_cell(px, py, pz, inv, ix, iy, iz):
        return cell_of(px, inv) == ix and cell_of(py, inv) == iy and cell_of(pz, inv) == iz

    @jit
    def hash_rows(x, y, z, reach, inv):
        """The cells a sphere of `reach` about (x, y, z) can touch, as rows along x:
        (x0, x1, y0, ny, z0, rows); row r (0 <= r < rows) is cy = y0 + r % ny,
        cz = z0 + r // ny, cells x0..x1. Threads sharing one query take every lanes-th row."""
        y0, z0 = cell_of(y - reach, inv), cell_of(z - reach, inv)
        ny = cell_of(y + reach, inv) - y0 + 1
        rows = ny * (cell_of(z + reach, inv) - z0 + 1)
        return cell_of(x - reach, inv), cell_of(x + reach, inv), y0, ny, z0, rows

    @jit
    def sort_key(x, p, pbody, flags, inv, mask):
        """Sort key of particle p: the hash bucket of its cell if its body pbody[p] is
        flagged (flags != 0), else the sentinel bucket mask + 1, which no query visits."""
        if flags[pbody[p]] == 0:
            return mask + 1
        return hash_cell(cell_of(x[p, 0], inv), cell_of(x[p, 1], inv), cell_of(x[p, 2], inv),
                         mask)

    return cell_of, hash_cell, same_cell, hash_rows, sort_key


cell_of, hash_cell, same_cell, hash_rows, sort_key = for_target(build, "cpu")


def bucket_count(n):
    return max(HASH_MIN_BUCKETS, 1 << int(math.ceil(math.log2(max(2 * n, 1)))))


def pack_hash(cell_m, nbuckets):
    return np.array([1.0 / cell_m], np.float32), np.array([nbuckets - 1], np.int64)


@CPU_KERNEL
def hash_keys_cpu(x, pbody, flags, hash_f, hash_i, key):
    """key[p] = sort_key of particle p (its bucket; the sentinel if its body is unflagged)."""
    inv, mask = hash_f[0], hash_i[0]
    for p in prange(x.shape[0]):
        key[p] = sort_key(x, p, pbody, flags, inv, mask)


@CPU_DEVICE
def flagged_rows(cell_start):
    """Sorted rows of the flagged bodies' particles (the flagged prefix of rigid_sorted):
    the start of the sentinel bucket, cell_start's second-last entry (buckets + 2 entries:
    the real buckets, the sentinel, the end). Host and CPU kernels alike."""
    return cell_start[cell_start.shape[0] - 2]


@CPU_KERNEL
def gather_sorted_cpu(order, n_flagged, px, pv, pbody, sx, sv, spart, sbody):
    """Sorted slot k <- particle order[k]: all four columns in the flagged prefix (k <
    n_flagged), only particle and body in the culled tail (its x, v are read by nothing)."""
    for k in prange(n_flagged):
        p = order[k]
        for d in range(3):
            sx[k, d] = px[p, d]
            sv[k, d] = pv[p, d]
        spart[k] = p
        sbody[k] = pbody[p]
    for k in prange(n_flagged, order.shape[0]):
        p = order[k]
        spart[k] = p
        sbody[k] = pbody[p]


@CPU_SERIAL
def counting_sort_sentinel_cpu(key, cell_start, order):
    """grid.counting_sort_cpu for sort_key's keys, the same output (count per bucket,
    exclusive scan into cell_start, stable scatter), with the sentinel bucket (the last
    key, cell_start.shape[0] - 2) counted and placed in registers: its particles, most of
    them where most bodies are culled, would otherwise each wait on the one counter the
    last one incremented (at S4 the sort took 0.17 ms so, 0.08 ms thus: docs/results.md).
    The CPU side of what the CUDA count does with a block-shared counter."""
    ncells = cell_start.shape[0] - 1
    sentinel = ncells - 1
    cell_start[:] = 0
    culled = 0
    for i in range(key.shape[0]):
        c = key[i]
        if c == sentinel:
            culled += 1
        else:
            cell_start[c + 1] += 1
    for c in range(sentinel):
        cell_start[c + 1] += cell_start[c]
    tail = cell_start[sentinel]
    cell_start[ncells] = tail + culled
    cursor = cell_start[:sentinel].copy()
    for i in range(key.shape[0]):
        c = key[i]
        if c == sentinel:
            order[tail] = i
            tail += 1
        else:
            order[cursor[c]] = i
            cursor[c] += 1


SERIAL_BELOW = 4096  # below this many particles the serial twins beat a prange launch
hash_keys_serial = CPU_SERIAL(hash_keys_cpu.py_func)
gather_sorted_serial = CPU_SERIAL(gather_sorted_cpu.py_func)


ALL_FLAGGED = np.ones(1, np.int32)  # flags of one body that holds every static particle


def sort_into_hash(x, pbody, flags, hash_f, hash_i, grid_table):
    """Counting-sort the particles x by sort_key (hash_i[0] + 1 buckets, then the sentinel
    of the unflagged bodies' particles); fills grid_table.cell_start (buckets + 2 entries)
    and returns `order`: sorted slot k holds particle order[k]."""
    n = len(x)
    key = np.empty(n, np.int32)
    (hash_keys_cpu if n >= SERIAL_BELOW else hash_keys_serial)(x, pbody, flags, hash_f,
                                                                 hash_i, key)
    grid_table.resize(int(hash_i[0]) + 3)
    order = np.empty(n, np.int32)
    counting_sort_sentinel_cpu(key, grid_table["cell_start"].host, order)
    grid_table["cell_start"].written("cpu")
    return order


def refresh_model(world):
    """Model upkeep between substeps (what the systems read and never write): the dynamic
    grid's hash constants for the current rigid particle count (bucket_count of all of
    them on both devices), the static grid when static bodies or its cell changed, and the
    static marks (near_static_marks) when the rigid-static contact reach changed."""
    r, n = world.rigid, len(world.tables["rigid_particle"])
    if (n, r.dyn_cell_m) != r.dyn_hash_for:
        r.dyn_hash_f, r.dyn_hash_i = pack_hash(r.dyn_cell_m, bucket_count(n))
        r.dyn_hash_for = (n, r.dyn_cell_m)
    if r.static_dirty:
        build_static_grid(world)
    elif r.static_marks_for != static_marks_reach_m(world):
        build_static_marks(world)


@CPU_SERIAL
def mark_near_static_cpu(sx, reach, grid_f, grid_i, near):
    """near[c] = 1 for every fluid-grid cell c that holds a point within `reach` of a static
    particle (clamped cells: a particle outside the box is in a border cell, as in grid.py)."""
    n = int(math.ceil(reach * grid_f[3]))
    for s in range(sx.shape[0]):
        ix, iy, iz = cell_coords(sx[s, 0], sx[s, 1], sx[s, 2], grid_f, grid_i)
        for cz in range(max(iz - n, 0), min(iz + n, grid_i[2] - 1) + 1):
            for cy in range(max(iy - n, 0), min(iy + n, grid_i[1] - 1) + 1):
                for cx in range(max(ix - n, 0), min(ix + n, grid_i[0] - 1) + 1):
                    near[cx + grid_i[0] * (cy + grid_i[1] * cz)] = 1


@CPU_SERIAL
def mark_static_cells_cpu(sx, inv, mask, marks):
    """Sets the bit hash_cell(c') of `marks` (uint32 words) for the 27 cells c' (of 1 / inv)
    around each static particle's cell c (sx's rows in any order)."""
    for s in range(sx.shape[0]):
        ix, iy, iz = cell_of(sx[s, 0], inv), cell_of(sx[s, 1], inv), cell_of(sx[s, 2], inv)
        for dz in range(-1, 2):
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    h = hash_cell(ix + dx, iy + dy, iz + dz, mask)
                    marks[h >> 5] |= np.uint32(1) << np.uint32(h & 31)


def marked(marks, h):
    """Bit h of the static marks (host side; dem.near_static_cell in the kernels)."""
    return bool((int(marks[h >> 5]) >> (h & 31)) & 1)


MARK_FILL = 32  # mark-table slots per occupied static cell: few false marks (below)
# cells a little wider than the reach: a pair within it is less than a cell apart even after
# float32 rounding of x / cell (~1e-4 cell at 10 m), so never two cells apart
MARK_MARGIN = 1.001


def near_static_marks(static_x, reach_m):
    """The DEM's gate of the rigid-static search (Model, with the static grid): a hashed
    bit table over cells of reach_m (a little more: MARK_MARGIN), a bit set wherever a cell
    lies within one cell of a static particle's (the 27 cells around it). A rigid particle
    touches a static one only within reach_m (the largest rigid radius plus the largest
    static one, dem C_RMAX + C_SMAX), so from a neighbouring cell at most: a particle whose
    cell is unmarked has no static particle within reach, and its 27-bucket search of the
    static grid would find nothing. Two cells sharing a slot only add marks (a search that
    finds nothing). The table has MARK_FILL slots per occupied static cell or more (a power
    of two): a thin layer of cells marks ~3 per occupied one, so ~10% of unmarked slots read
    as marked. Bits, not bytes: each rigid particle reads one slot at random, and the table
    stays in cache (S4: 2M slots, 256 KB; as bytes, 2 MB, dem_rigid's S part took 1.33-1.40
    ms against 0.76-1.29, and all of it 6.1-6.2 against 3.4-5.7, alternating runs).
    Returns (marks: uint32 words, [1/cell] float32, [slots - 1] int64). Settled S4: 1,209 of
    the 28,728 S-flagged bodies' particles lie in marked cells (the others skip 27 empty
    buckets)."""
    cell = float(reach_m) * MARK_MARGIN if reach_m > 0 else 1.0  # 0: no static, no rigid
    inv = np.float32(1.0 / cell)
    x = np.asarray(static_x, np.float32)
    occupied = len(np.unique(np.floor(x * inv).astype(np.int64), axis=0)) if len(x) else 0
    slots = max(HASH_MIN_BUCKETS, 1 << int(math.ceil(math.log2(max(MARK_FILL * occupied, 1)))))
    marks = np.zeros(slots // 32, np.uint32)
    mark_static_cells_cpu(x, inv, np.int64(slots - 1), marks)
    return marks, np.array([inv], np.float32), np.array([slots - 1], np.int64)


def build_static_grid(world):
    """Sort the static particle rows by hash bucket (only when static bodies changed), mark
    the fluid-grid cells within reach of them (the DEM's and the boundary's gates) and bin
    those near the fluid by fluid-grid cell (the boundary passes' static grid)."""
    r = world.rigid
    st = world.tables["static_particle"]
    r.static_hash_f, r.static_hash_i = pack_hash(r.static_cell_m, bucket_count(len(st)))
    order = sort_into_hash(st.host("x"), np.zeros(len(st), np.int32), ALL_FLAGGED,
                           r.static_hash_f, r.static_hash_i, world.tables["static_grid"])
    for col in st.columns.values():
        src = col.on("cpu")
        dst = np.empty_like(src)
        gather_rows_cpu(order, src, dst)
        col.replace(dst)
    r.near_static = near_cells(world, r.fluid_radius_m + r.static_radius_max_m)
    build_static_marks(world)
    h = world.params.fluid.smoothing_length_m
    r.fluid_static_start, r.fluid_static_x, r.fluid_static_radius_m = bin_static_by_fluid_cell(
        world, h, wide=False)
    r.fluid_static_wide = bin_static_by_fluid_cell(world, h, wide=True)
    # cells within h of a static particle: the boundary density/pressure (systems/boundary.py)
    r.near_static_h = near_cells(world, h)
    r.static_dirty = False


def static_marks_reach_m(world):
    """The rigid-static contact reach the marks are made for: largest rigid radius plus
    largest static radius (what dem.rigid_contacts_at's static search reaches at most)."""
    r = world.rigid
    return float(r.rigid_radius_max_m) + float(r.static_radius_max_m)


def build_static_marks(world):
    """near_static_marks of the static particles for the current contact reach (on a static
    change, and when a larger rigid particle joins: refresh_model)."""
    r = world.rigid
    reach = static_marks_reach_m(world)
    r.static_marks, r.static_marks_f, r.static_marks_i = near_static_marks(
        world.tables["static_particle"].host("x"), reach)
    r.static_marks_for = reach


COMPACT_MARGIN = 1.01  # the compact set's reach past h: float32 rounding of the inside test


def bin_static_by_fluid_cell(world, reach_m, wide):
    """The static grids of the fluid's boundary queries (Model, made with the static grid):
    static particles counting-sorted by fluid-grid cell (cell h), as (cell_start: ncells + 1
    entries, x, radius_m). The boundary density and pressure passes (systems/boundary.py)
    read a fluid particle's 9 rows of contiguous cells through gather.fluid_reach_gather
    instead of 8-27 buckets of the hash grid of all static particles. Two sets:
    - compact (wide=False): the static particles within reach_m (h, COMPACT_MARGIN more) of
      the fluid grid's box, for fluid particles inside that box (boundary.near_gates tells):
      those within h of such a particle are kept, and clamping a kept particle outside the
      box into a border cell keeps it in the 27 cells around it (grid.py);
    - wide: those within reach_m of the box holding the fluid grid and the world's bounds, for
      a fluid particle outside the grid (clamped into a border cell itself), which the
      faces seldom let out.
    Why two: at settled S4 the world's bounds hold the whole floor (2.4 x 2.4 m), so all 53,877
    static particles were kept and 46,072 of them, outside the grid, piled into its border
    cells: a fluid particle by the tank's wall read 128.5 static candidates for 7.7 within h;
    the compact set keeps those within h of the grid only. The DEM's rigid-static contacts
    keep the hash grid (the rigid particles roam the whole static geometry); so does
    dem_fluid on CUDA (its contact reach, ~0.4 h, is better served by that grid's cells of
    twice the reach than by the fluid grid's 27 cells of h: measured dem_fluid 2.5-3.1 ->
    5.0 ms), while on the CPU it reads the boundary list (systems/boundary_list.py)."""
    spec = world.fluid_grid_spec
    grid_f, grid_i = spec.packed()
    st = world.tables["static_particle"]
    x, radius = st.host("x"), st.host("radius_m")
    glo = np.asarray(spec.origin_m)
    ghi = glo + np.asarray(spec.dims) * spec.cell_m
    if wide:
        wlo, whi = world_bounds_m(world.params)
        lo, hi = np.minimum(wlo, glo) - reach_m, np.maximum(whi, ghi) + reach_m
    else:
        lo, hi = glo - reach_m * COMPACT_MARGIN, ghi + reach_m * COMPACT_MARGIN
    keep = np.flatnonzero(((x >= lo) & (x <= hi)).all(axis=1))
    cells = np.empty(len(keep), np.int64)
    cell_index_cpu(np.ascontiguousarray(x[keep]), grid_f, grid_i, cells)
    start, order = np.empty(spec.ncells + 1, np.int32), np.empty(len(keep), np.int32)
    counting_sort_cpu(cells, start, order)
    rows = keep[order]
    return start, np.ascontiguousarray(x[rows]), np.ascontiguousarray(radius[rows])


def near_cells(world, reach_m):
    """uint8 per fluid-grid cell: 1 where a point within reach_m of a static particle is."""
    spec = world.fluid_grid_spec
    grid_f, grid_i = spec.packed()
    near = np.zeros(spec.ncells, np.uint8)
    mark_near_static_cpu(world.tables["static_particle"].host("x"), reach_m, grid_f, grid_i,
                         near)
    return near


def sort_rigid_cpu(world, dt_s):
    r = world.rigid
    rp, srt = world.tables["rigid_particle"], world.tables["rigid_sorted"]
    px, pbody = rp["x"].host, rp["body"].host
    order = sort_into_hash(px, pbody, world.tables["body"]["flags"].host, r.dyn_hash_f,
                           r.dyn_hash_i, world.tables["rigid_grid"])
    srt.resize(len(px))
    gather = gather_sorted_cpu if len(px) >= SERIAL_BELOW else gather_sorted_serial
    gather(order, flagged_rows(world.tables["rigid_grid"]["cell_start"].host), px,
           rp["v"].host, pbody, srt["x"].host, srt["v"].host, srt["particle"].host,
           srt["body"].host)


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("sort_rigid", reads=("rigid_particle.x", "rigid_particle.v",
                                       "rigid_particle.body", "body.flags"),
                  writes=("rigid_sorted.x", "rigid_sorted.v", "rigid_sorted.particle",
                          "rigid_sorted.body", "rigid_grid.cell_start"),
                  cpu=sort_rigid_cpu, cuda=cuda_path("rigidgrid_cuda", "sort_rigid_cuda"),
                  checks=(),  # on CUDA: it only reorders rows (nothing new to check)
                  model=("rigid",),
                  doc="dynamic rigid grid: hash counting sort of flagged bodies' particles, "
                      "the others in a sentinel bucket (section 4; on the CPU only their "
                      "particle and body rows are gathered); the static grid is Model "
                      "(refresh_model)")


SORT_RIGID = _system()
