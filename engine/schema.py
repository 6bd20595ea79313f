"""Component schemas: the columns of each table, with dtype, per-row shape and unit."""
import numpy as np

from .table import ColumnSpec

F32, I32 = np.float32, np.int32

FLUID = {
    "x": ColumnSpec(F32, (3,), "m", "position"),
    "v": ColumnSpec(F32, (3,), "m/s", "velocity"),
    "a": ColumnSpec(F32, (3,), "m/s^2", "SPH acceleration, eq. 10 (without gravity and walls)",
                    derived=True),
    "rho": ColumnSpec(F32, (), "kg/m^3", "density, eq. 4", derived=True),
    "p": ColumnSpec(F32, (), "Pa", "pressure, eq. 9", derived=True),
    "moment": ColumnSpec(F32, (), "kg/m^3", "gradient moment: rho times eq. 7's gradient sum S "
                         "(sph.gradient_sum)", derived=True),
    "ps": ColumnSpec(F32, (), "Pa", "eq. 7's scaled pressure p / S (sph.scaled_pressure), "
                     "once per particle", derived=True),
    "id": ColumnSpec(I32, (), "", "persistent particle id; rows are re-sorted every step"),
    "entity": ColumnSpec(I32, (), "", "owning fluid entity"),
    "f_rigid": ColumnSpec(F32, (3,), "N", "force from rigid and static particles (DEM "
                          "contacts, eq. 12-13, and boundary pressure); its share of a", derived=True),
}

GRID = {
    "cell_start": ColumnSpec(I32, (), "", "first sorted row of each cell; ncells + 1 entries"),
}
# the F bodies' particles by fluid-grid cell (systems/body_bins.py), the boundary queries'
# dynamic neighbours: a row per sorted rigid slot, the F ones first
BODY_BIN = {
    "x": ColumnSpec(F32, (3,), "m", "position of an F body's particle", derived=True),
    "v": ColumnSpec(F32, (3,), "m/s", "its velocity", derived=True),
    "radius_m": ColumnSpec(F32, (), "m", "its radius", derived=True),
    "body": ColumnSpec(I32, (), "", "its body row", derived=True),
}
BODY_BIN_GRID = {
    "cell_start": ColumnSpec(I32, (), "", "first body_bin row of each fluid-grid cell; "
                             "ncells + 2 entries (the sentinel bucket last)", derived=True),
}

# --- rigid bodies (paper section 3.2, 4, 5.2-5.5; docs/rigid.md) ----------------------------
BODY_F, BODY_R, BODY_S = 1, 2, 4  # broad-phase flags: touches fluid, a body, a static body

BODY = {
    "x": ColumnSpec(F32, (3,), "m", "centre of mass"),
    "q": ColumnSpec(F32, (4,), "", "orientation, unit quaternion (w, x, y, z)"),
    "v": ColumnSpec(F32, (3,), "m/s", "centre-of-mass velocity"),
    "w": ColumnSpec(F32, (3,), "rad/s", "angular velocity (world frame)"),
    "mass_kg": ColumnSpec(F32, (), "kg", "mass"),
    "inertia_body": ColumnSpec(F32, (3, 3), "kg m^2", "inertia about the com, body frame"),
    "inv_inertia_body": ColumnSpec(F32, (3, 3), "1/(kg m^2)", "inverse inertia, body frame"),
    "shape": ColumnSpec(I32, (), "", "index into world.shapes"),
    "first_particle": ColumnSpec(I32, (), "", "first row of the body in rigid_particle"),
    "particle_count": ColumnSpec(I32, (), "", "rows of the body in rigid_particle"),
    "radius_m": ColumnSpec(F32, (), "m", "particle radius of the body's shape"),
    "bound_m": ColumnSpec(F32, (), "m", "bounding-sphere radius about the com"),
    "flags": ColumnSpec(I32, (), "", "broad phase: 1 touches fluid F, 2 a body R, 4 static S",
                        derived=True),
    "aabb_min": ColumnSpec(F32, (3,), "m", "world AABB, low corner", derived=True),
    "aabb_max": ColumnSpec(F32, (3,), "m", "world AABB, high corner", derived=True),
    "overlap_box": ColumnSpec(F32, (6,), "m", "broad phase: [lo xyz, hi xyz] of the union of "
                              "the AABB's overlaps with other bodies' (empty: lo > hi)",
                              derived=True),
    "force": ColumnSpec(F32, (3,), "N", "contact force (segmented reduction)", derived=True),
    "torque": ColumnSpec(F32, (3,), "N m", "contact torque about the com", derived=True),
    "entity": ColumnSpec(I32, (), "", "owning body entity"),
    # game control (engine/game.py): host-driven bodies and the external accumulators the
    # body integrator adds to the contact sums; cleared after every frame
    "kinematic": ColumnSpec(I32, (), "", "1: moved by its own v, w only (host-driven)"),
    "ext": ColumnSpec(F32, (6,), "N, N m", "external force (0:3) and torque about the com "
                      "(3:6) for this frame (apply_force, apply_torque)"),
}

