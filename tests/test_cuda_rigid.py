"""The rigid-body systems' CUDA paths (broad phase, transform, dynamic grid sort, DEM,
segmented reduction, body integration) against their CPU paths, with named tolerances.
A tiny scene with every contact kind: boxes in the fluid (F), touching each other (R), on a
static plate (S), and one far away (culled). Simulator in CI; HETFLOW_REAL_GPU=1 on a GPU."""
import math

import numpy as np
import pytest

from cuda_util import REAL_GPU, gpu_only
from hetflow.errors import NonFiniteStateError
from hetflow.scenes.rigid import every_contact
from hetflow.schema import BODY_F, BODY_R, BODY_S
from hetflow.table import CUDA

FORCE_RTOL = 1e-4     # DEM and body forces, relative to the largest magnitude
POSE_ATOL_M = 1e-6    # body positions after the substeps
VEL_RTOL = 1e-3       # body / fluid velocities, relative to the largest (+1e-6 m/s)
SUBSTEPS = 10 if REAL_GPU else 2


def tiny_world(backend):
    return every_contact(backend, cells=(8, 5, 8) if REAL_GPU else (5, 3, 5))


def run(backend, substeps=SUBSTEPS):
    w = tiny_world(backend)
    dt = w.loop.stable_dt(0.2) * 0.5
    for _ in range(substeps):
        w.substep(dt)
    return w


@pytest.fixture(scope="module")
def pair():
    return run("cpu"), run("cuda")


@pytest.fixture(scope="module")
def one_substep_snapshot():
    """tiny_world("cuda") one substep in, as a snapshot (the simulator takes seconds per
    substep): tests that go on with whole substeps each load a copy (`stepped`). A loaded
    world rebuilds its CUDA context at its first substep, so tests that call one system's
    launcher directly build their own world."""
    import pickle
    w = tiny_world("cuda")
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    return pickle.dumps(w), dt


@pytest.fixture()
def stepped(one_substep_snapshot):
    """(a fresh copy of tiny_world("cuda") after one substep, that substep's dt)."""
    import pickle
    blob, dt = one_substep_snapshot
    return pickle.loads(blob), dt


def test_every_rigid_system_has_a_cuda_path():
    """Every system declares a CUDA launcher, and each named one (systems/cuda_path.py)
    resolves to a function of its X_cuda module, so a misspelt name fails here, not at the
    first CUDA step."""
    from hetflow.systems.cuda_path import CudaPath
    w = tiny_world("cpu")
    missing = [s.name for s in w.scheduler.systems if s.cuda is None]
    assert missing == []
    named = [s.cuda for s in w.scheduler.systems if isinstance(s.cuda, CudaPath)]
    assert len(named) == len(w.scheduler.systems)
    for path in named:
        assert callable(path.launcher()) and path.launcher().__name__ == path.name


def test_broad_phase_flags_match(pair):
    cpu, gpu = pair
    fc, fg = cpu.tables["body"].host("flags"), gpu.tables["body"].host("flags")
    np.testing.assert_array_equal(fg, fc)
    assert fc[0] & BODY_F and fc[1] & BODY_R and fc[1] & BODY_S and fc[3] == 0


def test_rigid_stats_on_cuda_match_cpu_last_step(pair):
    """With the broad phase on CUDA, world stats read the last step's flags back: the same
    flag, pair and narrow-phase counts as the CPU path's counters; per-step means are NaN."""
    from hetflow.rigid import rigid_stats
    cpu, gpu = (rigid_stats(w) for w in pair)
    for key in ("flagged_fluid", "flagged_body", "flagged_static", "narrow_phase_bodies",
                "narrow_phase_particles", "culled_bodies", "broad_phase_particles",
                "broad_phase_pairs"):
        assert gpu[key] == cpu[key], key
    assert gpu["broad_phase_pairs"] >= 1 and gpu["culled_bodies"] >= 1
    assert math.isnan(gpu["narrow_phase_bodies_mean"])


