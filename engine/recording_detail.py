"""What `--record-detail full` adds to a recording, as plain numpy (no rerun import here):
per-particle values of the fluid (density, pressure, speed, neighbour count, id) and one colour
set per channel, per-body force split (fluid / contact), contact points and normals, velocity
arrows and body labels. engine/recording.py logs them; tests check the numbers directly.
"""
import numpy as np

from . import recording_layout as L
from hetflow.systems.jit import cpu_kernel

NEIGHBOUR_RANGE = (0.0, 60.0)  # colour range of the neighbour count (a full 3D h-sphere ~ 30)
CONTACT_FORCE_MIN_N = 1e-12    # |contact force| below this is no contact


# --- fluid ---------------------------------------------------------------------------------
def fluid_values(world):
    """{name: (N,) array} of every fluid particle in row order: density_kg_m3, pressure_pa,
    speed_m_s, neighbours (particles within h, itself excluded), id."""
    f = world.fluid
    v = f.host("v")
    return {"density_kg_m3": f.host("rho"), "pressure_pa": f.host("p"),
            "speed_m_s": np.sqrt(np.einsum("ij,ij->i", v, v)),
            "neighbours": neighbour_counts(f.host("x"),
                                           world.params.fluid.smoothing_length_m),
            "id": f.host("id")}


def channel_ranges(params, density_range, speed_range):
    """Fixed colour range per channel (so colours compare across frames)."""
    rho0, k = params.fluid.rest_density_kg_m3, params.fluid.stiffness_m2_s2
    p = k * (density_range[1] - rho0)  # eq. 9 at the top of the density range
    return {"density": density_range, "pressure": (-p, p), "speed": speed_range,
            "neighbours": NEIGHBOUR_RANGE}


CHANNEL_VALUE = {"density": "density_kg_m3", "pressure": "pressure_pa", "speed": "speed_m_s",
                 "neighbours": "neighbours"}


def channel_colors(values, ranges):
    """{channel: (N,3) uint8} colour of every particle per channel (L.CHANNELS)."""
    return {c: L.colormap(values[CHANNEL_VALUE[c]], *ranges[c]) for c in L.CHANNELS}


def neighbour_counts(x_m, h_m):
    """(N,) int32: how many other particles lie within h of each (|x_i - x_j| < h); all -1
    when a position is not finite (a broken state logged at its error: no grid to count on)."""
    x = np.asarray(x_m, np.float64)
    out = np.zeros(len(x), np.int32)
    if len(x) == 0 or not np.isfinite(x).all():
        return out if len(x) == 0 else np.full(len(x), -1, np.int32)
    cell = np.floor((x - x.min(axis=0)) / h_m).astype(np.int64) + 1  # a cell of pad each side
    dims = cell.max(axis=0) + 2
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    order = np.argsort(key, kind="stable")
    out[order] = _count_sorted(x[order], key[order], cell[order], dims, h_m * h_m)
    return out


def _count_sorted(xs, keys, cells, dims, h2):
    return _kernel()(xs, keys, cells, dims, h2)


_KERNEL = []


def _kernel():
    """The neighbour count over the 27 cells of each particle (9 runs of sorted rows),
    compiled once (numba, in hetflow's kernel cache)."""
    if not _KERNEL:
        @cpu_kernel()
        def count_sorted(xs, keys, cells, dims, h2):
            n = len(xs)
            out = np.zeros(n, np.int32)
            for i in range(n):
                c = 0
                for dx in range(-1, 2):
                    for dy in range(-1, 2):
                        # z is the fastest key: cells dz = -1..1 are one run of sorted rows
                        k = ((cells[i, 0] + dx) * dims[1] + cells[i, 1] + dy) * dims[2] \
                            + cells[i, 2]
                        a = np.searchsorted(keys, k - 1)
                        b = np.searchsorted(keys, k + 1, side="right")
                        for j in range(a, b):
                            d0 = xs[i, 0] - xs[j, 0]
                            d1 = xs[i, 1] - xs[j, 1]
                            d2 = xs[i, 2] - xs[j, 2]
                            if j != i and d0 * d0 + d1 * d1 + d2 * d2 < h2:
                                c += 1
                out[i] = c
            return out
        _KERNEL.append(count_sorted)
    return _KERNEL[0]


# --- bodies --------------------------------------------------------------------------------
def force_scale_m_per_n(world):
    """Arrow length per newton, fixed for a recording: the median body's weight is drawn as
    twice its bounding radius (so resting contact forces are about body-sized)."""
    b = world.tables["body"]
    if not len(b):
        return 0.0
    g = float(np.linalg.norm(world.params.solver.gravity_m_s2)) or 9.81
    weight = float(np.median(b.host("mass_kg"))) * g
    return 2.0 * float(np.median(b.host("bound_m"))) / weight


def velocity_scale_s(world):
    """Arrow length per m/s: the colour range's top speed (0.1 c) is drawn as h long."""
    p = world.params.fluid
    return p.smoothing_length_m / (0.1 * p.sound_speed_m_s)


def fluid_share(world):
    """Each rigid particle's force from the fluid (rigid_particle.force_fluid, written by
    dem_rigid and boundary_pressure_rigid on either device: from CUDA one column moves)."""
    return world.tables["rigid_particle"].host("force_fluid")


def body_forces(world, order):
    """(total, fluid, contact) (B,3) float32 per body (rows in `order`): the last substep's
    segmented sum body.force, its part from fluid particles (DEM and boundary pressure), and
    the rest (bodies and static particles / container faces)."""
    b = world.tables["body"]
    total = b.host("force")[order]
    first = b.host("first_particle")
    per_particle = fluid_share(world)
    fluid = np.add.reduceat(per_particle, first, axis=0) if len(per_particle) else \
        np.zeros_like(b.host("force"))
    empty = b.host("particle_count") == 0
    fluid[empty] = 0.0
    fluid = fluid[order].astype(np.float32)
    return total, fluid, (total - fluid).astype(np.float32)


def contact_points(world):
    """(points (C,3), normals (C,3) unit, body entity (C,)) of rigid particles that felt a
    contact force from a body, a static particle or a container face in the last substep:
    particles of flagged bodies whose force minus the fluid's share is non-zero; the normal is
    that force's direction (pushing the particle out of contact)."""
    rp, b = world.tables["rigid_particle"], world.tables["body"]
    empty = np.zeros((0, 3), np.float32)
    if not len(rp):
        return empty, empty, np.zeros(0, np.int64)
    body_row = rp.host("body")
    flagged = (b.host("flags")[body_row] & (2 | 4)) != 0  # R or S: a body or static nearby
    force = rp.host("force") - fluid_share(world)
    mag = np.sqrt(np.einsum("ij,ij->i", force, force))
    hit = flagged & (mag > CONTACT_FORCE_MIN_N)
    normals = (force[hit] / mag[hit, None]).astype(np.float32)
    entity = b.host("entity")[body_row[hit]].astype(np.int64)
    return rp.host("x")[hit].astype(np.float32), normals, entity


def body_labels(world, entities, shapes, flags):
    """'name #entity FLAGS' per body (FLAGS: F fluid, R body, S static, '-' culled)."""
    names = [s.name for s in getattr(world, "shapes", ())]
    return [f"{names[k] if 0 <= k < len(names) else 'body'} #{e} {L.flag_text(fl)}"
            for e, k, fl in zip(entities.tolist(), shapes.tolist(), flags.tolist())]
