"""Frozen parameter sets with SI units in every name. Validation happens at construction:
a bad value raises ParameterError naming the field, and nothing is clamped."""
import math
from dataclasses import dataclass, field

from .errors import ParameterError


def _positive(owner, **values):
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ParameterError(f"{owner}.{name} must be a finite number > 0, got {value!r}")


def _non_negative(owner, **values):
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ParameterError(f"{owner}.{name} must be a finite number >= 0, got {value!r}")


def _vec3(owner, name, value):
    if len(value) != 3 or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in value):
        raise ParameterError(f"{owner}.{name} must be three finite numbers, got {value!r}")
    return tuple(float(c) for c in value)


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
        _positive("FluidMaterial", rest_density_kg_m3=self.rest_density_kg_m3,
                  stiffness_m2_s2=self.stiffness_m2_s2, particle_mass_kg=self.particle_mass_kg,
                  smoothing_length_m=self.smoothing_length_m,
                  particle_spacing_m=self.particle_spacing_m)
        _non_negative("FluidMaterial", viscosity_pa_s=self.viscosity_pa_s)
        if not 0.0 <= self.tension_scale <= 1.0:
            raise ParameterError(
                f"FluidMaterial.tension_scale must be in [0, 1], got {self.tension_scale!r}")
        if self.smoothing_length_m <= self.particle_spacing_m:
            raise ParameterError(
                f"FluidMaterial.smoothing_length_m ({self.smoothing_length_m}) must be larger "
                f"than particle_spacing_m ({self.particle_spacing_m}); use h = 2 x spacing for "
                "about 33 neighbours")

    @property
    def sound_speed_m_s(self) -> float:
        return math.sqrt(self.stiffness_m2_s2)

    @classmethod
    def water(cls, spacing_m: float, height_scale_m: float, *, viscosity_pa_s: float = 0.05,
              mach: float = 0.1, h_over_spacing: float = 2.0):
        """Water seeded at `spacing_m` for a flow of height scale H: c = sqrt(2 g H) / mach,
        so density errors stay near mach^2 (validation.md, compressibility); the particle mass
        puts the seeded cubic lattice at rest density."""
        _positive("FluidMaterial.water", spacing_m=spacing_m, height_scale_m=height_scale_m,
                  mach=mach, h_over_spacing=h_over_spacing)
        c = math.sqrt(2.0 * 9.81 * height_scale_m) / mach
        rho0 = 1000.0
        h = h_over_spacing * spacing_m
        return cls(rest_density_kg_m3=rho0, stiffness_m2_s2=c * c, viscosity_pa_s=viscosity_pa_s,
                   particle_mass_kg=rho0 / lattice_poly6_sum(spacing_m, h),
                   smoothing_length_m=h_over_spacing * spacing_m, particle_spacing_m=spacing_m)


def lattice_poly6_sum(spacing_m, h_m):
    """sum_j W_poly6(|x_i - x_j|, h) over a cubic lattice of the given spacing (i interior).
    Particle mass rho0 / this sum makes the seeded lattice sit exactly at rest density."""
    n = int(math.ceil(h_m / spacing_m))
    total = 0.0
    for i in range(-n, n + 1):
        for j in range(-n, n + 1):
            for k in range(-n, n + 1):
                r2 = (i * i + j * j + k * k) * spacing_m ** 2
                if r2 < h_m * h_m:
                    total += (h_m * h_m - r2) ** 3
    return total * 315.0 / (64.0 * math.pi * h_m ** 9)


@dataclass(frozen=True)
class BoxContainer:
    """Axis-aligned tank with penalty walls (until static bodies shape containers).
    The faces act on the fluid as fluid at rest beyond them (systems/sph.py wall_terms), with
    wall_viscosity_pa_s (default: the fluid's) in the no-slip term; the penalty force per unit
    mass wall_stiffness_1_s2 * depth - wall_damping_1_s * v_normal backs them up.
    rigid_walls=True: the six faces hold the rigid bodies too (each body particle meets a
    face plane as a DEM rigid-static contact, systems/dem.py wall_at). On by default, so a
    body cannot leave the world through a face; a scene whose bodies live outside the fluid's
    box (the paper scenes stack them around the tank) turns it off and holds them itself."""
    min_m: tuple = (0.0, 0.0, 0.0)
    max_m: tuple = (1.0, 1.0, 1.0)
    wall_stiffness_1_s2: float = 2.0e5
    wall_damping_1_s: float = 200.0
    wall_viscosity_pa_s: float = None
    rigid_walls: bool = True

    def __post_init__(self):
        lo, hi = _vec3("BoxContainer", "min_m", self.min_m), _vec3("BoxContainer", "max_m", self.max_m)
        object.__setattr__(self, "min_m", lo)
        object.__setattr__(self, "max_m", hi)
        if not all(h > l for l, h in zip(lo, hi)):
            raise ParameterError(f"BoxContainer.max_m {hi} must exceed min_m {lo} on every axis")
        _positive("BoxContainer", wall_stiffness_1_s2=self.wall_stiffness_1_s2)
        _non_negative("BoxContainer", wall_damping_1_s=self.wall_damping_1_s)
        if self.wall_viscosity_pa_s is not None:
            _non_negative("BoxContainer", wall_viscosity_pa_s=self.wall_viscosity_pa_s)
        if not isinstance(self.rigid_walls, bool):
            raise ParameterError(f"BoxContainer.rigid_walls must be True or False, got "
                                 f"{self.rigid_walls!r}")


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
        object.__setattr__(self, "gravity_m_s2", _vec3("SolverParams", "gravity_m_s2",
                                                       self.gravity_m_s2))
        _positive("SolverParams", frame_dt_s=self.frame_dt_s, speed_limit_m_s=self.speed_limit_m_s)
        _non_negative("SolverParams", gravity_ramp_s=self.gravity_ramp_s)
        if not 0.0 < self.cfl_lambda <= 1.0:
            raise ParameterError(f"SolverParams.cfl_lambda must be in (0, 1], got {self.cfl_lambda}")
        for name in ("max_substeps", "max_catch_up_frames", "check_finite_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ParameterError(f"SolverParams.{name} must be an integer >= 1, got {value!r}")


@dataclass(frozen=True)
class WorldParams:
    fluid: FluidMaterial = field(default_factory=FluidMaterial)
    container: BoxContainer = field(default_factory=BoxContainer)
    solver: SolverParams = field(default_factory=SolverParams)
