"""Broad phase (paper section 5.2, Fig. 6-7): one algorithm on both devices, a uniform body
grid.

Each body's world AABB is its centre of mass +- its bounding-sphere radius (rotation
invariant, so no particle is transformed to find it). Each body is tested against the
fluid's AABB (F), the static bodies' AABBs and, with BoxContainer.rigid_walls, the container
faces (S), and against the other bodies (R) through a uniform hash grid of bodies:

- cell = the smallest power of two above the widest AABB edge of all bodies (so x * 1/cell
  is exact in floating point and every body spans at most two cells per axis);
- every body is binned by the cell of its AABB's min corner (rigidgrid's hash, a bucket
  table of at least twice the body count) with a counting sort;
- body b visits, on each axis, the cells from that of lo_b - reach (reach = the widest
  edge, rounded up) to that of hi_b, at most 3 (mostly 2): any body j whose AABB overlaps
  b's has its min corner there, since lo_j >= lo_b - reach and lo_j <= hi_b. A candidate
  counts only if its own cell is the visited one (two cells sharing a bucket never count
  it twice).

Every body finds all its overlaps itself (R without atomics) and bounds them in its overlap
box (body.overlap_box: the union of its AABB's intersections with the others'; dem_rigid
searches other bodies only near it); the pairs (b, j > b) of body
b go to its slot range (a scan of the per-body counts), insertion-sorted by j, so the pair
list is in (i, j) order whatever the order inside a bucket or of the threads: the CPU's
counting sort is stable, the CUDA one (broadphase_cuda.py) is not, and both give the same
flags, counts and pairs. The per-body functions are written once (`build_grid`) for
numba.njit and numba.cuda.jit(device=True); the prange loops (and BODY_PAIRS' CUDA twin)
are generated from them by jit.item_kernels.
Flag array: F=1 | R=2 | S=4. Measured against the former forms (sweep and prune on the CPU,
tiled all-pairs on CUDA): `hetflow bench broadphase` (tools/bench_broadphase.py).

Then a serial compaction writes the paper's compacted arrays (Fig. 7) of only the flagged
bodies: body row, offset of its first particle in the compacted particle arrays, particle
count, and the list of their particles. Only those particles are transformed and
narrow-phased; the rest integrate their centre of mass (and orientation) only.

With culling off (world.rigid.culling = False) every body is flagged F|R|S and its overlap
box is all space: every rigid particle goes through every stage each step (the paper's
GPU-bound baseline).
"""
import math

import numpy as np

from hetflow.schema import BODY_F, BODY_R, BODY_S, EMPTY_BOX

from . import rigidgrid
from .grid import counting_sort_cpu
from .jit import CPU_SERIAL, for_target, item_kernels

# An empty box's corners (EMPTY_BOX: low > high, finite so fastmath keeps the comparisons);
# swapped, the whole space
EMPTY_LO, EMPTY_HI = np.float32(EMPTY_BOX[0]), np.float32(EMPTY_BOX[3])

CELL_LIMIT = 2.0 ** 62  # |cell index| clamp: int64 hashing of any finite coordinate


def container_walls(world) -> np.ndarray:
    """[on, min xyz, max xyz] of the container faces that hold bodies
    (BoxContainer.rigid_walls), as the DEM constants carry them."""
    from .dem import C_WALL_HI, C_WALLS
    return world.rigid.packed[C_WALLS:C_WALL_HI + 3]


def build(jit):
    @jit
    def overlaps(alo, ahi, i, blo, bhi, j):
        """AABB a[i] and b[j] overlap (closed intervals on all three axes)."""
        return (alo[i, 0] <= bhi[j, 0] and blo[j, 0] <= ahi[i, 0]
                and alo[i, 1] <= bhi[j, 1] and blo[j, 1] <= ahi[i, 1]
                and alo[i, 2] <= bhi[j, 2] and blo[j, 2] <= ahi[i, 2])

    @jit
    def leaves_box(lo, hi, b, walls):
        """Body b's AABB reaches past a face of walls = [on, min xyz, max xyz] (the
        container faces that hold bodies, container_walls; on = 0: none)."""
        return walls[0] > 0 and (lo[b, 0] < walls[1] or lo[b, 1] < walls[2]
                                 or lo[b, 2] < walls[3] or hi[b, 0] > walls[4]
                                 or hi[b, 1] > walls[5] or hi[b, 2] > walls[6])

    @jit
    def static_flag(lo, hi, b, static_lo, static_hi, walls):
        """S if body b's AABB overlaps any static body's or reaches a container face that
        holds bodies, else 0."""
        if leaves_box(lo, hi, b, walls):
            return BODY_S
        for s in range(static_lo.shape[0]):
            if overlaps(lo, hi, b, static_lo, static_hi, s):
                return BODY_S
        return 0

    @jit
    def fluid_static_flags(lo, hi, b, fluid_lo, fluid_hi, static_lo, static_hi, walls):
        """F if body b's AABB overlaps the fluid's, | static_flag."""
        f = static_flag(lo, hi, b, static_lo, static_hi, walls)
        if fluid_lo.shape[0] > 0 and overlaps(lo, hi, b, fluid_lo, fluid_hi, 0):
            f |= BODY_F
        return f

    @jit
    def in_box(box, x, i):
        """Row i of x inside box = [lo xyz, hi xyz] (closed), e.g. a fluid particle inside
        narrow.box, so it may touch an F body."""
        return (box[0] <= x[i, 0] and x[i, 0] <= box[3] and box[1] <= x[i, 1]
                and x[i, 1] <= box[4] and box[2] <= x[i, 2] and x[i, 2] <= box[5])

    return overlaps, fluid_static_flags, static_flag, in_box



