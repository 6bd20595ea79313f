"""Issue 14, robustness: every public entry point validates its inputs before any work and
answers bad input with a typed error naming the field (each case the issue lists)."""
import math
import time

import numpy as np
import pytest

from hetflow import scenes
from hetflow.errors import (CudaUnavailableError, HetflowError, NonFiniteStateError,
                            ParameterError, SceneError, SizeLimitError)
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import ContactParams, DemParams, box_shape, cluster_shape, make_shape
from hetflow.world import World

FAIL_FAST_S = 1.0  # a refused request answers within this (no allocation, no long loop)


@pytest.mark.parametrize("name,options,field", [
    ("column", {"resolution": 0}, "resolution"),
    ("column", {"resolution": "20"}, "resolution"),
    ("column", {"resolution": None}, "resolution"),
    ("column", {"resolution": 20.0}, "resolution"),
    ("column", {"resolution": True}, "resolution"),
    ("paper-s1", {"into_fluid": -1}, "into_fluid"),
    ("fluid-block", {"particles": 0}, "particles"),
    ("floating-box", {"box_cells": 5561}, "box_cells"),
    ("floating-box", {"box_cells": 15}, "box_cells"),  # wider than the tank allows
    ("dam-break", {"L_m": math.nan}, "L_m"),
    ("dam-break", {"viscosity_pa_s": 1e39}, "viscosity_pa_s"),
    ("box-drop", {"height_m": "high"}, "height_m"),
    ("column", {"gravity_m_s2": (0, "down", 0)}, "gravity_m_s2"),
    ("column", {"max_substeps": 10 ** 9}, "max_substeps"),
    ("column", {"backend": 3}, "backend"),
    ("column", {"no_such_option": 1}, "no_such_option"),
])
def test_bad_scene_option_is_a_scene_error_naming_it(name, options, field):
    t0 = time.perf_counter()
    with pytest.raises(SceneError, match=field):
        scenes.make(name, **options)
    assert time.perf_counter() - t0 < FAIL_FAST_S


def test_scene_too_large_is_refused_before_building(monkeypatch):
    monkeypatch.setenv("HETFLOW_MAX_MEMORY_BYTES", str(64 << 20))
    t0 = time.perf_counter()
    with pytest.raises(SizeLimitError, match="GiB"):
        scenes.make("fluid-block", particles=1_000_000)
    assert time.perf_counter() - t0 < FAIL_FAST_S


def test_numpy_scalars_are_accepted_as_scene_options():
    world = scenes.make("fluid-block", particles=np.int64(27), spacing_m=np.float32(0.01),
                        frame_dt_s=np.float64(0.01))
    assert len(world.fluid) == 27


@pytest.mark.parametrize("particles", [8, 9, 26, 100, 1001])
def test_fluid_block_builds_exactly_the_particles_asked_for(particles):
    assert len(scenes.make("fluid-block", particles=particles).fluid) == particles


def test_backend_given_twice_is_a_scene_error():
    with pytest.raises(SceneError, match="backend given twice"):
        scenes.make_with_backend("column", "cpu", {"backend": "cuda"})
    assert scenes.make_with_backend("fluid-block", "cpu", {"backend": "cpu",
                                                          "particles": 8}) is not None


def test_cuda_option_without_a_device_is_cuda_unavailable(monkeypatch):
    from hetflow import backend
    monkeypatch.setattr(backend, "cuda_available", lambda: False)
    with pytest.raises(CudaUnavailableError):
        scenes.make("fluid-block", particles=8, backend="cuda")


def test_every_scene_declares_every_factory_option():
    from hetflow.scenes import schema
    for name in scenes.names():
        declared = {o["name"]: o for o in scenes.options(name)}
        for param, default in schema.factory_defaults(scenes.SCENES[name]).items():
            assert param in declared, (name, param)
            assert declared[param]["default"] == schema._plain(default), (name, param)
        for o in declared.values():
            assert o["type"] in ("float", "int", "bool", "str", "vec3")
            if o["default"] is not None and o["type"] in ("float", "int"):
                assert o["min"] <= o["default"] <= o["max"], (name, o)


def test_fluid_material_h_over_spacing_1000_fails_fast():
    t0 = time.perf_counter()
    with pytest.raises(ParameterError, match="h_over_spacing"):
        FluidMaterial.water(0.01, 0.1, h_over_spacing=1000)
    with pytest.raises(ParameterError, match="neighbours"):
        FluidMaterial(smoothing_length_m=1.0, particle_spacing_m=0.001)
    assert time.perf_counter() - t0 < FAIL_FAST_S


@pytest.mark.parametrize("make", [
    lambda: FluidMaterial(viscosity_pa_s="0.1"),
    lambda: FluidMaterial(rest_density_kg_m3=None),
    lambda: FluidMaterial(stiffness_m2_s2=1e39),          # beyond float32: would be inf
    lambda: FluidMaterial(particle_mass_kg=1e-50),        # flushed to 0 in float32
    lambda: FluidMaterial(tension_scale=True),
    lambda: BoxContainer(wall_stiffness_1_s2="1e5"),
    lambda: BoxContainer(min_m=(0, 0), max_m=(1, 1, 1)),
    lambda: BoxContainer(min_m="abc"),
    lambda: BoxContainer(rigid_walls=1),
    lambda: SolverParams(max_substeps=None),
    lambda: SolverParams(max_substeps=2.0),
    lambda: SolverParams(check_finite_every=0),
    lambda: SolverParams(frame_dt_s=[0.01]),
    lambda: WorldParams(fluid="water"),
    lambda: ContactParams(None),
    lambda: ContactParams(1e4, damping_n_s_m="2"),
    lambda: ContactParams.for_restitution(1e4, "0.5", 1.0),
    lambda: DemParams(steps_per_contact=1),
    lambda: DemParams(steps_per_contact=math.nan),
])
def test_bad_parameter_is_a_parameter_error(make):
    with pytest.raises(ParameterError):
        make()


