"""Every system's reads and writes are all of its inputs and outputs (issue 13): each system
of the rigid pipeline (which holds the fluid pipeline's too) runs alone through the access
spy (tests/access_spy.py) on the CPU and on CUDA (the simulator in CI), in a scene where every
stage has work (fluid, bodies in it, touching each other and a static plate, one culled),
and any column it touches or changes without declaring it, any world attribute outside its
declared Model resources, and any write to the Model fails the test."""
import pytest

from access_spy import run_spied, violations
from test_cuda_rigid import tiny_world

DEVICES = ("cpu", "cuda")


@pytest.fixture(scope="module", params=DEVICES)
def warm_world(request):
    """A world one substep in (kernels compiled, grids and lists built) on one device."""
    world = tiny_world(request.param)
    dt = world.loop.stable_dt(0.2) * 0.5
    world.substep(dt)
    return world, request.param, dt


def test_every_system_declares_all_it_touches(warm_world):
    world, device, dt = warm_world
    for hook in world.loop.pre_substep:
        hook(world)
    found = {}
    for system in world.scheduler.systems:
        bad = violations(system, run_spied(world, system, device, dt), device)
        if bad:
            found[system.name] = bad
    assert found == {}, "\n".join(f"{name} on {device}: {line}"
                                  for name, lines in found.items() for line in lines)
