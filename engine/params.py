"""Frozen parameter sets with SI units in every name. Validation happens at construction:
a bad value raises ParameterError naming the field, and nothing is clamped.

The checks here (`check_number`, `check_int`, `check_vec3`, `check_points`) are the ones every
public entry point uses: a number is an int/float or a numpy integer/floating scalar (never a
bool, a string or None), finite, inside its declared range and representable in float32 (the
kernels' precision): beyond float32's max it would become inf, below its smallest normal 0."""
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError, SizeLimitError

FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_TINY = float(np.finfo(np.float32).tiny)  # smallest normal float32
# Lengths a fluid may be seeded at (spacing, smoothing length): below a micrometre the
# kernel normalisations (h^-9) leave float64; above 10 km nothing fits a float32 world.
LENGTH_RANGE_M = (1.0e-6, 1.0e4)
# h / spacing above this means thousands of neighbours per particle (and lattice sums of
# (2 h/s)^3 terms at set-up): refused instead of hanging. 2 is usual (about 33 neighbours).
MAX_H_OVER_SPACING = 8.0


def _is_number(value):
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


def _range_text(lo, hi, lo_open, hi_open):
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts)


def check_number(name, value, lo=None, hi=None, *, lo_open=False, hi_open=False,
                 float32=True) -> float:
    """`value` as a float, or ParameterError naming `name`: not a real number (bool, str,
    None...), not finite, outside [lo, hi] (open ends with lo_open / hi_open), or (float32)
    beyond float32's range or so small and non-zero that float32 would flush it to 0."""
    rng = _range_text(lo, hi, lo_open, hi_open)
    want = f"a finite number{' ' + rng if rng else ''}"
    if not _is_number(value):
        raise ParameterError(f"{name} must be {want}, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be {want}, got {value!r}")
    if float32 and (abs(v) > FLOAT32_MAX or 0 < abs(v) < FLOAT32_TINY):
        raise ParameterError(f"{name} = {value!r} is outside float32's range (the kernels' "
                             f"precision: magnitudes {FLOAT32_TINY:.3g}..{FLOAT32_MAX:.3g}, or 0)")
    if (lo is not None and (v < lo or (lo_open and v == lo))) or \
            (hi is not None and (v > hi or (hi_open and v == hi))):
        raise ParameterError(f"{name} must be {want}, got {value!r}")
    return v


