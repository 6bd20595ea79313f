"""The world: entity ids, component tables, parameters, the scheduler and the frame loop.

    world = World(WorldParams(...))
    water = world.add_fluid_block(positions_m)
    world.step()                # one fixed frame (CFL-bounded substeps)
    alpha = world.tick(real_dt) # accumulator: runs 0..n frames, returns render alpha
"""
from dataclasses import dataclass

import numpy as np

from . import schema
from .errors import ParameterError, NonFiniteStateError
from .loop import FrameLoop
from .params import WorldParams
from .pipeline import fluid_pipeline
from .scheduler import Scheduler
from .table import Table


@dataclass(frozen=True)
class Entity:
    id: int
    kind: str
    table: str
    start: int   # first particle id (fluid) or row (bodies)
    count: int


class World:
    def __init__(self, params: WorldParams = None, *, backend=None, systems=None):
        from hetflow.systems.grid import GridSpec
        from hetflow.systems.sph import pack_material
        self.params = params or WorldParams()
        h = self.params.fluid.smoothing_length_m
        c = self.params.container
        self.tables = {"fluid": Table("fluid", schema.FLUID),
                       "fluid_grid": Table("fluid_grid", schema.GRID)}
        self.fluid_grid_spec = GridSpec.covering(c.min_m, c.max_m, h)
        self.material = pack_material(self.params.fluid)
        self.entities = {}
        self.time_s = 0.0
        self.frame = 0
        self.substeps = 0
        self.scheduler = Scheduler(systems if systems is not None else fluid_pipeline(),
                                   placement=backend)
        self.loop = FrameLoop(self)

    # --- components -------------------------------------------------------------------
    @property
    def fluid(self) -> Table:
        return self.tables["fluid"]

    def column(self, qualified):
        table, _, key = qualified.partition(".")
        return self.tables[table][key]

    def add_fluid_block(self, positions_m, velocities_m_s=None) -> int:
        """A fluid entity: a contiguous block of particle ids. Returns the entity id."""
        x = np.asarray(positions_m, np.float64)
        if x.ndim != 2 or x.shape[1] != 3 or len(x) == 0:
            raise ParameterError(f"positions_m must have shape (N>0, 3), got {x.shape}")
        v = np.zeros_like(x) if velocities_m_s is None else np.asarray(velocities_m_s, np.float64)
        if v.shape != x.shape:
            raise ParameterError(f"velocities_m_s shape {v.shape} != positions shape {x.shape}")
        for name, arr in (("positions_m", x), ("velocities_m_s", v)):
            if not np.isfinite(arr).all():
                row = int(np.argmax(~np.isfinite(arr).all(axis=1)))
                raise NonFiniteStateError(f"{name} row {row} is not finite: {arr[row]}",
                                          index=row)
        eid = len(self.entities)
        first_id = len(self.fluid)
        ids = np.arange(first_id, first_id + len(x), dtype=np.int32)
        self.fluid.append(len(x), x=x, v=v, id=ids, entity=np.full(len(x), eid, np.int32))
        self.entities[eid] = Entity(eid, "fluid", "fluid", first_id, len(x))
        return eid

    def entity_of_row(self, table, row):
        if "entity" in self.tables[table].columns:
            return int(self.tables[table].host("entity")[row])
        return None

    def fluid_state(self, entity=None):
        """(positions, velocities) in particle-id order, for one fluid entity or all fluid."""
        order = np.argsort(self.fluid.host("id"), kind="stable")
        x, v = self.fluid.host("x")[order], self.fluid.host("v")[order]
        if entity is None:
            return x, v
        e = self.entities[entity]
        return x[e.start:e.start + e.count], v[e.start:e.start + e.count]

    # --- time -------------------------------------------------------------------------
    def gravity_m_s2(self):
        s = self.params.solver
        ramp = 1.0 if s.gravity_ramp_s == 0 else min(1.0, self.time_s / s.gravity_ramp_s)
        return tuple(ramp * g for g in s.gravity_m_s2)

    def step(self):
        """Advance one fixed frame; returns the FrameReport (substeps, dt)."""
        return self.loop.step()

    def tick(self, real_dt_s):
        """Feed real elapsed time; runs whole frames and returns the render alpha in [0, 1)."""
        return self.loop.tick(real_dt_s)

    def substep(self, dt_s):
        """Advance exactly dt_s (CFLError if dt_s exceeds the stability bound)."""
        return self.loop.substep(dt_s)
