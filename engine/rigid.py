"""Rigid bodies made of particles (paper section 3.2): shapes, mass properties, contact
parameters and input validation.

A Shape is a set of equal-radius particles in body space, centred on the centre of mass.
Mass model (the same as the voxelizer's assets, hetflow.asset): each particle stands for a
cube of side 2R of the body's material, so volume = N (2R)^3 and the inertia is the
parallel-axis sum plus each cube's own m (2R)^2 / 6. Mass and inertia are the shape's
per-unit-density figures times the body's density.
"""
import math
from dataclasses import dataclass

import numpy as np

from .errors import NonFiniteStateError, ParameterError
from .params import (_is_triple, check_int, check_number, check_points, check_size,
                     memory_limit_bytes)
from .schema import BODY_F, BODY_R, BODY_S
from .systems.cuda_path import cuda_path

QUAT_UNIT_TOL = 1e-4  # |q| must be within this of 1 (float32 state is renormalised each step)


@dataclass(frozen=True, eq=False)
class Shape:
    name: str
    offsets_m: np.ndarray       # (N,3) float32 body-space particle centres, mean zero
    radius_m: float             # particle radius R
    volume_m3: float            # mass per unit density
    inertia_m5: np.ndarray      # (3,3) float64 inertia about the com per unit density
    # Optional source mesh in body space (for recordings; the physics never reads it):
    mesh_vertices_m: np.ndarray = None  # (V,3) float32, same frame as offsets_m
    mesh_faces: np.ndarray = None       # (T,3) int32 vertex indices

    @property
    def count(self) -> int:
        return int(self.offsets_m.shape[0])

    @property
    def bound_m(self) -> float:
        """Radius of the bounding sphere about the com, particle radius included."""
        return float(np.sqrt((self.offsets_m.astype(np.float64) ** 2).sum(1)).max()) \
            + self.radius_m

    def mass_properties(self, density_kg_m3):
        """(mass_kg, inertia about the com in kg m^2) at a uniform density."""
        check_positive("density_kg_m3", density_kg_m3)
        return self.volume_m3 * density_kg_m3, self.inertia_m5 * density_kg_m3


def check_positive(name, value):
    """A finite float32-representable number > 0 (numpy scalars too; not bool/str/None)."""
    return check_number(name, value, 0.0, lo_open=True)


# Bytes a shape particle costs while a shape is built (float64 lattice, offsets, sort keys).
SHAPE_BYTES_PER_PARTICLE = 96
MIN_STEPS_PER_CONTACT = 10  # docs/rigid.md: at 10, e is ~3% high for zeta = 0.2


def make_shape(offsets_m, radius_m, name="shape") -> Shape:
    """A shape from particle centres (any frame: they are re-centred on their centroid)."""
    radius_m = check_positive(f"shape {name!r} radius_m", radius_m)
    c = check_points(f"shape {name!r} particle offsets", offsets_m)
    if not np.isfinite(c).all():
        raise ParameterError(f"shape {name!r} has non-finite particle offsets")
    pitch = 2.0 * radius_m
    cell = pitch ** 3
    c = c - c.mean(axis=0)
    second = cell * (c.T @ c)
    inertia = np.trace(second) * np.eye(3) - second + np.eye(3) * cell * len(c) * pitch ** 2 / 6
    offsets = c.astype(np.float32)
    offsets.setflags(write=False)
    inertia.setflags(write=False)
    return Shape(name, offsets, radius_m, cell * len(c), inertia)


