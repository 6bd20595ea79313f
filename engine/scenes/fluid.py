"""Fluid-only scenes: the Koshizuka & Oka dam break, a resting column, a benchmark block."""
import math

import numpy as np

from ..errors import SceneError
from ..params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from ..world import World
from . import scene

# Koshizuka & Oka 1996 (validation.md): column L wide, 2L high, tank 4L long.
KO_L_M = 0.146


def lattice_block(lo_m, counts, spacing_m):
    """Particle centres of a block of counts=(nx, ny, nz) at spacing, lower corner lo_m."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), -1)
    return np.asarray(lo_m, np.float64) + (idx.reshape(-1, 3) + 0.5) * spacing_m


def _wall_params(spacing_m, sound_speed_m_s):
    """Penalty walls stiff enough that the bottom layer of a 2L column sinks < 10% spacing."""
    k = max(1.0e6, 50.0 * sound_speed_m_s ** 2 / spacing_m)
    return dict(wall_stiffness_1_s2=k, wall_damping_1_s=math.sqrt(k))


@scene("dam-break")
def dam_break(L_m=KO_L_M, resolution=16, depth_cells=8, backend=None, viscosity_pa_s=0.05,
              wall_viscosity_pa_s=5.0, **solver):
    """Water column L wide and 2L high against the left wall of a 4L x 3L tank.
    wall_viscosity_pa_s is the no-slip friction of the tank walls (see docs/physics.md: with
    free-slip walls the surge front runs 10-28% ahead of Koshizuka & Oka at T = 1..2.5)."""
    if resolution < 4 or depth_cells < 2:
        raise SceneError("dam-break needs resolution >= 4 and depth_cells >= 2")
    s = L_m / resolution
    mat = FluidMaterial.water(s, 2 * L_m, viscosity_pa_s=viscosity_pa_s)
    depth = depth_cells * s
    box = BoxContainer((0.0, 0.0, 0.0), (4 * L_m, 3 * L_m, depth),
                       wall_viscosity_pa_s=wall_viscosity_pa_s,
                       **_wall_params(s, mat.sound_speed_m_s))
    world = World(WorldParams(mat, box, SolverParams(**solver)), backend=backend)
    world.add_fluid_block(lattice_block((0.0, 0.0, 0.0), (resolution, 2 * resolution,
                                                          depth_cells), s))
    world.scene_info = {"name": "dam-break", "L_m": L_m, "spacing_m": s}
    return world


@scene("column")
def resting_column(height_m=0.1, resolution=20, width_cells=8, backend=None,
                   viscosity_pa_s=0.2, gravity_ramp_s=0.2, **solver):
    """A column of water at rest filling a narrow tank (hydrostatic case of validation.md)."""
    s = height_m / resolution
    mat = FluidMaterial.water(s, height_m, viscosity_pa_s=viscosity_pa_s)
    w = width_cells * s
    box = BoxContainer((0.0, 0.0, 0.0), (w, 2 * height_m, w), **_wall_params(s, mat.sound_speed_m_s))
    world = World(WorldParams(mat, box, SolverParams(gravity_ramp_s=gravity_ramp_s, **solver)),
                  backend=backend)
    world.add_fluid_block(lattice_block((0.0, 0.0, 0.0), (width_cells, resolution, width_cells), s))
    world.scene_info = {"name": "column", "height_m": height_m, "spacing_m": s}
    return world


@scene("fluid-block")
def fluid_block(particles=65536, spacing_m=0.01, backend=None, **solver):
    """A cube of exactly `particles` fluid particles at spacing h/2 collapsing in a tank twice
    as wide (the fluid benchmark: about 33 neighbours per particle): an n x n x m block, the
    last slab partly filled where `particles` is not n * n * m."""
    n = max(2, round(particles ** (1 / 3)))
    counts = (n, n, max(1, math.ceil(particles / (n * n))))
    s = spacing_m
    height = counts[1] * s
    mat = FluidMaterial.water(s, height)
    size = np.array(counts) * s
    box = BoxContainer((0.0, 0.0, 0.0), tuple(2.0 * size), **_wall_params(s, mat.sound_speed_m_s))
    world = World(WorldParams(mat, box, SolverParams(**solver)), backend=backend)
    block = lattice_block((0.0, 0.0, 0.0), counts, s)
    world.add_fluid_block(block[np.lexsort(block.T)][:particles])  # z-major: the last z slab
    world.scene_info = {"name": "fluid-block", "spacing_m": s}
    return world
