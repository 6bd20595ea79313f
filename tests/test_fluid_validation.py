"""Fluid physics against references (../shared/reference/validation.md): momentum
conservation, the hydrostatic column, and the Koshizuka & Oka dam-break surge front."""
import math

import numpy as np
import pytest

from hetflow import scenes
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.stats import fluid_stats
from hetflow.tools.bench_validate import ensemble_options
from hetflow.world import World

MOMENTUM_REL_TOL = 1e-5        # |sum m a| / sum m |a| and |Δ sum m v| / sum m |v|, float32
COMPRESSION_MEAN_MAX = 0.01    # issue 2 / validation.md: mean max(rho - rho0, 0) / rho0
COMPRESSION_PEAK_MAX = 0.03
SURFACE_OFFSET_SPACINGS = 1.5  # bottom pressure: the p = 0 level's depth below the surface
PROFILE_TOL = 0.10             # |p(y) - rho0 g (H - y)| / (rho0 g H) through the column
FRONT_REL_TOL = 0.10           # Z/L against Koshizuka & Oka at T = 1.0 ... 2.5

KOSHIZUKA_OKA = np.array([(0.0, 1.000), (0.381, 1.111), (0.769, 1.252), (1.153, 1.505),
                          (1.537, 1.892), (1.935, 2.241), (2.323, 2.615), (2.719, 3.003),
                          (3.096, 3.624)])