def shape_from_asset(asset, radius_m=None, name="asset") -> Shape:
    """A shape from a voxelized ParticleAsset (hetflow.asset), optionally rescaled so that
    its particle radius is `radius_m` (volume scales as s^3, inertia as s^5). The asset's
    source mesh, if it keeps one, comes along in body space (mesh - com, scaled by s)."""
    from .asset import ParticleAsset
    if not isinstance(asset, ParticleAsset):
        raise ParameterError(f"shape_from_asset needs a ParticleAsset (hetflow.asset), got "
                             f"{type(asset).__name__}")
    s = 1.0 if radius_m is None else check_positive("radius_m", radius_m) / asset.radius_m
    offsets = (asset.centres_body_m.astype(np.float64) * s).astype(np.float32)
    inertia = np.array(asset.inertia_com_m5, np.float64) * s ** 5
    verts = faces = None
    if getattr(asset, "mesh_vertices_m", None) is not None:
        verts = ((asset.mesh_vertices_m - asset.com_mesh_m) * s).astype(np.float32)
        faces = np.array(asset.mesh_faces, np.int32)
        verts.setflags(write=False)
        faces.setflags(write=False)
    offsets.setflags(write=False)
    inertia.setflags(write=False)
    return Shape(name, offsets, asset.radius_m * s, asset.volume_m3 * s ** 3, inertia,
                 mesh_vertices_m=verts, mesh_faces=faces)


def box_shape(counts, radius_m, name="box") -> Shape:
    """A box of counts = (nx, ny, nz) particles on a cubic lattice of pitch 2R."""
    if not _is_triple(counts):
        raise ParameterError(f"box counts must be three integers >= 1, got {counts!r}")
    counts = tuple(check_int(f"box counts[{k}]", n, 1) for k, n in enumerate(counts))
    check_positive(f"shape {name!r} radius_m", radius_m)
    check_size(f"box shape {counts}", math.prod(counts), SHAPE_BYTES_PER_PARTICLE,
               memory_limit_bytes())
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), -1)
    return make_shape(idx.reshape(-1, 3) * 2.0 * radius_m, radius_m, name)


def cluster_shape(count, radius_m, aspect=(1.0, 1.0, 1.0), name="cluster") -> Shape:
    """The `count` lattice sites (pitch 2R) nearest the centre of an ellipsoid of axis
    ratios `aspect`: a compact blob (ties broken by a fixed order, so it is deterministic)."""
    count = check_int("cluster count", count, 1)
    check_positive(f"shape {name!r} radius_m", radius_m)
    if not _is_triple(aspect):
        raise ParameterError(f"cluster aspect must be three numbers > 0, got {aspect!r}")
    aspect = [check_number(f"cluster aspect[{k}]", a, 1e-3, 1e3) for k, a in enumerate(aspect)]
    n = int(math.ceil(count ** (1 / 3) * 2 * max(aspect) / min(aspect))) + 2
    check_size(f"cluster shape of {count} particles (a lattice of {2 * n + 1}^3 sites)",
               (2 * n + 1) ** 3, SHAPE_BYTES_PER_PARTICLE, memory_limit_bytes())
    r = np.arange(-n, n + 1, dtype=np.float64) + 0.5
    idx = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    d2 = ((idx / np.asarray(aspect, np.float64)) ** 2).sum(1)
    keep = np.lexsort((idx[:, 2], idx[:, 1], idx[:, 0], d2))[:int(count)]
    return make_shape(idx[keep] * 2.0 * radius_m, radius_m, name)


TEAPOT_ASSET = "teapot_76.npz"  # in hetflow.assets (engine/resources.py)


def teapot_shape(radius_m=0.006) -> Shape:
    """The paper's 76-particle teapot: the voxelizer's asset hetflow/assets/teapot_76.npz,
    rescaled to particle radius `radius_m`. A missing asset is an AssetError."""
    from .asset import load_asset
    from .resources import packaged
    return shape_from_asset(load_asset(packaged(TEAPOT_ASSET)), radius_m, "teapot_76")