def build_grid(jit):
    """The body grid's per-body functions (module doc), for `jit` = a CPU or CUDA target."""
    fluid_static_flags = build(jit)[1]
    hash_cell = rigidgrid.build(jit)[1]

    @jit
    def body_aabb(b, x, bound, lo, hi):
        """lo[b], hi[b] = body b's AABB: its centre x[b] +- its bounding radius bound[b]."""
        for d in range(3):
            lo[b, d] = x[b, d] - bound[b]
            hi[b, d] = x[b, d] + bound[b]

    @jit
    def widest(lo, hi, b, w):
        """max(w, the longest AABB edge of body b) (m); a NaN edge is passed over (the
        state check names it), so that it cannot shrink the cell of the finite bodies."""
        for d in range(3):
            e = hi[b, d] - lo[b, d]
            if e > w:
                w = e
        return w

    @jit
    def inv_cell(w):
        """1 / cell for the widest AABB edge w (m): cell = the smallest power of two > w
        (1 for w <= 0 or NaN: any cell holds points; inf for an infinite w: one cell),
        so that v * (1 / cell) is exact."""
        c = np.float32(1.0)
        if not w > np.float32(0.0):
            return c
        for _ in range(300):
            if c > w:
                break
            c *= np.float32(2.0)
        for _ in range(300):
            if c * np.float32(0.5) <= w:
                break
            c *= np.float32(0.5)
        return np.float32(1.0) / c

    @jit
    def set_grid(w, gridf):
        """gridf = [1 / cell, reach] for the widest AABB edge w (float32, as computed):
        reach = w + 8 ulp >= every body's exact AABB width."""
        gridf[0] = inv_cell(w)
        gridf[1] = w + w * np.float32(2.0 ** -20)

    @jit
    def grid_cell(v, inv):
        """floor(v / cell), clamped to +-CELL_LIMIT (monotone, so no overlap is lost; NaN
        goes to -CELL_LIMIT where the comparisons are kept, i.e. without fastmath)."""
        f = v * inv
        if not f > np.float32(-CELL_LIMIT):
            f = np.float32(-CELL_LIMIT)
        if f > np.float32(CELL_LIMIT):
            f = np.float32(CELL_LIMIT)
        return int(math.floor(f))

    @jit
    def body_key(lo, b, gridf, mask):
        """Hash bucket of body b: the cell of its AABB's min corner."""
        inv = gridf[0]
        return hash_cell(grid_cell(lo[b, 0], inv), grid_cell(lo[b, 1], inv),
                         grid_cell(lo[b, 2], inv), mask)

    @jit
    def in_cell(lo, j, inv, cx, cy, cz):
        """Body j is binned in cell (cx, cy, cz) (not only in its bucket)."""
        return (grid_cell(lo[j, 0], inv) == cx and grid_cell(lo[j, 1], inv) == cy
                and grid_cell(lo[j, 2], inv) == cz)

    @jit
    def box_overlaps(l0, l1, l2, h0, h1, h2, lo, hi, j):
        """overlaps() of the box [l, h] and body j's AABB, branch-free (most candidates
        fail on some axis, unpredictably: `&` of the six tests, no early exit)."""
        return ((lo[j, 0] <= h0) & (l0 <= hi[j, 0]) & (lo[j, 1] <= h1) & (l1 <= hi[j, 1])
                & (lo[j, 2] <= h2) & (l2 <= hi[j, 2]))

    @jit
    def insert_pair(pairs, first, c, b, j):
        """pairs[first:first + c + 1] = the c sorted pairs of body b there and (b, j),
        sorted by j (insertion: a body has few pairs)."""
        m = first + c
        while m > first and pairs[m - 1, 1] > j:
            pairs[m, 0] = b
            pairs[m, 1] = pairs[m - 1, 1]
            m -= 1
        pairs[m, 0] = b
        pairs[m, 1] = j

    @jit
    def cell_span(lo_v, hi_v, gridf):
        """The cells a body's min corner can lie in to overlap [lo_v, hi_v] on one axis:
        from the cell of lo_v - reach (reach >= its width, so that lo_j >= lo_v - reach)
        to the cell of hi_v; each bound capped by the one cell >= width gives, so that at
        most 3 cells are visited whatever the floats (mostly 2)."""
        inv, reach = gridf[0], gridf[1]
        c = grid_cell(lo_v, inv)
        return max(grid_cell(lo_v - reach, inv), c - 1), min(grid_cell(hi_v, inv), c + 1)

    @jit
    def body_neighbours(lo, hi, b, order, start, gridf, mask, pairs, first, last):
        """(the number of bodies j > b whose AABBs overlap body b's, then the box [lo xyz,
        hi xyz] bounding b's AABB's overlaps with every other body's it meets: EMPTY_BOX
        where none, b is not R), found through the grid (order, start: the counting sort by
        body_key; a body counts only in its own cell, so never twice). With first >= 0 the
        pairs (b, j) are also written, sorted by j, into pairs[first:last] (never past last,
        whatever the AABBs: slots counted over other AABBs than these cannot be
        overrun)."""
        c = 0
        inv = gridf[0]
        l0, l1, l2, h0, h1, h2 = lo[b, 0], lo[b, 1], lo[b, 2], hi[b, 0], hi[b, 1], hi[b, 2]
        u0, u1, u2, v0, v1, v2 = EMPTY_LO, EMPTY_LO, EMPTY_LO, EMPTY_HI, EMPTY_HI, EMPTY_HI
        x0, x1 = cell_span(l0, h0, gridf)
        y0, y1 = cell_span(l1, h1, gridf)
        z0, z1 = cell_span(l2, h2, gridf)
        for cz in range(z0, z1 + 1):
            for cy in range(y0, y1 + 1):
                for cx in range(x0, x1 + 1):
                    h = hash_cell(cx, cy, cz, mask)
                    for s in range(start[h], start[h + 1]):
                        j = order[s]
                        if (box_overlaps(l0, l1, l2, h0, h1, h2, lo, hi, j) and j != b
                                and in_cell(lo, j, inv, cx, cy, cz)):
                            # the overlap box: max of the low corners, min of the high ones
                            u0 = min(u0, max(l0, lo[j, 0]))
                            u1 = min(u1, max(l1, lo[j, 1]))
                            u2 = min(u2, max(l2, lo[j, 2]))
                            v0 = max(v0, min(h0, hi[j, 0]))
                            v1 = max(v1, min(h1, hi[j, 1]))
                            v2 = max(v2, min(h2, hi[j, 2]))
                            if j > b:
                                if first >= 0 and first + c < last:
                                    insert_pair(pairs, first, c, b, j)
                                c += 1
        return c, u0, u1, u2, v0, v1, v2

    @jit
    def flag_body(b, lo, hi, order, start, gridf, mask, fluid_lo, fluid_hi, static_lo,
                  static_hi, walls, culling, no_pairs,
                  # outputs
                  flags, pair_count, obox):
        """flags[b] (F|R|S; all three with culling off), pair_count[b] = the number of
        bodies j > b whose AABB overlaps b's (no_pairs: an empty (0, 2) int32 array) and
        obox[b] = the union of b's AABB overlaps with other bodies' (body.overlap_box: a
        particle of b outside it, grown by the contact reach, touches no other body's; with
        culling off the whole space)."""
        f = fluid_static_flags(lo, hi, b, fluid_lo, fluid_hi, static_lo, static_hi, walls)
        c, u0, u1, u2, v0, v1, v2 = body_neighbours(lo, hi, b, order, start, gridf, mask,
                                                    no_pairs, -1, -1)
        if u0 <= v0:  # some overlap: the box is not empty
            f |= BODY_R
        if not culling:
            f = BODY_F | BODY_R | BODY_S
            u0, u1, u2, v0, v1, v2 = EMPTY_HI, EMPTY_HI, EMPTY_HI, EMPTY_LO, EMPTY_LO, EMPTY_LO
        obox[b, 0], obox[b, 1], obox[b, 2] = u0, u1, u2
        obox[b, 3], obox[b, 4], obox[b, 5] = v0, v1, v2
        flags[b] = f
        pair_count[b] = c

    @jit
    def body_pairs(b, lo, hi, order, start, gridf, mask, pair_start,
                   # outputs
                   pairs):
        """Body b's pairs (b, j > b), sorted by j, into pairs[pair_start[b]:]."""
        if pair_start[b + 1] > pair_start[b]:  # most bodies have no pair j > b
            body_neighbours(lo, hi, b, order, start, gridf, mask, pairs, pair_start[b],
                            pair_start[b + 1])

    return body_aabb, widest, set_grid, body_key, flag_body, body_pairs