def test_internal_forces_conserve_linear_momentum():
    rng = np.random.default_rng(7)
    s = 0.01
    mat = FluidMaterial.water(s, 0.1)
    world = World(WorldParams(mat, BoxContainer((0, 0, 0), (1, 1, 1)),
                              SolverParams(gravity_m_s2=(0, 0, 0))))
    lattice = np.stack(np.meshgrid(*[np.arange(12)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = 0.4 + s * (lattice + rng.uniform(-0.3, 0.3, lattice.shape))  # far from the walls
    world.add_fluid_block(x, rng.normal(0, 0.5, x.shape))
    m = mat.particle_mass_kg
    p0 = m * world.fluid.host("v").astype(np.float64).sum(0)
    dt = 0.5 * world.loop.stable_dt(world.loop.max_speed())
    for _ in range(20):
        world.substep(dt)
        a = world.fluid.host("a").astype(np.float64)
        assert np.linalg.norm(a.sum(0)) / np.linalg.norm(a, axis=1).sum() < MOMENTUM_REL_TOL
    v = world.fluid.host("v").astype(np.float64)
    assert np.linalg.norm(m * v.sum(0) - p0) / (m * np.linalg.norm(v, axis=1).sum()) \
        < MOMENTUM_REL_TOL


GRADIENT_REL_TOL = 0.02        # issue 14: interior dp/dy within 2% of rho0 g
# The column's gradient statistics are judged over COLUMN_RUNS realizations (the seeded
# lattice and the lattice moved by 1e-6 spacing, seeds 1, 2, ...) and over the fits every
# 0.1 s from 1 to 2 s: one fit at one time is not a property of the physics. The kernels'
# rounding seeds the packing as such a perturbation does (a kernel compiled in the process
# and the same kernel loaded from the disk cache round differently, docs/physics.md,
# rounding), and one fit swings with it: over 6 realizations the near-face/interior ratio
# of single fits spanned 0.976-1.048 and the whole column's gradient 0.993-1.026, their
# 1-2 s means 1.000-1.026 and 0.999-1.023 (mean 1.013 and 1.009).
COLUMN_RUNS = 4
COLUMN_FRAMES = 120            # 2 s at the scene's 60 frames/s
COLUMN_FIT_FRAMES = tuple(range(60, COLUMN_FRAMES + 1, 6))
# Eq. 7's response to a linear pressure field on the settled packing, per unit gradient:
# measured 0.995 with each particle's gradient sum S_i (the rest: S_yy / S_i of the packing's
# slight anisotropy), 0.974 with the seeded lattice's S (docs/physics.md, resting column).
GRADIENT_RESPONSE_TOL = 0.01
# The fluid within 2 spacings of a side face and the fluid further in hold themselves up
# with the same gradient (the faces' mirror images give a face's particle the interior's
# neighbourhood): their ratio, averaged as above, within 3% (the closed-form half-space
# faces before gave 0.96 and 1.094 rho0 g, 13% apart, averaging to 0.995).
FACE_INTERIOR_GRADIENT_TOL = 0.03
RESIDUAL_RMS_MAX = 0.01        # issue 14 / validation.md: RMS speed < 1% sqrt(g H)
CONVERGED_REL_TOL = 0.05       # issue 14: front of the two resolutions within 5%
# particles across L (make test: ~20 s). The front is the water layer's leading edge
# (bench_validate.layer_front_x); measured over 4 runs each (the seeded lattice and 3 with it
# moved by 1e-6 spacing): 16 -> 20 changes it by -3.3..-1.2, -2.7..+1.2, -2.4..+1.7,
# -1.6..+1.7% at T = 1, 1.5, 2, 2.5 (20 -> 24: within 3.4%; 12 -> 14 up to -5% at T = 1: the
# tip's jet breaks from the layer at 12-14 across, docs/physics.md, dam break)
DAM_RESOLUTIONS = (16, 20)
CONVERGED_TIMES_S = (1.0, 1.5, 2.0, 2.5)
# Stokes' first problem (the floor's no-slip): a slab moving at U over the floor loses
# momentum 2 rho U sqrt(nu t / pi) per unit area once the boundary layer spans a few spacings
# (measured 0.978 and 0.992 of it at sqrt(nu t) = 2.2 and 2.7 spacings; the lattice's sum of
# eq. 8's Laplacian is 2.1% short of the continuum's)
STOKES_REL_TOL = 0.05

def column_rms(world):
    v = world.fluid.host("v").astype(np.float64)
    return float(np.sqrt((v ** 2).sum(1).mean())) / math.sqrt(9.81 * world.scene_info["height_m"])


def settle_column(seed=0, fit_frames=COLUMN_FIT_FRAMES, rms_frames=(30, COLUMN_FRAMES)):
    """The column scene with its defaults for COLUMN_FRAMES frames, realization `seed` of its
    lattice (bench_validate.ensemble_options: jittered by 1e-6 spacing unless seed is 0);
    the gradient fits (column_gradients) at fit_frames and the RMS speeds at rms_frames."""
    world = scenes.make("column", **ensemble_options(seed))
    world.fits, world.rms_history = [], []
    for f in range(1, COLUMN_FRAMES + 1):
        world.step()
        if f in fit_frames:
            world.fits.append(column_gradients(world))
        if f in rms_frames:
            world.rms_history.append(column_rms(world))
    return world


@pytest.fixture(scope="module")
def settled_column():
    """The seeded column after 2 s, with its fits and its RMS speed at 0.5 s and at 2 s."""
    return settle_column()


@pytest.fixture(scope="module")
def column_fits(settled_column):
    """(whole column, near the side faces, further in) gradient fits: realization x time."""
    runs = [settled_column.fits] + [settle_column(seed, rms_frames=()).fits
                                    for seed in range(1, COLUMN_RUNS)]
    return np.array(runs)


def test_resting_column_compression(settled_column):
    stats = fluid_stats(settled_column)
    assert stats["density_error_mean"] < COMPRESSION_MEAN_MAX
    assert stats["density_error_max"] < COMPRESSION_PEAK_MAX


def column_gradient(world, where=None):
    """-dp/dy over rho0 g: the fit of p over 0.2..0.8 H (of the particles `where` says)."""
    x, p = world.fluid.host("x").astype(np.float64), world.fluid.host("p").astype(np.float64)
    height = world.scene_info["height_m"]
    band = (x[:, 1] > 0.2 * height) & (x[:, 1] < 0.8 * height)
    if where is not None:
        band &= where
    return -np.polyfit(x[band, 1], p[band], 1)[0] / (world.params.fluid.rest_density_kg_m3
                                                     * 9.81)


def near_side_faces(world):
    """The fluid within 2 spacings of a side face (x or z)."""
    x = world.fluid.host("x").astype(np.float64)
    lo, hi = np.asarray(world.params.container.min_m), np.asarray(world.params.container.max_m)
    xz = np.concatenate([x[:, [0, 2]] - lo[[0, 2]], hi[[0, 2]] - x[:, [0, 2]]], axis=1)
    return xz.min(1) < 2 * world.scene_info["spacing_m"]


def column_gradients(world):
    """column_gradient of the whole column, of the fluid near the side faces, of the rest."""
    near = near_side_faces(world)
    return column_gradient(world), column_gradient(world, near), column_gradient(world, ~near)


def test_resting_column_gradient_is_rho_g(column_fits):
    """Gradient within 2% of rho0 g (fit over 0.2..0.8 H), over the realizations and 1-2 s:
    measured 1.009 over 6 realizations (1.011 at 1.5 s, 1.000-1.017 over 0.5-3 s on the
    seeded one); 1.040 with eq. 7 normalised by the seeded lattice's gradient sum, which the
    settled packing's is 2% below (docs/physics.md, resting column)."""
    assert column_fits[:, :, 0].mean() == pytest.approx(1.0, rel=GRADIENT_REL_TOL)


def test_pressure_force_follows_a_linear_field_on_the_settled_packing(settled_column):
    """Frozen on the settled column's positions, eq. 7's response to p = rho0 g (H - y) less
    that to each particle's own pressure taken uniform (p_i times the response to p = 1: the
    zeroth-order term, noise of a disordered packing) is rho0 g / rho_i within
    GRADIENT_RESPONSE_TOL, averaged over 0.2..0.8 H: the force per unit pressure gradient does
    not depend on how the particles have packed (sph.gradient_sum)."""
    from hetflow.systems import sph
    w = scenes.make("column", gravity_ramp_s=0.0)
    f = w.fluid
    f.host("x")[:] = settled_column.fluid.host("x")
    f["x"].written("cpu")
    w.scheduler.systems[0].impl("cpu")(w, 0.0)  # sort
    sph.density_system_cpu(w, 0.0)
    x, rho = f.host("x").astype(np.float64), f.host("rho").astype(np.float64)
    height, rho0 = w.scene_info["height_m"], w.params.fluid.rest_density_kg_m3
    p_field = rho0 * 9.81 * (height - x[:, 1])
    ay = []
    for p in (p_field, np.ones_like(p_field)):
        f.host("p")[:] = p
        f.host("ps")[:] = [sph.scaled_pressure(pk, rk, mk, w.material) for pk, rk, mk in
                           zip(f.host("p"), f.host("rho"), f.host("moment"))]  # p / S
        sph.forces_system_cpu(w, 0.0)
        ay.append(f.host("a")[:, 1].astype(np.float64))
    response = (ay[0] - p_field * ay[1]) * rho / (rho0 * 9.81)
    band = (x[:, 1] > 0.2 * height) & (x[:, 1] < 0.8 * height)
    assert response[band].mean() == pytest.approx(1.0, abs=GRADIENT_RESPONSE_TOL)


def test_resting_column_faces_hold_as_the_interior(column_fits):
    """The fluid next to the side faces and the fluid further in need the same pressure
    gradient to stand (issue 14: the faces gave the fluid next to them a different one)."""
    ratio = column_fits[:, :, 1] / column_fits[:, :, 2]
    assert ratio.mean() == pytest.approx(1.0, rel=FACE_INTERIOR_GRADIENT_TOL)


def test_resting_column_is_hydrostatic(settled_column):
    """Bottom pressure within the surface offset of rho0 g H; p(y) within 10% of rho0 g H
    of rho0 g (H - y)."""
    w = settled_column
    x, p = w.fluid.host("x").astype(np.float64), w.fluid.host("p").astype(np.float64)
    s, height = w.scene_info["spacing_m"], w.scene_info["height_m"]
    assert x[:, 1].min() > 0.0  # nobody below the floor
    rho_g = w.params.fluid.rest_density_kg_m3 * 9.81
    bottom = x[:, 1] < s
    expected = rho_g * (height - x[bottom, 1].mean())
    # the free surface carries no pressure over its first layer(s) (tension off: the kernel
    # deficit there gives rho < rho0, p = 0), so the pressure is hydrostatic below a level
    # up to SURFACE_OFFSET_SPACINGS under the surface: -6% of rho0 g H at 20 layers
    assert abs(p[bottom].mean() - expected) < SURFACE_OFFSET_SPACINGS * s * rho_g
    for y in np.linspace(0.1, 0.8, 8) * height:
        band = np.abs(x[:, 1] - y) < s
        assert abs(p[band].mean() - rho_g * (height - y)) < PROFILE_TOL * rho_g * height, y


def test_resting_column_comes_to_rest(settled_column):
    early, late = settled_column.rms_history
    assert late < RESIDUAL_RMS_MAX
    assert late < early  # decaying


def test_floor_no_slip_matches_stokes_first_problem():
    """The container faces' no-slip (mirror images at -v, sph.image_pair_at) at the right place
    and strength: a fluid slab set moving at U along the floor (gravity off) loses the
    momentum of Stokes' first problem, 2 rho U sqrt(nu t / pi) per unit floor area, measured
    in the slab's middle (clear of the side faces' own boundary layers and of its ends)."""
    from hetflow.scenes.fluid import lattice_block
    s, mu, speed = 0.002, 2.0, 0.1
    nx, ny, nz = 16, 12, 24
    mat = FluidMaterial.water(s, ny * s, viscosity_pa_s=mu)
    box = BoxContainer((0, 0, 0), (3 * nx * s, 4 * ny * s, nz * s))
    world = World(WorldParams(mat, box, SolverParams(gravity_m_s2=(0, 0, 0),
                                                     frame_dt_s=0.005)))
    x = lattice_block((nx * s, 0, 0), (nx, ny, nz), s)
    world.add_fluid_block(x, np.tile([speed, 0.0, 0.0], (len(x), 1)))
    nu = mu / mat.rest_density_kg_m3
    for frame in range(3):
        world.step()
        if frame == 0:
            continue
        t = world.time_s
        xx = world.fluid.host("x").astype(np.float64)
        vx = world.fluid.host("v")[:, 0].astype(np.float64)
        margin = 3 * math.sqrt(nu * t) + mat.smoothing_length_m
        middle = (xx[:, 2] > margin) & (xx[:, 2] < nz * s - margin)
        middle &= np.abs(xx[:, 0] - 1.5 * nx * s - speed * t) < nx * s / 4
        area = middle.sum() / ny * s * s  # floor area of the middle's columns
        lost = mat.particle_mass_kg * (speed - vx[middle]).sum() / area
        stokes = 2 * mat.rest_density_kg_m3 * speed * math.sqrt(nu * t / math.pi)
        assert lost == pytest.approx(stokes, rel=STOKES_REL_TOL), t


def test_layer_front_is_the_layers_edge_not_drops():
    """bench_validate.layer_front_x: a blunt block's front is its face; drops ahead of a dry
    slice, however dense, do not move it; a layer one particle thick does; a slice's remnant
    (less than half a layer) adds its depth."""
    from hetflow.scenes.fluid import lattice_block
    from hetflow.tools.bench_validate import layer_front_x
    s, depth = 0.01, 0.06
    block = lattice_block((0, 0, 0), (10, 5, 6), s)[:, 0]
    assert layer_front_x(block, s, depth) == pytest.approx(10 * s)
    drops = np.array([13.5, 13.6, 14.5]) * s  # a dense pair and one more, 3 slices ahead
    assert layer_front_x(np.concatenate([block, drops]), s, depth) == pytest.approx(10 * s)
    sheet = lattice_block((10 * s, 0, 0), (4, 1, 6), s)[:, 0]  # one layer, 4 spacings on
    assert layer_front_x(np.concatenate([block, sheet]), s, depth) == pytest.approx(14 * s)
    remnant = np.full(2, 14.5 * s)  # a third of a layer in slice 14
    assert layer_front_x(np.concatenate([block, sheet, remnant]), s, depth) == \
        pytest.approx(14 * s + s / 3)


@pytest.fixture(scope="module")
def dam_break_fronts():
    from hetflow.tools.bench_validate import dam_break_front
    return [dam_break_front(r) for r in DAM_RESOLUTIONS]


@pytest.mark.slow
def test_dam_break_front_converges_with_resolution(dam_break_fronts):
    """Physical walls (mirror faces: no slip at the fluid's viscosity), depth and tank in
    metres: the fronts (the water layer's leading edge) of the two resolutions within 5% at
    T = 1 ... 2.5, never moving backwards by more than the front's resolution
    (bench_validate.FRONT_BACKSTEP_SPACINGS; `hetflow bench validate` runs 16, 20, 24)."""
    coarse, fine = dam_break_fronts
    assert coarse["monotone"] and fine["monotone"], "the front moved backwards"
    for t in CONVERGED_TIMES_S:
        assert fine["front"][t] == pytest.approx(coarse["front"][t], rel=CONVERGED_REL_TOL), t


@pytest.mark.slow
def test_dam_break_early_front_follows_koshizuka_oka(dam_break_fronts):
    for t in (1.0, 1.5):
        ref = np.interp(t, *KOSHIZUKA_OKA.T)
        assert dam_break_fronts[-1]["front"][t] == pytest.approx(ref, rel=FRONT_REL_TOL), t


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="converged (16-24 across L) 10-13% ahead of Koshizuka & "
                   "Oka's experiment at T = 2.0 and 14-17% at 2.5, with the floor's friction "
                   "already water's; their own MPS run is 15% and 19% ahead, Martin & Moyce's "
                   "experiment 2% and 7%: the experiments' release, not resolved physics "
                   "(docs/physics.md, dam break)")
def test_dam_break_late_front_follows_koshizuka_oka(dam_break_fronts):
    for t in (2.0, 2.5):
        ref = np.interp(t, *KOSHIZUKA_OKA.T)
        assert dam_break_fronts[-1]["front"][t] == pytest.approx(ref, rel=FRONT_REL_TOL), t