# --- poses ---------------------------------------------------------------------------------
def _real_vector(name, value, n, what):
    """A float64 (n,) array of real numbers from any array-like, or ParameterError (strings,
    None, ragged, complex, wrong length); NaN/inf is a NonFiniteStateError; magnitudes beyond
    float32 (they would become inf in the state) a ParameterError."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError):
        a = np.asarray(None)
    if a.dtype.kind not in "iuf" or a.shape != (n,):
        raise ParameterError(f"{name} must be {what}, got {value!r}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise NonFiniteStateError(f"{name} is not finite: {a}")
    if np.abs(a).max() > np.finfo(np.float32).max:
        raise ParameterError(f"{name} = {a} is beyond float32's range: it would become inf")
    return a


def check_vec3(name, value):
    return _real_vector(name, value, 3, "three numbers")


def check_quaternion(q):
    """A unit quaternion (w, x, y, z); not unit within QUAT_UNIT_TOL is a ParameterError
    (nothing is silently normalised)."""
    a = _real_vector("orientation", q, 4, "a quaternion (w, x, y, z) of four numbers")
    norm = float(np.sqrt((a * a).sum()))
    if abs(norm - 1.0) > QUAT_UNIT_TOL:
        raise ParameterError(f"orientation {a} is not a unit quaternion (|q| = {norm:.6g}); "
                             "normalise it first")
    return a


def quat_about(axis, angle_rad):
    """Unit quaternion (w, x, y, z) of a rotation by angle_rad about axis (non-zero)."""
    axis = check_vec3("axis", axis)
    angle_rad = check_number("angle_rad", angle_rad, float32=False)
    norm = float(np.linalg.norm(axis))
    if not norm > 0 or not math.isfinite(norm):
        raise ParameterError(f"axis must be a non-zero vector, got {axis}")
    axis = axis / norm
    return np.array([math.cos(angle_rad / 2), *(math.sin(angle_rad / 2) * axis)])


def quat_matrix(q):
    """3x3 rotation matrix of a unit quaternion (w, x, y, z), float64."""
    w, x, y, z = (float(c) for c in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# --- contact parameters --------------------------------------------------------------------
@dataclass(frozen=True)
class ContactParams:
    """One DEM contact law (eq. 12-13) for one kind of particle pair.
    stiffness_n_m: k of eq. 12; damping_n_s_m: eta of eq. 13 (normal relative velocity);
    friction: Coulomb coefficient of the tangential force, which is viscous
    (tangential_damping_n_s_m * |v_t|) and capped at friction * |f_n|."""
    stiffness_n_m: float
    damping_n_s_m: float = 0.0
    friction: float = 0.0
    tangential_damping_n_s_m: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "stiffness_n_m", check_positive(
            "ContactParams.stiffness_n_m", self.stiffness_n_m))
        for name in ("damping_n_s_m", "friction", "tangential_damping_n_s_m"):
            object.__setattr__(self, name, check_number(f"ContactParams.{name}",
                                                        getattr(self, name), 0.0))

    @classmethod
    def for_restitution(cls, stiffness_n_m, restitution, mass_eff_kg, **kw):
        """The damping that gives restitution e for a head-on contact of effective mass m:
        e = exp(-pi zeta / sqrt(1 - zeta^2)), zeta = eta / (2 sqrt(k m))."""
        restitution = check_number("restitution", restitution, 0.0, 1.0, lo_open=True)
        mass_eff_kg = check_positive("mass_eff_kg", mass_eff_kg)
        stiffness_n_m = check_positive("ContactParams.stiffness_n_m", stiffness_n_m)
        lne = math.log(restitution)
        zeta = -lne / math.sqrt(math.pi ** 2 + lne * lne)
        return cls(stiffness_n_m, 2 * zeta * math.sqrt(stiffness_n_m * mass_eff_kg), **kw)


@dataclass(frozen=True)
class DemParams:
    """Contact laws per pair kind, and how finely a contact is resolved in time: the world's
    substep is bounded so that a contact lasts >= steps_per_contact steps."""
    rigid_rigid: ContactParams = ContactParams(1.0e4, 2.0, 0.5, 2.0)
    rigid_static: ContactParams = ContactParams(1.0e4, 2.0, 0.5, 2.0)
    fluid_rigid: ContactParams = ContactParams(400.0, 0.05)
    fluid_static: ContactParams = ContactParams(400.0, 0.05)
    steps_per_contact: float = 20.0  # >= 10; at 10, e is ~3% high for zeta = 0.2

    def __post_init__(self):
        for name in ("rigid_rigid", "rigid_static", "fluid_rigid", "fluid_static"):
            if not isinstance(getattr(self, name), ContactParams):
                raise ParameterError(f"DemParams.{name} must be a ContactParams")
        object.__setattr__(self, "steps_per_contact", check_number(
            "DemParams.steps_per_contact", self.steps_per_contact, MIN_STEPS_PER_CONTACT,
            1.0e4))

    def kinds(self):
        return (self.rigid_rigid, self.rigid_static, self.fluid_rigid, self.fluid_static)

    @classmethod
    def for_scale(cls, fluid_particle_mass_kg, rigid_particle_mass_kg, dt_s, *,
                  contact_steps=None, solid_zeta=0.3, fluid_zeta=0.2, friction=0.4,
                  steps_per_contact=20.0):
        """Contact laws scaled to the particles and the fluid's substep dt_s (the paper
        scenes' recipe, the World's default when no DemParams is given). Each pair kind's
        spring makes a contact of its effective mass m_eff last contact_steps substeps:
            k = m_eff (pi / (contact_steps dt))^2      (half a period of sqrt(k / m_eff))
            eta = 2 zeta sqrt(k m)                      (damping ratio zeta, eq. 13)
        with m_eff = m_p / 2 (rigid-rigid), m_p (rigid-static), m_f m_p / (m_f + m_p)
        (fluid-rigid), m_f (fluid-static); the fluid kinds' dashpots use m = m_f, the solid
        kinds' tangential dashpots m = m_p. contact_steps defaults to steps_per_contact, so
        the contact bound (contact_dt_bound) is no tighter than dt_s: a scene built with
        defaults runs at the fluid's own substep."""
        m_f = check_positive("fluid_particle_mass_kg", fluid_particle_mass_kg)
        m_p = check_positive("rigid_particle_mass_kg", rigid_particle_mass_kg)
        dt = check_positive("dt_s", dt_s)
        steps = check_number("steps_per_contact", steps_per_contact, MIN_STEPS_PER_CONTACT,
                             1.0e4)
        span = steps if contact_steps is None else check_number(
            "contact_steps", contact_steps, 1.0, 1.0e4)
        zs = check_number("solid_zeta", solid_zeta, 0.0, 1.0, hi_open=True)
        zf = check_number("fluid_zeta", fluid_zeta, 0.0, 1.0, hi_open=True)
        mu = check_number("friction", friction, 0.0)
        k = lambda m: m * (math.pi / (span * dt)) ** 2  # noqa: E731
        eta = lambda kk, m, z: 2 * z * math.sqrt(kk * m)  # noqa: E731
        k_rr, k_rs, k_fr, k_fs = k(0.5 * m_p), k(m_p), k(m_f * m_p / (m_f + m_p)), k(m_f)
        return cls(rigid_rigid=ContactParams(k_rr, eta(k_rr, 0.5 * m_p, zs), mu,
                                             eta(k_rr, m_p, zs)),
                   rigid_static=ContactParams(k_rs, eta(k_rs, m_p, zs), mu, eta(k_rs, m_p, zs)),
                   fluid_rigid=ContactParams(k_fr, eta(k_fr, m_f, zf)),
                   fluid_static=ContactParams(k_fs, eta(k_fs, m_f, zf)),
                   steps_per_contact=steps)


