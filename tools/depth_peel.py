"""Depth peeling on a lattice: the core of the asset voxelizer (paper section 3.2, Fig. 2).

The paper discretises a mesh into equal spheres with a modified depth peeling [Everitt 2001]:
render every depth layer of the mesh (a layered depth image), pair entry and exit layers, and
fill between them. Here the "render" is our own axis-aligned multi-hit ray cast, in numpy:

1. `cast_layers`: rays run along +w through the pixel centres of a (u, v) grid of pitch 2R
   ((u, v, w) is a cyclic permutation of (x, y, z)). For each triangle we visit the pixels of
   its projected bounding box and keep those whose centre passes an exact edge-function test
   with a top-left tie rule, so a ray through an edge or vertex shared by two triangles counts
   once (or, at a silhouette, twice with opposite signs, which cancels). Each hit is a layer:
   (ray, depth, sign), sign +1 = entry (ray against the face normal), -1 = exit (along it).
2. `pair_layers`: sort the layers of each ray by depth and pair them into inside intervals.
   Default pairing is by winding number (nonzero rule): an interval starts where the running
   sum of signs leaves 0 and ends where it returns to 0. This keeps the overlapping closed
   shells of the teapot (spout and handle pierce the body) correct, where even-odd pairing
   would hollow out the overlaps. `pairing="parity"` gives the classic even-odd rule.
3. `solid_cells` / `shell_points`: lattice cell centres inside each interval (solid), or one
   particle a radius in from each interval end (shell).

All three work on flat arrays; nothing is a Python loop over triangles, rays or particles.
"""
from dataclasses import dataclass

import numpy as np

AXIS_NAMES = "xyz"
# Candidate (triangle, pixel) pairs handled per numpy batch: bounds temporary memory.
CANDIDATES_PER_BATCH = 1 << 21
# Bytes of temporaries per candidate pair (about a dozen float64/int64 columns).
BYTES_PER_CANDIDATE = 160
# Bytes per stored layer (ray int64, depth float64, sign int8) and its sort/pairing copies.
BYTES_PER_LAYER = 64
# Bytes per solid cell key (int64) and its combine/unique copies, per peeled axis.
BYTES_PER_CELL = 40
# Tolerance (in pixels) that widens a projected bounding box so rounding never drops a pixel
# whose centre lies exactly on the box; the exact edge test decides.
BBOX_SLACK_PX = 1e-7