@pytest.mark.parametrize("system", ["dem_fluid", "boundary_pressure_fluid"])
def test_debug_check_names_the_system_and_fluid_particle(system):
    """A NaN velocity on a fluid particle beside the F body: the debug pass's check launch
    after the system that adds the particle's contact force flags its fluid.a row."""
    from hetflow.systems.checks import check_columns_cuda
    w = tiny_world("cuda")
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    rp = w.tables["rigid_particle"].host("x")[:8]  # the F body's particles
    x = w.fluid.host("x")
    # the fluid particle closest to one of them (within the DEM contact's reach)
    row = int(np.argmin(np.linalg.norm(x[:, None] - rp[None], axis=2).min(1)))
    v = w.fluid.host("v")
    v[row] = np.nan
    w.fluid["v"].written("cpu")
    ctx = w.cuda
    assert ctx.read_flags() is None
    for s in w.scheduler.systems:
        if s.name == system:
            s.impl(CUDA)(w, dt)
            check_columns_cuda(ctx, w, s.checked, s.name)
    got = ctx.read_flags()
    assert got is not None and got[:3] == (system, "fluid.a", row)
    assert got[3] == w.entity_of_row("fluid", row)


def test_physics_kernels_launch_no_checks_outside_the_debug_pass():
    """Diagnostics are a pass of their own (issue 13): a substep without the debug pass
    launches no row check; with it, one per checked column after each system, all named."""
    counts = {}
    w = tiny_world("cuda")
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    for debug in (False, True):
        w.scheduler.debug_checks = debug
        ctx = w.cuda
        ctx.profile_kernels = []
        w.loop._advance(dt)
        names = [name for name, *_ in ctx.profile_kernels]
        counts[debug] = names.count("check_rows_cuda")
    assert counts[False] == 0 and counts[True] >= 8 and w.cuda.check_slots


@pytest.mark.parametrize("constant, system, column", [
    ("M_MASS", "sph_density", "fluid.rho"), ("M_MU", "sph_forces", "fluid.a")])
def test_debug_check_names_the_sph_system(constant, system, column, stepped):
    """A NaN material constant makes SPH density (or forces) the first to go bad: the debug
    pass names it, not the systems downstream that read its rows."""
    from hetflow.systems import sph
    w, dt = stepped
    w.scheduler.debug_checks = True
    mat = w.material.copy()
    mat[getattr(sph, constant)] = np.nan
    w.material = mat
    with pytest.raises(NonFiniteStateError) as err:
        w.substep(dt)
    assert err.value.system == system and column in str(err.value)


def test_cuda_broad_phase_with_cpu_narrow_phase_is_a_placement_error():
    """The CUDA broad phase does not build the compacted arrays the CPU transform and rigid
    sort read: that mix is refused when the scheduler is built, naming both systems."""
    from hetflow.errors import PlacementError
    from hetflow.pipeline import rigid_pipeline
    from hetflow.scheduler import Scheduler
    with pytest.raises(PlacementError, match="transform_bodies.*broad_phase"):
        Scheduler(rigid_pipeline(), placement={"broad_phase": "cuda"})
    mixed = Scheduler(rigid_pipeline(), placement={"broad_phase": "cpu", "sph_density": "cpu",
                                                   "transform_bodies": "cuda",
                                                   "sort_rigid": "cuda"})
    assert mixed.device_of["broad_phase"] == "cpu"


def test_debug_checks_of_body_reduction_and_integration():
    """The debug pass after reduce_bodies flags a NaN particle force in its body's force,
    after integrate_bodies a body faster than the speed limit; each names the body."""
    from hetflow.systems.checks import check_columns_cuda

    def run(system):
        system.impl(CUDA)(w, dt)
        check_columns_cuda(ctx, w, system.checked, system.name)
    w = tiny_world("cuda")
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    ctx, body, rp = w.cuda, w.tables["body"], w.tables["rigid_particle"]
    systems = {s.name: s for s in w.scheduler.systems}
    first = int(body.host("first_particle")[0])
    rp.host("force")[first] = np.nan
    rp["force"].written("cpu")
    run(systems["reduce_bodies"])
    assert ctx.read_flags() == ("reduce_bodies", "body.force", 0, w.entity_of_row("body", 0))
    body.host("force")[:] = 0.0
    body.host("torque")[:] = 0.0  # NaN for body 0 too after the reduction
    body["torque"].written("cpu")
    body.host("v")[2] = (2.0 * w.params.solver.speed_limit_m_s, 0.0, 0.0)
    body["force"].written("cpu")
    body["v"].written("cpu")
    run(systems["integrate_bodies"])
    assert ctx.read_flags() == ("integrate_bodies", "body.v", 2, w.entity_of_row("body", 2))


