"""The F bodies' particles by fluid-grid cell (systems/body_bins.py), the boundary queries'
dynamic neighbours. Against brute force: body_bin holds exactly the F bodies' sorted
particles first, each in its cell's rows in slot order, and every fluid particle's dynamic
boundary density share and pressure force through it are the brute-force sums over all F
particles. The CUDA path (body_bins_cuda.py) runs in tests/test_cuda_rigid.py's parity runs."""
import numpy as np

from hetflow.rigid import box_shape
from hetflow.scenes import make
from hetflow.schema import BODY_F
from hetflow.systems import boundary, grid
from hetflow.systems.integrate import S_GX, S_GY, S_GZ
from hetflow.systems.sph import M_H2

SHARE_RTOL = 1e-5  # float32 sums in another order (of the largest share, for the smallest)
FORCE_ATOL_N = 1e-9  # the same, for forces of ~1e-5 N (a fluid particle's weight: 1e-5 N)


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


def f_slots(w):
    """Sorted rigid slots of the F bodies' particles, in slot order."""
    srt, flags = w.tables["rigid_sorted"], w.tables["body"].host("flags")
    return np.flatnonzero((flags[srt.host("body")] & BODY_F) != 0)


def test_bins_hold_every_f_particle_once_in_its_cell_in_slot_order():
    w, _ = two_boxes()
    srt, bins = w.tables["rigid_sorted"], w.tables["body_bin"]
    start = w.tables["body_bin_grid"].host("cell_start")
    spec = w.fluid_grid_spec
    grid_f, grid_i = spec.packed()
    slots = f_slots(w)
    assert len(slots) == 2 * 64  # both boxes touch the fluid
    assert len(start) == spec.ncells + 2 and start[spec.ncells] == len(slots)
    assert start[-1] == len(srt) and np.all(np.diff(start) >= 0)
    cell = np.array([grid.linear_cell(*grid.cell_coords(p[0], p[1], p[2], grid_f, grid_i),
                                      grid_i) for p in srt.host("x")[slots]])
    want = slots[np.argsort(cell, kind="stable")]  # by cell, slot order inside one
    m = len(slots)
    np.testing.assert_array_equal(bins.host("x")[:m], srt.host("x")[want])
    np.testing.assert_array_equal(bins.host("v")[:m], srt.host("v")[want])
    body = srt.host("body")[want]
    np.testing.assert_array_equal(bins.host("body")[:m], body)
    np.testing.assert_array_equal(bins.host("radius_m")[:m],
                                  w.tables["body"].host("radius_m")[body])
    for row, c in enumerate(np.sort(cell, kind="stable")):
        assert start[c] <= row < start[c + 1]


def brute_force(w, dt):
    """Per fluid particle: the dynamic density share sum_k Psi_k (h^2 - r^2)^3 and the
    boundary force from every F particle within h (boundary.boundary_force), in float64
    sums over all F particles."""
    srt, body, f = w.tables["rigid_sorted"], w.tables["body"], w.fluid
    slots = f_slots(w)
    kx, kv = srt.host("x")[slots], srt.host("v")[slots]
    krad = body.host("radius_m")[srt.host("body")[slots]]
    mat = boundary.packed(w)
    step = boundary.step_constants(w, dt)
    psi = np.array([boundary.boundary_psi(r, mat) for r in krad], np.float64)
    h2 = float(mat[M_H2])
    fx, fv, p, rho = (f.host(k) for k in ("x", "v", "p", "rho"))
    share, force = np.zeros(len(fx)), np.zeros((len(fx), 3))
    for i in range(len(fx)):
        d = fx[i] - kx
        r2 = (d.astype(np.float64) ** 2).sum(1)
        share[i] = (psi * np.maximum(h2 - r2, 0.0) ** 3).sum()
        for k in np.flatnonzero(r2 < h2):
            dv = kv[k] - fv[i]
            force[i] += boundary.boundary_force(
                d[k, 0], d[k, 1], d[k, 2], dv[0], dv[1], dv[2], p[i], rho[i],
                np.float32(psi[k]), step[S_GX], step[S_GY], step[S_GZ], mat)
    return share, force


def test_dynamic_density_share_and_pressure_force_are_the_brute_force_sums():
    w, dt = two_boxes()
    share, force = brute_force(w, dt)
    f, bins = w.fluid, w.tables["body_bin"]
    box, bx, brad, b_start, stx, strad, st_start, wx, wrad, w_start, near_h, grid_f, grid_i, \
        mat = boundary._common(w)
    fx, fv, p, rho = (f.host(k) for k in ("x", "v", "p", "rho"))
    step = boundary.step_constants(w, dt)
    in_box = np.all((fx >= box[:3]) & (fx <= box[3:]), axis=1)
    touched = np.flatnonzero(share > 0)
    assert len(touched) > 50 and in_box[touched].all()  # narrow.box lets them through
    assert (in_box & (share == 0)).sum() > 100  # fluid in the box with 9 empty rows
    top = share.max()  # a pair at r ~ h: (h^2 - r^2)^3 cancels in float32, so relative to it
    for i in range(len(fx)):
        got = boundary.fluid_density_share(i, True, 0, fx, bx, brad, b_start, stx, strad,
                                           st_start, wx, wrad, w_start, grid_f, grid_i, mat,
                                           0, 1)[0]
        np.testing.assert_allclose(got, share[i], rtol=SHARE_RTOL, atol=SHARE_RTOL * top,
                                   err_msg=f"fluid row {i}")
        u = boundary.fluid_pressure_share(i, True, 0, fx, fv, p, rho, bx, bins.host("v"),
                                          brad, b_start, stx, strad, st_start, wx, wrad,
                                          w_start, grid_f, grid_i, step, mat, 0, 1)[:3]
        np.testing.assert_allclose(u, force[i], rtol=SHARE_RTOL, atol=FORCE_ATOL_N,
                                   err_msg=f"fluid row {i}")
    assert np.abs(force).max() > 100 * FORCE_ATOL_N  # forces well above the tolerance
