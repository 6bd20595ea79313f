"""The world: entity ids, component tables, parameters, the scheduler and the frame loop.

    world = World(WorldParams(...))
    water = world.add_fluid_block(positions_m)
    world.step()                # one fixed frame (CFL-bounded substeps)
    alpha = world.tick(real_dt) # accumulator: runs 0..n frames, returns render alpha

Rigid bodies (docs/rigid.md): `world.add_body(shape, position_m, ...)` and
`world.add_static(positions_m, radius_m)`. The first one switches the frame to the rigid
pipeline (engine/pipeline.py); a fluid-only world runs the fluid systems only.
"""
import math
from dataclasses import dataclass

import numpy as np

from . import schema
from .errors import ParameterError, NonFiniteStateError
from .game import GameMixin, GameState
from .emitter import EmitterMixin
from .bounds import BoundsMixin, BoundsWatch
from .events import EventsMixin
from .spawn import SpawnMixin
from .loop import FrameLoop
from .params import WorldParams, check_points
from .placer import AutoParams
from .pipeline import fluid_pipeline, make_resources, rigid_pipeline, rigid_system_names
from .rigid import (DemParams, RigidCounters, RigidState, Shape, check_positive,
                    check_quaternion, check_vec3, contact_dt_bound, rigid_stats)
from .scheduler import Scheduler
from .table import Table
from hetflow.systems.checks import describe_row
from hetflow.systems.dem import pack_dem
from hetflow.systems.grid import GridSpec
from hetflow.systems.rigidgrid import refresh_model
from hetflow.systems.sph import pack_material


def contact_bound(world):
    """The world's contact substep bound as (name, seconds, fix) (a dt_bounds entry)."""
    return world.rigid.dt_bound_named[len(world.fluid) > 0]


def contact_fix(kind, c, m_eff, steps):
    """What makes a contact of kind `kind` allow a substep dt: (stiffness, damping) limits."""
    def fix(dt_s):
        k_max = m_eff * (math.pi / (steps * dt_s)) ** 2
        text = f"DemParams.{kind}.stiffness_n_m <= {k_max:.4g} N/m (now {c.stiffness_n_m:.4g})"
        if c.damping_n_s_m > m_eff / dt_s:
            text += f" and damping_n_s_m <= {m_eff / dt_s:.4g} N s/m"
        return text + " (or World(dem=None): derived from the particle scale)"
    return fix


@dataclass(frozen=True)
class Entity:
    id: int
    kind: str
    table: str
    start: int   # first particle id (fluid) or row (bodies)
    count: int


