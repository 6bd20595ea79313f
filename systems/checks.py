"""State checks: a diagnostics pass of its own, outside the physics kernels.

Two passes (`Scheduler.begin_frame` / `end_frame`, every `SolverParams.check_finite_every`-th
frame, `check_finite=False` turns them off):
- the state pass (`check_state`): at the start of a checked frame the State the frame starts
  from (`STATE_COLUMNS`: fluid, bodies, rigid offsets, static particles) where its host copy
  is current (a value planted from outside the step is named as found there, system
  `FRAME_START`), and at its end the State the frame's step left, on whichever device holds
  it (system `FRAME_STEP`; device copies by the probe below).
  A NaN anywhere in a substep reaches the State within it (rho -> p -> a -> v -> x), so the
  pass finds it in the frame it happened; it names the table, row, entity and particle.
- the debug pass (`HETFLOW_DEBUG_CHECKS=1` or `Scheduler(debug_checks=True)`): after every
  system, the columns it wrote (`check_written` on the CPU; on CUDA `check_columns_cuda`
  launches one row check per float column of `System.checked` inside the captured graph), so
  the report names the system that produced the value: the stream runs the checks in
  pipeline order, and the first (system, column) flagged claims the one flag record
  [slot, row, entity] with an atomic compare-and-swap.
Every report names the table, column, row, entity and particle (`describe_row`). The
physics kernels take no check arguments; compiled with numba's numpy error model, a bad
divisor gives inf/NaN for a pass to find, not an exception.

On CUDA the end-of-frame pass is one probe (`probe_cuda`): the row checks of the device
columns and the fluid's |v|max reduction, captured into a CUDA graph, then the 16-byte frame
record ([flagged slot, row, entity, |v|max^2], `CudaContext.read_record`) back into pinned
memory: one graph launch, one copy and one synchronisation a frame. `max_speed_cuda` is the
frame loop's |v|max: the probe's, when neither fluid column was written since, else a probe
of its own. A non-finite speed or position comes back as +inf (the loop then looks on the
host for the particle to name). The check kernels are compiled without
fastmath, which would let the compiler assume no NaN/inf and drop the tests.
"""
import functools
import math

import numpy as np

from hetflow.cuda_graph import NO_FLAG
from hetflow.errors import FRAME_START, FRAME_STEP, NonFiniteStateError

# What the frame-start check reads: the State and the per-row constants the step divides by
# (derived columns are rewritten before they are read, so a value planted there is harmless).
STATE_COLUMNS = {
    "fluid": ("x", "v"),
    "body": ("x", "q", "v", "w", "mass_kg", "inertia_body", "inv_inertia_body"),
    "rigid_particle": ("offset",),
    "static_particle": ("x", "radius_m"),
}


# Per-row constants the step divides by: a value <= 0 there is as bad as NaN.
STATE_POSITIVE = ("body.mass_kg", "static_particle.radius_m")


# --- host side -------------------------------------------------------------------------------
def first_bad_row(arr, speed_limit=None, positive=False):
    """(row, what) of the first row of `arr` holding NaN/inf (or, with speed_limit, a 3-vector
    faster than it; with positive, a value <= 0), or None. Rows are arr's first axis."""
    if arr.dtype.kind != "f" or arr.size == 0:
        return None
    rows = arr.reshape(len(arr), -1)
    bad = ~np.isfinite(rows).all(axis=1)
    what = "non-finite"
    if positive and not bad.any():
        bad = (rows <= 0).any(axis=1)
        what = "non-positive"
    if speed_limit is not None and not bad.any():
        bad = np.einsum("ij,ij->i", rows, rows) > speed_limit * speed_limit
        what = f"over-speed (above the speed limit {speed_limit:g} m/s)"
    if not bad.any():
        return None
    return int(np.argmax(bad)), what


def describe_row(world, table, row):
    """(entity, particle) of a row: the owning entity, and the particle's persistent id
    (fluid, static) or its number within its body (rigid particles); None where the table
    has no such notion (bodies have no particle; grids and pair lists no entity)."""
    t = world.tables[table]
    if not 0 <= row < len(t):
        return None, None
    if table in ("fluid", "static_particle"):
        return int(t.host("entity")[row]), int(t.host("id")[row])
    if table == "body":
        return int(t.host("entity")[row]), None
    if table == "rigid_sorted":
        table, row = "rigid_particle", int(t.host("particle")[row])
    if table == "rigid_particle":
        body = int(world.tables["rigid_particle"].host("body")[row])
        b = world.tables["body"]
        return int(b.host("entity")[body]), row - int(b.host("first_particle")[body])
    if "entity" in t.columns:
        return int(t.host("entity")[row]), None
    return None, None


