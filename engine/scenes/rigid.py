"""Rigid-body scenes: a box dropped on a floor, a stack of three boxes, a floating box, and
the paper's benchmark scenes S1-S4 (Tables 1-3: 4096/8192 fluid particles, 200/400
teapots of 76 particles)."""
import inspect
import math

import numpy as np

from ..errors import SceneError
from ..params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from ..rigid import ContactParams, DemParams, box_shape, quat_about, quat_matrix, teapot_shape
from ..world import World
from . import scene
from .fluid import _wall_params, jittered, lattice_block

BOX_RADIUS_M = 0.01     # particle radius of the demo boxes (pitch 2 cm)
BOX_COUNTS = (4, 4, 4)  # 8 cm boxes of 64 particles
IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


def plate(lo_m, hi_m, pitch_m, y_m):
    """Particle centres of a horizontal plate at height y_m covering [lo, hi] in x and z."""
    xs = np.arange(lo_m[0], hi_m[0] + 0.5 * pitch_m, pitch_m)
    zs = np.arange(lo_m[1], hi_m[1] + 0.5 * pitch_m, pitch_m)
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    return np.stack([gx.ravel(), np.full(gx.size, y_m), gz.ravel()], 1)


def tank(lo_m, hi_m, pitch_m):
    """An open-top box of particles (floor and four walls): a container 'mesh'."""
    lo, hi = np.asarray(lo_m, float), np.asarray(hi_m, float)
    pts = [plate((lo[0], lo[2]), (hi[0], hi[2]), pitch_m, lo[1])]
    ys = np.arange(lo[1] + pitch_m, hi[1] + 0.5 * pitch_m, pitch_m)
    for axis, other in ((0, 2), (2, 0)):
        for side in (lo[axis], hi[axis]):
            os_ = np.arange(lo[other], hi[other] + 0.5 * pitch_m, pitch_m)
            g1, g2 = np.meshgrid(os_, ys, indexing="ij")
            p = np.empty((g1.size, 3))
            p[:, axis], p[:, other], p[:, 1] = side, g1.ravel(), g2.ravel()
            pts.append(p)
    return np.unique(np.round(np.vstack(pts), 9), axis=0)


def box_dem(radius_m=BOX_RADIUS_M, counts=BOX_COUNTS, density_kg_m3=1000.0, stiffness_n_m=1e4,
            zeta=0.5, friction=0.5):
    """Contact laws for the demo boxes: a per-particle damping ratio zeta."""
    m_p = density_kg_m3 * (2 * radius_m) ** 3
    eta = 2 * zeta * math.sqrt(stiffness_n_m * m_p)
    solid = ContactParams(stiffness_n_m, eta, friction, eta)
    return DemParams(rigid_rigid=solid, rigid_static=solid)


def _rigid_world(container, dem, backend, fluid=None, **solver):
    params = WorldParams(fluid or FluidMaterial(), container, SolverParams(**solver))
    return World(params, backend=backend, dem=dem)


