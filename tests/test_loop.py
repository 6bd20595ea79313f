"""Frame loop: exact semi-implicit free fall, CFL substeps, the tick accumulator,
determinism, and non-finite state reported in the frame it happens."""
import hashlib
import math

import numpy as np
import pytest

from hetflow import scenes
from hetflow.errors import FRAME_STEP, NonFiniteStateError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.scheduler import System
from hetflow.world import World

FREE_FALL_REL_TOL = 2e-5  # float32 accumulation over ~100 substeps


def lone_particle_world(**solver):
    mat = FluidMaterial.water(0.01, 0.1)
    world = World(WorldParams(mat, BoxContainer((-1, 0, -0.5), (1, 6, 0.5)),
                              SolverParams(**solver)))
    world.add_fluid_block([[0.0, 5.0, 0.0]], [[1.0, 2.0, 0.0]])
    return world


def test_free_fall_matches_semi_implicit_euler_exactly():
    """x_n = x0 + v0 t + g t^2 / 2 + g t dt / 2 (validation.md, conservation)."""
    world = lone_particle_world()
    for _ in range(3):
        world.step()
    dt = world.loop.last_report.dt_s
    t = world.time_s
    x, v = world.fluid_state()
    g = -9.81
    assert x[0, 0] == pytest.approx(1.0 * t, rel=FREE_FALL_REL_TOL)
    assert x[0, 1] == pytest.approx(5.0 + 2.0 * t + 0.5 * g * t * t + 0.5 * g * t * dt,
                                    rel=FREE_FALL_REL_TOL)
    assert v[0, 1] == pytest.approx(2.0 + g * t, rel=FREE_FALL_REL_TOL)


def test_step_uses_equal_substeps_within_the_cfl_bound():
    world = lone_particle_world()
    report = world.step()
    f = world.params.fluid
    cfl = world.params.solver.cfl_lambda * f.smoothing_length_m / (f.sound_speed_m_s + 0.0)
    assert report.dt_s <= cfl
    assert report.substeps * report.dt_s == pytest.approx(world.params.solver.frame_dt_s)
    assert report.substeps == math.ceil(world.params.solver.frame_dt_s / world.loop.stable_dt(
        report.max_speed_m_s) - 1e-9)


def test_tick_accumulates_and_returns_alpha():
    world = lone_particle_world(frame_dt_s=0.01, max_catch_up_frames=3)
    assert world.tick(0.004) == pytest.approx(0.4)
    assert world.frame == 0
    assert world.tick(0.0075) == pytest.approx(0.15)
    assert world.frame == 1
    with pytest.warns(RuntimeWarning, match="dropped"):
        alpha = world.tick(0.1)  # 10 frames due, 3 allowed
    assert world.frame == 4
    assert world.loop.dropped_s == pytest.approx(0.07, abs=1e-9)
    assert 0 <= alpha < 1


def state_hash(world):
    h = hashlib.sha256()
    for key in ("x", "v", "rho", "p", "id"):
        h.update(np.ascontiguousarray(world.fluid.host(key)).tobytes())
    return h.hexdigest()


def test_cpu_runs_are_bit_identical():
    hashes = []
    for _ in range(2):
        world = scenes.make("dam-break", resolution=6, depth_cells=3)
        for _ in range(4):
            world.step()
        hashes.append(state_hash(world))
    assert hashes[0] == hashes[1]


def test_nan_planted_in_velocity_is_reported_in_that_frame_by_entity():
    world = scenes.make("dam-break", resolution=6, depth_cells=3)
    second = world.add_fluid_block([[0.3, 0.05, 0.01], [0.31, 0.05, 0.01]])
    world.step()
    v = world.fluid.host("v")
    row = int(np.nonzero(world.fluid.host("entity") == second)[0][1])
    v[row, 0] = np.nan
    with pytest.raises(NonFiniteStateError) as err:
        world.step()
    assert err.value.entity == second and err.value.frame == 1


def test_nan_produced_by_a_system_names_the_system():
    world = scenes.make("dam-break", resolution=6, depth_cells=3)

    def poison(w, dt):
        w.fluid["a"].host[7, 1] = np.inf

    from hetflow.pipeline import fluid_pipeline
    systems = fluid_pipeline()
    systems.insert(3, System("poison", reads=(), writes=("fluid.a",), cpu=poison))
    world.scheduler = type(world.scheduler)(systems, debug_checks=True)
    with pytest.raises(NonFiniteStateError, match="poison") as err:
        world.step()
    assert err.value.system == "poison" and err.value.entity == 0 and err.value.frame == 0
    # without the debug pass the end-of-frame pass finds it in the State, in that frame
    world = scenes.make("dam-break", resolution=6, depth_cells=3)
    world.scheduler = type(world.scheduler)(systems)
    with pytest.raises(NonFiniteStateError, match="HETFLOW_DEBUG_CHECKS") as err:
        world.step()
    assert err.value.system == FRAME_STEP and err.value.table == "fluid" and err.value.frame == 0


def test_grid_too_large_is_refused_before_allocating():
    from hetflow.errors import ParameterError
    mat = FluidMaterial.water(0.01, 0.1)
    with pytest.raises(ParameterError, match="cells"):
        World(WorldParams(mat, BoxContainer((-10, -10, -10), (10, 10, 10))))


def test_speed_limit_trips_the_same_guard():
    world = lone_particle_world(speed_limit_m_s=50.0)
    world.fluid.host("v")[0] = (60.0, 0.0, 0.0)
    with pytest.raises(NonFiniteStateError, match="speed limit"):
        world.step()


def test_unknown_scene_option_is_a_scene_error_naming_it():
    from hetflow.errors import SceneError
    with pytest.raises(SceneError, match="'fluid-block' has no option 'resolution'"):
        scenes.make("fluid-block", particles=64, resolution=10)
    with pytest.raises(SceneError, match="unknown scene"):
        scenes.make("no-such-scene")
