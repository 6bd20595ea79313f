"""SPH density and forces on CUDA (paper section 3.1): thin kernels over systems/sph.py's
`build` factory (poly6_sum_at, force_sum_at, force_images_at and the per-particle
finishers), the same physics as the CPU passes, with the container's mirror faces included
(density, pressure, the gradient moment and the scaled pressure p / S in one pass; eq. 7 over
the scaled pressures in the other, one read per neighbour).

Two forms of each pass, the same sums:
- fused: one kernel, every particle's query points (itself and its mirror images,
  sph.image_query) in its thread group. The image loop takes the kernels from 56 / 58
  registers to 79 / 95 (sm_90, `python -m hetflow.tools.ptx_check --registers`): fewer
  threads an SM keeps resident, which costs less than two more kernels up to ~1M particles.
- split (many particles): the pair kernel without images (56 / 58 registers), which
  appends the particles within h of a face to a list (append_block: ~6% of the 1M block's
  particles), then an image kernel over that list only, its groups dense (IMAGE_LANES
  threads per listed particle: the images of 6% of the particles on one lane each left the
  card waiting on their gathers, 0.49 ms of a 1.74 ms step on an H100, branch
  exp-images-split). The density's pair kernel leaves a listed particle's sums in a scratch
  for the image kernel to finish; the forces' image kernel adds the images' acceleration to
  the pair kernel's (eq. 10 is linear in f).
"""
import functools
import os

import numpy as np

from hetflow.errors import ParameterError

from . import coop_cuda, sph
from .jit import cuda_kernel, for_target

FORM_ENV = "HETFLOW_SPH_FORM"   # fused | split | auto (default): for measuring the two
IMAGE_LANES = 8                 # threads per listed particle in the image kernels (9 rows)
IMAGE_LANES_ENV = "HETFLOW_SPH_IMAGE_LANES"  # for tuning
# split once the particles are this many times the resident threads. Measured on an H200
# (270k resident threads; bench gpu, ms per step, docs/results.md 2026-12-24 18:05): fused /
# split 0.183 / 0.212 at 65k, 0.422 / 0.439 at 262k, 1.504 / 1.460 at 1M.
SPLIT_FILL = 2.0
# registers a thread each kernel is held to (ptxas' -maxrregcount; 0: ptxas' choice). These
# gathers are latency-bound, so resident threads matter: with 128-thread blocks an SM keeps
# 10 blocks at 48 registers, 9 at 56, 8 at 64, 6 at 80, 5 at 96 (65,536 registers).
MAX_REGISTERS = {"density": 0, "forces": 0, "density_pairs": 0, "forces_pairs": 0,
                 "density_images": 0, "forces_images": 0}
