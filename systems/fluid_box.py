"""The fluid's bounding box as a reduction where the fluid lives (issue 16).

The CPU broad phase (paper section 5.2) tests every body's AABB against the fluid's AABB.
In the paper's layout the fluid lives on the GPU; taking its box on the CPU would copy all
of fluid.x (12 bytes a particle) to the host every substep. This system reduces fluid.x to
one row `fluid_box.box` = [min xyz, max xyz] on the device that holds the fluid, so only
those 24 bytes cross to the broad phase. Unpadded (the broad phase pads it by its reach);
EMPTY_BOX when there is no fluid.

CPU: one serial pass (broadphase.aabb_cpu, no padding). CUDA: per-block min/max partials
in shared memory (no atomics), then one block reduces the partials into the row: two
launches of fixed shape (a graph replays them), deterministic.
"""
import numpy as np

from hetflow.schema import EMPTY_BOX

from .broadphase import aabb_cpu


def fluid_box_cpu(world, dt_s):
    box = world.tables["fluid_box"]["box"].host
    x = world.fluid.host("x")
    if len(x) == 0:
        box[0] = EMPTY_BOX
        return
    lo, hi = np.empty((1, 3), np.float32), np.empty((1, 3), np.float32)
    aabb_cpu(x, np.float32(0.0), lo, hi)
    box[0, :3], box[0, 3:] = lo[0], hi[0]


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("fluid_box", reads=("fluid.x",), writes=("fluid_box.box",),
                  cpu=fluid_box_cpu, cuda=cuda_path("fluid_box_cuda", "fluid_box_cuda"),
                  checks=(),
                  doc="fluid AABB as a reduction where the fluid lives (24 bytes cross "
                      "to a broad phase on the other device, not fluid.x)")


FLUID_BOX = _system()
