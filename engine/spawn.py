"""Run-time entities (issue 15): many bodies at once, despawn of bodies, fluid blocks and
static bodies, without rebuilding the world. Spawning one body or fluid block at run time
is world.add_body / add_fluid_block (they append rows; the scheduler sees the new counts).

Despawn keeps every other entity's data intact: rows are removed in place (order kept),
body rows and rigid-particle ranges re-indexed, fluid particle ids and static ids
renumbered so each entity still owns a contiguous block, and the entities' starts moved.
Entity ids are never reused.
"""
import numpy as np

from .errors import ParameterError
from .rigid import check_positive, check_quaternion, check_vec3, quat_matrix
from .table import CPU


def keep_rows(table, keep):
    """Keep the rows where the boolean mask `keep` is set, in order (host copies)."""
    for col in table.columns.values():
        col.replace(np.ascontiguousarray(col.on(CPU)[keep]))


class SpawnMixin:
    def add_bodies(self, shape, positions_m, orientations=None, velocities_m_s=None,
                   density_kg_m3=1000.0, angular_velocities_rad_s=None, what=None) -> list:
        """Many bodies of one shape at once (one table append, not one per body): positions
        (n, 3), optional orientations (n, 4) unit quaternions, velocities (n, 3) and angular
        velocities (n, 3); `shape` a Shape or an index into world.shapes. Returns their
        entity ids (World.add_body: one body). `what`: the call a refusal names."""
        from .params import check_points
        shape, sid = self._registered_shape(shape)
        x = check_points("positions_m", positions_m)
        n = len(x)
        q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) if orientations is None else \
            np.array([check_quaternion(o) for o in orientations]).reshape(-1, 4)
        v, w = (np.zeros((n, 3)) if vec is None else
                np.array([check_vec3(name, u) for u in vec]).reshape(-1, 3)
                for name, vec in (("velocities_m_s", velocities_m_s),
                                  ("angular_velocities_rad_s", angular_velocities_rad_s)))
        if len(q) != n or len(v) != n or len(w) != n:
            raise ParameterError(f"add_bodies: {n} positions but {len(q)} orientations, "
                                 f"{len(v)} velocities and {len(w)} angular velocities")
        if not np.isfinite(x).all():
            raise ParameterError("add_bodies: positions_m must be finite")
        mass, inertia = self._mass_properties(shape, density_kg_m3)
        arms = np.stack([shape.offsets_m.astype(np.float64) @ quat_matrix(qi).T for qi in q])
        particles = (x[:, None, :] + arms).reshape(-1, 3)
        self.params.container.check_holds(
            particles, what or f"add_bodies (shape {shape.name!r}, {n} bodies)")
        body, rp = self.tables["body"], self.tables["rigid_particle"]
        row0, first0, c = len(body), len(rp), shape.count
        eids = [self._new_entity_id() for _ in range(n)]
        body.append(n, x=x, q=q, v=v, w=w, mass_kg=np.full(n, mass),
                    inertia_body=np.broadcast_to(inertia, (n, 3, 3)),
                    inv_inertia_body=np.broadcast_to(np.linalg.inv(inertia), (n, 3, 3)),
                    shape=np.full(n, sid), first_particle=first0 + c * np.arange(n),
                    particle_count=np.full(n, c), radius_m=np.full(n, shape.radius_m),
                    bound_m=np.full(n, shape.bound_m), entity=eids)
        rp.append(n * c, offset=np.tile(shape.offsets_m, (n, 1)),
                  body=np.repeat(np.arange(row0, row0 + n, dtype=np.int32), c),
                  x=particles,
                  v=np.repeat(v, c, axis=0) + np.cross(np.repeat(w, c, axis=0),
                                                       arms.reshape(-1, 3)))
        from .world import Entity
        for k, eid in enumerate(eids):
            self.entities[eid] = Entity(eid, "body", "body", row0 + k, 1)
        self.rigid.add_rigid_radius(shape.radius_m)
        self._rigid_changed()
        return eids

    def _registered_shape(self, shape):
        """(Shape, its index in world.shapes) of a Shape (registered here: add_shape, which
        refuses anything else) or of an index into world.shapes."""
        if isinstance(shape, (int, np.integer)) and not isinstance(shape, (bool, np.bool_)):
            if not 0 <= shape < len(self.shapes):
                raise ParameterError(f"shape index {shape} is not in world.shapes "
                                     f"({len(self.shapes)} shapes)")
            return self.shapes[int(shape)], int(shape)
        return shape, self.add_shape(shape)

    @staticmethod
    def _mass_properties(shape, density_kg_m3):
        """(mass, inertia) of a body of `shape` at density_kg_m3, both checked positive."""
        mass, inertia = shape.mass_properties(check_positive("density_kg_m3", density_kg_m3))
        check_positive(f"mass of body (shape {shape.name!r})", mass)
        if np.linalg.eigvalsh(inertia).min() <= 0:
            raise ParameterError(f"shape {shape.name!r} has a non-positive-definite inertia")
        return mass, inertia

    def despawn(self, entity):
        """Remove an entity (body, fluid block or static body) now; the others keep their
        state. Its id is not reused."""
        e = self.entities.get(entity) if isinstance(entity, (int, np.integer)) else None
        if e is None:
            raise ParameterError(f"entity {entity!r} does not exist (already despawned?)")
        {"body": self._despawn_body, "fluid": self._despawn_fluid,
         "static": self._despawn_static}[e.kind](e)
        del self.entities[e.id]
        self.game.targets.pop(e.id, None)
        self.game.growing.pop(e.id, None)

    def _shift_entities(self, kind, after, by):
        from dataclasses import replace
        for eid, other in list(self.entities.items()):
            if other.kind == kind and other.start > after:
                self.entities[eid] = replace(other, start=other.start - by)

    def _despawn_body(self, e):
        body, rp = self.tables["body"], self.tables["rigid_particle"]
        row = e.start
        first = int(body.host("first_particle")[row])
        count = int(body.host("particle_count")[row])
        keep_b = np.arange(len(body)) != row
        prow = np.arange(len(rp))
        keep_p = (prow < first) | (prow >= first + count)
        keep_rows(body, keep_b)
        keep_rows(rp, keep_p)
        fp = body.host("first_particle")
        fp[fp > first] -= count
        pb = rp.host("body")
        pb[pb > row] -= 1
        self._shift_entities("body", row, 1)
        self._rigid_changed()

    def _despawn_fluid(self, e):
        f = self.fluid
        keep_rows(f, f.host("entity") != e.id)
        ids = f.host("id")
        ids[ids >= e.start + e.count] -= e.count
        self._shift_entities("fluid", e.start, e.count)

    def _despawn_static(self, e):
        st, r = self.tables["static_particle"], self.rigid
        statics = sorted(k for k, o in self.entities.items() if o.kind == "static")
        k = statics.index(e.id)
        keep_rows(st, st.host("entity") != e.id)
        ids = st.host("id")
        ids[ids >= e.start + e.count] -= e.count
        keep = np.arange(len(r.static_lo)) != k
        r.static_lo, r.static_hi = r.static_lo[keep], r.static_hi[keep]
        r.static_dirty = True
        self._shift_entities("static", e.start, e.count)
        self._rigid_changed()