def contact_dt_bound(k, eta, m_eff, steps):
    """Largest substep that resolves a contact of spring k, dashpot eta, mass m_eff in
    `steps` steps: t_c = pi / sqrt(k/m - (eta/2m)^2) (validation.md), and explicit damping
    stays stable (dt < m/eta)."""
    omega2 = k / m_eff - (eta / (2 * m_eff)) ** 2
    t_c = math.pi / math.sqrt(k / m_eff) if omega2 <= 0 else math.pi / math.sqrt(omega2)
    bound = t_c / steps
    if eta > 0:
        bound = min(bound, m_eff / eta)
    return bound


# --- world-level rigid state ---------------------------------------------------------------
# The dynamic grid's cell in rigid particle diameters. The paper (section 4) takes one: a
# contact query (reach one diameter) then visits 3 x 3 x 3 buckets for ~1 candidate each;
# at two it visits 2 x 2 x 2 for ~8 (mostly of the particle's own body, turned away by one
# integer compare), and the bucket lookups are what costs: settled S4, dem_rigid's R part
# 5.2-5.5 -> 2.2-2.4 ms on the 2-core CPU (three diameters: 2.4-2.5; docs/results.md).
DYNAMIC_CELL_DIAMETERS = 2.0


class RigidState:
    """The rigid Model: what the rigid systems read and never write (contact constants,
    grid cells and hash constants, the static bodies' bounds and near-cell masks). The world
    rebuilds it when bodies or static bodies change (World._rigid_changed) and between
    substeps (systems/rigidgrid.py refresh_model); every per-step product of a system is a
    declared table column (active_particle, body_pair, rigid_sorted, ...)."""

    def __init__(self, dem: DemParams, fluid_radius_m: float):
        self.dem = dem
        self.culling = True
        self.fluid_radius_m = float(fluid_radius_m)
        self.dyn_cell_m = DYNAMIC_CELL_DIAMETERS * 2.0 * self.fluid_radius_m
        self.static_cell_m = 2.0 * self.fluid_radius_m
        self.static_dirty = True
        self.static_lo = np.zeros((0, 3), np.float32)
        self.static_hi = np.zeros((0, 3), np.float32)
        self.rigid_radius_max_m = 0.0
        self.static_radius_max_m = 0.0
        self.packed = None
        self.dyn_hash_f = self.static_hash_f = np.array([1.0], np.float32)
        self.dyn_hash_i = self.static_hash_i = np.array([63], np.int64)
        self.dyn_hash_for = None  # (rigid particles, cell) the dynamic hash was made for
        self.near_static = np.zeros(1, np.uint8)  # fluid-grid cells within reach of static
        self.near_static_h = np.zeros(1, np.uint8)  # ... within h (boundary particles)
        # the rigid-static search's gate: hashed cells near static particles (rigidgrid.
        # near_static_marks), its [1/cell] and [slots - 1], and the reach it was made for
        self.static_marks = np.zeros(2, np.uint32)  # 64 bits
        self.static_marks_f = np.array([1.0], np.float32)
        self.static_marks_i = np.array([63], np.int64)
        self.static_marks_for = None
        # the static particles within h of the fluid by fluid-grid cell (rigidgrid.
        # bin_static_by_fluid_cell): the boundary passes' static queries
        self.fluid_static_start = np.zeros(1, np.int32)
        self.fluid_static_x = np.zeros((0, 3), np.float32)
        self.fluid_static_radius_m = np.zeros(0, np.float32)
        # ... and (start, x, radius_m) of those within h of the world, for fluid off the grid
        self.fluid_static_wide = (np.zeros(1, np.int32), np.zeros((0, 3), np.float32),
                                  np.zeros(0, np.float32))
        self.dt_bound_s = (math.inf, math.inf)  # (without fluid, with fluid)

    def add_rigid_radius(self, radius_m):
        """A body of particles of radius_m joins: the largest rigid radius and the dynamic
        grid's cell (DYNAMIC_CELL_DIAMETERS of its diameter) follow it."""
        self.rigid_radius_max_m = max(self.rigid_radius_max_m, radius_m)
        self.dyn_cell_m = DYNAMIC_CELL_DIAMETERS * 2.0 * self.rigid_radius_max_m


