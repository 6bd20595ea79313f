"""Issue 14, robustness: non-finite state is named by system, table, entity and particle in
every table (fluid, bodies, rigid and static particles), values planted between frames are
reported as found at the frame start, and SolverParams.check_finite_every is a real period."""
import numpy as np
import pytest

from hetflow import scenes
from hetflow.errors import FRAME_START, FRAME_STEP, NonFiniteStateError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.scheduler import Scheduler, System
from hetflow.world import World


def world_with(systems=(), every=1, debug=False):
    """Fluid (8 particles), two 8-particle bodies and a static plate; only `systems` run."""
    world = World(WorldParams(FluidMaterial.water(0.01, 0.1),
                              BoxContainer((0, 0, 0), (0.3, 0.3, 0.3)),
                              SolverParams(check_finite_every=every, frame_dt_s=0.002)),
                  systems=list(systems))
    world.scheduler = Scheduler(list(systems), debug_checks=debug)
    grid = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    world.add_fluid_block(0.05 + 0.01 * grid)
    shape = box_shape((2, 2, 2), 0.005)
    world.add_body(shape, (0.15, 0.1, 0.15))
    world.add_body(shape, (0.15, 0.2, 0.15))
    world.add_static(0.02 * grid + [0.2, 0.02, 0.2], 0.005)
    return world


ENTITIES = {"fluid": 0, "body0": 1, "body1": 2, "static": 3}


@pytest.mark.parametrize("table,column,row,entity,particle", [
    ("fluid", "x", 5, ENTITIES["fluid"], 5),
    ("fluid", "v", 2, ENTITIES["fluid"], 2),
    ("static_particle", "x", 6, ENTITIES["static"], None),  # its id (see below)
    ("static_particle", "radius_m", 1, ENTITIES["static"], None),
    ("rigid_particle", "offset", 11, ENTITIES["body1"], 3),  # body 1's fourth particle
    ("body", "q", 1, ENTITIES["body1"], None),
    ("body", "w", 0, ENTITIES["body0"], None),
    ("body", "mass_kg", 1, ENTITIES["body1"], None),
    ("body", "inv_inertia_body", 0, ENTITIES["body0"], None),
])
def test_value_planted_between_frames_is_named_at_the_frame_start(table, column, row, entity,
                                                                   particle):
    world = world_with()
    world.step()
    world.tables[table][column].host[row] = np.nan
    if table == "static_particle":  # rows sorted by hash cell (the static grid, Model):
        particle = int(world.tables[table]["id"].host[row])  # named by persistent id
    with pytest.raises(NonFiniteStateError, match="start of the frame") as err:
        world.step()
    e = err.value
    assert (e.system, e.table, e.index, e.entity, e.particle, e.frame) == \
        (FRAME_START, table, row, entity, particle, 1)
    assert f"{table}.{column}" in str(e) and f"entity {entity}" in str(e)


def test_rigid_particle_written_by_a_system_names_the_body_entity_and_particle():
    def poison(w, dt):
        w.tables["rigid_particle"]["force"].host[13] = (0.0, np.inf, 0.0)

    world = world_with([System("poison", reads=(), writes=("rigid_particle.force",),
                               cpu=poison)], debug=True)  # the per-system pass names it
    with pytest.raises(NonFiniteStateError) as err:
        world.step()
    e = err.value
    assert (e.system, e.table, e.index, e.entity, e.particle) == \
        ("poison", "rigid_particle", 13, ENTITIES["body1"], 5)


def poison_from_frame(first_frame, column="body.w"):
    table, key = column.split(".")

    def poison(w, dt):
        if w.frame >= first_frame:
            w.tables[table][key].host[0] = np.nan
    return System("poison", reads=(), writes=(column,), cpu=poison)


def run_until_error(world, frames=10):
    for _ in range(frames):
        try:
            world.step()
        except NonFiniteStateError as e:
            return e
    return None


def test_check_finite_every_checks_every_nth_frame():
    assert run_until_error(world_with([poison_from_frame(1)])).frame == 1
    assert run_until_error(world_with([poison_from_frame(1)], every=3)).frame == 3
    assert run_until_error(world_with([poison_from_frame(4)], every=3)).frame == 6
    assert run_until_error(world_with([poison_from_frame(1)], every=3, debug=True)).frame == 1


