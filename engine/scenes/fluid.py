"""Fluid-only scenes: the Koshizuka & Oka dam break, a resting column, a benchmark block."""
import math

import numpy as np

from ..errors import SceneError
from ..params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from ..rigid import check_positive
from ..world import World
from . import scene

# Koshizuka & Oka 1996 (validation.md): column L wide, 2L high, tank 4L long.
KO_L_M = 0.146


def lattice_block(lo_m, counts, spacing_m):
    """Particle centres of a block of counts=(nx, ny, nz) at spacing, lower corner lo_m."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), -1)
    return np.asarray(lo_m, np.float64) + (idx.reshape(-1, 3) + 0.5) * spacing_m


def jittered(x, spacing_m, jitter_spacings, seed):
    """x with each coordinate moved by up to jitter_spacings spacings (uniform, from
    `seed`): another realization of a seeded lattice, for studies of chaotic outcomes (a
    surge's tip, a settled packing, a resting angle), whose one run is one draw
    (docs/physics.md, rounding and reproducibility)."""
    if jitter_spacings <= 0:
        return x
    rng = np.random.default_rng(seed)
    return x + rng.uniform(-jitter_spacings, jitter_spacings, x.shape) * spacing_m


def _wall_params(spacing_m, sound_speed_m_s):
    """Penalty walls stiff enough that the bottom layer of a 2L column sinks < 10% spacing."""
    k = max(1.0e6, 50.0 * sound_speed_m_s ** 2 / spacing_m)
    return dict(wall_stiffness_1_s2=k, wall_damping_1_s=math.sqrt(k))


@scene("dam-break")
def dam_break(L_m=KO_L_M, resolution=16, depth_m=0.5 * KO_L_M, tank_length_m=4 * KO_L_M,
              depth_cells=None, backend=None, viscosity_pa_s=0.05, wall_viscosity_pa_s=None,
              jitter_spacings=0.0, seed=0, **solver):
    """Water column L wide and 2L high against the left wall of a tank tank_length_m long
    (Koshizuka & Oka: 4 L, the front reaches its end at T ~ 3.4), 3 L high and depth_m deep
    (round(depth_m / spacing) particles across it, so the depth stays in metres as the
    resolution changes). The tank faces are a no-slip boundary condition (sph.py: mirror
    images across each face, moving at minus the fluid's velocity) with wall_viscosity_pa_s,
    by default the fluid's own viscosity (docs/physics.md, dam break). depth_cells, where
    given, sets the depth in particles instead (tiny test worlds). jitter_spacings moves each
    seeded particle by up to that many spacings per axis (uniform, from `seed`): the surge's
    tip breaks up chaotically, so a study of its front runs an ensemble (bench validate)."""
    if resolution < 4:
        raise SceneError("dam-break needs resolution >= 4")
    s = L_m / resolution
    depth_cells = round(depth_m / s) if depth_cells is None else depth_cells
    if depth_cells < 2 or tank_length_m < 2 * L_m:
        raise SceneError(f"dam-break needs depth_m >= 2 spacings ({2 * s:.4g} m) and "
                         f"tank_length_m >= 2 L ({2 * L_m:.4g} m)")
    mat = FluidMaterial.water(s, 2 * L_m, viscosity_pa_s=viscosity_pa_s)
    box = BoxContainer((0.0, 0.0, 0.0), (tank_length_m, 3 * L_m, depth_cells * s),
                       wall_viscosity_pa_s=wall_viscosity_pa_s,
                       **_wall_params(s, mat.sound_speed_m_s))
    world = World(WorldParams(mat, box, SolverParams(**solver)), backend=backend)
    x = lattice_block((0.0, 0.0, 0.0), (resolution, 2 * resolution, depth_cells), s)
    world.add_fluid_block(jittered(x, s, jitter_spacings, seed))
    world.scene_info = {"name": "dam-break", "L_m": L_m, "spacing_m": s,
                        "depth_m": depth_cells * s, "tank_length_m": tank_length_m}
    return world


@scene("column")
def resting_column(height_m=0.1, resolution=20, width_cells=8, backend=None,
                   viscosity_pa_s=1.0, gravity_ramp_s=0.3, jitter_spacings=0.0, seed=0,
                   **solver):
    """A column of water at rest filling a narrow tank (hydrostatic case of validation.md).
    Gravity ramps in over gravity_ramp_s (validation.md: else the column rings). The
    viscosity damps the seeded cubic lattice's rearrangement under load, the start-up motion
    of this numerical state, not of water: 1 Pa s is Monaghan's artificial viscosity
    nu = alpha h c / 10 at alpha ~ 0.07 (the usual 0.01..0.1) for the defaults' h and c;
    with 0.2 Pa s the rearrangement churns the column (RMS 0.4-0.8 sqrt(g H) for seconds,
    docs/physics.md). jitter_spacings, seed: another realization of the lattice (jittered):
    how the packing settles is chaotic."""
    s = height_m / resolution
    mat = FluidMaterial.water(s, height_m, viscosity_pa_s=viscosity_pa_s)
    w = width_cells * s
    box = BoxContainer((0.0, 0.0, 0.0), (w, 2 * height_m, w), **_wall_params(s, mat.sound_speed_m_s))
    world = World(WorldParams(mat, box, SolverParams(gravity_ramp_s=gravity_ramp_s, **solver)),
                  backend=backend)
    x = lattice_block((0.0, 0.0, 0.0), (width_cells, resolution, width_cells), s)
    world.add_fluid_block(jittered(x, s, jitter_spacings, seed))
    world.scene_info = {"name": "column", "height_m": height_m, "spacing_m": s}
    return world


@scene("fluid-block")
def fluid_block(particles=65536, spacing_m=0.01, h_over_spacing=2.0, backend=None,
                tank_height_m=None, **solver):
    """A cube of exactly `particles` fluid particles at spacing h/2 collapsing in a tank twice
    as wide (the fluid benchmark: about 33 neighbours per particle): an n x n x m block, the
    last slab partly filled where `particles` is not n * n * m. h_over_spacing near 1 is
    Warp's example_sph layout (`hetflow bench peer`). tank_height_m: the tank's height
    (default twice the block's), e.g. room for bodies stacked above the fluid."""
    s = spacing_m
    counts = block_counts(particles)
    size = np.array(counts) * s
    mat = FluidMaterial.water(s, size[1], h_over_spacing=h_over_spacing)
    tank = 2.0 * size
    if tank_height_m is not None:
        tank[1] = check_positive("tank_height_m", tank_height_m)
        if tank[1] < size[1]:
            raise SceneError(f"fluid-block: tank_height_m {tank_height_m} is below the "
                             f"block's height {size[1]:.4g} m")
    box = BoxContainer((0.0, 0.0, 0.0), tuple(tank), **_wall_params(s, mat.sound_speed_m_s))
    world = World(WorldParams(mat, box, SolverParams(**solver)), backend=backend)
    block = lattice_block((0.0, 0.0, 0.0), counts, s)
    world.add_fluid_block(block[np.lexsort(block.T)][:particles])  # z-major: the last z slab
    world.scene_info = {"name": "fluid-block", "spacing_m": s}
    return world


def block_counts(particles):
    """fluid_block's lattice for `particles`: (n, n, m) cells, the last z slab partly full."""
    n = max(2, round(particles ** (1 / 3)))
    return n, n, max(1, math.ceil(particles / (n * n)))