class RigidCounters:
    """Per-stage body and particle counts, kept by a diagnostics pass after each substep
    (`count`, a loop.post_substep hook) from the broad phase's declared products, when the
    broad phase ran on the CPU (on CUDA they would cost a copy per step: rigid_stats reads
    the last step's flags instead)."""

    STAGES = ("broad_phase", "narrow_phase")

    def __init__(self):
        self.reset()

    def reset(self):
        # stage -> [calls, bodies last, particles last, bodies total, particles total]
        self.stages = {s: [0, 0, 0, 0, 0] for s in self.STAGES}
        self.narrow_steps = np.zeros(0, np.int64)  # per body row: substeps narrow-phased
        self.flag_counts = (0, 0, 0)
        self.pairs = 0

    def count_stage(self, stage, bodies, particles):
        c = self.stages[stage]
        c[0] += 1
        c[1], c[2] = bodies, particles
        c[3] += bodies
        c[4] += particles

    def count(self, world, dt_s=None):
        sched = world.scheduler
        if sched.device_of.get("broad_phase") != "cpu":
            return
        body = world.tables["body"]
        flags = body.host("flags")
        npart = len(world.tables["active_particle"])
        self.count_stage("broad_phase", len(body), len(world.tables["rigid_particle"]))
        self.count_stage("narrow_phase", len(world.tables["active_body"]), npart)
        if len(self.narrow_steps) != len(body):  # bodies joined or left: counted anew
            self.narrow_steps = np.zeros(len(body), np.int64)
        self.narrow_steps[flags != 0] += 1
        self.flag_counts = (int(np.count_nonzero(flags & BODY_F)),
                            int(np.count_nonzero(flags & BODY_R)),
                            int(np.count_nonzero(flags & BODY_S)))
        self.pairs = len(world.tables["body_pair"])