def test_cpu_broad_phase_with_cuda_narrow_phase_matches_cpu(pair):
    """The supported mix: broad phase on the CPU cores (as in the paper), everything else on
    CUDA; its flags and narrow.box move to the device, and the bodies end where the all-CPU
    run puts them."""
    cpu, _ = pair
    w = tiny_world({"broad_phase": "cpu", **{s: "cuda" for s in (
        "transform_bodies", "sort_fluid", "sort_rigid", "bin_body_particles", "sph_density",
        "boundary_density",
        "sph_forces", "dem_fluid", "boundary_pressure_fluid", "dem_rigid",
        "boundary_pressure_rigid", "reduce_bodies", "integrate_fluid", "integrate_bodies")}})
    dt = w.loop.stable_dt(0.2) * 0.5
    for _ in range(SUBSTEPS):
        w.substep(dt)
    assert [seg[0] for seg in w.scheduler.segments] == ["cpu", "cuda"]
    np.testing.assert_allclose(w.tables["body"].host("x"), cpu.tables["body"].host("x"),
                               rtol=0, atol=POSE_ATOL_M)


def test_body_forces_and_torques_match(pair):
    cpu, gpu = pair
    for key in ("force", "torque"):
        c, g = cpu.tables["body"].host(key), gpu.tables["body"].host(key)
        scale = np.abs(c).max()
        assert scale > 0, key
        np.testing.assert_allclose(g, c, atol=FORCE_RTOL * scale, err_msg=key)


@pytest.mark.parametrize("device", [0, 1])
def test_dynamic_grid_buckets_keep_row_order(pair, device):
    """Inside each real bucket of the dynamic grid the sorted slots keep rigid_particle row
    order, on both devices (CUDA: atomic ranks, then stable_row), so each body's particles
    are one run there: what dem.own_bucket's test of a bucket's first and last slot needs."""
    w = pair[device]
    srt = w.tables["rigid_sorted"]
    start = w.tables["rigid_grid"].host("cell_start")
    part, body = srt.host("particle"), srt.host("body")
    n_flagged = int(start[-2])  # the sentinel bucket's start: the flagged prefix ends there
    assert n_flagged > 0
    bucket = np.repeat(np.arange(len(start) - 2), np.diff(start[:-1]))
    same = bucket[1:] == bucket[:-1]
    assert same.sum() > n_flagged // 2  # buckets of several particles
    assert (np.diff(part[:n_flagged].astype(np.int64))[same[:n_flagged - 1]] > 0).all()
    assert (np.diff(body[:n_flagged])[same[:n_flagged - 1]] >= 0).all()


def test_particle_forces_match(pair):
    cpu, gpu = pair
    flagged = cpu.tables["body"].host("flags")[cpu.tables["rigid_particle"].host("body")] != 0
    c = cpu.tables["rigid_particle"].host("force")[flagged]
    g = gpu.tables["rigid_particle"].host("force")[flagged]
    np.testing.assert_allclose(g, c, atol=FORCE_RTOL * np.abs(c).max())


def test_poses_and_fluid_match(pair):
    cpu, gpu = pair
    bc, bg = cpu.tables["body"], gpu.tables["body"]
    np.testing.assert_allclose(bg.host("x"), bc.host("x"), atol=POSE_ATOL_M)
    np.testing.assert_allclose(bg.host("q"), bc.host("q"), atol=1e-5)
    for key in ("v", "w"):
        c = bc.host(key)
        np.testing.assert_allclose(bg.host(key), c, atol=VEL_RTOL * np.abs(c).max() + 1e-6)
    xc, vc = cpu.fluid_state()
    xg, vg = gpu.fluid_state()
    np.testing.assert_allclose(xg, xc, atol=POSE_ATOL_M)
    np.testing.assert_allclose(vg, vc, atol=VEL_RTOL * np.abs(vc).max() + 1e-6)


def test_segmented_reduction_on_same_input():
    """CUDA reduce_bodies against the float64 per-segment sums of the same particle forces."""
    from hetflow.systems import reduce, reduce_cuda
    w = tiny_world("cuda")
    w.scheduler.cuda_context(w)
    b, rp = w.tables["body"], w.tables["rigid_particle"]
    rng = np.random.default_rng(5)
    rp.host("force")[:] = rng.normal(0, 1, (len(rp), 3))
    rp["force"].written("cpu")
    b.host("flags")[:] = [1, 2, 6, 0]
    b["flags"].written("cpu")
    reduce_cuda.reduce_bodies_system_cuda(w, 0.0)
    b["force"].written(CUDA)
    want = reduce.segment_sums(rp.host("force"), b.host("first_particle"),
                               b.host("particle_count"))
    want[3] = 0.0  # unflagged body
    np.testing.assert_allclose(b.host("force"), want, atol=1e-5)