overlaps, fluid_static_flags, _, _ = for_target(build, "cpu")
_, widest, set_grid, body_key, _, _ = for_target(build_grid, "cpu")
NO_WALLS = np.zeros(7, np.float32)  # container faces hold no bodies


# The per-body kernels, the prange loops generated from the argument names (jit.item_kernels;
# broadphase_cuda launches BODY_PAIRS' CUDA twin).
BODY_AABB = item_kernels(build_grid, "body_aabb", ("x", "bound", "lo", "hi"))
FLAG_BODIES = item_kernels(build_grid, "flag_body", (
    "lo", "hi", "order", "start", "gridf", "mask", "fluid_lo", "fluid_hi", "static_lo",
    "static_hi", "walls", "culling", "no_pairs", "flags", "pair_count", "obox"))
BODY_PAIRS = item_kernels(build_grid, "body_pairs", (
    "lo", "hi", "order", "start", "gridf", "mask", "pair_start", "pairs"))
NO_PAIRS = np.zeros((0, 2), np.int32)


@CPU_SERIAL
def bin_bodies_cpu(lo, hi, mask,
                   # outputs
                   gridf, key, start, order):
    """The body grid: gridf = [1 / cell, reach] (set_grid of the widest AABB edge); key =
    each body's bucket, (start, order) = the stable counting sort of the bodies by key."""
    w = np.float32(0.0)
    for b in range(lo.shape[0]):
        w = widest(lo, hi, b, w)
    set_grid(w, gridf)
    for b in range(lo.shape[0]):
        key[b] = body_key(lo, b, gridf, mask)
    counting_sort_cpu(key, start, order)


