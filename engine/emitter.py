"""Fluid emitters (issue 15): a nozzle that adds fluid at run time.

    nozzle = world.add_emitter(position_m, direction=(0, -1, 0), radius_m=0.03,
                               speed_m_s=1.0, max_particles=2000)

A nozzle is a disc of radius_m centred at position_m facing `direction`. Fluid leaves it at
speed_m_s: before each frame the emitter advances its front by speed * frame_dt_s and, for
each whole particle spacing the front has moved, adds one layer (the disc's points on a
square lattice of the fluid's spacing) as a fluid entity, placed where that layer has got
to and moving at speed along direction. The rate is therefore the disc's points times
speed / spacing per second. With max_particles it stops after that many (the last layer is
cut to fit) and queues an "emitter_exhausted" event (world.events()); `stop()` ends it.
"""
import numpy as np

from .errors import ParameterError
from .params import check_number
from .rigid import check_vec3


def disc_points(radius_m, spacing_m, normal):
    """Points of a square lattice (pitch spacing_m) within radius_m of the origin, in the
    plane through the origin normal to `normal`."""
    n = np.asarray(normal, np.float64)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    k = int(np.floor(radius_m / spacing_m))
    g = np.arange(-k, k + 1) * spacing_m
    a, b = np.meshgrid(g, g, indexing="ij")
    keep = a * a + b * b <= radius_m * radius_m + 1e-12
    return a[keep][:, None] * u + b[keep][:, None] * w


class Emitter:
    def __init__(self, world, position_m, direction=(0.0, -1.0, 0.0), radius_m=0.02,
                 speed_m_s=1.0, max_particles=None):
        self.world = world
        self.position_m = check_vec3("position_m", position_m)
        d = check_vec3("direction", direction)
        if np.linalg.norm(d) == 0:
            raise ParameterError("emitter direction must not be the zero vector")
        self.direction = d / np.linalg.norm(d)
        self.radius_m = check_number("radius_m", radius_m, 0.0, lo_open=True)
        self.speed_m_s = check_number("speed_m_s", speed_m_s, 0.0, lo_open=True)
        if max_particles is not None:
            from .params import check_int
            max_particles = check_int("max_particles", max_particles, 1)
        self.max_particles = max_particles
        self.spacing_m = world.params.fluid.particle_spacing_m
        self.layer = disc_points(self.radius_m, self.spacing_m, self.direction)
        self.front_m = 0.0
        self.emitted = 0
        self.entities = []   # the fluid entities it made, one per layer
        self.active = True

    @property
    def rate_particles_s(self):
        return len(self.layer) * self.speed_m_s / self.spacing_m

    def stop(self):
        """No more fluid from this nozzle (its particles stay)."""
        if self.active:
            self.active = False
            if self in self.world.loop.pre_frame:
                self.world.loop.pre_frame.remove(self)

    def __call__(self, world):
        """Before a frame: emit the layers the front has passed."""
        if not self.active:
            return
        self.front_m += self.speed_m_s * world.params.solver.frame_dt_s
        while self.front_m >= self.spacing_m and self.active:
            self.front_m -= self.spacing_m
            pts = self.position_m + self.layer + self.direction * self.front_m
            if self.max_particles is not None:
                pts = pts[:self.max_particles - self.emitted]
            v = np.tile(self.direction * self.speed_m_s, (len(pts), 1))
            self.entities.append(world.add_fluid_block(pts, v))
            self.emitted += len(pts)
            if self.max_particles is not None and self.emitted >= self.max_particles:
                self.stop()
                self._exhausted(world)

    def state(self) -> dict:
        """What a snapshot keeps (engine/snapshot.py)."""
        return {"position_m": self.position_m.tolist(), "direction": self.direction.tolist(),
                "radius_m": self.radius_m, "speed_m_s": self.speed_m_s,
                "max_particles": self.max_particles, "front_m": self.front_m,
                "emitted": self.emitted, "entities": list(self.entities)}

    @classmethod
    def from_state(cls, world, d):
        em = cls(world, d["position_m"], d["direction"], d["radius_m"], d["speed_m_s"],
                 d["max_particles"])
        em.front_m, em.emitted, em.entities = float(d["front_m"]), int(d["emitted"]), \
            [int(e) for e in d["entities"]]
        return em

    def _exhausted(self, world):
        from .events import Event
        tracker = getattr(world, "_event_tracker", None)
        if tracker is not None:
            tracker.queue.append(Event("emitter_exhausted", world.frame, world.time_s,
                                       None, self.entities[-1], tuple(self.position_m)))


class EmitterMixin:
    def add_emitter(self, position_m, direction=(0.0, -1.0, 0.0), radius_m=0.02,
                    speed_m_s=1.0, max_particles=None) -> Emitter:
        """A fluid nozzle that emits before every frame (engine/emitter.py)."""
        em = Emitter(self, position_m, direction, radius_m, speed_m_s, max_particles)
        self.loop.pre_frame.append(em)
        return em