@dataclass(frozen=True)
class Lattice:
    """Cell centres at origin_m + (index + 0.5) * pitch_m, dims cells per axis (x, y, z)."""

    origin_m: np.ndarray  # (3,) float64
    pitch_m: float
    dims: tuple  # (nx, ny, nz)

    @property
    def cell_count(self) -> int:
        return int(self.dims[0]) * int(self.dims[1]) * int(self.dims[2])

    def centres_m(self, index: np.ndarray) -> np.ndarray:
        """Centres (M,3) float64 of integer cell indices (M,3)."""
        return self.origin_m + (index + 0.5) * self.pitch_m

    def keys(self, index: np.ndarray) -> np.ndarray:
        """Linear int64 key (x-major) of integer cell indices (M,3)."""
        nx, ny, nz = self.dims
        return (index[:, 0] * ny + index[:, 1]) * nz + index[:, 2]

    def unkey(self, keys: np.ndarray) -> np.ndarray:
        nx, ny, nz = self.dims
        return np.stack([keys // (ny * nz), (keys // nz) % ny, keys % nz], axis=1)


def lattice_around(bounds_m: np.ndarray, pitch_m: float) -> Lattice:
    """The smallest lattice of pitch `pitch_m` centred on the box `bounds_m` (2,3)."""
    extent_m = bounds_m[1] - bounds_m[0]
    dims = np.maximum(np.ceil(extent_m / pitch_m - 1e-9), 1).astype(np.int64)
    centre_m = 0.5 * (bounds_m[0] + bounds_m[1])
    origin_m = centre_m - 0.5 * dims * pitch_m
    return Lattice(origin_m=origin_m, pitch_m=float(pitch_m), dims=tuple(int(d) for d in dims))


def axis_frame(axis: int) -> tuple:
    """(u, v, w) with w the ray axis and (u, v, w) right-handed (a cyclic permutation)."""
    return (axis + 1) % 3, (axis + 2) % 3, axis


def pixel_ranges(tri_uv: np.ndarray, origin_uv: np.ndarray, pitch_m: float, dims_uv) -> tuple:
    """Per triangle, the inclusive pixel index range [i0, i1] x [j0, j1] of its projected
    bounding box (clipped to the grid) and its pixel count."""
    lo = (tri_uv.min(axis=1) - origin_uv) / pitch_m - 0.5
    hi = (tri_uv.max(axis=1) - origin_uv) / pitch_m - 0.5
    i0 = np.maximum(np.ceil(lo - BBOX_SLACK_PX), 0).astype(np.int64)
    i1 = np.minimum(np.floor(hi + BBOX_SLACK_PX), np.asarray(dims_uv) - 1).astype(np.int64)
    span = np.maximum(i1 - i0 + 1, 0)
    return i0, i1, span[:, 0] * span[:, 1]


def estimate_candidates(tri_m: np.ndarray, lattice: Lattice, axis: int) -> float:
    """Number of (triangle, pixel) pairs `cast_layers` will test along `axis` (float, so a
    huge grid cannot overflow): used to refuse a job before allocating for it."""
    u, v, _ = axis_frame(axis)
    tri_uv = tri_m[:, :, [u, v]]
    dims_uv = (lattice.dims[u], lattice.dims[v])
    lo = (tri_uv.min(axis=1) - lattice.origin_m[[u, v]]) / lattice.pitch_m - 0.5
    hi = (tri_uv.max(axis=1) - lattice.origin_m[[u, v]]) / lattice.pitch_m - 0.5
    i0 = np.clip(np.ceil(lo), 0, np.asarray(dims_uv, float))
    i1 = np.clip(np.floor(hi), -1, np.asarray(dims_uv, float) - 1)
    span = np.maximum(i1 - i0 + 1, 0)
    return float(np.sum(span[:, 0] * span[:, 1]))


def canonical_edges(tri_uv: np.ndarray, tri_ids: np.ndarray) -> tuple:
    """Edge k of a triangle runs from corner k to corner k+1. Its edge function is evaluated
    from the lower vertex id towards the higher one and then negated if needed, so the two
    triangles sharing an edge get exactly opposite values (exact ties, no cracks)."""
    start = np.empty_like(tri_uv)
    direction = np.empty_like(tri_uv)
    flip = np.empty(tri_ids.shape, dtype=np.float64)
    for k in range(3):
        a, b = tri_uv[:, k], tri_uv[:, (k + 1) % 3]
        forward = tri_ids[:, k] < tri_ids[:, (k + 1) % 3]
        start[:, k] = np.where(forward[:, None], a, b)
        direction[:, k] = np.where(forward[:, None], b - a, a - b)
        flip[:, k] = np.where(forward, 1.0, -1.0)
    return start, direction, flip


def _edge_owns_ties(direction_ccw: np.ndarray) -> np.ndarray:
    """Top-left rule: a pixel centre exactly on an edge belongs to the triangle whose
    counter-clockwise edge direction d has d.v > 0, or d.v == 0 and d.u < 0. Of the two
    triangles sharing an edge exactly one qualifies (it is a fixed infinitesimal nudge of the
    pixel centre), which also settles vertices."""
    du, dv = direction_ccw[..., 0], direction_ccw[..., 1]
    return (dv > 0) | ((dv == 0) & (du < 0))


def _prepare_axis(tri_m, tri_ids, axis):
    """Project triangles on the (u, v) plane, orient them counter-clockwise, keep non-degenerate
    ones. Returns uv, depths, sign (+1 entry / -1 exit) and vertex ids, all re-ordered CCW."""
    u, v, w = axis_frame(axis)
    uv = tri_m[:, :, [u, v]]
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # = 2 * (face normal . w) * area
    keep = area2 != 0
    uv, depth, ids, area2 = uv[keep], tri_m[keep][:, :, w], tri_ids[keep], area2[keep]
    cw = area2 < 0  # normal against +w: the ray enters here
    order = np.where(cw[:, None], [0, 2, 1], [0, 1, 2])
    rows = np.arange(len(uv))[:, None]
    return uv[rows, order], depth[rows, order], ids[rows, order], np.where(cw, 1, -1).astype(np.int8)


def cast_layers(tri_m: np.ndarray, tri_ids: np.ndarray, lattice: Lattice, axis: int,
                progress=None) -> tuple:
    """All ray/triangle crossings along +axis: (ray int64, depth_m float64, sign int8).
    ray = i * n_v + j for pixel (i, j) of the (u, v) grid. The layered depth image, unsorted."""
    u, v, _ = axis_frame(axis)
    uv, depth, ids, sign = _prepare_axis(tri_m, tri_ids, axis)
    origin_uv, pitch_m = lattice.origin_m[[u, v]], lattice.pitch_m
    n_v = lattice.dims[v]
    i0, i1, count = pixel_ranges(uv, origin_uv, pitch_m, (lattice.dims[u], n_v))
    span_u = i1[:, 0] - i0[:, 0] + 1
    start, direction, flip = canonical_edges(uv, ids)
    owns = _edge_owns_ties(direction * flip[..., None])
    out, total, done = [], int(count.sum()), 0
    for lo, hi in _batches(count):
        t = np.repeat(np.arange(lo, hi), count[lo:hi])
        local = np.arange(len(t)) - np.repeat(np.cumsum(count[lo:hi]) - count[lo:hi], count[lo:hi])
        pi = i0[t, 0] + local % span_u[t]
        pj = i0[t, 1] + local // span_u[t]
        pu = origin_uv[0] + (pi + 0.5) * pitch_m
        pv = origin_uv[1] + (pj + 0.5) * pitch_m
        edge = flip[t] * (direction[t, :, 0] * (pv[:, None] - start[t, :, 1])
                          - direction[t, :, 1] * (pu[:, None] - start[t, :, 0]))
        hit = np.all((edge > 0) | ((edge == 0) & owns[t]), axis=1)
        t, edge, pi, pj = t[hit], edge[hit], pi[hit], pj[hit]
        # barycentric depth: the weight of corner k is the edge function of the opposite edge
        weights = edge[:, [1, 2, 0]] / edge.sum(axis=1, keepdims=True)
        out.append((pi * n_v + pj, np.sum(weights * depth[t], axis=1), sign[t]))
        done += int(count[lo:hi].sum())
        if progress is not None:
            progress(AXIS_NAMES[axis], done, total)
    if not out:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int8)
    return tuple(np.concatenate(cols) for cols in zip(*out))


def _batches(count: np.ndarray):
    """Split triangles into contiguous runs of about CANDIDATES_PER_BATCH candidate pairs."""
    if len(count) == 0:
        return
    batch = (np.cumsum(count) - count) // CANDIDATES_PER_BATCH
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(batch)) + 1, [len(count)]])
    yield from zip(bounds[:-1].tolist(), bounds[1:].tolist())