def check_int(name, value, lo=None, hi=None) -> int:
    """`value` as an int (Python or numpy integer, not bool, not a float) in [lo, hi]."""
    rng = _range_text(lo, hi, False, False)
    want = f"an integer{' ' + rng if rng else ''}"
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be {want}, got {type(value).__name__} {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ParameterError(f"{name} must be {want}, got {v}")
    return v


def check_bool(name, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be True or False, got {type(value).__name__} "
                             f"{value!r}")
    return bool(value)


def check_vec3(name, value, lo=None, hi=None) -> tuple:
    """Three finite float32-representable numbers (a tuple, list or (3,) array)."""
    if not _is_triple(value):
        raise ParameterError(f"{name} must be three finite numbers, got {value!r}")
    return tuple(check_number(f"{name}[{k}]", c, lo, hi) for k, c in enumerate(value))


def _is_triple(value):
    if isinstance(value, (str, bytes, dict, set)):
        return False
    try:
        return len(value) == 3
    except TypeError:  # no length (a number, a 0-d array)
        return False


def check_points(name, value, *, allow_empty=False, limit=FLOAT32_MAX) -> np.ndarray:
    """An (N, 3) float64 array of finite numbers within float32's range from any array-like;
    ragged, string, object, boolean or complex input, or the wrong shape, is a
    ParameterError naming `name` (non-finite rows are left for the caller, who names the
    row as a NonFiniteStateError)."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nested sequences
        raise ParameterError(f"{name} must be an (N, 3) array of numbers; it cannot be read "
                             f"as one ({exc})") from None
    if a.dtype.kind not in "iuf":
        raise ParameterError(f"{name} must be an (N, 3) array of real numbers, got dtype "
                             f"{a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3 or (len(a) == 0 and not allow_empty):
        raise ParameterError(f"{name} must have shape (N{'' if allow_empty else '>0'}, 3), "
                             f"got {a.shape}")
    a = a.astype(np.float64)
    with np.errstate(invalid="ignore"):
        over = np.abs(a) > limit
    if over.any():
        row = int(np.argmax(over.any(axis=1)))
        raise ParameterError(f"{name} row {row} = {a[row]} is beyond float32's range "
                             f"(|x| <= {limit:.3g}): it would become inf")
    return a


def check_size(what, count, per_item_bytes, limit_bytes) -> int:
    """SizeLimitError, before anything is allocated, when count items of per_item_bytes
    exceed limit_bytes. Returns the estimate in bytes."""
    return check_bytes(f"{what}: {float(count):.3g} items", float(count) * per_item_bytes,
                       limit_bytes)


def check_bytes(what, need_bytes, limit_bytes) -> int:
    """SizeLimitError when a planned allocation of need_bytes exceeds limit_bytes."""
    need = float(need_bytes)
    if not need <= limit_bytes:
        raise SizeLimitError(f"{what} would need about {need / 2**30:.3g} GiB, over the limit "
                             f"of {limit_bytes / 2**30:.3g} GiB; ask for less, or raise "
                             f"HETFLOW_MAX_MEMORY_BYTES")
    return int(need)


def _positive(owner, **values):
    for name, value in values.items():
        check_number(f"{owner}.{name}", value, 0.0, lo_open=True)


def _non_negative(owner, **values):
    for name, value in values.items():
        check_number(f"{owner}.{name}", value, 0.0)


def _vec3(owner, name, value):
    return check_vec3(f"{owner}.{name}", value)


@dataclass(frozen=True)
class FluidMaterial:
    """One fluid per world (Müller et al. 2003; paper section 3.1).

    stiffness_m2_s2 is k of eq. 9, p = k(rho - rho0); it is the squared sound speed c^2.
    particle_spacing_m is the spacing the fluid is seeded at; h must exceed it.
    tension_scale multiplies eq. 9 where rho < rho0: 0 (default) drops the negative pressure
    that makes free-surface particles clump (the tensile instability), 1 keeps eq. 9 as is.
    """
    rest_density_kg_m3: float = 1000.0
    stiffness_m2_s2: float = 400.0
    viscosity_pa_s: float = 0.01
    particle_mass_kg: float = 1.25e-4
    smoothing_length_m: float = 0.01
    particle_spacing_m: float = 0.005
    tension_scale: float = 0.0

    def __post_init__(self):
        own = "FluidMaterial"
        _store(self, own, "rest_density_kg_m3", 0.0, lo_open=True)
        _store(self, own, "stiffness_m2_s2", 0.0, lo_open=True)
        _store(self, own, "viscosity_pa_s", 0.0)
        _store(self, own, "particle_mass_kg", 0.0, lo_open=True)
        _store(self, own, "smoothing_length_m", *LENGTH_RANGE_M)
        _store(self, own, "particle_spacing_m", *LENGTH_RANGE_M)
        _store(self, own, "tension_scale", 0.0, 1.0)
        h, s = self.smoothing_length_m, self.particle_spacing_m
        if h <= s:
            raise ParameterError(
                f"FluidMaterial.smoothing_length_m ({h}) must be larger than "
                f"particle_spacing_m ({s}); use h = 2 x spacing for about 33 neighbours")
        if h > MAX_H_OVER_SPACING * s:
            raise ParameterError(
                f"FluidMaterial.smoothing_length_m ({h}) is {h / s:.3g} x particle_spacing_m "
                f"({s}), over {MAX_H_OVER_SPACING:g}: about {4.19 * (h / s) ** 3:.3g} "
                "neighbours per particle; use h = 2 x spacing for about 33 neighbours")

    @property
    def sound_speed_m_s(self) -> float:
        return math.sqrt(self.stiffness_m2_s2)

    @classmethod
    def water(cls, spacing_m: float, height_scale_m: float, *, viscosity_pa_s: float = 0.05,
              mach: float = 0.1, h_over_spacing: float = 2.0):
        """Water seeded at `spacing_m` for a flow of height scale H: c = sqrt(2 g H) / mach,
        so density errors stay near mach^2 (validation.md, compressibility); the particle mass
        puts the seeded cubic lattice at rest density."""
        own = "FluidMaterial.water"
        spacing_m = check_number(f"{own} spacing_m", spacing_m, *LENGTH_RANGE_M)
        height_scale_m = check_number(f"{own} height_scale_m", height_scale_m,
                                      *LENGTH_RANGE_M)
        viscosity_pa_s = check_number(f"{own} viscosity_pa_s", viscosity_pa_s, 0.0)
        mach = check_number(f"{own} mach", mach, 0.0, 1.0, lo_open=True)
        h_over_spacing = check_number(f"{own} h_over_spacing", h_over_spacing, 1.0,
                                      MAX_H_OVER_SPACING, lo_open=True)
        c = math.sqrt(2.0 * 9.81 * height_scale_m) / mach
        rho0 = 1000.0
        h = h_over_spacing * spacing_m
        return cls(rest_density_kg_m3=rho0, stiffness_m2_s2=c * c, viscosity_pa_s=viscosity_pa_s,
                   particle_mass_kg=rho0 / lattice_poly6_sum(spacing_m, h),
                   smoothing_length_m=h_over_spacing * spacing_m, particle_spacing_m=spacing_m)


def lattice_poly6_sum(spacing_m, h_m):
    """sum_j W_poly6(|x_i - x_j|, h) over a cubic lattice of the given spacing (i interior).
    Particle mass rho0 / this sum makes the seeded lattice sit exactly at rest density."""
    ratio = h_m / spacing_m
    if not 0 < ratio <= MAX_H_OVER_SPACING:
        raise ParameterError(f"lattice_poly6_sum: h / spacing = {ratio:.3g} must be in "
                             f"(0, {MAX_H_OVER_SPACING:g}]")
    n = int(math.ceil(ratio))
    i = np.arange(-n, n + 1, dtype=np.float64)
    k2 = (i[:, None, None] ** 2 + i[None, :, None] ** 2 + i[None, None, :] ** 2).ravel()
    u = 1.0 - k2 / ratio ** 2  # (h^2 - r^2) / h^2
    total = float(np.sum(u[u > 0] ** 3))
    return total * 315.0 / (64.0 * math.pi * h_m ** 3)


def _store(obj, owner, name, lo=None, hi=None, **kw):
    """Validate a number field of a frozen dataclass and store it as a float."""
    object.__setattr__(obj, name, check_number(f"{owner}.{name}", getattr(obj, name), lo, hi,
                                               **kw))


def _store_int(obj, owner, name, lo, hi):
    object.__setattr__(obj, name, check_int(f"{owner}.{name}", getattr(obj, name), lo, hi))


@dataclass(frozen=True)
class BoxContainer:
    """Axis-aligned tank with penalty walls (until static bodies shape containers).
    The faces are mirror planes for the fluid (systems/sph.py: each particle within h of a
    face sees its neighbours' mirror images), with wall_viscosity_pa_s (default: the fluid's)
    in their no-slip term; the penalty force per unit mass wall_stiffness_1_s2 * depth -
    wall_damping_1_s * v_normal backs them up.
    rigid_walls=True: the six faces hold the rigid bodies too (each body particle meets a
    face plane as a DEM rigid-static contact, systems/dem.py wall_at). On by default, so a
    body cannot leave the world through a face, nor start outside it (check_holds); a scene
    whose bodies live outside the fluid's box (the paper scenes stack them around the tank)
    turns it off and holds them itself.
    world_min_m / world_max_m: the world's bounds (both or neither; default the container's
    faces pushed out by the smoothing length). A body whose centre, or a fluid particle
    that gets outside them is reported (engine/bounds.py): on_leave_world "event" (a
    left_world event) or "error" (EntityLeftWorldError)."""
    min_m: tuple = (0.0, 0.0, 0.0)
    max_m: tuple = (1.0, 1.0, 1.0)
    wall_stiffness_1_s2: float = 2.0e5
    wall_damping_1_s: float = 200.0
    wall_viscosity_pa_s: float = None
    rigid_walls: bool = True
    world_min_m: tuple = None
    world_max_m: tuple = None
    on_leave_world: str = "event"

    def __post_init__(self):
        own = "BoxContainer"
        lo, hi = _vec3(own, "min_m", self.min_m), _vec3(own, "max_m", self.max_m)
        object.__setattr__(self, "min_m", lo)
        object.__setattr__(self, "max_m", hi)
        if not all(h > l for l, h in zip(lo, hi)):
            raise ParameterError(f"BoxContainer.max_m {hi} must exceed min_m {lo} on every axis")
        _store(self, own, "wall_stiffness_1_s2", 0.0, lo_open=True)
        _store(self, own, "wall_damping_1_s", 0.0)
        if self.wall_viscosity_pa_s is not None:
            _store(self, own, "wall_viscosity_pa_s", 0.0)
        object.__setattr__(self, "rigid_walls", check_bool(f"{own}.rigid_walls",
                                                           self.rigid_walls))
        self._world_bounds(own)

    def check_holds(self, points_m, what):
        """ParameterError naming `what` if a face holds bodies (rigid_walls) and a point of
        points_m (n, 3: a body's particles) lies outside the box: the wall contacts of
        systems/dem.py would throw it in (a penalty as deep as it is out), or hold it out."""
        if not self.rigid_walls:
            return
        pts = np.asarray(points_m, np.float64).reshape(-1, 3)
        out = ~((pts >= self.min_m) & (pts <= self.max_m)).all(axis=1)
        if out.any():
            p = pts[np.argmax(out)]
            raise ParameterError(
                f"{what}: its particle at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g}) m lies outside "
                f"the container {self.min_m}..{self.max_m} m, whose faces hold bodies "
                f"(BoxContainer.rigid_walls=True); place it inside, or set rigid_walls=False "
                f"and hold it with static bodies")

    def _world_bounds(self, own):
        if (self.world_min_m is None) != (self.world_max_m is None):
            raise ParameterError(f"{own}.world_min_m and world_max_m are set together "
                                 f"(got {self.world_min_m!r} and {self.world_max_m!r})")
        if self.world_min_m is not None:
            lo = _vec3(own, "world_min_m", self.world_min_m)
            hi = _vec3(own, "world_max_m", self.world_max_m)
            if not all(h > l for l, h in zip(lo, hi)):
                raise ParameterError(f"{own}.world_max_m {hi} must exceed world_min_m {lo} "
                                     "on every axis")
            object.__setattr__(self, "world_min_m", lo)
            object.__setattr__(self, "world_max_m", hi)
        if not (isinstance(self.on_leave_world, str) and
                self.on_leave_world in ("event", "error")):
            raise ParameterError(f"{own}.on_leave_world must be 'event' or 'error', got "
                                 f"{self.on_leave_world!r}")


@dataclass(frozen=True)
class SolverParams:
    """Time stepping. One frame is frame_dt_s, split into substeps no larger than the CFL bound
    dt <= cfl_lambda * h / (c + |v|max); more than max_substeps per frame is an error.
    gravity_ramp_s ramps gravity in linearly over the first seconds (hydrostatic start)."""
    frame_dt_s: float = 1.0 / 60.0
    cfl_lambda: float = 0.4
    max_substeps: int = 400
    gravity_m_s2: tuple = (0.0, -9.81, 0.0)
    gravity_ramp_s: float = 0.0
    max_catch_up_frames: int = 4
    speed_limit_m_s: float = 1.0e3
    check_finite_every: int = 1

    def __post_init__(self):
        own = "SolverParams"
        for name, (kind, lo, hi, lo_open, _, _) in SOLVER_FIELDS.items():
            value = getattr(self, name)
            if kind == "vec3":
                value = check_vec3(f"{own}.{name}", value, lo, hi)
            elif kind == "int":
                value = check_int(f"{own}.{name}", value, lo, hi)
            else:
                value = check_number(f"{own}.{name}", value, lo, hi, lo_open=lo_open)
            object.__setattr__(self, name, value)


# SolverParams' fields: (kind, min, max, min exclusive, unit, doc). The integer maxima keep a
# frame finite (more substeps than that: a CFLError says what to change instead). Scene
# options take the same fields (engine/scenes/schema.py).
SOLVER_FIELDS = {
    "frame_dt_s": ("float", 0.0, 1.0, True, "s", "one frame"),
    "cfl_lambda": ("float", 0.0, 1.0, True, "", "CFL number lambda"),
    "max_substeps": ("int", 1, 100_000, False, "", "substeps a frame may need"),
    "gravity_m_s2": ("vec3", -1.0e4, 1.0e4, False, "m/s^2", "gravity"),
    "gravity_ramp_s": ("float", 0.0, 1.0e4, False, "s", "gravity ramps in over this time"),
    "max_catch_up_frames": ("int", 1, 1_000, False, "", "frames one tick may run"),
    "speed_limit_m_s": ("float", 0.0, 1.0e6, True, "m/s", "faster is an error"),
    "check_finite_every": ("int", 1, 1_000_000, False, "frames",
                           "state checks every N frames (1: every frame)"),
}


@dataclass(frozen=True)
class WorldParams:
    fluid: FluidMaterial = field(default_factory=FluidMaterial)
    container: BoxContainer = field(default_factory=BoxContainer)
    solver: SolverParams = field(default_factory=SolverParams)

    def __post_init__(self):
        for name, kind in (("fluid", FluidMaterial), ("container", BoxContainer),
                           ("solver", SolverParams)):
            if not isinstance(getattr(self, name), kind):
                raise ParameterError(f"WorldParams.{name} must be a {kind.__name__}, got "
                                     f"{type(getattr(self, name)).__name__}")


def memory_limit_bytes() -> float:
    """The largest allocation a scene or entry point may plan: $HETFLOW_MAX_MEMORY_BYTES,
    else half of this machine's memory (8 GiB where that cannot be read)."""
    import os
    env = os.environ.get("HETFLOW_MAX_MEMORY_BYTES")
    if env is not None:
        try:
            value = float(env)
        except ValueError:
            value = math.nan
        return check_number("HETFLOW_MAX_MEMORY_BYTES", value, 1.0, float32=False)
    try:
        return 0.5 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return float(8 << 30)
