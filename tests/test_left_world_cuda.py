"""left_world on CUDA (engine/bounds.py): where the fluid's positions live on the device only
a count of outside particles crosses; the event equals the CPU world's. Simulator in CI."""
import numpy as np
import pytest

from hetflow import bounds
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.scenes.fluid import lattice_block
from hetflow.world import World

S_M = 0.02
TOP_M = 0.09  # the world's bounds end below the container's top (0.2 m): no wall in the way


def rising_world(backend):
    box = BoxContainer((0, 0, 0), (0.2, 0.2, 0.2), world_min_m=(-0.1, -0.1, -0.1),
                       world_max_m=(0.3, TOP_M, 0.3))
    world = World(WorldParams(FluidMaterial.water(S_M, 0.1), box,
                              SolverParams(gravity_m_s2=(0, 0, 0))), backend=backend)
    v = np.zeros((8, 3))
    v[7] = (0, 2.0, 0)  # particle 7 (top, y 0.07 m) rises through y = TOP_M in frame 1
    world.add_fluid_block(lattice_block((0.08, 0.05, 0.08), (2, 2, 2), S_M), velocities_m_s=v)
    return world


def events_by_frame(world, frames):
    world.events()
    out = []
    for _ in range(frames):
        world.step()
        out += [(e.frame, e.kind, e.a, e.b) for e in world.events() if e.kind == "left_world"]
    return out


def test_cuda_left_world_equals_cpu_and_moves_a_count(monkeypatch):
    calls = []
    real = bounds.count_outside_cuda

    def spy(world, x_dev, lo, hi):
        calls.append(real(world, x_dev, lo, hi))
        return calls[-1]
    monkeypatch.setattr(bounds, "count_outside_cuda", spy)
    cpu = events_by_frame(rising_world("cpu"), 2)
    assert calls == []  # the CPU world reads its host positions
    gpu = events_by_frame(rising_world("cuda"), 2)
    assert cpu == gpu and len(cpu) == 1 and cpu[0][3] == 7
    assert calls and calls[0] == 0 and 1 in calls  # the device count saw it leave
