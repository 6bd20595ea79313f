"""left_world on CUDA (engine/bounds.py): where the fluid's positions live on the device only
a count of outside particles crosses; the event equals the CPU world's. Simulator in CI."""
import numpy as np
import pytest

from hetflow import bounds
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.scenes.fluid import lattice_block
from hetflow.world import World

S_M = 0.02
TOP_M = 0.1  # the world's bounds end below the container's top (0.2 m): no wall in the way
FRAME_DT_S = 1 / 600  # 3 substeps a frame (the simulator runs each thread in Python)


def rising_world(backend):
    box = BoxContainer((0, 0, 0), (0.2, 0.2, 0.2), world_min_m=(-0.1, -0.1, -0.1),
                       world_max_m=(0.3, TOP_M, 0.3))
    world = World(WorldParams(FluidMaterial.water(S_M, 0.1), box,
                              SolverParams(gravity_m_s2=(0, 0, 0), frame_dt_s=FRAME_DT_S)),
                  backend=backend)
    v = np.zeros((8, 3))
    v[7] = (0, 8.0, 0)  # particle 7 (y 0.08 m) rises through y = TOP_M in frame 2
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
    cpu = events_by_frame(rising_world("cpu"), 3)
    assert calls == []  # the CPU world reads its host positions
    gpu = events_by_frame(rising_world("cuda"), 3)
    assert cpu == gpu and [(f, b) for f, _, _, b in cpu] == [(2, 7)]
    # frame 1: nothing out (4 bytes crossed, no positions); frame 2: the count saw it
    # leave; frame 3: something is outside, so the host positions are read
    assert calls == [0, 1]
