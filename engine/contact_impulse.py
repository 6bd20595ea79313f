"""Per-pair contact impulses for the events (issue 15), computed on the host after every
substep from what that substep's DEM read.

The DEM (systems/dem.py) sums each rigid particle's force over all its partners; it keeps
no per-pair record. After a substep, rigid_sorted still holds the particle positions and
velocities the DEM used (nothing later writes it), so `substep_forces` evaluates the same
pair law again, `dem.contact_force` compiled for the CPU without fastmath (eq. 12 spring,
eq. 13 damper at the half-step velocity, friction), on the same float32 inputs, in the same
canonical order (a = the lower rigid_particle row of a body-body pair, the rigid particle
of a body-static pair), with the same h_over_m (dt/2 (1/m_a + 1/m_b), a kinematic body's
1/m = 0: dem.damper_mass_kg). Each particle pair's force is then bit-equal to the term the
DEM added; the per-pair sum (float64 here, float32 particle and body sums in the DEM) times
dt is the pair's impulse over the substep. ImpulseMeter sums them over a frame.

What is covered: body-body pairs (both broad-phase R) and body-static-entity pairs (the body
S-flagged), i.e. exactly the pairs the events report. Not covered: the container faces that
hold bodies (BoxContainer.rigid_walls, dem.wall_at: no entity to name) and the fluid.
Cost: per substep, a bounding-box cull of the flagged bodies and every particle pair of the
candidate body pairs; nothing at all while no body is R- or S-flagged. Substeps run by
loop.substep() outside a frame count toward the next frame's sums. On CUDA it copies
rigid_sorted and the body flags to the host each substep while a body is flagged (a
synchronisation: track_events(impulses=False) turns the meter off).
"""
import numpy as np

from hetflow.schema import BODY_R, BODY_S
from hetflow.systems import dem
from hetflow.systems.jit import cpu_kernel

from .table import CPU

_contact_force = dem.contact_force


@cpu_kernel()
def pair_forces_cpu(sx, sv, spart, order, start, pairs, bradius, bmass, dem_c, half_dt,
                    # outputs
                    out):
    """Force on body pairs[p, 0] from body pairs[p, 1] (body rows), summed over their
    particles; order[start[b]:start[b + 1]] are body b's rigid_sorted slots."""
    one = np.float32(1.0)
    for p in range(pairs.shape[0]):
        bi, bj = pairs[p, 0], pairs[p, 1]
        t_rad = bradius[bi] + bradius[bj]
        hm = half_dt * (one / bmass[bi] + one / bmass[bj])
        fx = fy = fz = 0.0
        for u in range(start[bi], start[bi + 1]):
            k = order[u]
            for w in range(start[bj], start[bj + 1]):
                j = order[w]
                if spart[k] < spart[j]:  # k is a (canonical order): force on k
                    gx, gy, gz = _contact_force(
                        sx[k, 0] - sx[j, 0], sx[k, 1] - sx[j, 1], sx[k, 2] - sx[j, 2],
                        sv[j, 0] - sv[k, 0], sv[j, 1] - sv[k, 1], sv[j, 2] - sv[k, 2],
                        t_rad, dem_c, dem.K_RR, hm)
                    fx, fy, fz = fx + gx, fy + gy, fz + gz
                else:  # j is a: the force on k is minus the force on j
                    gx, gy, gz = _contact_force(
                        sx[j, 0] - sx[k, 0], sx[j, 1] - sx[k, 1], sx[j, 2] - sx[k, 2],
                        sv[k, 0] - sv[j, 0], sv[k, 1] - sv[j, 1], sv[k, 2] - sv[j, 2],
                        t_rad, dem_c, dem.K_RR, hm)
                    fx, fy, fz = fx - gx, fy - gy, fz - gz
        out[p, 0], out[p, 1], out[p, 2] = fx, fy, fz


@cpu_kernel()
def static_forces_cpu(sx, sv, order, start, bodies, box_lo, box_hi, bradius, bmass, stx,
                      strad, st_group, dem_c, half_dt,
                      # outputs
                      out):
    """Force on body bodies[q] from each static entity (st_group[j]: its dense index),
    out[q, group]; only static particles inside the body's padded box are tried."""
    one = np.float32(1.0)
    for q in range(bodies.shape[0]):
        b = bodies[q]
        rb, hm = bradius[b], half_dt * (one / bmass[b])
        for j in range(stx.shape[0]):
            if (stx[j, 0] < box_lo[q, 0] or stx[j, 0] > box_hi[q, 0] or stx[j, 1] < box_lo[q, 1]
                    or stx[j, 1] > box_hi[q, 1] or stx[j, 2] < box_lo[q, 2]
                    or stx[j, 2] > box_hi[q, 2]):
                continue
            g = st_group[j]
            for u in range(start[b], start[b + 1]):
                k = order[u]
                gx, gy, gz = _contact_force(
                    sx[k, 0] - stx[j, 0], sx[k, 1] - stx[j, 1], sx[k, 2] - stx[j, 2],
                    -sv[k, 0], -sv[k, 1], -sv[k, 2], rb + strad[j], dem_c, dem.K_RS, hm)
                out[q, g, 0] += gx
                out[q, g, 1] += gy
                out[q, g, 2] += gz