def every_contact(backend=None, cells=(5, 3, 5)):
    """A few hundred particles with every rigid stage at work: a fluid block of `cells`
    at 1 cm, a box in it (F), two boxes touching each other on a static plate (R, S) and one
    far from everything (culled). The CUDA parity tests' world, and what tools/ptx_check.py
    launches to learn every kernel's argument types."""
    s = 0.01
    mat = FluidMaterial.water(s, 0.1, viscosity_pa_s=0.1)
    w = cells[0] * s
    box = BoxContainer((0, 0, 0), (3 * w, 8 * cells[1] * s, 3 * w), wall_stiffness_1_s2=4e6,
                       wall_damping_1_s=2e3, rigid_walls=False)  # the plate reaches past x
    r = s
    m_p = 500.0 * (2 * r) ** 3
    k = 1e4
    eta = 2 * 0.5 * math.sqrt(k * m_p)
    k_rf = 400.0 * mat.particle_mass_kg / 1e-3
    dem = DemParams(rigid_rigid=ContactParams(k, eta, 0.4, eta),
                    rigid_static=ContactParams(k, eta, 0.4, eta),
                    fluid_rigid=ContactParams(k_rf,
                                              2 * 0.5 * math.sqrt(k_rf * mat.particle_mass_kg)),
                    fluid_static=ContactParams(k_rf, 0.01))
    world = World(WorldParams(mat, box, SolverParams()), backend=backend, dem=dem)
    world.add_fluid_block(lattice_block((0, 0, 0), cells, s))
    shape = box_shape((2, 2, 2), r)
    top = cells[1] * s
    world.add_body(shape, (0.5 * w, top + 0.5 * r, 0.5 * w), velocity_m_s=(0, -0.1, 0),
                   angular_velocity_rad_s=(0.5, 0.2, 0.0), density_kg_m3=500.0)   # F
    world.add_static(plate((w + 0.05, 0.05), (w + 0.15, 0.15), 2 * r, 0.0), r)
    world.add_body(shape, (w + 0.1, 2.8 * r, 0.1), density_kg_m3=500.0)              # S, R
    world.add_body(shape, (w + 0.1 + 3.8 * r, 2.8 * r, 0.1), velocity_m_s=(-0.05, 0, 0),
                   density_kg_m3=500.0)                                               # S, R
    world.add_body(shape, (2.5 * w, 3 * top, 2.5 * w), density_kg_m3=500.0)          # culled
    return world


@scene("box-drop")
def box_drop(height_m=0.2, backend=None, zeta=0.5, **solver):
    """One 64-particle box dropped from height_m onto a static floor plate."""
    r = BOX_RADIUS_M
    world = _rigid_world(BoxContainer((0, -0.1, 0), (0.5, 0.5, 0.5)), box_dem(zeta=zeta),
                         backend, **solver)
    world.add_static(plate((0.1, 0.1), (0.4, 0.4), 2 * r, 0.0), r)
    world.add_body(box_shape(BOX_COUNTS, r), (0.25, height_m, 0.25))
    world.scene_info = {"name": "box-drop", "floor_top_m": r, "half_height_m": 4 * r}
    return world


@scene("box-stack")
def box_stack(backend=None, zeta=0.5, gap_m=0.002, **solver):
    """Three boxes stacked face to face on a floor plate, released at rest."""
    r = BOX_RADIUS_M
    world = _rigid_world(BoxContainer((0, -0.1, 0), (0.5, 0.6, 0.5)), box_dem(zeta=zeta),
                         backend, **solver)
    world.add_static(plate((0.1, 0.1), (0.4, 0.4), 2 * r, 0.0), r)
    shape = box_shape(BOX_COUNTS, r)
    side = BOX_COUNTS[1] * 2 * r
    for k in range(3):  # box particles sit over the floor's pockets: offset by r
        world.add_body(shape, (0.25 + r, r + 0.5 * side + k * (side + gap_m) + gap_m, 0.25 + r))
    world.scene_info = {"name": "box-stack", "side_m": side, "floor_top_m": r}
    return world


def _floating_tank(density_kg_m3, spacing_m, width_cells, depth_cells, viscosity_pa_s,
                   wall_viscosity_pa_s, backend, solver):
    """The floating scenes' world (no fluid or body yet): a width x 4 depth x width tank,
    water of that spacing and viscosity, and the contact recipe for a body of density_kg_m3
    made of particles at the fluid's spacing (no gap a fluid particle fits through)."""
    s = spacing_m
    depth = depth_cells * s
    mat = FluidMaterial.water(s, 2 * depth, viscosity_pa_s=viscosity_pa_s)
    w = width_cells * s
    box = BoxContainer((0, 0, 0), (w, 4 * depth, w), wall_viscosity_pa_s=wall_viscosity_pa_s,
                       **_wall_params(s, mat.sound_speed_m_s))
    m_p = density_kg_m3 * s ** 3
    k_rf = 400.0 * mat.particle_mass_kg / 1e-3  # ~400 N/m for 1 g fluid particles
    # the tank faces hold the box (rigid_walls): a contact of >= 10 of the fluid's CFL
    # substeps (as the paper scenes'), so the faces do not shorten the substep (a 1e4 N/m
    # face needed ~10x more substeps than the fluid)
    dt = 0.4 * mat.smoothing_length_m / mat.sound_speed_m_s
    k_rs = m_p * (math.pi / (10.5 * dt)) ** 2
    dem = DemParams(fluid_rigid=ContactParams(k_rf, math.sqrt(k_rf * mat.particle_mass_kg)),
                    rigid_static=ContactParams(k_rs, math.sqrt(k_rs * m_p)))  # zeta 0.5
    world = World(WorldParams(mat, box, SolverParams(**solver)), backend=backend, dem=dem)
    return world, mat