MAX_REGISTERS_ENV = "HETFLOW_SPH_MAX_REGISTERS"  # e.g. "density_pairs=48,forces=64"


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    d = for_target(sph.build, "cuda")
    density_from_sum, accel_from_sum = d.density_from_sum, d.accel_from_sum
    poly6_sum_at, force_sum_at, force_images_at = d.poly6_sum_at, d.force_sum_at, \
        d.force_images_at
    queries, face_mask = d.queries, d.face_mask
    group_sum, group_thread, put, BLOCK = coop_cuda.group_tools()
    append_block, list_rounds, listed_item, last_block_resets = coop_cuda.list_tools()
    caps = max_registers()

    @cuda_kernel(fastmath=True, max_registers=caps["density"])
    def density_cuda(x, cell_start, grid_f, grid_i, mat, rho, p, moment, ps, group):
        sh = cuda.shared.array((2, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 2, group, x.shape[0])
        if live:
            mask, k1 = queries(i, x, mat)
            sh[0, t], sh[1, t] = poly6_sum_at(i, 0, k1, mask, x, cell_start, grid_f, grid_i,
                                              mat, lane, group)
        group_sum(sh, 2, t, group)
        if live and lane == 0:
            rho[i], p[i], moment[i], ps[i] = density_from_sum((sh[0, t], sh[1, t]), mat)

    @cuda_kernel(fastmath=True, max_registers=caps["density_pairs"])
    def density_pairs_cuda(x, cell_start, grid_f, grid_i, mat, rho, p, moment, ps, sums,
                           faces, counter, group):
        sh = cuda.shared.array((2, BLOCK), np.float32)
        slots = cuda.shared.array(2, np.int32)
        i, lane, t, live = group_thread(sh, 2, group, x.shape[0])
        if live:
            sh[0, t], sh[1, t] = poly6_sum_at(i, 0, 1, 0, x, cell_start, grid_f, grid_i,
                                              mat, lane, group)
        group_sum(sh, 2, t, group)
        at_face = False
        if live and lane == 0:
            at_face = face_mask(x[i, 0], x[i, 1], x[i, 2], mat) != 0
            if at_face:  # density_images_cuda finishes it
                sums[i, 0], sums[i, 1] = sh[0, t], sh[1, t]
            else:
                rho[i], p[i], moment[i], ps[i] = density_from_sum((sh[0, t], sh[1, t]), mat)
        append_block(slots, at_face, i, faces, counter)

    @cuda_kernel(fastmath=True, max_registers=caps["density_images"])
    def density_images_cuda(x, cell_start, grid_f, grid_i, mat, sums, faces, counter, rho, p,
                            moment, ps, group):
        sh = cuda.shared.array((2, BLOCK), np.float32)
        count = min(counter[0], faces.shape[0])
        for rnd in range(list_rounds(count, group)):
            i, lane, t, live = listed_item(sh, 2, group, faces, count, rnd)
            if live:
                mask, k1 = queries(i, x, mat)
                sh[0, t], sh[1, t] = poly6_sum_at(i, 1, k1, mask, x, cell_start, grid_f,
                                                  grid_i, mat, lane, group)
            group_sum(sh, 2, t, group)
            if live and lane == 0:
                rho[i], p[i], moment[i], ps[i] = density_from_sum(
                    (sums[i, 0] + sh[0, t], sums[i, 1] + sh[1, t]), mat)
        last_block_resets(counter)

    @cuda_kernel(fastmath=True, max_registers=caps["forces"])
    def forces_cuda(x, v, rho, ps, moment, cell_start, grid_f, grid_i, mat, step, a, group):
        sh = cuda.shared.array((3, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 3, group, x.shape[0])
        if live:
            f = force_sum_at(i, x, v, rho, ps, cell_start, grid_f, grid_i, mat, lane, group)
            mask, k1 = queries(i, x, mat)
            sh[0, t], sh[1, t], sh[2, t] = force_images_at(f, i, k1, mask, x, v, rho, ps,
                                                           moment, cell_start, grid_f, grid_i,
                                                           mat, step, lane, group)
        group_sum(sh, 3, t, group)
        if live and lane == 0:
            a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(sh[0, t], sh[1, t], sh[2, t], rho[i])

    @cuda_kernel(fastmath=True, max_registers=caps["forces_pairs"])
    def forces_pairs_cuda(x, v, rho, ps, cell_start, grid_f, grid_i, mat, a, faces, counter,
                          group):
        sh = cuda.shared.array((3, BLOCK), np.float32)
        slots = cuda.shared.array(2, np.int32)
        i, lane, t, live = group_thread(sh, 3, group, x.shape[0])
        if live:
            sh[0, t], sh[1, t], sh[2, t] = force_sum_at(i, x, v, rho, ps, cell_start, grid_f,
                                                        grid_i, mat, lane, group)
        group_sum(sh, 3, t, group)
        at_face = False
        if live and lane == 0:
            a[i, 0], a[i, 1], a[i, 2] = accel_from_sum(sh[0, t], sh[1, t], sh[2, t], rho[i])
            at_face = face_mask(x[i, 0], x[i, 1], x[i, 2], mat) != 0
        append_block(slots, at_face, i, faces, counter)

    @cuda_kernel(fastmath=True, max_registers=caps["forces_images"])
    def forces_images_cuda(x, v, rho, ps, moment, cell_start, grid_f, grid_i, mat, step, faces,
                           counter, a, group):
        sh = cuda.shared.array((3, BLOCK), np.float32)
        zero = np.float32(0.0)
        count = min(counter[0], faces.shape[0])
        for rnd in range(list_rounds(count, group)):
            i, lane, t, live = listed_item(sh, 3, group, faces, count, rnd)
            if live:
                mask, k1 = queries(i, x, mat)
                sh[0, t], sh[1, t], sh[2, t] = force_images_at(
                    (zero, zero, zero), i, k1, mask, x, v, rho, ps, moment, cell_start,
                    grid_f, grid_i, mat, step, lane, group)
            group_sum(sh, 3, t, group)
            if live and lane == 0:
                ax, ay, az = accel_from_sum(sh[0, t], sh[1, t], sh[2, t], rho[i])
                a[i, 0], a[i, 1], a[i, 2] = a[i, 0] + ax, a[i, 1] + ay, a[i, 2] + az
        last_block_resets(counter)

    return dict(density=density_cuda, density_pairs=density_pairs_cuda,
                density_images=density_images_cuda, forces=forces_cuda,
                forces_pairs=forces_pairs_cuda, forces_images=forces_images_cuda)


def split_form(particles):
    """True where the passes take the split form: $HETFLOW_SPH_FORM (fused, split) or, by
    default, from SPLIT_FILL times the threads the card keeps resident on (where the fused
    kernels' registers cost more than the image kernels' launches and sparse work)."""
    form = os.environ.get(FORM_ENV, "auto").strip() or "auto"
    if form not in ("auto", "fused", "split"):
        raise ParameterError(f"{FORM_ENV}={form!r}: use fused, split or auto")
    if form != "auto":
        return form == "split"
    return particles >= SPLIT_FILL * coop_cuda.fill_threads()


def max_registers():
    """MAX_REGISTERS with $HETFLOW_SPH_MAX_REGISTERS's "kernel=N,..." over it (for
    measuring; read once, when the kernels are made)."""
    caps = dict(MAX_REGISTERS)
    for item in filter(None, os.environ.get(MAX_REGISTERS_ENV, "").replace(" ", "").split(",")):
        name, _, value = item.partition("=")
        if name not in caps or not value.isdigit() or 0 < int(value) < 16 or int(value) > 255:
            raise ParameterError(f"{MAX_REGISTERS_ENV}: {item!r}: use kernel=N with a kernel "
                                 f"of {sorted(caps)} and N 0 (ptxas' choice) or 16 to 255")
        caps[name] = int(value)
    return caps


def image_lanes():
    """Threads per listed particle of the image kernels: $HETFLOW_SPH_IMAGE_LANES (a power
    of two dividing the block, for tuning) or IMAGE_LANES."""
    lanes = os.environ.get(IMAGE_LANES_ENV, str(IMAGE_LANES))
    if not lanes.isdigit() or not coop_cuda.divides_block(int(lanes)):
        raise ParameterError(f"{IMAGE_LANES_ENV}={lanes!r}: threads per listed particle must "
                             f"be a power of two dividing {coop_cuda.BLOCK}")
    return int(lanes)


def _grid_args_cuda(world):
    ctx = world.cuda
    grid_f, grid_i = world.fluid_grid_spec.packed()
    return (world.tables["fluid_grid"]["cell_start"].on("cuda"),
            ctx.const("fluid.grid_f", grid_f), ctx.const("fluid.grid_i", grid_i),
            ctx.const("fluid.material", world.material))


def _face_list(ctx, system, n):
    """The face list of `system`'s split form: rows (n,) and its [count, blocks done]
    (zeroed here once, then back at zero after each image kernel: last_block_resets)."""
    return (ctx.scratch_array(f"{system}.faces", n, np.int32),
            coop_cuda.zeroed_counter(ctx, f"{system}.face_count"))


def density_system_cuda(world, dt_s):
    f = world.fluid
    x = f["x"].on("cuda")
    n = x.shape[0]
    k, grid, ctx = cuda_kernels(), _grid_args_cuda(world), world.cuda
    out = (f["rho"].device_out((n,)), f["p"].device_out((n,)), f["moment"].device_out((n,)),
           f["ps"].device_out((n,)))
    rows = coop_cuda.FLUID_GRID_ROWS
    if not split_form(n):
        coop_cuda.launch(ctx, k["density"], n, x, *grid, *out, rows=rows, occupancy=True)
        return
    lanes = image_lanes()  # before the pair kernel appends: nothing raises between the two
    sums = ctx.scratch_array("sph_density.sums", (n, 2), np.float32)
    faces, counter = _face_list(ctx, "sph_density", n)
    coop_cuda.launch(ctx, k["density_pairs"], n, x, *grid, *out, sums, faces, counter,
                     rows=rows, occupancy=True)
    coop_cuda.launch_list(ctx, k["density_images"], n, lanes, x, *grid, sums, faces, counter,
                          *out)


def forces_system_cuda(world, dt_s):
    f = world.fluid
    x = f["x"].on("cuda")
    n = x.shape[0]
    k, grid, ctx = cuda_kernels(), _grid_args_cuda(world), world.cuda
    v, rho, ps, moment = (f[c].on("cuda") for c in ("v", "rho", "ps", "moment"))
    a = f["a"].device_out((n, 3))
    rows = coop_cuda.FLUID_GRID_ROWS
    if not split_form(n):
        coop_cuda.launch(ctx, k["forces"], n, x, v, rho, ps, moment, *grid, ctx.step, a,
                         rows=rows, occupancy=True)
        return
    lanes = image_lanes()
    faces, counter = _face_list(ctx, "sph_forces", n)
    coop_cuda.launch(ctx, k["forces_pairs"], n, x, v, rho, ps, *grid, a, faces, counter,
                     rows=rows, occupancy=True)
    coop_cuda.launch_list(ctx, k["forces_images"], n, lanes, x, v, rho, ps, moment, *grid,
                          ctx.step, faces, counter, a)
