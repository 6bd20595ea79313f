"""Two-way fluid-rigid coupling (validation.md, buoyancy and conservation): a box lighter than
the fluid floats at the Archimedes draft within a quarter spacing of the fluid around it (0.5,
0.8 rho_f here, 0.65 in docs/rigid.md: the body's particles are SPH boundary particles at the
hydrostatically extrapolated pressure, systems/boundary.py), a heavier one sinks to the floor; the DEM and
boundary-pressure forces between fluid and rigid particles are equal and opposite in every
step."""
import numpy as np
import pytest

from hetflow.scenes import make
from hetflow.tools.validate_floating import (DRAFT_TOL_SPACINGS, MEAN_LEVEL_DRAFT_SPACINGS,
                                             run_floating)

# Archimedes' draft within DRAFT_TOL_SPACINGS (a quarter spacing) of the level of the fluid the
# box floats in (validate_floating.surrounding_level): measured -0.09, -0.11, 0.00 at 0.5, 0.65,
# 0.8 rho_f (frames 20-40, docs/rigid.md). From the tank's mean volume level
# (MEAN_LEVEL_DRAFT_SPACINGS, +-0.15): +0.02, -0.01, -0.01. The container faces' mirror images
# give the fluid at a side face the interior's level; with the closed-form half-space faces
# before, the fluid there held ~0.3 spacing less and the box sat 0.19-0.27 high.
DRIFT_M_S = 0.03           # mean vertical velocity over the last frames: no net rise/sink
# The body is averaged over the last frames: it jitters with the fluid's own noise
# (SPH particles near a free surface move at a few cm/s to dm/s), so it is not still.
LIFT_RTOL = 0.25           # mean fluid force on a floating body vs m g (SPH noise, float32)
EXCHANGE_RTOL = 1e-4       # sum of fluid-rigid forces vs the sum of their magnitudes
SINK_FRAMES = 25


@pytest.mark.slow
# The two ends of the range in make test; 650 kg/m^3 sits between them (docs/rigid.md).
@pytest.mark.parametrize("density_kg_m3", [500.0, 800.0])
def test_lighter_box_floats_at_archimedes_draft(density_kg_m3):
    r = run_floating(density_kg_m3)
    expected = r["archimedes"]
    s = r["info"]["spacing_m"]
    assert abs(r["draft"] - expected) <= DRAFT_TOL_SPACINGS * s
    lo, hi = MEAN_LEVEL_DRAFT_SPACINGS
    assert lo * s <= r["mean_level_draft"] - expected <= hi * s
    assert abs(r["speed"]) < DRIFT_M_S
    assert r["lift"] == pytest.approx(r["mg"], rel=LIFT_RTOL)


@pytest.mark.slow
def test_heavier_box_sinks_to_the_floor():
    # the small tank of the exchange tests below (4^3 box): it reaches the floor by frame 15
    r = run_floating(2500.0, frames=SINK_FRAMES, tail=5, width_cells=10, depth_cells=6,
                     box_cells=4)
    bottom = r["x"][1] - 0.5 * r["info"]["box_height_m"]
    # on the tank floor (the penalty wall holds the fluid, the fluid's last layer the box)
    assert bottom < 1.5 * r["info"]["spacing_m"]
    assert r["draft"] >= r["info"]["box_height_m"] - 1e-9  # fully under water


def test_fluid_rigid_forces_are_equal_and_opposite_every_step():
    world = make("floating-box", density_kg_m3=800.0, width_cells=10, depth_cells=6,
                 box_cells=4, gravity_ramp_s=0.0)
    dt = world.loop.stable_dt(0.0)
    touching = 0
    for step in range(40):
        world.substep(dt)
        rows = world.tables["active_particle"].host("row")  # the narrow-phased particles
        on_rigid = world.tables["rigid_particle"].host("force_fluid")[rows].astype(np.float64)
        on_fluid = world.fluid.host("f_rigid").astype(np.float64)
        scale = np.abs(on_fluid).sum()
        touching += scale > 0
        np.testing.assert_allclose(on_rigid.sum(0), -on_fluid.sum(0), rtol=0,
                                   atol=EXCHANGE_RTOL * scale)
    assert touching >= 20, "the box should touch the fluid in most steps"


def _small_box_world(**kw):
    return make("floating-box", density_kg_m3=650.0, width_cells=10, depth_cells=6,
                box_cells=4, gravity_ramp_s=0.0, **kw)


