"""Snapshots (issue 15): `world.save(path)` / `World.load(path)`, one .npz of plain arrays
(no pickles inside) written atomically (engine/atomic.py).

What it holds: every column of every table (host copies, rows in their current order, so
the next sort sees the same input), the rigid state the systems keep between steps
(static bounds, grid and hash constants, compacted lists, counters), the shapes, the entity
registry and the next entity id, time, frame, substeps, the tick accumulator and its
drop counters, pause and time scale, the parameters (WorldParams, DemParams or "derived"),
the placement asked for (backend), the scene info (which holds a scene's seed), the
kinematic targets, growing bodies and the active fluid emitters. A JSON document (key "meta") says what the arrays are. The kernels'
scratch (neighbour lists, CUDA buffers, graphs) is rebuilt; the CPU run restored from a
snapshot continues bit-identically.

The event tracker (world.events(), engine/events.py) is saved as data when tracking is on:
the touching pairs and wet bodies seen at the last frame's end (so a contact in progress does
not fire "began" again after a load), the events queued and not yet drained, the last
frame's impulses and the impulse meter's sums of a frame in progress; the loaded world
tracks as the saved one did (impulses on or off).

Not saved (code, not state): other frame observers (a Recorder, any callable), other
pre-frame and post-substep hooks; save warns with a SnapshotWarning naming each, so attach
them again after World.load. Custom system lists (World(systems=...)): such a world cannot
be saved (SnapshotError). The scheduler's timings and the auto placer's measurements.
`pickle.dumps(world)` goes through the same format (World.__reduce__).
"""
import dataclasses
import io
import json

import numpy as np

from .atomic import atomic_write
from .emitter import Emitter
import warnings

from .errors import HetflowError, SnapshotError, SnapshotWarning
from .table import CPU

FORMAT = "hetflow-snapshot"
VERSION = 1
# RigidState attributes rebuilt from the rest (closures, packed constants): never saved
RIGID_DERIVED = ("dem", "packed", "dt_bound_named", "dt_bound_s",
                 # rebuilt with the static grids on load (static_dirty, build_static_grid)
                 "static_hash_f", "static_hash_i", "near_static", "near_static_h",
                 "fluid_static_start", "fluid_static_x", "fluid_static_radius_m",
                 "fluid_static_wide",
                 "static_marks", "static_marks_f", "static_marks_i", "static_marks_for")


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def to_bytes(world) -> bytes:
    if world._custom_systems:
        raise SnapshotError("a world built with World(systems=...) cannot be saved: its "
                            "systems are code, not state; rebuild it and load its tables")
    arrays, meta = {}, {"format": FORMAT, "version": VERSION}
    for tname, table in world.tables.items():
        for cname, col in table.columns.items():
            arrays[f"table/{tname}/{cname}"] = col.on(CPU)
    rigid = {}
    for key, value in vars(world.rigid).items():
        if key in RIGID_DERIVED:
            continue
        if isinstance(value, np.ndarray):
            arrays[f"rigid/{key}"] = value
        else:
            rigid[key] = _jsonable(value)
    shapes = []
    for k, sh in enumerate(world.shapes):
        arrays[f"shape/{k}/offsets_m"] = sh.offsets_m
        arrays[f"shape/{k}/inertia_m5"] = sh.inertia_m5
        if sh.mesh_vertices_m is not None:
            arrays[f"shape/{k}/mesh_vertices_m"] = sh.mesh_vertices_m
            arrays[f"shape/{k}/mesh_faces"] = sh.mesh_faces
        shapes.append({"name": sh.name, "radius_m": sh.radius_m, "volume_m3": sh.volume_m3})
    loop, g = world.loop, world.game
    meta.update(
        params=_jsonable(dataclasses.asdict(world.params)),
        dem=None if world.dem_auto else _jsonable(dataclasses.asdict(world.rigid.dem)),
        backend=_jsonable(world._backend), rigid_on=world._rigid_on, rigid=rigid,
        shapes=shapes, scene_info=_jsonable(world.scene_info),
        entities=[dataclasses.astuple(e) for e in world.entities.values()],
        next_entity_id=world.next_entity_id, time_s=world.time_s, frame=world.frame,
        substeps=world.substeps,
        loop={k: getattr(loop, k) for k in ("accumulator_s", "dropped_s", "dropped_budget_s",
                                            "dropped_frames", "paused", "time_scale")},
        targets=[[eid, _jsonable(x), _jsonable(q)] for eid, (x, q) in g.targets.items()],
        forces_dirty=g.forces_dirty,
        growing=[[eid, done, total] for eid, (done, total) in g.growing.items()],
        emitters=[hook.state() for hook in loop.pre_frame if isinstance(hook, Emitter)],
        events=None if _tracker(world) is None else _tracker(world).state())
    _warn_unsaved(world)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _restore_table(table, tname, npz):
    """The saved columns of one table; a derived column newer than the snapshot (not in it)
    as zeros of the table's length: the next step fills it."""
    missing, rows = [], 0
    for cname, col in table.columns.items():
        key = f"table/{tname}/{cname}"
        if key not in npz and col.spec.derived:
            missing.append(col)
            continue
        col.replace(np.array(npz[key]))
        rows = len(col.host)
    for col in missing:
        col.replace(np.zeros((rows, *col.spec.row_shape), col.spec.dtype))