class World(GameMixin, SpawnMixin, EventsMixin, EmitterMixin, BoundsMixin):
    def __init__(self, params: WorldParams = None, *, backend=None, systems=None,
                 dem: DemParams = None, auto: AutoParams = None):
        self.params = params if params is not None else WorldParams()
        if not isinstance(self.params, WorldParams):
            raise ParameterError(f"params must be a WorldParams, got {type(params).__name__}")
        h = self.params.fluid.smoothing_length_m
        c = self.params.container
        self.tables = {"fluid": Table("fluid", schema.FLUID),
                       "fluid_grid": Table("fluid_grid", schema.GRID)}
        self.fluid_grid_spec = GridSpec.covering(c.min_m, c.max_m, h)
        self.material = pack_material(self.params.fluid, self.params.container)
        self.resources = make_resources()  # shared CPU products (System.resources)
        self.entities = {}
        self.time_s = 0.0
        self.frame = 0
        self.substeps = 0
        self.scheduler = Scheduler(  # a placement dict may already pin the rigid systems
            systems if systems is not None else fluid_pipeline(), placement=backend,
            later_systems=() if systems is not None else rigid_system_names(),
            auto_params=auto)
        self._backend, self._custom_systems, self._auto = backend, systems is not None, auto
        self.loop = FrameLoop(self)
        self.bounds_watch = BoundsWatch(self)  # bodies/fluid leaving the world (bounds.py)
        self.loop.observers.append(self.bounds_watch)
        self.game = GameState()    # previous poses, kinematic targets (engine/game.py)
        self.dt_bounds = []        # callables world -> seconds (read by loop.stable_dt)
        self.stats_providers = []  # callables world -> dict (merged into world_stats)
        # rigid bodies: tables exist from the start (empty), systems join on the first body
        for name, spec in (("body", schema.BODY), ("rigid_particle", schema.RIGID_PARTICLE),
                           ("static_particle", schema.STATIC_PARTICLE),
                           ("active_body", schema.ACTIVE_BODY),
                           ("active_particle", schema.ACTIVE_PARTICLE),
                           ("body_pair", schema.BODY_PAIR),
                           ("rigid_sorted", schema.RIGID_SORTED),
                           ("rigid_grid", schema.GRID), ("static_grid", schema.GRID),
                           ("body_bin", schema.BODY_BIN), ("body_bin_grid", schema.BODY_BIN_GRID),
                           ("narrow", schema.NARROW),
                           ("fluid_box", schema.FLUID_BOX)):
            self.tables[name] = Table(name, spec)
        self.tables["narrow"].append(1, box=[schema.EMPTY_BOX])
        self.tables["fluid_box"].append(1, box=[schema.EMPTY_BOX])
        if dem is not None and not isinstance(dem, DemParams):
            raise ParameterError(f"dem must be a DemParams, got {type(dem).__name__}")
        self.shapes = []           # Shape registry; body.shape indexes it
        self.scene_info = {}       # what a scene factory says of itself (name, sizes, ...)
        # dem=None: contact laws derived from the particles and the fluid's substep
        # (DemParams.for_scale, re-derived as bodies join: see _auto_dem)
        self.dem_auto = dem is None
        self.rigid = RigidState(dem or DemParams(), 0.5 * self.params.fluid.particle_spacing_m)
        self.rigid_counters = RigidCounters()  # diagnostics (loop.post_substep), not Model
        self._rigid_on = False
        self.next_entity_id = 0    # entity ids are never reused (a despawned id stays gone)

    # --- components -------------------------------------------------------------------
    @property
    def fluid(self) -> Table:
        return self.tables["fluid"]

    def column(self, qualified):
        table, _, key = qualified.partition(".")
        return self.tables[table][key]

    def add_fluid_block(self, positions_m, velocities_m_s=None) -> int:
        """A fluid entity: a contiguous block of particle ids. Returns the entity id."""
        x = check_points("positions_m", positions_m)
        v = np.zeros_like(x) if velocities_m_s is None else check_points(
            "velocities_m_s", velocities_m_s, allow_empty=True)
        if v.shape != x.shape:
            raise ParameterError(f"velocities_m_s shape {v.shape} != positions shape {x.shape}")
        for name, arr in (("positions_m", x), ("velocities_m_s", v)):
            if not np.isfinite(arr).all():
                row = int(np.argmax(~np.isfinite(arr).all(axis=1)))
                raise NonFiniteStateError(f"{name} row {row} is not finite: {arr[row]}",
                                          index=row)
        eid = self._new_entity_id()
        first_id = len(self.fluid)
        ids = np.arange(first_id, first_id + len(x), dtype=np.int32)
        self.fluid.append(len(x), x=x, v=v, id=ids, entity=np.full(len(x), eid, np.int32))
        self.entities[eid] = Entity(eid, "fluid", "fluid", first_id, len(x))
        return eid

    # --- rigid bodies -------------------------------------------------------------------
    def add_shape(self, shape: Shape) -> int:
        """Register a shape (once per Shape object); returns its index in world.shapes."""
        if not isinstance(shape, Shape):
            raise ParameterError(f"shape must be a hetflow.rigid.Shape, got {type(shape).__name__}")
        for i, s in enumerate(self.shapes):
            if s is shape:
                return i
        if shape.count == 0:
            raise ParameterError(f"shape {shape.name!r} has no particles")
        self.shapes.append(shape)
        return len(self.shapes) - 1

    def add_body(self, shape, position_m, orientation=(1.0, 0.0, 0.0, 0.0),
                 velocity_m_s=(0.0, 0.0, 0.0), angular_velocity_rad_s=(0.0, 0.0, 0.0),
                 density_kg_m3=1000.0, grow_frames=0) -> int:
        """A dynamic rigid body of `shape` (a Shape or an index into world.shapes) with its
        centre of mass at position_m; mass and inertia from the shape's particles at
        density_kg_m3. grow_frames > 0: its particles' contact radius grows from 1/N of the
        shape's to all of it over the next N frames (engine/game.py), so a body spawned
        inside fluid or another body pushes it aside gently. Returns the entity id."""
        shape, _ = self._registered_shape(shape)
        x, v = check_vec3("position_m", position_m), check_vec3("velocity_m_s", velocity_m_s)
        w = check_vec3("angular_velocity_rad_s", angular_velocity_rad_s)
        eid, = self.add_bodies(shape, [x], [check_quaternion(orientation)], [v],
                               density_kg_m3, angular_velocities_rad_s=[w],
                               what=f"add_body (shape {shape.name!r}) at ({x[0]:.4g}, "
                                    f"{x[1]:.4g}, {x[2]:.4g}) m")
        if grow_frames:
            self.grow_body(eid, grow_frames)
        return eid

    def add_static(self, positions_m, radius_m) -> int:
        """A static body (floor, wall, container mesh): particles of radius_m at world
        positions that never move. Returns the entity id; the static grid is rebuilt."""
        radius = check_positive("radius_m", radius_m)
        x = check_points("static positions_m", positions_m)
        if not np.isfinite(x).all():
            row = int(np.argmax(~np.isfinite(x).all(axis=1)))
            raise NonFiniteStateError(f"static positions_m row {row} is not finite: {x[row]}",
                                      index=row)
        st = self.tables["static_particle"]
        eid, first = self._new_entity_id(), len(st)
        st.append(len(x), x=x, radius_m=np.full(len(x), radius),
                  id=np.arange(first, first + len(x)), entity=np.full(len(x), eid, np.int32))
        self.entities[eid] = Entity(eid, "static", "static_particle", first, len(x))
        r = self.rigid
        r.static_lo = np.vstack([r.static_lo, (x.min(0) - radius)[None]]).astype(np.float32)
        r.static_hi = np.vstack([r.static_hi, (x.max(0) + radius)[None]]).astype(np.float32)
        r.static_radius_max_m = max(r.static_radius_max_m, radius)
        r.static_dirty = True
        self._rigid_changed()
        return eid

    def _new_entity_id(self) -> int:
        eid = max(self.next_entity_id, max(self.entities, default=-1) + 1)
        self.next_entity_id = eid + 1
        return eid

    def _auto_dem(self):
        """dem=None: DemParams.for_scale from the fluid particle mass, the lightest body
        particle (m / N; the fluid particle's mass while there is no body) and the fluid's
        own substep bound at rest (loop.fluid_bounds). Re-derived whenever a body joins or
        leaves, so a lighter body never makes the contacts bind the substep."""
        body, m_f = self.tables["body"], self.params.fluid.particle_mass_kg
        m_p = float((body.host("mass_kg") / body.host("particle_count")).min()) if len(body) \
            else m_f
        dt = min(b[1] for b in self.loop.fluid_bounds(0.0))
        self.rigid.dem = DemParams.for_scale(m_f, m_p, dt)

    def _rigid_changed(self):
        r, f = self.rigid, self.params.fluid
        if self.dem_auto:
            self._auto_dem()
        # static grid cell: twice the largest query distance into it, so that a query
        # visits at most 2 x 2 x 2 cells (static particles never move: one sort, ever)
        reach = r.static_radius_max_m + max(r.fluid_radius_m, r.rigid_radius_max_m)
        if 2.0 * reach != r.static_cell_m:
            r.static_cell_m, r.static_dirty = 2.0 * reach, True
        r.packed = pack_dem(r.dem, r.fluid_radius_m, f.particle_mass_kg,
                            r.rigid_radius_max_m, r.static_radius_max_m, self.params.container)
        r.dt_bound_named = (self._contact_dt_bound(False), self._contact_dt_bound(True))
        r.dt_bound_s = tuple(b[1] for b in r.dt_bound_named)
        if not self._rigid_on:
            self._rigid_on = True
            if not self._custom_systems:
                self.scheduler.set_systems(rigid_pipeline())
            self.dt_bounds.append(contact_bound)
            self.stats_providers.append(rigid_stats)
            self.loop.pre_substep.append(refresh_model)  # rigid Model upkeep (static grid)
            self.loop.post_substep.append(self.rigid_counters.count)

    def own_hooks(self):
        """The loop hooks the world attaches itself (a loaded world attaches them again)."""
        return [self.bounds_watch, refresh_model, self.rigid_counters.count]

    def _contact_dt_bound(self, with_fluid):
        """Substep bound that resolves every contact kind in dem.steps_per_contact steps,
        as (name, seconds, fix) of the kind that binds (loop.stable_dt names it).
        A body's per-particle mass m/N stands for its contact mass (conservative: a face of
        n contacts carries more than m/N each)."""
        r, body = self.rigid, self.tables["body"]
        steps, d = r.dem.steps_per_contact, r.dem
        m_f = self.params.fluid.particle_mass_kg
        bounds = []
        if len(body):
            m_p = float((body.host("mass_kg") / body.host("particle_count")).min())
            if len(body) > 1:
                bounds.append(("rigid_rigid", 0.5 * m_p))
            if len(self.tables["static_particle"]) or self.params.container.rigid_walls:
                bounds.append(("rigid_static", m_p))  # static particles or the faces
            if with_fluid:
                bounds.append(("fluid_rigid", m_f * m_p / (m_f + m_p)))
        if with_fluid and len(self.tables["static_particle"]):
            bounds.append(("fluid_static", m_f))
        named = [("contact (no contacts)", math.inf, None)]
        for kind, m in bounds:
            c = getattr(d, kind)
            named.append((f"contact {kind.replace('_', '-')}",
                          contact_dt_bound(c.stiffness_n_m, c.damping_n_s_m, m, steps),
                          contact_fix(kind, c, m, steps)))
        return min(named, key=lambda b: b[1])

    def body_state(self, entity):
        """(x, q, v, w) of a body entity, float64 copies."""
        e = self._entity(entity, "body")
        b = self.tables["body"]
        return tuple(b.host(k)[e.start].astype(np.float64) for k in ("x", "q", "v", "w"))

    def entity_of_row(self, table, row):
        """The entity owning `row` of `table` (rigid particles: their body's), or None."""
        return describe_row(self, table, row)[0]

    def fluid_state(self, entity=None):
        """(positions, velocities) in particle-id order, for one fluid entity or all fluid."""
        order = np.argsort(self.fluid.host("id"), kind="stable")
        x, v = self.fluid.host("x")[order], self.fluid.host("v")[order]
        if entity is None:
            return x, v
        e = self._entity(entity, "fluid")
        return x[e.start:e.start + e.count], v[e.start:e.start + e.count]

    def _entity(self, entity, kind):
        """The Entity of id `entity`, which must be of `kind`; ParameterError otherwise."""
        e = None
        if isinstance(entity, (int, np.integer)) and not isinstance(entity, (bool, np.bool_)):
            e = self.entities.get(int(entity))
        if e is None:
            raise ParameterError(f"no entity {entity!r} in this world (ids 0.."
                                 f"{len(self.entities) - 1})")
        if e.kind != kind:
            raise ParameterError(f"entity {entity} is a {e.kind}, not a {kind}")
        return e

    # --- snapshots (engine/snapshot.py) -------------------------------------------------
    def save(self, path):
        """The whole state as one .npz (atomic); World.load(path) continues it."""
        from .snapshot import save
        return save(self, path)

    @classmethod
    def load(cls, path, backend=None):
        from .snapshot import load
        return load(path, backend=backend)

    def __reduce__(self):
        """pickle goes through the snapshot format (observers and timings are left out)."""
        from .snapshot import from_bytes, to_bytes
        return from_bytes, (to_bytes(self),)

    # --- time -------------------------------------------------------------------------
    def gravity_m_s2(self):
        s = self.params.solver
        ramp = 1.0 if s.gravity_ramp_s == 0 else min(1.0, self.time_s / s.gravity_ramp_s)
        return tuple(ramp * g for g in s.gravity_m_s2)

    def step(self):
        """Advance one fixed frame; returns the FrameReport (substeps, dt)."""
        return self.loop.step()

    def tick(self, real_dt_s, budget_ms=None, min_frames=0):
        """Feed real elapsed time; runs whole frames (at most max_catch_up_frames, and with
        budget_ms at most that much wall time, min_frames whatever it costs) and returns
        the render alpha in [0, 1). world.loop.last_tick says what it did."""
        return self.loop.tick(real_dt_s, budget_ms, min_frames)

    @property
    def paused(self):
        """While paused, tick ignores real time (nothing is dropped); step() still runs."""
        return self.loop.paused

    @paused.setter
    def paused(self, value):
        if not isinstance(value, (bool, np.bool_)):
            raise ParameterError(f"paused must be True or False, got {value!r}")
        self.loop.paused = bool(value)

    @property
    def time_scale(self):
        """Simulated seconds per real second fed to tick (slow motion < 1 < fast)."""
        return self.loop.time_scale

    @time_scale.setter
    def time_scale(self, value):
        from .params import check_number
        self.loop.time_scale = check_number("time_scale", value, 0.0, 100.0, lo_open=True,
                                            float32=False)

    def substep(self, dt_s):
        """Advance exactly dt_s (CFLError if dt_s exceeds the stability bound)."""
        return self.loop.substep(dt_s)