def _float_in_tank(world, s, counts, centre_m, orientation, density_kg_m3, width_cells,
                   depth_cells, jitter_spacings, seed):
    """The tank's fluid (width x depth x width at spacing s on the lattice, the part within a
    quarter spacing of the body removed, jittered) and the body, a box of `counts` particles
    at the fluid's spacing; returns its entity id."""
    fluid = lattice_block((0, 0, 0), (width_cells, depth_cells, width_cells), s)
    half = np.array(counts) * (0.5 * s)
    body_frame = (fluid - centre_m) @ quat_matrix(orientation)
    inside = np.all(np.abs(body_frame) < half + 0.25 * s, axis=1)
    world.add_fluid_block(jittered(fluid[~inside], s, jitter_spacings, seed))
    return world.add_body(box_shape(counts, 0.5 * s), centre_m, orientation=orientation,
                          density_kg_m3=density_kg_m3)


@scene("floating-box")
def floating_box(density_kg_m3=500.0, spacing_m=0.01, width_cells=16, depth_cells=10,
                 box_cells=8, viscosity_pa_s=0.5, wall_viscosity_pa_s=None, backend=None,
                 jitter_spacings=0.0, seed=0, **solver):
    """A box of box_cells^3 particles of density_kg_m3 placed on water in a tank; it floats
    at the Archimedes draft if lighter than water and sinks otherwise. wall_viscosity_pa_s is
    the no-slip friction of the tank faces (their mirror images, systems/sph.py) and of the
    body's boundary particles (systems/boundary.py); None: the fluid's own. (Until the faces
    were mirror planes the box's heave rang for seconds with the fluid's own and the scene
    used 5 Pa s; with them it settles within ~20 frames, docs/rigid.md.) jitter_spacings,
    seed: another realization of the fluid's lattice (ensembles, tools/bench_validate.py)."""
    s = spacing_m
    world, mat = _floating_tank(density_kg_m3, s, width_cells, depth_cells, viscosity_pa_s,
                                wall_viscosity_pa_s, backend, solver)
    depth, w = depth_cells * s, width_cells * s
    half = box_cells * (0.5 * s)
    # start with the bottom near the expected draft (so it settles quickly), on the fluid's
    # lattice (bottom at a whole number of spacings: the fluid layer under it sits one spacing
    # from its particles, as fluid neighbours do), and the fluid it displaces removed, so the
    # level around it stays `depth`. (Refilling the displaced volume on top raised the level
    # by draft A_box / A_free, and fluid closer than a spacing under the box is compressed:
    # either start launches the box into a heave oscillation that the fluid damps slowly.)
    draft = min(density_kg_m3 / mat.rest_density_kg_m3, 1.0) * 2 * half
    bottom = max(round((depth - draft) / s), 0) * s
    centre = np.array([0.5 * w, bottom + half, 0.5 * w])
    _float_in_tank(world, s, (box_cells,) * 3, centre, IDENTITY_Q,
                   density_kg_m3, width_cells, depth_cells, jitter_spacings, seed)
    world.scene_info = {"name": "floating-box", "spacing_m": s, "fluid_depth_m": depth,
                        "box_height_m": 2 * half, "density_ratio":
                        density_kg_m3 / mat.rest_density_kg_m3}
    return world