def _tracker(world):
    return getattr(world, "_event_tracker", None)


def _warn_unsaved(world):
    """A SnapshotWarning naming every hook the snapshot cannot keep (see module doc)."""
    loop, tracker = world.loop, _tracker(world)
    meter = tracker.meter if tracker is not None else None
    own = world.own_hooks()  # attached again by the loaded world itself
    left = ([("frame observer", h) for h in loop.observers if h is not tracker and h not in own]
            + [("pre-frame hook", h) for h in loop.pre_frame if not isinstance(h, Emitter)]
            + [("pre-substep hook", h) for h in loop.pre_substep if h not in own]
            + [("post-substep hook", h) for h in loop.post_substep
               if h is not meter and h not in own])
    if left:
        names = "; ".join(f"{kind} {getattr(h, '__qualname__', type(h).__qualname__)}"
                          for kind, h in left)
        warnings.warn(f"snapshot: not saved (code, not state): {names}; attach them again "
                      "after World.load", SnapshotWarning, stacklevel=3)


def save(world, path):
    """Write the world's whole state to `path` (.npz) atomically; returns the path."""
    data = to_bytes(world)
    return atomic_write(path, lambda fh: fh.write(data), what="snapshot")


def load(path, backend=None):
    """A World from a snapshot file; `backend` overrides the saved placement."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise SnapshotError(f"cannot read snapshot {path}: {exc.strerror or exc}") from None
    return from_bytes(data, backend=backend, source=str(path))


def _params(d):
    from .params import BoxContainer, FluidMaterial, SolverParams, WorldParams
    c = dict(d["container"])
    c["min_m"], c["max_m"] = tuple(c["min_m"]), tuple(c["max_m"])
    s = dict(d["solver"])
    s["gravity_m_s2"] = tuple(s["gravity_m_s2"])
    return WorldParams(FluidMaterial(**d["fluid"]), BoxContainer(**c), SolverParams(**s))


def _dem(d):
    from .rigid import ContactParams, DemParams
    if d is None:
        return None
    kinds = {k: ContactParams(**v) for k, v in d.items() if isinstance(v, dict)}
    return DemParams(**kinds, steps_per_contact=d["steps_per_contact"])


def from_bytes(data, backend=None, source="snapshot"):
    from .rigid import Shape
    from .world import Entity, World
    try:  # every member read now: a damaged zip fails here, not halfway through building
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            npz = {key: z[key] for key in z.files}
        meta = json.loads(bytes(npz["meta"]).decode())
    except Exception as exc:  # not an npz, a damaged member, no meta, bad JSON: one answer
        raise SnapshotError(f"{source} is not a hetflow snapshot ({type(exc).__name__}: "
                            f"{exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or \
            meta.get("version") != VERSION:
        meta = meta if isinstance(meta, dict) else {}
        raise SnapshotError(f"{source}: format {meta.get('format')!r} version "
                            f"{meta.get('version')!r}, expected {FORMAT!r} version {VERSION}")
    try:
        saved_backend = meta["backend"]
        world = World(_params(meta["params"]), dem=_dem(meta["dem"]),
                      backend=backend if backend is not None else saved_backend)
        world._backend = saved_backend if backend is None else backend
        for k, sd in enumerate(meta["shapes"]):
            get = lambda key: npz[f"shape/{k}/{key}"] if f"shape/{k}/{key}" in npz else None  # noqa: E731,B023
            world.shapes.append(Shape(sd["name"], _frozen(get("offsets_m")), sd["radius_m"],
                                      sd["volume_m3"], _frozen(get("inertia_m5")),
                                      mesh_vertices_m=_frozen(get("mesh_vertices_m")),
                                      mesh_faces=_frozen(get("mesh_faces"))))
        for tname, table in world.tables.items():
            _restore_table(table, tname, npz)
        world.entities = {int(t[0]): Entity(int(t[0]), t[1], t[2], int(t[3]), int(t[4]))
                          for t in meta["entities"]}
        world.next_entity_id = meta["next_entity_id"]
        check_loaded(world, source)
        _restore_rigid(world, meta, npz)
        world.time_s, world.frame, world.substeps = meta["time_s"], meta["frame"], \
            meta["substeps"]
        for k, v in meta["loop"].items():
            setattr(world.loop, k, v)
        world.game.targets = {int(eid): (np.array(x), None if q is None else np.array(q))
                              for eid, x, q in meta["targets"]}
        world.game.forces_dirty = meta["forces_dirty"]
        world.game.growing = {int(e): (int(d), int(t)) for e, d, t in meta.get("growing", [])}
        for d in meta.get("emitters", []):
            world.loop.pre_frame.append(Emitter.from_state(world, d))
        world.scene_info = meta["scene_info"]
        if meta.get("events") is not None:  # snapshots before the tracker was kept: none
            from .events import EventTracker
            world._attach_tracker(EventTracker.from_state(meta["events"]))
    except Exception as exc:  # a damaged document: any member or meta field may be wrong
        if isinstance(exc, HetflowError):
            raise
        raise SnapshotError(f"{source}: inconsistent snapshot ({type(exc).__name__}: {exc})") \
            from None
    return world


def check_loaded(world, source):
    """A loaded state is whole: columns of their schema's dtype and row shape, one length
    per table, finite floats in the state columns, body and particle indices in range,
    positive masses, fluid ids a permutation. Else SnapshotError (never silent garbage)."""
    def bad(what):
        return SnapshotError(f"{source}: {what}; the snapshot is damaged")
    for tname, table in world.tables.items():
        lengths = set()
        for cname, col in table.columns.items():
            a, spec = col.host, col.spec
            if a.dtype != np.dtype(spec.dtype) or a.shape[1:] != tuple(spec.row_shape):
                raise bad(f"{tname}.{cname} is {a.dtype} {a.shape}, expected "
                          f"{np.dtype(spec.dtype)} (n, {spec.row_shape})")
            lengths.add(len(a))
            if not spec.derived and a.dtype.kind == "f" and not np.isfinite(a).all():
                raise bad(f"{tname}.{cname} holds non-finite values")
        if len(lengths) > 1:
            raise bad(f"table {tname} has columns of different lengths {sorted(lengths)}")
    body, rp, f = world.tables["body"], world.tables["rigid_particle"], world.fluid
    first, count = body.host("first_particle"), body.host("particle_count")
    if len(body) and ((first < 0).any() or (count < 1).any() or
                      (first + count > len(rp)).any()):
        raise bad("body particle ranges reach outside rigid_particle")
    if len(rp) and ((rp.host("body") < 0) | (rp.host("body") >= len(body))).any():
        raise bad("rigid_particle.body names a body row that does not exist")
    if len(body) and ((body.host("shape") < 0) | (body.host("shape") >= len(world.shapes))).any():
        raise bad("body.shape names a shape that does not exist")
    if len(body) and not (body.host("mass_kg") > 0).all():
        raise bad("a body has a non-positive mass")
    if not np.array_equal(np.sort(f.host("id")), np.arange(len(f))):
        raise bad("fluid ids are not 0..n-1")
    for sh in world.shapes:
        if not (np.isfinite(sh.offsets_m).all() and np.isfinite(sh.inertia_m5).all()):
            raise bad(f"shape {sh.name!r} holds non-finite values")


def _restore_rigid(world, meta, npz):
    r = world.rigid
    saved = dict(meta["rigid"])
    for key in npz:
        if key.startswith("rigid/"):
            saved[key[6:]] = np.array(npz[key])
    for key, value in saved.items():
        setattr(r, key, tuple(value) if isinstance(value, list) and key == "flag_counts"
                else value)
    if meta["rigid_on"]:
        keep = {k: getattr(r, k) for k in ("static_cell_m", "dyn_cell_m")}
        world._rigid_changed()  # the rigid pipeline, packed constants, contact bounds
        for k, v in keep.items():
            setattr(r, k, v)
        # the static grids again from the saved static rows (a stable sort of rows already
        # in its order: the same rows and grids), fluid_static (not saved) with them
        r.static_dirty = True


def _frozen(a):
    if a is None:
        return None
    a = np.array(a)
    a.setflags(write=False)
    return a