def test_boundary_density_leaves_fluid_beyond_h_bit_for_bit():
    """boundary_density changes rho and p only within h of a rigid particle, and there adds
    the share of the body (rho up); everywhere else the SPH density is left bit for bit."""
    world = _small_box_world()
    dt = world.loop.stable_dt(0.0)
    for _ in range(3):
        world.substep(dt)
    before = None
    for s in world.scheduler.systems:
        s.cpu(world, dt)
        if s.name == "sph_density":
            before = world.fluid.host("rho").copy(), world.fluid.host("p").copy()
        if s.name == "boundary_density":
            break
    rho, p = world.fluid.host("rho"), world.fluid.host("p")
    x = world.fluid.host("x").astype(np.float64)
    rp = world.tables["rigid_particle"].host("x").astype(np.float64)
    d = np.sqrt(((x[:, None] - rp[None]) ** 2).sum(2)).min(1)
    h = world.params.fluid.smoothing_length_m
    far, near = d > h * (1 + 1e-4), d < h * (1 - 1e-2)
    assert far.sum() > 100 and near.sum() > 20
    np.testing.assert_array_equal(rho[far], before[0][far])
    np.testing.assert_array_equal(p[far], before[1][far])
    assert np.all(rho[near] > before[0][near])


def test_fluid_is_bit_for_bit_the_fluid_only_world_when_no_body_is_near():
    """A body far from the fluid (culled) leaves the fluid exactly as the fluid pipeline."""
    from hetflow.world import World
    from hetflow.rigid import box_shape
    ref = _small_box_world()
    fluid_only = World(ref.params)
    fluid_only.add_fluid_block(ref.fluid_state()[0])
    with_body = World(ref.params, dem=ref.rigid.dem)
    with_body.add_fluid_block(ref.fluid_state()[0])
    with_body.add_body(box_shape((4, 4, 4), 0.005), (0.05, 0.2, 0.05), density_kg_m3=650.0)
    assert len(with_body.scheduler.systems) > len(fluid_only.scheduler.systems)
    dt = ref.loop.stable_dt(0.0)
    for _ in range(5):
        fluid_only.substep(dt)
        with_body.substep(dt)
    for a, b in zip(fluid_only.fluid_state(), with_body.fluid_state()):
        np.testing.assert_array_equal(a, b)


def _frozen_lift(bottom_cells, box=4, depth=10, width=12):
    """The boundary pressure force (boundary.boundary_force, the kernels' own pair function)
    on a box of lattice particles in fluid frozen on the seeded lattice at the hydrostatic
    pressure rho0 g (L - y), L the lattice's top; over rho0 g V_sub."""
    from hetflow.params import FluidMaterial
    from hetflow.scenes.fluid import lattice_block
    from hetflow.systems import boundary, sph
    s, g = 0.01, 9.81
    fluid = FluidMaterial.water(s, 0.2)
    mat = boundary.pack_boundary(fluid, sph.pack_material(fluid))
    rho0, h = fluid.rest_density_kg_m3, fluid.smoothing_length_m
    centre = np.array([0.5 * width, bottom_cells + 0.5 * box, 0.5 * width]) * s
    body = lattice_block(centre - 0.5 * box * s, (box,) * 3, s)
    x = lattice_block((0, 0, 0), (width, depth, width), s)
    x = x[~np.all(np.abs(x - centre) < 0.5 * box * s, axis=1)]
    x = x[np.all((x > body.min(0) - h) & (x < body.max(0) + h), axis=1)]
    psi = boundary.boundary_psi(np.float32(0.5 * s), mat)
    lift = 0.0
    for xi in x.astype(np.float32):
        p_i = np.float32(rho0 * g * (depth * s - xi[1]))
        for xk in body.astype(np.float32):
            d = xi - xk
            f = boundary.boundary_force(d[0], d[1], d[2], 0, 0, 0, p_i, np.float32(rho0), psi,
                                        0, np.float32(-g), 0, mat)
            lift -= float(f[1])  # the body gets the opposite
    submerged = (min(depth, bottom_cells + box) - bottom_cells) * s
    return lift / (rho0 * g * (box * s) ** 2 * submerged), fluid


FROZEN_LIFT_RTOL = 1e-3  # float32 sums over ~2e4 pairs
WATERLINE_GAIN_MAX = 0.02  # floating 4^3 box, 3 spacings deep: measured +1.2% (0.04 spacing)


def test_boundary_pressure_lifts_the_displaced_fluid_s_weight():
    """The body's share of Archimedes, without the fluid's dynamics: on the seeded lattice at
    hydrostatic pressure a submerged box gets exactly the weight of the fluid particles it
    replaces (m_f g each, m_f = rho0 / sum_lattice W: 0.990 rho0 s^3 at h = 2 s): Psi_k and
    the pressure normalisation add no lift of their own (issue 14: not why boxes sat high).
    Floating (top above the lattice), the waterline adds ~1% (0.04 spacing of draft)."""
    submerged, fluid = _frozen_lift(bottom_cells=3)
    per_particle = fluid.particle_mass_kg / (fluid.rest_density_kg_m3
                                             * fluid.particle_spacing_m ** 3)
    assert submerged == pytest.approx(per_particle, rel=FROZEN_LIFT_RTOL)
    floating, _ = _frozen_lift(bottom_cells=7)
    assert per_particle <= floating <= per_particle * (1 + WATERLINE_GAIN_MAX)