@scene("floating-plank")
def floating_plank(density_kg_m3=500.0, spacing_m=0.01, width_cells=10, depth_cells=7,
                   plank_cells=(4, 6, 2), tilt_deg=15.0, viscosity_pa_s=0.5,
                   wall_viscosity_pa_s=None, gravity_ramp_s=0.1, backend=None,
                   jitter_spacings=0.0, seed=0, **solver):
    """A plank of plank_cells particles (width, length, thickness along body x, y, z) of
    density_kg_m3 released on end in the floating-box tank: its long axis tilt_deg off the
    vertical (about the diagonal (1, 0, 1) / sqrt 2), centred at the upright draft, the fluid
    it displaces removed. Lighter than water and flat enough it capsizes and comes to rest
    lying flat (the metacentric criterion, tests/test_capsize.py). jitter_spacings, seed:
    another realization of the fluid's lattice (the rest angle is chaotic)."""
    s = spacing_m
    world, mat = _floating_tank(density_kg_m3, s, width_cells, depth_cells, viscosity_pa_s,
                                wall_viscosity_pa_s, backend,
                                dict(solver, gravity_ramp_s=gravity_ramp_s))
    dims = tuple(int(c) for c in plank_cells)
    q = quat_about((1.0, 0.0, 1.0), math.radians(tilt_deg))
    half = np.array(dims) * (0.5 * s)
    depth, w = depth_cells * s, width_cells * s
    draft = min(density_kg_m3 / mat.rest_density_kg_m3, 1.0) * 2 * half[1]
    reach = float(np.linalg.norm(half))  # above the floor in any pose
    centre = np.array([0.5 * w, max(depth - draft + half[1], reach), 0.5 * w])
    _float_in_tank(world, s, dims, centre, q, density_kg_m3, width_cells,
                   depth_cells, jitter_spacings, seed)
    world.scene_info = {"name": "floating-plank", "spacing_m": s, "fluid_depth_m": depth,
                        "plank_cells": dims, "density_ratio":
                        density_kg_m3 / mat.rest_density_kg_m3}
    return world


PAPER_SCENES = {"S1": (4096, 200), "S2": (4096, 400), "S3": (8192, 200), "S4": (8192, 400)}
TEAPOT_RADIUS_M = 0.006
FLOOR_RIM_M = 0.1  # static rim around the paper scenes' floor: bodies cannot roll off it


WORLD_TOP_M = 10.0  # the paper scenes' world ends this high above the floor


