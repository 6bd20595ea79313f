"""Invalid parameters raise a clear typed error naming the field; nothing is clamped."""
import math

import numpy as np
import pytest

from hetflow.errors import CFLError, CudaUnavailableError, NonFiniteStateError, ParameterError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.world import World


@pytest.mark.parametrize("field,value", [
    ("particle_mass_kg", -1.0), ("particle_mass_kg", 0.0), ("rest_density_kg_m3", -5.0),
    ("stiffness_m2_s2", 0.0), ("smoothing_length_m", math.nan), ("viscosity_pa_s", -0.1),
    ("tension_scale", 2.0),
])
def test_bad_material_field_is_named(field, value):
    with pytest.raises(ParameterError, match=field):
        FluidMaterial(**{field: value})


def test_h_must_exceed_particle_spacing():
    with pytest.raises(ParameterError, match="smoothing_length_m.*particle_spacing_m"):
        FluidMaterial(smoothing_length_m=0.01, particle_spacing_m=0.01)
    with pytest.raises(ParameterError):
        FluidMaterial.water(0.01, 0.2, h_over_spacing=0.9)


def test_bad_container_and_solver():
    with pytest.raises(ParameterError, match="max_m"):
        BoxContainer((0, 0, 0), (1, 0, 1))
    with pytest.raises(ParameterError, match="cfl_lambda"):
        SolverParams(cfl_lambda=1.5)
    with pytest.raises(ParameterError, match="max_substeps"):
        SolverParams(max_substeps=0)
    with pytest.raises(ParameterError, match="gravity_m_s2"):
        SolverParams(gravity_m_s2=(0, math.inf, 0))


def small_world(**solver):
    mat = FluidMaterial.water(0.01, 0.1)
    world = World(WorldParams(mat, BoxContainer((0, 0, 0), (0.2, 0.2, 0.2)),
                              SolverParams(**solver)))
    return world


def test_non_finite_positions_rejected_at_insertion():
    world = small_world()
    pts = np.full((4, 3), 0.05)
    pts[2, 1] = np.nan
    with pytest.raises(NonFiniteStateError, match="row 2"):
        world.add_fluid_block(pts)
    with pytest.raises(ParameterError, match="shape"):
        world.add_fluid_block(np.zeros((5, 2)))


def test_dt_above_cfl_bound_raises():
    world = small_world()
    world.add_fluid_block(np.random.default_rng(0).uniform(0.05, 0.1, (50, 3)))
    bound = world.loop.stable_dt(0.0)
    world.substep(0.9 * bound)  # fine
    with pytest.raises(CFLError, match="stability bound"):
        world.substep(2.0 * world.loop.stable_dt(world.loop.max_speed()))


def test_frame_needing_too_many_substeps_raises():
    world = small_world(max_substeps=2)
    world.add_fluid_block(np.full((1, 3), 0.1))
    with pytest.raises(CFLError, match="max_substeps"):
        world.step()


def test_unknown_backend_and_missing_cuda(monkeypatch):
    from hetflow import backend
    with pytest.raises(ParameterError, match="unknown backend"):
        backend.resolve_backend("tpu")
    monkeypatch.setattr(backend, "cuda_available", lambda: False)
    with pytest.raises(CudaUnavailableError, match="no CUDA device"):
        backend.resolve_backend("cuda")
    monkeypatch.setenv(backend.ENV_VAR, "cuda")
    with pytest.raises(CudaUnavailableError):
        backend.resolve_backend(None)