RIGID_PARTICLE = {
    "offset": ColumnSpec(F32, (3,), "m", "body-space centre relative to the com"),
    "body": ColumnSpec(I32, (), "", "owning body row"),
    "x": ColumnSpec(F32, (3,), "m", "world position (current for flagged bodies only)"),
    "v": ColumnSpec(F32, (3,), "m/s", "world velocity (current for flagged bodies only)"),
    "force": ColumnSpec(F32, (3,), "N", "DEM force (zero unless the body is flagged)"),
    "force_fluid": ColumnSpec(F32, (3,), "N", "the fluid's share of force (DEM fluid "
                              "contacts and boundary pressure)", derived=True),
}

STATIC_PARTICLE = {
    "x": ColumnSpec(F32, (3,), "m", "world position (never moves); rows sorted by hash cell"),
    "radius_m": ColumnSpec(F32, (), "m", "particle radius"),
    "id": ColumnSpec(I32, (), "", "persistent static particle id"),
    "entity": ColumnSpec(I32, (), "", "owning static entity"),
}

# Compacted arrays of the flagged bodies (paper Fig. 7): body row, offset of its first
# particle in the compacted particle arrays, particle count. Rebuilt by the broad phase.
ACTIVE_BODY = {
    "body": ColumnSpec(I32, (), "", "flagged body row (ascending)"),
    "offset": ColumnSpec(I32, (), "", "first compacted particle slot of the body"),
    "count": ColumnSpec(I32, (), "", "particle count of the body"),
}

# The broad phase's other products (CPU path): the rigid_particle rows of the flagged
# bodies, in body order (active_body.offset / count index into it), and the overlapping
# body pairs (i < j, sorted) it found through the body grid.
ACTIVE_PARTICLE = {
    "row": ColumnSpec(I32, (), "", "rigid_particle row of a flagged body's particle"),
}
BODY_PAIR = {
    "bodies": ColumnSpec(I32, (2,), "", "body rows (i < j) whose AABBs overlap"),
}

# Particles of flagged bodies, sorted by dynamic-grid hash cell (the narrow phase's input).
RIGID_SORTED = {
    "x": ColumnSpec(F32, (3,), "m", "world position"),
    "v": ColumnSpec(F32, (3,), "m/s", "world velocity"),
    "particle": ColumnSpec(I32, (), "", "row in rigid_particle"),
    "body": ColumnSpec(I32, (), "", "body row"),
}

# One row: the box of fluid positions that can touch a broad-phase F body, [lo xyz, hi xyz]
# = the F bodies' union AABB padded by the narrow phase's reach to the fluid (max of h and
# the DEM fluid radius); empty (lo > hi) when no body is F. Written by the broad phase; the
# fluid-side narrow-phase passes skip the particles outside it.
NARROW = {
    "box": ColumnSpec(F32, (6,), "m", "union AABB of the F bodies + reach", derived=True),
}
# One row: the fluid's bounding box [lo xyz, hi xyz] of fluid.x (unpadded), a reduction
# made where the fluid lives (systems/fluid_box.py), so a broad phase on the other device
# reads 24 bytes instead of the whole of fluid.x; EMPTY_BOX when there is no fluid.
FLUID_BOX = {
    "box": ColumnSpec(F32, (6,), "m", "min and max of fluid.x", derived=True),
}
EMPTY_BOX = (3.0e38, 3.0e38, 3.0e38, -3.0e38, -3.0e38, -3.0e38)  # finite (fastmath-safe), lo > hi