def pair_layers(ray: np.ndarray, depth_m: np.ndarray, sign: np.ndarray,
                pairing: str = "winding") -> tuple:
    """Sort the layers of each ray by depth and pair them into inside intervals.
    Returns (ray, start_m, end_m) of every interval and the number of unbalanced rays (rays
    whose layers do not close: an open mesh, or a numerical graze)."""
    order = np.lexsort((depth_m, ray))
    ray, depth_m, sign = ray[order], depth_m[order], sign[order].astype(np.int64)
    if len(ray) == 0:
        return ray, depth_m, depth_m, 0
    first = np.ones(len(ray), dtype=bool)
    first[1:] = ray[1:] != ray[:-1]
    group = np.cumsum(first) - 1
    if pairing == "winding":
        level_after = np.cumsum(sign)
        level_after -= (level_after - sign)[first][group]
    elif pairing == "parity":
        rank = np.arange(len(ray)) - np.flatnonzero(first)[group]
        level_after = (rank + 1) % 2
    else:
        raise ValueError(f"unknown pairing {pairing!r}")
    level_before = np.where(first, 0, np.roll(level_after, 1))
    opens = (level_before == 0) & (level_after != 0)
    closes = (level_before != 0) & (level_after == 0)
    last = np.ones(len(ray), dtype=bool)
    last[:-1] = first[1:]
    unbalanced = int(np.count_nonzero(last & (level_after != 0)))
    events = np.flatnonzero(opens | closes)
    is_open = opens[events]
    pair = is_open[:-1] & ~is_open[1:] & (ray[events[:-1]] == ray[events[1:]])
    a, b = events[:-1][pair], events[1:][pair]
    return ray[a], depth_m[a], depth_m[b], unbalanced


