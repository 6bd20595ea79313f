"""The near-body gate of the fluid's boundary queries (systems/boundary.py): fluid-grid cells
holding a particle of an F-flagged body, marked each substep after the rigid sort.

A fluid particle can have an F body's particle within h only if one lies in its own or one
of its 26 neighbouring fluid-grid cells (cell = h; particles outside the grid are clamped into
its border cells, which keeps that true). So a fluid particle whose 27 cells hold no mark has
no dynamic boundary share, and the density and pressure passes skip its dynamic-grid query
(a sphere of h over cells of a body particle's diameter: 64-125 hash cells) instead of
running it to find nothing. Inside narrow.box (the F bodies' union box, the gate before this
one) most of the fluid can sit away from every body: S4 settled, 7,718 of 8,192 fluid
particles in the box, 2,710 within h of a body particle (docs/results.md). The results are
bit for bit those of the box alone: a skipped query would have added nothing.

Two per-item functions (jit.item_kernels: the prange loop and the CUDA kernel generated from
one definition): clear every cell, then mark the cell of each F body's sorted particle
(idempotent writes of 1: no atomics needed).
"""
import numpy as np

from hetflow.schema import BODY_F

from . import grid
from .jit import for_target, item_kernels
from .rigidgrid import flagged_rows


def build(jit):
    _, cell_coords, linear_cell, _, grid_rows, _ = grid.build(jit)
    one = np.int32(1)

    @jit
    def clear_mark(c, near_body):
        near_body[c] = 0

    @jit
    def mark_body_cell(k, sx, sbody, bflags, grid_f, grid_i, near_body):
        """near_body[the fluid-grid cell of sorted rigid particle k] = 1 if its body is F."""
        if (bflags[sbody[k]] & BODY_F) != 0:
            ix, iy, iz = cell_coords(sx[k, 0], sx[k, 1], sx[k, 2], grid_f, grid_i)
            near_body[linear_cell(ix, iy, iz, grid_i)] = one

    @jit
    def near_marked(px, py, pz, near_body, grid_f, grid_i):
        """Whether a mark lies in the point's fluid-grid cell or one of its neighbours."""
        x0, x1, y0, ny, z0, rows = grid_rows(px, py, pz, 1, grid_f, grid_i)
        for r in range(rows):
            base = grid_i[0] * (y0 + r % ny + grid_i[1] * (z0 + r // ny))
            for c in range(base + x0, base + x1 + 1):
                if near_body[c] != 0:
                    return True
        return False

    return clear_mark, mark_body_cell, near_marked


CLEAR = item_kernels(build, "clear_mark", ("near_body",))
MARK = item_kernels(build, "mark_body_cell", ("sx", "sbody", "bflags", "grid_f", "grid_i",
                                              "near_body"))
near_marked = for_target(build, "cpu")[2]


def mark_near_bodies_cpu(world, dt_s):
    srt, marks = world.tables["rigid_sorted"], world.tables["near_body"]
    marks.resize(world.fluid_grid_spec.ncells)
    near = marks["mark"].host
    CLEAR.cpu(near)
    flagged = flagged_rows(world.tables["rigid_grid"]["cell_start"].host)
    grid_f, grid_i = world.fluid_grid_spec.packed()
    MARK.cpu(srt["x"].host[:flagged], srt["body"].host[:flagged],
             world.tables["body"]["flags"].host, grid_f, grid_i, near)


def _system():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    return System("mark_near_bodies",
                  reads=("rigid_sorted.x", "rigid_sorted.body", "rigid_grid.cell_start",
                         "body.flags"),
                  writes=("near_body.mark",), cpu=mark_near_bodies_cpu,
                  cuda=cuda_path("near_body_cuda", "mark_near_bodies_cuda"),
                  cuda_unread=("rigid_grid.cell_start",),  # CUDA: every slot, by body flag
                  checks=(), model=("fluid_grid_spec",),
                  doc="the boundary queries' gate: fluid-grid cells holding an F body's "
                      "particle (clear, mark)")


MARK_NEAR_BODIES = _system()