def non_finite_error(world, system, column, row, what, where):
    """The NonFiniteStateError for `row` of `column` (qualified), naming everything."""
    table = column.split(".")[0]
    entity, particle = describe_row(world, table, row)
    who = f"entity {entity}" + ("" if particle is None else f", particle {particle}")
    return NonFiniteStateError(
        f"{what} value in {column} {where} at row {row} ({who}) in frame {world.frame}",
        system=system, entity=entity, index=row, frame=world.frame, table=table,
        particle=particle)


def _limit_for(world, column):
    return world.params.solver.speed_limit_m_s if column.endswith(".v") else None


def check_written(world, system):
    """After CPU system `system`: raise NonFiniteStateError if a float column it wrote holds
    NaN/inf or a velocity column exceeds the solver's speed limit."""
    for name in system.writes:
        bad = first_bad_row(world.column(name).host, _limit_for(world, name))
        if bad is not None:
            raise non_finite_error(world, system.name, name, bad[0], bad[1],
                                   f"written by system {system.name!r}")


def check_state(world, since_frame=None):
    """At the start of a checked frame: the state in STATE_COLUMNS whose host copy is current
    (what the game can write; the device copies were checked at the end of the last checked
    frame, `check_step_state`). A bad value was set from outside the step, or (since_frame
    given) produced by an unchecked frame since since_frame."""
    if since_frame is not None and since_frame < world.frame - 1:
        where = (f"found at the start of the frame (set outside the step, or produced by "
                 f"frames {since_frame + 1}..{world.frame - 1}, which ran without checks)")
    else:
        where = "found at the start of the frame (set outside the step)"
    for table, keys in STATE_COLUMNS.items():
        t = world.tables.get(table)
        if t is None or len(t) == 0:
            continue
        for key in keys:
            col = t[key]
            if "cpu" not in col.current:
                continue
            bad = first_bad_row(col.host, _limit_for(world, col.name),
                                positive=col.name in STATE_POSITIVE)
            if bad is not None:
                raise non_finite_error(world, FRAME_START, col.name, bad[0], bad[1], where)


# What a frame's step writes of the State: the end-of-frame pass checks these.
STEP_COLUMNS = {"fluid": ("x", "v"), "body": ("x", "q", "v", "w")}


def check_step_state(world):
    """At the end of a checked frame: the State the step wrote (STEP_COLUMNS), where its
    current copy is. Host copies by numpy; device copies by one probe (`probe_cuda`: the
    fluid's |v|max reduction and a row check of each body column, one captured graph, 16
    bytes back; only if the fluid's speed is bad does its column come to the host, to name
    the row). Raises NonFiniteStateError with system FRAME_STEP."""
    where = (f"left by the step of frame {world.frame} (set HETFLOW_DEBUG_CHECKS=1 to check "
             f"after every system and name the one that produced it)")
    on_device, fluid = [], None
    for table, keys in STEP_COLUMNS.items():
        t = world.tables.get(table)
        if t is None or len(t) == 0:
            continue
        if table == "fluid" and _device_only(t["v"]) and _device_only(t["x"]):
            fluid = (t["v"], t["x"])
            continue
        for col in (t[key] for key in keys):
            if _device_only(col):
                on_device.append(col.name)
                continue
            _check_on_host(world, col, where)
    if on_device or fluid:
        vmax = probe_cuda(world, on_device, fluid, where)
        if fluid and not (math.isfinite(vmax) and vmax <= world.params.solver.speed_limit_m_s):
            for col in fluid:  # to the host, which names the row
                _check_on_host(world, col, where)


def _check_on_host(world, col, where):
    bad = first_bad_row(col.on("cpu"), _limit_for(world, col.name))
    if bad is not None:
        raise non_finite_error(world, FRAME_STEP, col.name, bad[0], bad[1], where)


def _device_only(col):
    return "cpu" not in col.current


# --- device side -----------------------------------------------------------------------------

from . import coop_cuda
from .jit import cuda_kernel

BLOCK = 256


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    block_max = coop_cuda.cuda_kernels()["block_max"]

    @cuda.jit(device=True)
    def flag_row(flags, slot, row, entity):
        """Claim the flag record for (slot, row, entity) unless something claimed it first."""
        if cuda.atomic.cas(flags, 0, NO_FLAG, slot) == NO_FLAG:
            flags[1] = row  # only the thread that claimed the record writes the rest
            flags[2] = entity

    @cuda_kernel
    def check_rows_cuda(arr, ent, limit2, is_velocity, flags, slot):
        i = cuda.grid(1)
        if i >= arr.shape[0]:
            return
        bad = False
        s2 = np.float32(0.0)
        for d in range(arr.shape[1]):
            q = arr[i, d]
            if not math.isfinite(q):
                bad = True
            s2 += q * q
        if is_velocity and not (s2 <= limit2):
            bad = True
        if bad:
            flag_row(flags, slot, i, ent[i])

    @cuda_kernel
    def max_speed2_cuda(v, x, out):
        sh = cuda.shared.array(BLOCK, np.float32)
        i = cuda.grid(1)
        t = cuda.threadIdx.x
        m = np.float32(0.0)
        if i < v.shape[0]:
            s2 = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
            xs = x[i, 0] + x[i, 1] + x[i, 2]
            if math.isfinite(s2) and math.isfinite(xs):
                m = s2
            else:
                m = np.float32(math.inf)
        sh[t] = m
        block_max(sh, t, BLOCK)
        if t == 0:
            cuda.atomic.max(out, 0, sh[0])

    @cuda_kernel
    def reset_max_cuda(out):
        if cuda.grid(1) == 0:
            out[0] = np.float32(0.0)

    return dict(check=check_rows_cuda, max_speed2=max_speed2_cuda, reset_max=reset_max_cuda,
                flag_row=flag_row)