SERIAL_BELOW = 2048  # fewer bodies: the loops compiled serially (a prange launch costs more)


def grid_pairs(lo, hi, fluid_lo, fluid_hi, static_lo, static_hi, culling, flags, obox,
               walls=NO_WALLS, serial_below=SERIAL_BELOW):
    """Flags (F|R|S) and overlap boxes (flag_body) of all bodies into flags, obox, and the
    overlapping body pairs (i < j, sorted), by the body grid (module doc)."""
    n = lo.shape[0]
    nb = rigidgrid.bucket_count(n)
    key, order = np.empty(n, np.int32), np.empty(n, np.int32)
    start, gridf = np.empty(nb + 1, np.int32), np.empty(2, np.float32)
    bin_bodies_cpu(lo, hi, nb - 1, gridf, key, start, order)
    serial = n < serial_below
    pair_count = np.empty(n, np.int32)
    (FLAG_BODIES.serial if serial else FLAG_BODIES.cpu)(
        lo, hi, order, start, gridf, nb - 1, fluid_lo, fluid_hi, static_lo, static_hi, walls,
        culling, NO_PAIRS, flags, pair_count, obox)
    pair_start = np.zeros(n + 1, np.int64)
    np.cumsum(pair_count, out=pair_start[1:])
    pairs = np.empty((int(pair_start[-1]), 2), np.int32)
    if len(pairs):
        (BODY_PAIRS.serial if serial else BODY_PAIRS.cpu)(lo, hi, order, start, gridf,
                                                          nb - 1, pair_start, pairs)
    return pairs


@CPU_SERIAL
def compact_cpu(flags, first, count, active_body, active_offset, active_count,
                active_particles):
    """Compacted arrays of the flagged bodies (paper Fig. 7); returns (bodies, particles)."""
    nb = 0
    npart = 0
    for b in range(flags.shape[0]):
        if flags[b] != 0:
            active_body[nb] = b
            active_offset[nb] = npart
            active_count[nb] = count[b]
            for k in range(count[b]):
                active_particles[npart + k] = first[b] + k
            npart += count[b]
            nb += 1
    return nb, npart