def paper_scene(fluid_particles, bodies, backend=None, spacing_m=0.01, seed=0, into_fluid=0.1,
                **solver):
    """Fluid (a block of fluid_particles at spacing_m) in a tank of static particles that
    holds a small part of the world (0.24 m of a 2.4 m floor with a 0.1 m rim), and `bodies` 76-particle
    teapots on random sites of a jittered lattice (pitch 0.16 m) around it, the lowest layer resting
    on the floor, the others in the air; a fraction `into_fluid` of them in a column above
    the fluid, the lowest four touching it at the start."""
    if fluid_particles < 8 or bodies < 1:
        raise SceneError("paper scene needs >= 8 fluid particles and >= 1 body")
    rng = np.random.default_rng(seed)
    s = spacing_m
    n = max(1, round(fluid_particles ** (1 / 3)))
    while n > 1 and fluid_particles % (n * n):
        n -= 1  # exact counts: 4096 = 16^3, 8192 = 16 x 32 x 16
    counts = (n, fluid_particles // (n * n), n)
    size = np.array(counts) * s
    mat = FluidMaterial.water(s, size[1])
    tank_w = 1.5 * size[0]
    world_w = 2.4
    c = 0.5 * world_w
    lo = np.array([c - 0.5 * tank_w, 0.0, c - 0.5 * tank_w])
    hi = np.array([c + 0.5 * tank_w, 2.0 * size[1], c + 0.5 * tank_w])
    rs = 0.5 * s  # tank particle radius
    # The container is the fluid's box (its grid is dense: cell h over the container), so it
    # does not hold the bodies, which stand around the tank: the world's floor plate and a rim
    # of static particles around it do (rigid_walls off; the layout is the paper's).
    floor_y = -rs - 0.02
    # the world is the floor plate's column (the bodies live there): leaving it is reported
    box = BoxContainer(tuple(lo - 2 * s), tuple(hi + [2 * s, 4 * size[1], 2 * s]),
                       rigid_walls=False, world_min_m=(-0.1, floor_y - 0.1, -0.1),
                       world_max_m=(world_w + 0.1, WORLD_TOP_M, world_w + 0.1),
                       **_wall_params(s, mat.sound_speed_m_s))
    shape = teapot_shape(TEAPOT_RADIUS_M)
    density = 700.0
    m_p = shape.volume_m3 * density / shape.count
    m_f = mat.particle_mass_kg
    dt = 0.4 * mat.smoothing_length_m / mat.sound_speed_m_s  # the fluid's CFL substep
    # contacts span >= 10 substeps (the recipe DemParams.for_scale generalises)
    dem = DemParams.for_scale(m_f, m_p, dt, contact_steps=10.5)
    world = World(WorldParams(mat, box, SolverParams(**solver)), backend=backend, dem=dem)
    world.add_fluid_block(lattice_block(lo + [0.25 * size[0], rs + 0.5 * s, 0.25 * size[0]],
                                        counts, s))
    world.add_static(tank(lo - [rs, 0, rs], hi + [rs, 0, rs], 2 * rs), rs)
    world.add_static(tank((0.0, floor_y, 0.0), (world_w, floor_y + FLOOR_RIM_M, world_w),
                          2 * TEAPOT_RADIUS_M), TEAPOT_RADIUS_M)  # floor plate and its rim
    n_in = int(round(into_fluid * bodies))
    pitch = 0.16
    sites = []
    g = np.arange(0.1, world_w - 0.05, pitch)
    floor_top = -rs - 0.02 + TEAPOT_RADIUS_M
    y0 = floor_top + shape.bound_m  # the lowest layer rests on the floor (touches static)
    for y in np.arange(y0, y0 + 0.8, pitch):
        for x in g:
            for z in g:
                if not (lo[0] - 0.1 < x < hi[0] + 0.1 and lo[2] - 0.1 < z < hi[2] + 0.1):
                    sites.append((x, y, z))
    sites = np.array(sites)
    if len(sites) < bodies - n_in:
        raise SceneError(f"paper scene has room for {len(sites)} bodies around the tank")
    order = rng.permutation(len(sites))  # spread over all layers (seeded: deterministic)
    out = sites[order[:bodies - n_in]] + rng.uniform(-0.02, 0.02, (bodies - n_in, 3)) * [1, 0, 1]
    # the first layer above the tank touches the fluid's top at the start, the rest fall in
    top = rs + counts[1] * s + 0.8 * shape.bound_m
    quad = 0.5 * max(0.09, 0.5 * tank_w - 2 * shape.bound_m)  # four per layer, apart
    above = [(c + quad * (1 if i % 2 else -1), top + 0.09 * (i // 4),
              c + quad * (1 if (i // 2) % 2 else -1)) for i in range(n_in)]
    for i, p in enumerate(list(out) + above):
        angle = rng.uniform(0, 2 * math.pi)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        q = np.array([math.cos(angle / 2), *(math.sin(angle / 2) * axis)])
        world.add_body(shape, p, orientation=q, density_kg_m3=density)
    world.scene_info = {"name": "paper", "fluid_particles": len(world.fluid), "bodies": bodies,
                        "teapot_shape": shape.name, "into_fluid": n_in}
    return world


def _register_paper(tag, fluid_particles, bodies):
    @scene(f"paper-{tag.lower()}")
    def make(backend=None, **options):
        return paper_scene(fluid_particles, bodies, backend=backend, **options)
    make.__doc__ = f"Paper scene {tag}: {fluid_particles} fluid + {bodies} teapots."
    full = inspect.signature(paper_scene)  # the options and defaults `hetflow info` shows
    make.__signature__ = full.replace(parameters=[
        p for name, p in full.parameters.items() if name not in ("fluid_particles", "bodies")])
    return make


for _tag, (_cf, _rb) in PAPER_SCENES.items():
    _register_paper(_tag, _cf, _rb)
