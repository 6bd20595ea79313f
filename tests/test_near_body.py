"""The near-body gate of the boundary queries (systems/near_body.py): the fluid-grid cells
holding an F body's particle. A fluid particle with an F body's particle within h is always
let through (brute force), and the boundary density and pressure passes give bit for bit
what they give with the box gate alone, while skipping fluid inside the box but away from
every body. The CUDA path runs the same per-item functions (tests/test_cuda_rigid.py's
parity runs include it)."""
import numpy as np

from hetflow.rigid import box_shape
from hetflow.scenes import make
from hetflow.schema import BODY_F
from hetflow.systems import boundary, broadphase, near_body


def two_boxes():
    """A tank with a floating box in the middle and a second one in a corner, so the F
    bodies' union box (narrow.box) holds fluid far from both; the systems run up to the
    boundary passes of the third substep."""
    w = make("floating-box", density_kg_m3=650.0, width_cells=16, depth_cells=6, box_cells=4,
             gravity_ramp_s=0.0)
    s = 0.01
    w.add_body(box_shape((4, 4, 4), 0.5 * s), (0.03, 0.06, 0.03), density_kg_m3=650.0)
    dt = w.loop.stable_dt(0.0)
    for _ in range(2):
        w.substep(dt)
    for system in w.scheduler.systems:
        if system.name == "boundary_density":
            break
        system.cpu(w, dt)
    return w, dt


def test_marks_let_every_fluid_particle_near_a_body_through_and_skip_the_rest():
    w, _ = two_boxes()
    x = w.fluid.host("x")
    near = w.tables["near_body"].host("mark")
    grid_f, grid_i = w.fluid_grid_spec.packed()
    marked = np.array([near_body.near_marked(p[0], p[1], p[2], near, grid_f, grid_i)
                       for p in x])
    srt = w.tables["rigid_sorted"]
    flags = w.tables["body"].host("flags")
    f_rows = (flags[srt.host("body")] & BODY_F) != 0
    rp = srt.host("x")[f_rows].astype(np.float64)
    assert len(rp) == 2 * 64  # both boxes touch the fluid
    h = w.params.fluid.smoothing_length_m
    d2 = ((x[:, None].astype(np.float64) - rp[None]) ** 2).sum(2).min(1)
    assert np.all(marked[d2 < h * h])
    box = np.ravel(broadphase.narrow_box(w, "cpu"))
    in_box = np.all((x >= box[:3]) & (x <= box[3:]), axis=1)
    assert (in_box & ~marked).sum() > 100, "the scene should hold fluid the marks skip"


def test_boundary_passes_are_bit_for_bit_those_of_the_box_gate_alone():
    w, dt = two_boxes()
    f = w.fluid
    c = boundary._common(w)
    every = np.ones_like(c[1])  # every cell marked: the box gate alone
    outs = []
    for marks in (c[1], every):
        rho, p, moment, ps = (f.host(k).copy() for k in ("rho", "p", "moment", "ps"))
        boundary.boundary_density_cpu(f.host("x"), c[0], marks, *c[2:], rho, p, moment, ps)
        a, f_rigid = f.host("a").copy(), f.host("f_rigid").copy()
        boundary.boundary_pressure_fluid_cpu(
            f.host("x"), f.host("v"), p, rho, c[0], marks, c[2],
            w.tables["rigid_sorted"].host("v"), *c[3:],
            boundary.step_constants(w, dt), a, f_rigid)
        outs.append((rho, p, moment, ps, a, f_rigid))
    changed = outs[0][0] != f.host("rho")
    assert changed.sum() > 20  # the passes did something
    for gated, ungated in zip(*outs):
        np.testing.assert_array_equal(gated, ungated)