@CPU_SERIAL
def aabb_cpu(x, pad, lo, hi):
    """lo[0], hi[0] = the min / max of the rows of x, padded (one pass, no temporaries)."""
    for d in range(3):
        lo[0, d] = x[0, d]
        hi[0, d] = x[0, d]
    for i in range(1, x.shape[0]):
        for d in range(3):
            lo[0, d] = min(lo[0, d], x[i, d])
            hi[0, d] = max(hi[0, d], x[i, d])
    for d in range(3):
        lo[0, d] -= pad
        hi[0, d] += pad


def fluid_aabb(world, pad_m):
    """The fluid's AABB padded by pad_m, from the fluid_box reduction (24 bytes, made where
    the fluid lives: systems/fluid_box.py), not from fluid.x."""
    box = world.tables["fluid_box"]["box"].host[0]
    if box[0] > box[3]:  # EMPTY_BOX: no fluid
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    pad = np.float32(pad_m)
    return (box[:3] - pad).reshape(1, 3), (box[3:] + pad).reshape(1, 3)


def narrow_reach_m(world):
    """How far from a body's AABB a fluid particle can interact with it: the boundary
    particles' kernel support h or the DEM contact radius, whichever is larger."""
    return max(world.rigid.fluid_radius_m, world.params.fluid.smoothing_length_m)


def narrow_box(world, device):
    """narrow.box's one row [lo xyz, hi xyz] on `device`, for the fluid-side narrow phase."""
    return world.tables["narrow"]["box"].on(device)[0]


def narrow_box_cpu(world, flags, lo, hi):
    """narrow.box: union AABB of the F bodies padded by the narrow reach (schema.NARROW)."""
    box = world.tables["narrow"]["box"].host
    mask = (flags & BODY_F) != 0
    if mask.any():
        pad = narrow_reach_m(world)
        box[0, :3] = lo[mask].min(0) - pad
        box[0, 3:] = hi[mask].max(0) + pad
    else:
        box[0] = EMPTY_BOX


def broad_phase_cpu(world, dt_s):
    r = world.rigid
    body = world.tables["body"]
    n = len(body)
    lo, hi = body["aabb_min"].host, body["aabb_max"].host
    # serial below SERIAL_BELOW: 400 bodies took 62 us by prange, 1.7 us serially (2 cores)
    (BODY_AABB.serial if n < SERIAL_BELOW else BODY_AABB.cpu)(body["x"].host,
                                                              body["bound_m"].host, lo, hi)
    flo, fhi = fluid_aabb(world, r.fluid_radius_m)
    flags = body["flags"].host
    pairs = grid_pairs(lo, hi, flo, fhi, r.static_lo, r.static_hi, r.culling, flags,
                       body["overlap_box"].host, container_walls(world))
    world.tables["body_pair"]["bodies"].replace(pairs)
    narrow_box_cpu(world, flags, lo, hi)
    act = world.tables["active_body"]
    act.resize(n)
    particles = np.empty(int(body["particle_count"].host.sum()), np.int32)
    nb, npart = compact_cpu(flags, body["first_particle"].host, body["particle_count"].host,
                            act["body"].host, act["offset"].host, act["count"].host,
                            particles)
    _truncate(act, nb)
    world.tables["active_particle"]["row"].replace(particles[:npart])


def _truncate(table, n):
    for col in table.columns.values():
        col.replace(col.host[:n].copy())


def brute_force_pairs(lo, hi):
    """Reference for tests: every pair (i < j) of overlapping AABBs, in order, with numpy."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    ov = np.all((lo[:, None, :] <= hi[None, :, :]) & (lo[None, :, :] <= hi[:, None, :]), axis=2)
    i, j = np.nonzero(np.triu(ov, 1))
    return np.stack([i, j], 1).astype(np.int32)


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("broad_phase", reads=("body.x", "body.bound_m", "body.first_particle",
                                        "body.particle_count", "fluid_box.box"),
                  writes=("body.flags", "body.aabb_min", "body.aabb_max", "body.overlap_box",
                          "narrow.box",
                          "active_body.body", "active_body.offset", "active_body.count",
                          "active_particle.row", "body_pair.bodies"),
                  cpu=broad_phase_cpu, own_group=True,
                  cuda=cuda_path("broadphase_cuda", "broad_phase_cuda"), checks=(),
                  # the compacted lists and the pair list are CPU-path products (the CUDA
                  # kernels skip unflagged bodies; broadphase_cuda.pairs_cuda on request)
                  cuda_omits=("active_body.body", "active_body.offset", "active_body.count",
                              "active_particle.row", "body_pair.bodies"),
                  model=("rigid", "params"),
                  doc="AABB culling on all CPU cores; flags F/R/S and compacted arrays "
                      "(section 5.2, Fig. 6-7)")


BROAD_PHASE = _system()
