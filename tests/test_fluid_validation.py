"""Fluid physics against references (../shared/reference/validation.md): momentum
conservation, the hydrostatic column, and the Koshizuka & Oka dam-break surge front."""
import math

import numpy as np
import pytest

from hetflow import scenes
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.stats import fluid_stats
from hetflow.world import World

MOMENTUM_REL_TOL = 1e-5        # |sum m a| / sum m |a| and |Δ sum m v| / sum m |v|, float32
COMPRESSION_MEAN_MAX = 0.01    # issue 2 / validation.md: mean max(rho - rho0, 0) / rho0
COMPRESSION_PEAK_MAX = 0.03
BOTTOM_PRESSURE_REL_TOL = 0.05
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


@pytest.fixture(scope="module")
def settled_column():
    world = scenes.make("column", viscosity_pa_s=1.0, gravity_ramp_s=0.3)
    for _ in range(60):  # 1 s
        world.step()
    return world


def test_resting_column_compression(settled_column):
    stats = fluid_stats(settled_column)
    assert stats["density_error_mean"] < COMPRESSION_MEAN_MAX
    assert stats["density_error_max"] < COMPRESSION_PEAK_MAX


def test_resting_column_is_hydrostatic(settled_column):
    """Bottom pressure within 5% of rho0 g H; p(y) within 10% of rho0 g H of rho0 g (H - y)."""
    w = settled_column
    x, p = w.fluid.host("x"), w.fluid.host("p")
    s, height = w.scene_info["spacing_m"], w.scene_info["height_m"]
    assert x[:, 1].min() > 0.0  # nobody below the floor
    rho_g = w.params.fluid.rest_density_kg_m3 * 9.81
    bottom = x[:, 1] < s
    expected = rho_g * (height - x[bottom, 1].mean())
    assert p[bottom].mean() == pytest.approx(expected, rel=BOTTOM_PRESSURE_REL_TOL)
    for y in np.linspace(0.1, 0.8, 8) * height:
        band = np.abs(x[:, 1] - y) < s
        assert abs(p[band].mean() - rho_g * (height - y)) < PROFILE_TOL * rho_g * height, y


def test_resting_column_comes_to_rest(settled_column):
    v = settled_column.fluid.host("v")
    rms = float(np.sqrt((v.astype(np.float64) ** 2).sum(1).mean()))
    assert rms < 0.05 * math.sqrt(9.81 * settled_column.scene_info["height_m"])


@pytest.mark.slow
def test_dam_break_front_follows_koshizuka_oka():
    world = scenes.make("dam-break", resolution=16, frame_dt_s=1 / 240)
    L, s = world.scene_info["L_m"], world.scene_info["spacing_m"]
    to_T = math.sqrt(2 * 9.81 / L)
    T, Z = [0.0], [1.0]
    while T[-1] < 2.6:
        world.step()
        T.append(world.time_s * to_T)
        Z.append((world.fluid.host("x")[:, 0].max() + 0.5 * s) / L)
    assert np.all(np.diff(Z) >= 0), "the front moved backwards"
    for t in (1.0, 1.5, 2.0, 2.5):
        ref = np.interp(t, *KOSHIZUKA_OKA.T)
        assert np.interp(t, T, Z) == pytest.approx(ref, rel=FRONT_REL_TOL), f"T = {t}"
