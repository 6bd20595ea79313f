"""The near-body marks (systems/near_body.py) on CUDA: the two kernels generated with the
CPU loops from near_body's per-item functions (jit.item_kernels), so the two cannot drift.
Every sorted slot is visited (the culled bodies' particles fail the F test): the flagged
count stays on the device and the launch shape is fixed (graph replay)."""
from .near_body import CLEAR, MARK

_cuda = {}


def cuda_kernels():
    if not _cuda:
        _cuda.update(clear=CLEAR.cuda(), mark=MARK.cuda())
    return _cuda


def mark_near_bodies_cuda(world, dt_s):
    ctx = world.cuda
    srt = world.tables["rigid_sorted"]
    near = world.tables["near_body"]["mark"].device_out((world.fluid_grid_spec.ncells,))
    CLEAR.launch_cuda(ctx, near)
    if len(srt) == 0:
        return
    grid_f, grid_i = world.fluid_grid_spec.packed()
    MARK.launch_cuda(ctx, srt["x"].on("cuda"), srt["body"].on("cuda"),
                     world.tables["body"]["flags"].on("cuda"),
                     ctx.const("fluid.grid_f", grid_f), ctx.const("fluid.grid_i", grid_i), near)