def _body_boxes(sx, order, start, rows):
    lo = np.array([sx[order[start[b]:start[b + 1]]].min(0) for b in rows], np.float64)
    hi = np.array([sx[order[start[b]:start[b + 1]]].max(0) for b in rows], np.float64)
    return lo.reshape(-1, 3), hi.reshape(-1, 3)


def substep_forces(world, dt_s):
    """{(entity a, entity b): force on a from b (N, float64 3-vector)} of this substep's
    body-body and body-static contacts, keyed as the events key them (a = the body of the
    lower body row; b = the other body or the static entity). {} when nothing is flagged."""
    body = world.tables["body"]
    if len(body) == 0 or not world._rigid_on:
        return {}
    flags = body["flags"].on(CPU)
    if not (flags & (BODY_R | BODY_S)).any():
        return {}
    srt, st = world.tables["rigid_sorted"], world.tables["static_particle"]
    sx, sv = srt["x"].on(CPU), srt["v"].on(CPU)
    sbody, spart = srt["body"].on(CPU), srt["particle"].on(CPU)
    order = np.argsort(sbody, kind="stable").astype(np.int32)
    start = np.searchsorted(sbody[order], np.arange(len(body) + 1)).astype(np.int32)
    body["mass_kg"].on(CPU), body["kinematic"].on(CPU)  # host-written: current there
    rad, mass = body["radius_m"].on(CPU), dem.damper_mass_kg(body)
    ent = body["entity"].on(CPU)
    half_dt = np.float32(0.5 * dt_s)  # dem._packed's C_HALF_DT (CUDA: 0.5f * float32 dt)
    packed = world.rigid.packed
    out = {}
    rows = np.flatnonzero((flags & BODY_R) != 0)
    rows = rows[start[rows + 1] > start[rows]]
    if len(rows) > 1:
        lo, hi = _body_boxes(sx, order, start, rows)
        reach = rad[rows].astype(np.float64)
        lo, hi = lo - reach[:, None], hi + reach[:, None]
        near = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
        pairs = np.array([(rows[i], rows[j]) for i, j in zip(*np.nonzero(np.triu(near, 1)))],
                         np.int32).reshape(-1, 2)
        f = np.zeros((len(pairs), 3), np.float64)
        pair_forces_cpu(sx, sv, spart, order, start, pairs, rad, mass, packed, half_dt, f)
        for (i, j), fij in zip(pairs, f):
            if fij.any():
                out[(int(ent[i]), int(ent[j]))] = fij
    srows = np.flatnonzero((flags & BODY_S) != 0)
    srows = srows[start[srows + 1] > start[srows]]
    if len(srows) and len(st):
        groups, st_group = np.unique(st["entity"].on(CPU), return_inverse=True)
        lo, hi = _body_boxes(sx, order, start, srows)
        pad = (rad[srows] + st["radius_m"].on(CPU).max()).astype(np.float64)[:, None]
        f = np.zeros((len(srows), len(groups), 3), np.float64)
        static_forces_cpu(sx, sv, order, start, srows.astype(np.int32), lo - pad, hi + pad,
                          rad, mass, st["x"].on(CPU), st["radius_m"].on(CPU),
                          st_group.astype(np.int32), packed, half_dt, f)
        for q, g in zip(*np.nonzero(f.any(axis=2))):
            out[(int(ent[srows[q]]), int(groups[g]))] = f[q, g]
    return out


class ImpulseMeter:
    """A post-substep hook (world.loop.post_substep): sums dt * substep_forces over a frame.
    `close_frame()` (the event tracker, at each frame end) returns the frame's
    {(a, b): impulse on a from b (N s)} and starts the next."""

    def __init__(self):
        self.frame = {}

    def __call__(self, world, dt_s):
        for pair, f in substep_forces(world, dt_s).items():
            acc = self.frame.get(pair)
            self.frame[pair] = dt_s * f if acc is None else acc + dt_s * f

    def close_frame(self):
        out, self.frame = self.frame, {}
        return out