def rigid_stats(world) -> dict:
    """Per-stage body and particle counts (last step and mean per step) for world_stats.
    With the broad phase on CUDA the counters are not kept per step (that would cost a copy
    per step): the last step's flags and per-body pair counts are read back here (on request)
    and the means are NaN."""
    r, counters = world.rigid, world.rigid_counters
    if world.scheduler.device_of.get("broad_phase") == "cuda":
        return _rigid_stats_from_flags(world)
    out = {"bodies": len(world.tables["body"]),
           "rigid_particles": len(world.tables["rigid_particle"]),
           "static_particles": len(world.tables["static_particle"]),
           "culling": r.culling, "broad_phase_pairs": counters.pairs,
           "flagged_fluid": counters.flag_counts[0], "flagged_body": counters.flag_counts[1],
           "flagged_static": counters.flag_counts[2]}
    for stage, (calls, nb, npart, tb, tp) in counters.stages.items():
        out[f"{stage}_bodies"] = nb
        out[f"{stage}_particles"] = npart
        out[f"{stage}_bodies_mean"] = tb / calls if calls else 0.0
        out[f"{stage}_particles_mean"] = tp / calls if calls else 0.0
    out["culled_bodies"] = out["bodies"] - out["narrow_phase_bodies"]
    out["culled_particles"] = out["rigid_particles"] - out["narrow_phase_particles"]
    return out


PAIR_TOTAL_CUDA = cuda_path("broadphase_cuda", "pair_total")  # numba.cuda on first call


def _rigid_stats_from_flags(world):
    body, nan = world.tables["body"], float("nan")
    flags = body.host("flags") if len(body) else np.zeros(0, np.int32)
    counts = body.host("particle_count") if len(body) else np.zeros(0, np.int32)
    active = flags != 0
    out = {"bodies": len(body), "rigid_particles": len(world.tables["rigid_particle"]),
           "static_particles": len(world.tables["static_particle"]),
           "culling": world.rigid.culling,
           "broad_phase_pairs": PAIR_TOTAL_CUDA.launcher()(world.cuda, len(body)),
           "flagged_fluid": int(np.count_nonzero(flags & BODY_F)),
           "flagged_body": int(np.count_nonzero(flags & BODY_R)),
           "flagged_static": int(np.count_nonzero(flags & BODY_S))}
    last = {"broad_phase": (len(body), out["rigid_particles"]),
            "narrow_phase": (int(active.sum()), int(counts[active].sum()))}
    for stage in RigidCounters.STAGES:
        nb, npart = last.get(stage, (nan, nan))
        out[f"{stage}_bodies"], out[f"{stage}_particles"] = nb, npart
        out[f"{stage}_bodies_mean"] = out[f"{stage}_particles_mean"] = nan
    out["culled_bodies"] = out["bodies"] - out["narrow_phase_bodies"]
    out["culled_particles"] = out["rigid_particles"] - out["narrow_phase_particles"]
    return out
