"""Broad phase (paper section 5.2, Fig. 6-7), on all CPU cores.

Each body's world AABB is its centre of mass +- its bounding-sphere radius (rotation
invariant, so no particle is transformed to find it). In parallel over bodies (prange), each
body is tested against the fluid's AABB (F), the static bodies' AABBs and, with
BoxContainer.rigid_walls, the container faces (S), and against
the other bodies (R) by sweep and prune: bodies sorted by aabb_min.x (stable), each scans
forward only while the next interval starts before its own ends. A scan of the per-body
pair counts gives each body's offset, a second prange pass writes the pairs (i < j), sorted,
and a serial pass sets R on both bodies of each pair: flag array F=1 | R=2 | S=4.
(flag_bodies_cpu/write_pairs_cpu are the O(N^2) all-pairs version, kept as a reference.) Then a serial compaction writes the paper's compacted arrays
(Fig. 7) of only the flagged bodies: body row, offset of its first particle in the compacted
particle arrays, particle count, and the list of their particles. Only those particles are
transformed, sorted into the dynamic grid and narrow-phased; the rest integrate their
centre of mass (and orientation) only.

With culling off (world.rigid.culling = False) every body is flagged F|R|S: every rigid
particle goes through every stage each step (the paper's GPU-bound baseline).
"""
import numpy as np
from numba import prange

from hetflow.schema import BODY_F, BODY_R, BODY_S, EMPTY_BOX

from .jit import CPU_KERNEL, CPU_SERIAL, for_target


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


overlaps, fluid_static_flags, _, _ = for_target(build, "cpu")
NO_WALLS = np.zeros(7, np.float32)  # container faces hold no bodies


@CPU_KERNEL
def body_aabb_cpu(x, bound, lo, hi):
    for b in prange(x.shape[0]):
        for d in range(3):
            lo[b, d] = x[b, d] - bound[b]
            hi[b, d] = x[b, d] + bound[b]


@CPU_KERNEL
def flag_bodies_cpu(lo, hi, fluid_lo, fluid_hi, static_lo, static_hi, walls, culling,
                    # outputs
                    flags, pair_count):
    """flags[b] (F|R|S) and pair_count[b] = number of bodies j > b whose AABB overlaps b's.
    Brute force over all bodies (reference for the sweep below; O(N^2))."""
    n = lo.shape[0]
    for b in prange(n):
        f = fluid_static_flags(lo, hi, b, fluid_lo, fluid_hi, static_lo, static_hi, walls)
        c = 0
        for j in range(n):
            if j != b and overlaps(lo, hi, b, lo, hi, j):
                f |= BODY_R
                if j > b:
                    c += 1
        if not culling:
            f = BODY_F | BODY_R | BODY_S
        flags[b] = f
        pair_count[b] = c


@CPU_KERNEL
def write_pairs_cpu(lo, hi, pair_start, pairs):
    n = lo.shape[0]
    for b in prange(n):
        k = pair_start[b]
        for j in range(b + 1, n):
            if overlaps(lo, hi, b, lo, hi, j):
                pairs[k, 0] = b
                pairs[k, 1] = j
                k += 1


@CPU_KERNEL
def sweep_count_cpu(lo, hi, order, fluid_lo, fluid_hi, static_lo, static_hi, walls,
                    # outputs
                    flags, pair_count):
    """Sweep and prune along x (bodies in `order` of aabb_min.x): slot a counts the bodies
    after it in that order whose x-interval starts before its own ends and that overlap on
    all axes. Also the F and S flags of every body."""
    n = lo.shape[0]
    for a in prange(n):
        b = order[a]
        f = fluid_static_flags(lo, hi, b, fluid_lo, fluid_hi, static_lo, static_hi, walls)
        flags[b] = f
        c = 0
        k = a + 1
        while k < n and lo[order[k], 0] <= hi[b, 0]:
            if overlaps(lo, hi, b, lo, hi, order[k]):
                c += 1
            k += 1
        pair_count[a] = c


@CPU_KERNEL
def sweep_pairs_cpu(lo, hi, order, pair_start, pairs):
    n = lo.shape[0]
    for a in prange(n):
        b = order[a]
        m = pair_start[a]
        k = a + 1
        while k < n and lo[order[k], 0] <= hi[b, 0]:
            j = order[k]
            if overlaps(lo, hi, b, lo, hi, j):
                pairs[m, 0] = min(b, j)
                pairs[m, 1] = max(b, j)
                m += 1
            k += 1


@CPU_SERIAL
def flag_pairs_cpu(pairs, culling, flags):
    for k in range(pairs.shape[0]):
        flags[pairs[k, 0]] |= BODY_R
        flags[pairs[k, 1]] |= BODY_R
    if not culling:
        for b in range(flags.shape[0]):
            flags[b] = BODY_F | BODY_R | BODY_S


def sweep_and_prune(lo, hi, fluid_lo, fluid_hi, static_lo, static_hi, culling, flags,
                    walls=NO_WALLS):
    """Flags (F|R|S) and the overlapping body pairs (i < j, sorted) of all bodies."""
    n = lo.shape[0]
    order = np.argsort(lo[:, 0], kind="stable").astype(np.int32)
    pair_count = np.empty(n, np.int32)
    sweep_count_cpu(lo, hi, order, fluid_lo, fluid_hi, static_lo, static_hi, walls, flags,
                    pair_count)
    pair_start = np.zeros(n + 1, np.int64)
    np.cumsum(pair_count, out=pair_start[1:])
    pairs = np.empty((int(pair_start[-1]), 2), np.int32)
    sweep_pairs_cpu(lo, hi, order, pair_start, pairs)
    if len(pairs) > 1:
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    flag_pairs_cpu(pairs, culling, flags)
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
    body_aabb_cpu(body["x"].host, body["bound_m"].host, lo, hi)
    flo, fhi = fluid_aabb(world, r.fluid_radius_m)
    flags = body["flags"].host
    pairs = sweep_and_prune(lo, hi, flo, fhi, r.static_lo, r.static_hi, r.culling, flags,
                            container_walls(world))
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
    return System("broad_phase", reads=("body.x", "body.bound_m", "body.first_particle",
                                        "body.particle_count", "fluid_box.box"),
                  writes=("body.flags", "body.aabb_min", "body.aabb_max", "narrow.box",
                          "active_body.body", "active_body.offset", "active_body.count",
                          "active_particle.row", "body_pair.bodies"),
                  cpu=broad_phase_cpu, own_group=True,
                  model=("rigid", "params"),
                  doc="AABB culling on all CPU cores; flags F/R/S and compacted arrays "
                      "(section 5.2, Fig. 6-7)")


BROAD_PHASE = _system()