@gpu_only
def test_rigid_graph_replay_matches_plain_launches():
    from hetflow.cuda_graph import CudaContext
    out = {}
    for graphs in (False, True):
        w = tiny_world("cuda")
        w.cuda = CudaContext(use_graphs=graphs)
        dt = w.loop.stable_dt(0.2) * 0.5
        for _ in range(8):
            w.substep(dt)
        out[graphs] = w.tables["body"].host("x").copy()
    np.testing.assert_allclose(out[True], out[False], atol=1e-7)


@gpu_only
def test_lanes_match_one_stream_bit_for_bit():
    """Systems on concurrent lanes (engine/cuda_graph.py) give what one in-order stream gives:
    a missing hazard between two overlapping systems would show as a race here."""
    from hetflow.cuda_graph import CudaContext
    out = {}
    for lanes in (False, True):
        w = tiny_world("cuda")
        w.cuda = CudaContext(use_graphs=True, use_lanes=lanes)
        dt = w.loop.stable_dt(0.2) * 0.5
        for _ in range(12):
            w.substep(dt)
        out[lanes] = (w.tables["body"].host("x").copy(), w.fluid.host("x").copy())
    np.testing.assert_array_equal(out[True][0], out[False][0])
    np.testing.assert_array_equal(out[True][1], out[False][1])


def test_cuda_systems_touch_only_declared_columns():
    """Every column a CUDA launcher takes (on, device_out, spare_device, replace_device) is one
    its System declares; outputs (device_out, replace_device) are among its writes. The lane
    plan's hazards come from these declarations."""
    from hetflow import table as table_mod
    w = tiny_world("cuda")
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    seen, current = {}, [None]
    originals = {m: getattr(table_mod.Column, m) for m in
                 ("on", "device_out", "spare_device", "replace_device")}

    def spy(method):
        def wrapped(col, *a, **k):
            if current[0] is not None:
                seen.setdefault(current[0], set()).add((method, col.name))
            return originals[method](col, *a, **k)
        return wrapped
    try:
        for m in originals:
            setattr(table_mod.Column, m, spy(m))
        for system in w.scheduler.systems:
            current[0] = system
            system.impl(CUDA)(w, dt)
    finally:
        for m, fn in originals.items():
            setattr(table_mod.Column, m, fn)
    assert len(seen) >= 10
    for system, uses in seen.items():
        declared = set(system.reads) | set(system.writes)
        names = {c for _, c in uses}
        assert names <= declared, f"{system.name} uses undeclared {sorted(names - declared)}"
        outs = {c for m, c in uses if m in ("device_out", "replace_device")}
        assert outs <= set(system.writes), f"{system.name} writes undeclared {outs}"


def test_force_split_and_contact_points_match_cpu(pair):
    """The recording's per-body split (engine/recording_detail.py: fluid share vs contacts)
    and contact points from the CUDA path's declared rigid_particle.force_fluid column."""
    from hetflow import recording_detail as D
    cpu, gpu = pair
    order = np.arange(len(cpu.tables["body"]))
    for c, g in zip(D.body_forces(cpu, order), D.body_forces(gpu, order)):
        np.testing.assert_allclose(g, c, atol=FORCE_RTOL * np.abs(c).max())
    assert np.abs(D.body_forces(cpu, order)[1]).max() > 0  # a body is in the fluid
    pc, pg = D.contact_points(cpu), D.contact_points(gpu)
    assert len(pc[0]) > 0 and sorted(pc[2].tolist()) == sorted(pg[2].tolist())


def test_boundary_density_and_pressure_match(pair):
    """systems/boundary_cuda.py against systems/boundary.py: the fluid's density and gradient
    moment (with the body's boundary shares), pressure, scaled pressure p / S and
    acceleration, and the fluid's force on the body."""
    cpu, gpu = pair
    oc, og = np.argsort(cpu.fluid.host("id")), np.argsort(gpu.fluid.host("id"))
    for key, rtol in (("rho", 1e-5), ("moment", 1e-5), ("p", 1e-3), ("ps", 1e-3),
                      ("a", FORCE_RTOL)):
        c, g = cpu.fluid.host(key)[oc], gpu.fluid.host(key)[og]
        np.testing.assert_allclose(g, c, atol=rtol * np.abs(c).max(), err_msg=key)
    c = cpu.tables["rigid_particle"].host("force_fluid")
    assert np.abs(c).max() > 0  # the body is in the fluid
    g = gpu.tables["rigid_particle"].host("force_fluid")
    np.testing.assert_allclose(g, c, atol=FORCE_RTOL * np.abs(c).max())