def test_numpy_scalars_are_accepted_and_stored_as_python_numbers():
    m = FluidMaterial(rest_density_kg_m3=np.float32(998.0), viscosity_pa_s=np.int64(0))
    assert type(m.rest_density_kg_m3) is float and m.rest_density_kg_m3 == 998.0
    s = SolverParams(max_substeps=np.int32(7), gravity_m_s2=np.array([0, -9.81, 0]))
    assert type(s.max_substeps) is int and s.max_substeps == 7


def small_world():
    return World(WorldParams(FluidMaterial.water(0.01, 0.1),
                             BoxContainer((0, 0, 0), (0.2, 0.2, 0.2))), systems=[])


@pytest.mark.parametrize("points", [
    [[0, 0, 0], [1, 2]],                  # ragged
    [["a", "b", "c"]],                    # strings
    [[0, 0, 0], [0.1, None, 0]],          # None
    [[1e39, 0.0, 0.0]],                   # beyond float32
    [[1 + 2j, 0, 0]],                     # complex
    [[True, False, True]],                # booleans are not positions
    "0,0,0",
    None,
    np.zeros((0, 3)),
    np.zeros((4, 2)),
])
def test_bad_position_arrays_are_parameter_errors(points):
    world = small_world()
    for add in (world.add_fluid_block, lambda p: world.add_static(p, 0.005),
                lambda p: make_shape(p, 0.005)):
        with pytest.raises(ParameterError, match="positions_m|offsets"):
            add(points)
    assert len(world.fluid) == 0 and len(world.tables["static_particle"]) == 0


def test_bad_body_arguments_are_typed():
    world = small_world()
    shape = box_shape((2, 2, 2), 0.005)
    with pytest.raises(ParameterError, match="position_m"):
        world.add_body(shape, ["x", 0, 0])
    with pytest.raises(ParameterError, match="position_m"):
        world.add_body(shape, (1e39, 0, 0))
    with pytest.raises(NonFiniteStateError, match="orientation"):
        world.add_body(shape, (0.1, 0.1, 0.1), orientation=(math.nan, 0, 0, 0))
    with pytest.raises(ParameterError, match="density"):
        world.add_body(shape, (0.1, 0.1, 0.1), density_kg_m3="heavy")
    with pytest.raises(ParameterError, match="shape"):
        world.add_body(True, (0.1, 0.1, 0.1))
    assert len(world.tables["body"]) == 0


def test_shapes_too_large_fail_fast():
    t0 = time.perf_counter()
    with pytest.raises(SizeLimitError):
        box_shape((5561, 5561, 5561), 0.01)
    with pytest.raises(SizeLimitError):
        cluster_shape(10 ** 12, 0.01)
    with pytest.raises(ParameterError):
        box_shape(("4", 4, 4), 0.01)
    assert time.perf_counter() - t0 < FAIL_FAST_S


def test_voxelizer_guards():
    from hetflow.tools import voxelize
    mesh, _ = voxelize.prepare_mesh(_unit_cube())
    for bad in (math.nan, -1.0, "2GiB", None):
        with pytest.raises(ParameterError, match="max_memory_bytes"):
            voxelize.voxelize_mesh(mesh, 0.1, max_memory_bytes=bad)
    t0 = time.perf_counter()
    for radius in (1e-300, 5e-324, 1e308):
        with pytest.raises(ParameterError):
            voxelize.voxelize_mesh(mesh, radius)
    assert time.perf_counter() - t0 < FAIL_FAST_S
    with pytest.raises(ParameterError, match="count"):
        voxelize.radius_for_count(mesh, 7.5)


def _unit_cube():
    import trimesh
    return trimesh.creation.box((1.0, 1.0, 1.0))


def test_all_these_errors_are_hetflow_errors():
    for kind in (ParameterError, SceneError, SizeLimitError, NonFiniteStateError,
                 CudaUnavailableError):
        assert issubclass(kind, HetflowError)


def test_more_entry_points_reject_bad_input():
    from hetflow.asset import asset_from_mesh
    from hetflow.errors import MeshError
    from hetflow.rigid import quat_about, shape_from_asset
    from hetflow.scheduler import Scheduler
    with pytest.raises(ParameterError, match="non-zero"):
        quat_about((0, 0, 0), 1.0)  # was a NaN quaternion
    with pytest.raises(ParameterError, match="axis"):
        quat_about("z", 1.0)
    with pytest.raises(ParameterError, match="ParticleAsset"):
        shape_from_asset({"radius_m": 0.1})
    with pytest.raises(ParameterError, match="System"):
        Scheduler([lambda w, dt: None])
    with pytest.raises(MeshError, match="file path"):
        asset_from_mesh(None, radius=0.1)
    world = small_world()
    eid = world.add_fluid_block(np.zeros((2, 3)) + 0.1)
    for bad in (99, -1, "0", None, 1.0, True):
        with pytest.raises(ParameterError, match="entity"):
            world.body_state(bad)
    with pytest.raises(ParameterError, match="not a body"):
        world.body_state(eid)
    assert len(world.fluid_state(eid)[0]) == 2