def test_state_spoilt_in_unchecked_frames_is_named_at_the_next_checked_frame():
    e = run_until_error(world_with([poison_from_frame(1, "body.w")], every=3))
    assert (e.system, e.table, e.frame, e.entity) == (FRAME_START, "body", 3, ENTITIES["body0"])
    assert "frames 1..2, which ran without checks" in str(e)


def test_debug_checks_from_the_environment(monkeypatch):
    monkeypatch.setenv("HETFLOW_DEBUG_CHECKS", "1")
    assert Scheduler([]).debug_checks
    monkeypatch.setenv("HETFLOW_DEBUG_CHECKS", "0")
    assert not Scheduler([]).debug_checks


def test_checks_off_checks_nothing():
    world = world_with([poison_from_frame(0)])
    world.scheduler.check_finite = False
    world.step()
    world.tables["static_particle"]["x"].host[0] = np.nan
    world.step()  # nothing checked: the caller turned checks off


def test_nan_in_static_x_of_a_real_scene_is_reported():
    world = scenes.make("box-drop")
    world.tables["static_particle"]["x"].host[3, 1] = np.nan
    with pytest.raises(NonFiniteStateError) as err:
        world.step()
    assert err.value.system == FRAME_START and err.value.table == "static_particle"
    assert err.value.entity is not None and err.value.particle is not None


def test_device_check_of_rigid_particles_names_the_body_entity_and_particle():
    """A check launch over rigid_particle.force (boundary_pressure_rigid on CUDA declares
    it): the table has no entity column, the flag names the row and the scheduler names the
    body's entity and the particle (under the CUDA simulator here)."""
    from hetflow.cuda_graph import CudaContext
    from hetflow.systems.checks import check_columns_cuda
    world = world_with(debug=True)  # the per-system pass reads the flags at the frame end
    world.cuda = CudaContext()
    world.tables["rigid_particle"]["force"].host[13] = (0.0, np.nan, 0.0)
    check_columns_cuda(world.cuda, world, ("rigid_particle.force",), "boundary_pressure_rigid")
    with pytest.raises(NonFiniteStateError) as err:
        world.scheduler.end_frame(world)
    e = err.value
    assert (e.system, e.table, e.index, e.entity, e.particle) == \
        ("boundary_pressure_rigid", "rigid_particle", 13, ENTITIES["body1"], 5)


@pytest.mark.parametrize("table,column,value", [("body", "mass_kg", 0.0),
                                                ("body", "mass_kg", -2.0),
                                                ("static_particle", "radius_m", 0.0)])
def test_non_positive_mass_or_radius_planted_is_named(table, column, value):
    world = world_with()
    world.step()
    world.tables[table][column].host[1] = value
    with pytest.raises(NonFiniteStateError, match="non-positive") as err:
        world.step()
    assert (err.value.system, err.value.table, err.value.index) == (FRAME_START, table, 1)


def test_value_a_step_leaves_in_the_state_is_named_at_the_frame_end():
    """Without the debug pass a NaN a system writes into the State is found by the
    end-of-frame pass in the frame it happened: system FRAME_STEP, the table, row, entity."""
    e = run_until_error(world_with([poison_from_frame(2, "body.q")]))
    assert (e.system, e.table, e.index, e.frame, e.entity) == \
        (FRAME_STEP, "body", 0, 2, ENTITIES["body0"])
    assert "HETFLOW_DEBUG_CHECKS=1" in str(e)


def test_a_bad_value_outside_the_state_is_left_to_the_debug_pass():
    """fluid.a is not State: the normal passes leave it (it reaches v, x within the
    substep where a system reads it); the debug pass names its writer."""
    assert run_until_error(world_with([poison_from_frame(0, "fluid.a")]), frames=3) is None
    e = run_until_error(world_with([poison_from_frame(0, "fluid.a")], debug=True))
    assert (e.system, e.table, e.frame) == ("poison", "fluid", 0)