def check_columns_cuda(ctx, world, column_names, system_name):
    """Launch one row check per float column in `column_names` (qualified names) that
    `system_name` wrote; flags go to the (system, column) slot."""
    _launch_checks(ctx, _row_checks(ctx, world, column_names, system_name), speed_limit2(world))


def _row_checks(ctx, world, column_names, system_name):
    """[(slot, column, owner column)] of the float columns among `column_names`: the slots
    taken before any launch (a capture must not grow the slot list)."""
    checked = []
    for name in column_names:
        col = world.column(name)
        owner = _owner_column(world.tables[name.split(".")[0]])
        if np.dtype(col.spec.dtype).kind == "f" and owner is not None and len(col):
            checked.append((ctx.check_slot(system_name, name), col, owner))
    return checked


def _launch_checks(ctx, checked, limit2):
    k = cuda_kernels()["check"]
    for slot, col, owner in checked:
        arr = col.on("cuda")
        n = arr.shape[0]
        arr2 = arr.reshape(n, int(np.prod(arr.shape[1:], dtype=np.int64)))
        ctx.launch(k, n, arr2, owner.on("cuda"), limit2, col.name.endswith(".v"),
                   ctx.flags, np.int32(slot), block=BLOCK)


def _owner_column(table):
    """The int column a check launch records with a flagged row: the entity, or for rigid
    particles their body row (the scheduler names entity and particle from the row on the
    host, `describe_row`); None for tables of neither (grids, the narrow box)."""
    for key in ("entity", "body"):
        if key in table.columns:
            return table[key]
    return None


def speed_limit2(world):
    """The solver's speed limit squared, float32, for the row checks of velocity columns."""
    return np.float32(np.float32(world.params.solver.speed_limit_m_s) ** 2)


def max_speed_cuda(world, v_col, x_col):
    """max |v| in m/s of the fluid columns' device copies (+inf if any v or x is not
    finite): what the last probe found if neither column was written since (the end of the
    last checked frame), else a probe of the speed alone (16 bytes back)."""
    speed = world.cuda.speed
    if speed is not None and speed[0] == _speed_stamp(v_col, x_col):
        return speed[1]
    return probe_cuda(world, (), (v_col, x_col), f"found at the start of frame {world.frame}")


def _speed_stamp(v_col, x_col):
    return (v_col.version, x_col.version, id(v_col.device), id(x_col.device), len(v_col))


def probe_cuda(world, column_names, fluid, where):
    """One launch sequence, captured into a CUDA graph and replayed from its second run: the
    row check of every column in `column_names` (system FRAME_STEP) and, if `fluid` is its
    (v, x) columns, the |v|max^2 reduction into the frame record; then the record's 16 bytes
    back (one synchronisation). Raises NonFiniteStateError for a flagged row; returns the
    fluid's |v|max in m/s (None without `fluid`), kept as `ctx.speed` for the next frame."""
    ctx = world.cuda
    k = cuda_kernels()
    checked = _row_checks(ctx, world, column_names, FRAME_STEP)
    limit2 = speed_limit2(world)
    cols = [c for _, col, owner in checked for c in (col, owner)] + list(fluid or ())

    def launch_all():
        if fluid is not None:
            v, x = (c.on("cuda") for c in fluid)
            ctx.launch(k["reset_max"], 1, ctx.max_speed2)
            ctx.launch(k["max_speed2"], v.shape[0], v, x, ctx.max_speed2, block=BLOCK)
        _launch_checks(ctx, checked, limit2)
    for col in cols:  # the owner columns (entity, body) may be stale there: before the
        col.on("cuda", stream=ctx.stream)  # graph, which replays without calling launch_all
    key = ("probe", *((c.name, id(c.device), len(c)) for c in cols))  # the uploaded buffers
    ctx.run(key, launch_all, cols)
    bad, speed2 = ctx.read_record()
    if bad is not None:
        _, column, row, _ = bad
        raise non_finite_error(world, FRAME_STEP, column, row, "non-finite or over-limit",
                               where)
    if fluid is None:
        return None
    vmax = float(np.sqrt(np.float64(speed2)))
    ctx.speed = (_speed_stamp(*fluid), vmax)
    return vmax