def layer_rank(ray: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """Depth layer of each hit within its ray: 0 for the nearest crossing, 1 for the next...
    (the k-th peel of depth peeling; a recording shows the layers one step each)."""
    order = np.lexsort((depth_m, ray))
    rank = np.empty(len(ray), np.int64)
    if len(ray) == 0:
        return rank
    sorted_ray = ray[order]
    first = np.ones(len(ray), dtype=bool)
    first[1:] = sorted_ray[1:] != sorted_ray[:-1]
    starts = np.flatnonzero(first)
    rank[order] = np.arange(len(ray)) - np.repeat(starts, np.diff(np.append(starts, len(ray))))
    return rank


def hit_points(ray: np.ndarray, depth_m: np.ndarray, lattice: Lattice, axis: int) -> np.ndarray:
    """World positions (M,3) of ray crossings: the pixel centre at the crossing's depth."""
    u, v, w = axis_frame(axis)
    i, j = ray_index(ray, lattice, axis)
    points = np.empty((len(ray), 3))
    points[:, u] = lattice.origin_m[u] + (i + 0.5) * lattice.pitch_m
    points[:, v] = lattice.origin_m[v] + (j + 0.5) * lattice.pitch_m
    points[:, w] = depth_m
    return points


def ray_index(ray: np.ndarray, lattice: Lattice, axis: int) -> tuple:
    """Pixel (i, j) of ray ids on the (u, v) grid of `axis`."""
    n_v = lattice.dims[axis_frame(axis)[1]]
    return ray // n_v, ray % n_v


def solid_cells(ray, start_m, end_m, lattice: Lattice, axis: int) -> np.ndarray:
    """Keys of the lattice cells whose centre lies in [start, end) of an interval: particles
    at pitch-spaced positions along the ray inside each interval (section 3.2)."""
    u, v, w = axis_frame(axis)
    scale = 1.0 / lattice.pitch_m
    k0 = np.ceil((start_m - lattice.origin_m[w]) * scale - 0.5).astype(np.int64)
    k1 = np.ceil((end_m - lattice.origin_m[w]) * scale - 0.5).astype(np.int64)
    k0, k1 = np.clip(k0, 0, lattice.dims[w]), np.clip(k1, 0, lattice.dims[w])
    count = np.maximum(k1 - k0, 0)
    owner = np.repeat(np.arange(len(ray)), count)
    k = k0[owner] + np.arange(len(owner)) - np.repeat(np.cumsum(count) - count, count)
    index = np.empty((len(owner), 3), dtype=np.int64)
    index[:, u], index[:, v] = ray_index(ray[owner], lattice, axis)
    index[:, w] = k
    return lattice.keys(index)


def shell_points(ray, start_m, end_m, lattice: Lattice, axis: int, radius_m: float) -> np.ndarray:
    """Particles at the ends of each interval, one radius in (so each sphere touches the
    surface from inside along the ray); an interval shorter than a diameter gets one particle
    at its middle. Every centre is within one radius of the surface. Returns (M,3) float64."""
    keep = end_m > start_m
    ray, start_m, end_m = ray[keep], start_m[keep], end_m[keep]
    short = end_m - start_m <= 2.0 * radius_m
    depth = np.concatenate([np.where(short, 0.5 * (start_m + end_m), start_m + radius_m),
                            (end_m - radius_m)[~short]])
    return hit_points(np.concatenate([ray, ray[~short]]), depth, lattice, axis)


def combine_axes(keys_per_axis: list, combine: str) -> np.ndarray:
    """Multi-axis peeling: a cell is kept when it is inside along `all` chosen axes (default:
    conservative, a leak along one axis cannot add cells), `any` of them, or a `majority`."""
    n_axes = len(keys_per_axis)
    if n_axes == 1:
        return np.unique(keys_per_axis[0])
    need = {"all": n_axes, "any": 1, "majority": n_axes // 2 + 1}[combine]
    keys, votes = np.unique(np.concatenate(keys_per_axis), return_counts=True)
    return keys[votes >= need]


def unique_per_cell(points_m: np.ndarray, lattice: Lattice) -> np.ndarray:
    """Drop shell particles that fall in a lattice cell already holding one (the layers of
    several axes meet at edges); the first (in axis order) is kept."""
    index = np.floor((points_m - lattice.origin_m) / lattice.pitch_m).astype(np.int64)
    index = np.clip(index, 0, np.asarray(lattice.dims) - 1)
    _, first = np.unique(lattice.keys(index), return_index=True)
    return points_m[np.sort(first)]


def estimate_bytes(tri_m: np.ndarray, lattice: Lattice, axes, mode: str) -> int:
    """Peak memory estimate of a job (before any big allocation): candidate temporaries of one
    batch, the layered depth image (<= candidates), and the solid cell keys (bounded by the
    lattice's cell count per axis)."""
    candidates = [estimate_candidates(tri_m, lattice, a) for a in axes]
    batch = min(max(candidates), CANDIDATES_PER_BATCH + float(len(tri_m)))
    layers = sum(candidates)
    cells = float(lattice.cell_count) * len(axes) if mode == "solid" else layers
    return int(batch * BYTES_PER_CANDIDATE + layers * BYTES_PER_LAYER + cells * BYTES_PER_CELL)
