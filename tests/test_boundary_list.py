"""The boundary passes' CPU list form (systems/boundary_list.py) against their cell scan
(the density kernel with a list of no places, where every particle takes the scan, and
boundary_pressure_fluid_cpu): the same pairs in the same order, so the same bits, with the
list wide enough, too narrow for some particles (those get the scan) and stale (the
pressure pass scans)."""
import numpy as np
import pytest

from hetflow.scenes.rigid import paper_scene
from hetflow.systems import boundary, boundary_list

CONTACT_SUM_RTOL = 1e-5  # the same float32 pair forces summed in another order


@pytest.fixture(scope="module")
def stepped():
    """A small paper scene (fluid in a tank of static particles, every body dropped into the
    fluid), three substeps in: fluid particles near bodies and near the tank."""
    w = paper_scene(1000, 12, into_fluid=1.0)
    dt = w.loop.stable_dt(0.0)
    for _ in range(3):
        w.substep(dt)
    return w, dt


def scan(w, dt):
    """(rho, p, moment, ps, a, f_rigid) after both passes of the scan, on copies."""
    f = w.fluid
    c = boundary._common(w)
    dens = [f.host(k).copy() for k in ("rho", "p", "moment", "ps")]
    n = len(f)
    one_place = np.empty((n, 1), np.int32), np.empty(n, np.int64)  # holds none: all scan
    boundary_list.boundary_density_list_cpu(f.host("x"), *c, *dens, *one_place)
    assert (one_place[1] > 0).sum() > 100  # ... of those with a boundary particle within h
    a, f_rigid = f.host("a").copy(), f.host("f_rigid").copy()
    boundary.boundary_pressure_fluid_cpu(f.host("x"), f.host("v"), dens[1], dens[0], *c[:2],
                                         w.tables["body_bin"].host("v"), *c[2:],
                                         boundary.step_constants(w, dt), a, f_rigid)
    return (*dens, a, f_rigid)


def listed(w, dt, width):
    """The same through the list form's launchers (a fresh list of `width` places)."""
    f = w.fluid
    before = {k: f.host(k).copy() for k in ("rho", "p", "moment", "ps", "a", "f_rigid")}
    bl = w.resources["boundary.neighbours"] = boundary_list.BoundaryList()
    bl.wanted_width = width
    boundary_list.boundary_density_system_cpu(w, dt)
    boundary_list.boundary_pressure_fluid_system_cpu(w, dt)
    out = tuple(f.host(k).copy() for k in ("rho", "p", "moment", "ps", "a", "f_rigid"))
    for k, v in before.items():
        f.host(k)[:] = v
    return out, bl


@pytest.mark.parametrize("width", [boundary_list.LIST_WIDTH, 3])
def test_list_form_gives_the_scans_bits(stepped, width):
    w, dt = stepped
    want = scan(w, dt)
    got, bl = listed(w, dt, width)
    for name, g, s in zip(("rho", "p", "moment", "ps", "a", "f_rigid"), got, want):
        np.testing.assert_array_equal(g, s, err_msg=name)
    assert bl.built_from == boundary_list.list_key(w)  # the pressure pass read the list
    overflowed = (bl.count >= width).sum()
    if width == 3:  # those got the scan in both passes; the next list is wider
        assert overflowed > 10 and bl.wanted_width > bl.count.max()
    else:
        assert overflowed == 0
        entries = np.concatenate([bl.nbr[i, :c] for i, c in enumerate(bl.count)])
        assert (entries < 0).sum() > 50 and (entries > 0).sum() > 50  # bodies' and the tank's
    assert np.abs(want[4] - w.fluid.host("a")).max() > 0  # the passes did change a


def test_a_stale_list_is_not_read(stepped):
    """After fluid.x is written (another substep, or a density pass on CUDA), the pressure
    pass scans: here the list is scrambled, and the result is still the scan's."""
    w, dt = stepped
    want = scan(w, dt)
    f = w.fluid
    keep = {k: f.host(k).copy() for k in ("rho", "p", "moment", "ps", "a", "f_rigid")}
    bl = w.resources["boundary.neighbours"]
    boundary_list.boundary_density_system_cpu(w, dt)
    bl.nbr[:] = 1  # garbage a read of the list would sum
    f["x"].written("cpu")
    boundary_list.boundary_pressure_fluid_system_cpu(w, dt)
    np.testing.assert_array_equal(f.host("a"), want[4])
    np.testing.assert_array_equal(f.host("f_rigid"), want[5])
    for k, v in keep.items():
        f.host(k)[:] = v


@pytest.mark.parametrize("width", [boundary_list.LIST_WIDTH, 3])
def test_fluid_contacts_from_the_list_are_the_grid_searchs(width):
    """dem_fluid through the boundary list (every contact reach inside h) against its hash
    and bin grid search: the same pairs, summed in another order (to float32 rounding); with
    3 places most particles overflow and search the grids. The 60 fluid particles nearest
    the tank are moved to 6 mm of their nearest static particle first (static contacts: the
    reach is 8.5 mm), besides the bodies in the fluid."""
    from hetflow.systems import dem
    w = paper_scene(1000, 12, into_fluid=1.0)
    dt = w.loop.stable_dt(0.0)
    for _ in range(3):
        w.substep(dt)
    f = w.fluid
    x, st = f.host("x"), w.tables["static_particle"].host("x")
    gap = x[:, None].astype(np.float64) - st[None]
    nearest = np.linalg.norm(gap, axis=2).argmin(1)
    d = gap[np.arange(len(x)), nearest]
    r = np.linalg.norm(d, axis=1)
    near = np.argsort(r)[:60]  # the 60 nearest the tank, moved to 6 mm of their static one
    x[near] = (st[nearest[near]] + d[near] * (0.006 / r[near])[:, None]).astype(np.float32)
    f["x"].written("cpu")
    bl = w.resources["boundary.neighbours"] = boundary_list.BoundaryList()
    bl.wanted_width = width
    for hook in w.loop.pre_substep:  # the Model for the moved fluid (rigidgrid.refresh_model)
        hook(w)
    for s in w.scheduler.systems:  # then a substep's systems up to dem_fluid
        if s.name == "dem_fluid":
            break
        s.impl("cpu")(w, dt)
    assert boundary_list.contacts_within_h(w) and bl.built_from == boundary_list.list_key(w)
    f.host("a")[:] = 0
    dem.dem_fluid_cpu(w, dt)  # the list
    listed = f.host("a").copy(), f.host("f_rigid").copy()
    bl.built_from = None
    f.host("a")[:] = 0
    dem.dem_fluid_cpu(w, dt)  # the grids
    for got, want in zip(listed, (f.host("a"), f.host("f_rigid"))):
        scale = np.abs(want).max()
        assert scale > 0
        np.testing.assert_allclose(got, want, rtol=0, atol=CONTACT_SUM_RTOL * scale)
    touched = np.abs(f.host("a")).max(1) > 0
    by_bodies = np.abs(f.host("f_rigid")).max(1) > 0
    assert (touched & ~by_bodies).sum() > 20 and by_bodies.sum() > 3  # floor and bodies
