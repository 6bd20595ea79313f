"""The fluid systems' CUDA paths (sort, SPH density, SPH forces, integrate) against their CPU
paths on the same input, with named tolerances; the device-side max speed and NaN flags.
In CI under NUMBA_ENABLE_CUDASIM=1 at tiny sizes; on a real GPU with HETFLOW_REAL_GPU=1."""
import os
import subprocess
import sys

import numpy as np
import pytest

from cuda_util import FLUID_PARTICLES, REAL_GPU, SUBSTEPS, gpu_only
from hetflow.errors import FRAME_STEP, NonFiniteStateError
from hetflow.scenes.fluid import fluid_block
from hetflow.systems import grid, grid_cuda, sph, sph_cuda
from hetflow.table import CUDA, TRANSFERS

# float32 on both sides; the kernels differ only in rounding (fastmath sqrt/div, FMA)
RHO_RTOL = 2e-5            # density, relative
ACC_RTOL = 2e-4            # SPH acceleration, relative to max |a|
SCALED_P_TOL_OF_MAX = 1e-3  # fluid.ps = p / S, relative to max |p / S| (as p's in test_cuda_rigid)
X_ATOL_M = 1e-6            # positions after SUBSTEPS substeps
V_RTOL = 1e-3              # velocities, relative to max |v| (+ 1e-6 m/s)


def stepped_pair(n=FLUID_PARTICLES, substeps=SUBSTEPS, **kw):
    worlds = {}
    for backend in ("cpu", "cuda"):
        w = fluid_block(particles=n, backend=backend, **kw)
        w.velocity_seed = np.random.default_rng(3).normal(0, 0.05, (len(w.fluid), 3))
        w.fluid.host("v")[:] = w.velocity_seed
        w.fluid["v"].written("cpu")
        dt = w.loop.stable_dt(0.2) * 0.5
        for _ in range(substeps):
            w.substep(dt)
        worlds[backend] = w
    return worlds["cpu"], worlds["cuda"]


@pytest.fixture(scope="module")
def pair():
    return stepped_pair()


def test_sort_matches_cpu_exactly():
    rng = np.random.default_rng(0)
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    x = w.fluid.host("x")
    x += rng.uniform(-0.02, 0.02, x.shape).astype(np.float32)  # shuffle cells
    w.fluid["x"].written("cpu")
    perm = rng.permutation(len(x))
    for key in ("x", "v", "id", "entity"):
        w.fluid[key].replace(w.fluid.host(key)[perm].copy())
    want_x = w.fluid.host("x").copy()
    from hetflow.table import Table
    from hetflow.schema import FLUID, GRID
    cpu_t = Table("fluid", FLUID)
    cpu_t.append(len(x), x=want_x, id=w.fluid.host("id"))
    cpu_g = Table("fluid_grid", GRID)
    order = grid.sort_by_cell(cpu_t, w.fluid_grid_spec, cpu_g)
    w.scheduler.cuda_context(w)
    grid_cuda.sort_by_cell_cuda(w.cuda, w.fluid, w.fluid_grid_spec, w.tables["fluid_grid"])
    assert w.fluid["x"].current == {CUDA}
    np.testing.assert_array_equal(w.tables["fluid_grid"].host("cell_start"),
                                  cpu_g.host("cell_start"))
    np.testing.assert_array_equal(w.fluid.host("id"), cpu_t.host("id"))
    np.testing.assert_array_equal(w.fluid.host("x"), want_x[order])


@pytest.mark.parametrize("direct_tiles", [0, grid_cuda.DIRECT_SCAN_TILES])
def test_scan_and_scatter_match_numpy(monkeypatch, direct_tiles):
    """Both scans (one launch up to DIRECT_SCAN_TILES tiles, tile sums + scan above) give
    cell_start = exclusive cumsum of the counts, a scatter that is a permutation grouping rows
    by cell, and counts zeroed for the next sort."""
    from numba import cuda
    from hetflow.cuda_graph import CudaContext
    monkeypatch.setattr(grid_cuda, "DIRECT_SCAN_TILES", direct_tiles)
    rng = np.random.default_rng(5)
    ncells = 2 * grid_cuda.SCAN_TILE + 77  # three tiles
    key = rng.integers(0, ncells, 600).astype(np.int32)
    count = np.bincount(key, minlength=ncells).astype(np.int32)
    rank = np.zeros_like(key)
    seen = {}
    for i, c in enumerate(key):
        rank[i] = seen.get(c, 0)
        seen[c] = rank[i] + 1
    ctx = CudaContext(use_graphs=False)
    count_d, start_d = cuda.to_device(count), cuda.device_array(ncells + 1, np.int32)
    order_d = cuda.device_array(len(key), np.int32)
    grid_cuda.scan_scatter_cuda(ctx, count_d, cuda.to_device(key), cuda.to_device(rank),
                                start_d, order_d, "test")
    start, order = start_d.copy_to_host(), order_d.copy_to_host()
    np.testing.assert_array_equal(start, np.concatenate([[0], np.cumsum(count)]))
    np.testing.assert_array_equal(np.sort(order), np.arange(len(key)))
    np.testing.assert_array_equal(key[order], np.sort(key))
    assert not count_d.copy_to_host().any()


# sph_cuda's two forms; the split one with a fill of 64 threads: the image kernels take
# their list in several rounds (launch_list)
FORMS = [("fused", None), ("split", "64")]


@pytest.mark.parametrize("form,fill", FORMS)
def test_density_and_forces_match_cpu_on_same_input(pair, monkeypatch, form, fill):
    monkeypatch.setenv(sph_cuda.FORM_ENV, form)
    if fill and not REAL_GPU:
        monkeypatch.setenv("HETFLOW_CUDA_FILL_THREADS", fill)
    cpu, gpu = pair
    np.testing.assert_array_equal(cpu.fluid.host("id"), gpu.fluid.host("id"))
    np.testing.assert_allclose(gpu.fluid.host("rho"), cpu.fluid.host("rho"),
                               rtol=RHO_RTOL * max(1, SUBSTEPS / 2))
    # same input: the CPU world's current state through both paths
    grid.sort_fluid_cpu(cpu, 0.0)
    sph.density_system_cpu(cpu, 0.0)
    sph.forces_system_cpu(cpu, 0.0)
    f = cpu.fluid
    rho_c, moment_c, ps_c = f.host("rho"), f.host("moment"), f.host("ps")
    at_face = [sph.face_mask(*xi, cpu.material) != 0 for xi in f.host("x")]
    assert 0 < sum(at_face) < len(at_face)  # particles with mirror images and without
    gpu.scheduler.cuda_context(gpu)
    for key in ("x", "v", "rho", "p", "moment", "ps"):
        gpu.fluid[key].replace(f.host(key).copy())
    gpu.tables["fluid_grid"]["cell_start"].replace(
        cpu.tables["fluid_grid"].host("cell_start").copy())
    sph_cuda.forces_system_cuda(gpu, 0.0)
    gpu.fluid["a"].written(CUDA)
    a_c, a_g = f.host("a"), gpu.fluid.host("a")
    scale = np.abs(a_c).max()
    assert scale > 0
    np.testing.assert_allclose(a_g, a_c, atol=ACC_RTOL * scale)
    sph_cuda.density_system_cuda(gpu, 0.0)
    gpu.fluid["rho"].written(CUDA)
    gpu.fluid["moment"].written(CUDA)
    gpu.fluid["ps"].written(CUDA)
    np.testing.assert_allclose(gpu.fluid.host("rho"), rho_c, rtol=RHO_RTOL)
    np.testing.assert_allclose(gpu.fluid.host("moment"), moment_c, rtol=RHO_RTOL)
    # p / S: p = k (rho - rho0) turns rho's round-off into ~1e-4 of the largest p
    np.testing.assert_allclose(gpu.fluid.host("ps"), ps_c, rtol=0,
                               atol=SCALED_P_TOL_OF_MAX * np.abs(ps_c).max())
    if form == "split":  # both passes listed exactly the face particles, counters back at 0
        want = np.flatnonzero(at_face)
        for system in ("sph_density", "sph_forces"):
            listed = gpu.cuda.scratch[f"{system}.faces"].copy_to_host()[:len(want)]
            np.testing.assert_array_equal(np.sort(listed), want)
            assert not gpu.cuda.scratch[f"{system}.face_count"].copy_to_host().any()


def test_register_caps_are_read_by_kernel_name_and_bad_ones_refused(monkeypatch):
    """sph_cuda.max_registers: MAX_REGISTERS with $HETFLOW_SPH_MAX_REGISTERS over it, by
    kernel name; an unknown kernel or a cap ptxas cannot honour is refused, not dropped."""
    from hetflow.errors import ParameterError
    monkeypatch.delenv(sph_cuda.MAX_REGISTERS_ENV, raising=False)
    assert sph_cuda.max_registers() == sph_cuda.MAX_REGISTERS
    monkeypatch.setenv(sph_cuda.MAX_REGISTERS_ENV, "density_pairs=48, forces=0")
    caps = sph_cuda.max_registers()
    assert caps["density_pairs"] == 48 and caps["forces"] == 0
    assert {k: v for k, v in caps.items() if k != "density_pairs"} == \
        {k: v for k, v in sph_cuda.MAX_REGISTERS.items() if k != "density_pairs"}
    for bad in ("density=8", "density=300", "densty=48", "density", "density=-1"):
        monkeypatch.setenv(sph_cuda.MAX_REGISTERS_ENV, bad)
        with pytest.raises(ParameterError, match=sph_cuda.MAX_REGISTERS_ENV):
            sph_cuda.max_registers()


def test_split_form_and_image_lanes_are_chosen_by_size_or_by_name(monkeypatch):
    """sph_cuda.split_form: split from SPLIT_FILL times the resident threads on, or as
    $HETFLOW_SPH_FORM names it; any other name is refused, not taken as auto. The image
    kernels' lanes: IMAGE_LANES, or a power of two dividing the block from the environment."""
    from hetflow.errors import ParameterError
    monkeypatch.setenv("HETFLOW_CUDA_FILL_THREADS", "1000")
    monkeypatch.delenv(sph_cuda.FORM_ENV, raising=False)
    edge = int(sph_cuda.SPLIT_FILL * 1000)
    assert not sph_cuda.split_form(edge - 1) and sph_cuda.split_form(edge)
    monkeypatch.setenv(sph_cuda.FORM_ENV, "fused")
    assert not sph_cuda.split_form(10 ** 9)
    monkeypatch.setenv(sph_cuda.FORM_ENV, "split")
    assert sph_cuda.split_form(1)
    monkeypatch.setenv(sph_cuda.FORM_ENV, "fast")
    with pytest.raises(ParameterError, match="HETFLOW_SPH_FORM"):
        sph_cuda.split_form(1)
    assert sph_cuda.image_lanes() == sph_cuda.IMAGE_LANES
    monkeypatch.setenv(sph_cuda.IMAGE_LANES_ENV, "4")
    assert sph_cuda.image_lanes() == 4
    for bad in ("3", "0", "four"):
        monkeypatch.setenv(sph_cuda.IMAGE_LANES_ENV, bad)
        with pytest.raises(ParameterError, match=sph_cuda.IMAGE_LANES_ENV):
            sph_cuda.image_lanes()


def test_whole_steps_match_cpu(pair):
    cpu, gpu = pair
    xc, vc = cpu.fluid_state()
    xg, vg = gpu.fluid_state()
    np.testing.assert_allclose(xg, xc, atol=X_ATOL_M)
    np.testing.assert_allclose(vg, vc, atol=V_RTOL * np.abs(vc).max() + 1e-6)


def test_whole_steps_match_cpu_in_the_split_form(monkeypatch):
    """The split form stepped (on a card: graph replays, each reusing the face lists, whose
    counters the image kernels zero) against the CPU, several rounds per image kernel."""
    monkeypatch.setenv(sph_cuda.FORM_ENV, "split")
    monkeypatch.setenv("HETFLOW_CUDA_FILL_THREADS", "64" if not REAL_GPU else "4096")
    cpu, gpu = stepped_pair()
    xc, vc = cpu.fluid_state()
    xg, vg = gpu.fluid_state()
    np.testing.assert_allclose(xg, xc, atol=X_ATOL_M)
    np.testing.assert_allclose(vg, vc, atol=V_RTOL * np.abs(vc).max() + 1e-6)


def test_state_stays_on_device_across_steps():
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    dt = w.loop.stable_dt(0.0) * 0.5
    w.substep(dt)
    TRANSFERS.reset()
    for _ in range(2):
        w.substep(dt)
    moved = {k: n for k, n in TRANSFERS.by_column.items()}
    assert moved == {}, moved  # no column moved either way; the frame record's 16 bytes
    x, _ = w.fluid_state()  # a user query moves x (and v, id) to the host, counted
    assert TRANSFERS.by_column[("fluid.x", "cpu")] == 1
    assert np.isfinite(x).all()


def test_device_max_speed_matches_host():
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    rng = np.random.default_rng(1)
    w.fluid.host("v")[:] = rng.normal(0, 0.3, (len(w.fluid), 3))
    want = float(np.sqrt((w.fluid.host("v").astype(np.float64) ** 2).sum(1).max()))
    w.scheduler.cuda_context(w)
    for key in ("x", "v"):
        w.fluid[key].on(CUDA)
        w.fluid[key].written(CUDA)
    got = w.loop._device_max_speed()
    assert got == pytest.approx(want, rel=1e-6)


def test_frame_start_speed_is_the_end_of_frame_probes_until_the_fluid_is_written():
    """The end-of-frame probe's |v|max (one graph, 16 bytes back) is the next frame's: no
    launch at the frame start; a write to the fluid's velocities makes a new probe."""
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    dt = w.loop.stable_dt(0.0) * 0.5
    for _ in range(3):
        w.substep(dt)
    ctx = w.cuda
    n0 = ctx.launches + ctx.graph_launches
    got = w.loop.max_speed()
    assert ctx.launches + ctx.graph_launches == n0
    v = w.fluid["v"].on(CUDA).copy_to_host().astype(np.float64)
    assert got == pytest.approx(float(np.sqrt((v ** 2).sum(1).max())), rel=1e-6)
    w.fluid["v"].written(CUDA)  # as a system writing it would
    assert w.loop.max_speed() == pytest.approx(got, rel=1e-6)
    assert ctx.launches + ctx.graph_launches > n0


@pytest.mark.parametrize("debug, system", [(True, "integrate_fluid"), (False, FRAME_STEP)])
def test_device_check_names_system_and_entity(debug, system):
    """Over the speed limit: the debug pass names the integration that wrote v; the
    end-of-frame pass finds it in the State the step left (the |v|max reduction)."""
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda", speed_limit_m_s=1e-3)
    w.scheduler.debug_checks = debug
    dt = w.loop.stable_dt(0.0) * 0.5
    with pytest.raises(NonFiniteStateError) as err:
        for _ in range(50):
            w.substep(dt)  # gravity accelerates the fluid past 1 mm/s
    assert err.value.system == system
    assert err.value.entity == 0 and err.value.index is not None
    assert "fluid.v" in str(err.value)


def test_device_check_names_density_for_nan_input():
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    w.scheduler.debug_checks = True
    dt = w.loop.stable_dt(0.0) * 0.5
    w.substep(dt)
    mat = w.material.copy()
    mat[sph.M_MASS] = np.nan  # a corrupted constant: density is the first to go bad
    w.material = mat
    with pytest.raises(NonFiniteStateError) as err:
        w.substep(dt)
    assert err.value.system == "sph_density"


def test_device_check_names_forces_not_their_reader():
    """A NaN viscosity: the debug pass names sph_forces, not the integration that reads
    its rows."""
    w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    w.scheduler.debug_checks = True
    dt = w.loop.stable_dt(0.0) * 0.5
    w.substep(dt)
    mat = w.material.copy()
    mat[sph.M_MU] = np.nan  # only the forces read it: they are the first to go bad
    w.material = mat
    with pytest.raises(NonFiniteStateError) as err:
        w.substep(dt)
    assert err.value.system == "sph_forces" and "fluid.a" in str(err.value)


@gpu_only
def test_graph_replay_matches_plain_launches():
    from hetflow.cuda_graph import CudaContext
    out = {}
    for graphs in (False, True):
        w = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
        w.cuda = CudaContext(use_graphs=graphs)
        dt = w.loop.stable_dt(0.0) * 0.5
        for _ in range(8):
            w.substep(dt)
        out[graphs] = w.fluid_state()
        if graphs:  # the step's two (double buffers), and the end-of-frame probe's
            step = [k for k in w.cuda.graphs if k[0][0] != "probe"]
            assert w.cuda.graph_launches >= 4 and len(step) == 2
            assert len(w.cuda.graphs) > len(step)
    np.testing.assert_array_equal(out[True][0], out[False][0])
    np.testing.assert_array_equal(out[True][1], out[False][1])


@gpu_only
def test_kernels_compile_to_float32_only():
    """No accidental float64 in the PTX of any kernel the fluid and rigid steps launched (a
    bare 1.0 or a float32-int comparison would do it)."""
    import importlib
    from test_cuda_rigid import tiny_world
    w = fluid_block(particles=1024, backend="cuda")
    w.step()
    w = tiny_world("cuda")
    w.step()
    kernels = {}
    for mod in ("grid_cuda", "sph_cuda", "integrate_cuda", "checks", "broadphase_cuda",
                "rigid_cuda", "rigidgrid_cuda", "dem_cuda", "reduce_cuda", "boundary_cuda",
                "fluid_box_cuda"):
        m = importlib.import_module(f"hetflow.systems.{mod}")
        kernels.update({f"{mod}.{k}": v for k, v in m.cuda_kernels().items()})
    found = 0
    for name, k in kernels.items():
        if not hasattr(k, "inspect_asm") or getattr(k, "targetoptions", {}).get("device"):
            continue
        for sig, ptx in k.inspect_asm().items():
            found += 1
            lines = [ln for ln in ptx.splitlines()
                     if ".f64" in ln and not ln.strip().startswith("//")]
            assert not lines, f"{name} {sig} uses float64: {lines[:3]}"
    assert found >= 20, found


def test_cuda_without_device_is_a_clear_error():
    if REAL_GPU:
        pytest.skip("a real device is present")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    env["HETFLOW_BACKEND"] = "cuda"
    code = ("from hetflow.scenes.fluid import fluid_block\n"
            "from hetflow.errors import CudaUnavailableError\n"
            "try:\n    fluid_block(particles=64)\n"
            "except CudaUnavailableError as e:\n    print('RAISED', e)\n")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert "RAISED" in r.stdout, r.stdout + r.stderr
    assert "no CUDA device" in r.stdout


def test_every_launched_kernel_compiles_for_sm90_without_float64():
    """Every kernel the small CUDA worlds launch (under the simulator), compiled to sm_90 PTX
    with the argument types it was launched with (NVVM only, no device): it compiles, as
    on the card, and is float32 throughout; tools/ptx_check.py lists what fails."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    r = subprocess.run([sys.executable, "-m", "hetflow.tools.ptx_check"], env=env,
                       capture_output=True, text=True, timeout=600)
    if "float64 in:" not in r.stdout:
        if "nvvm" in r.stderr.lower():  # no NVVM on this machine: nothing to compile with
            pytest.skip(f"could not compile PTX here: {r.stderr.strip().splitlines()[-1:]}")
        pytest.fail(f"ptx_check failed:\n{r.stderr[-3000:]}")
    assert "not compiling: none" in r.stdout and "float64 in: none" in r.stdout, r.stdout
    assert r.returncode == 0, r.stdout
    launched = int(r.stdout.split(" launches of ")[1].split()[0])
    assert launched >= 25, r.stdout  # every stage of the step reached its kernels


def test_register_report_reads_ptxas_counts_for_sm90():
    """tools/ptx_check.registers (`ptx_check --registers`): a kernel's PTX linked for sm_90
    by nvJitLink reports its registers and spills; a kernel that keeps 40 float32 values
    live uses more registers than one that keeps 1, and neither spills."""
    if REAL_GPU:
        pytest.skip("compiles PTX under the host's NVVM (CI); the card runs the kernels")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    code = ("from numba import cuda, float32\n"
            "from hetflow.tools import ptx_check\n"
            "def small(a):\n    a[cuda.grid(1)] += 1.0\n"
            "def wide(a):\n    i = cuda.grid(1)\n"
            + "".join(f"    v{k} = a[i + {k}] * a[i + {k + 1}]\n" for k in range(40))
            + "    a[i] = " + " * ".join(f"v{k}" for k in range(40)) + "\n"
            "for f in (small, wide):\n"
            "    ptx, _ = cuda.compile_ptx(f, 'void(float32[::1])', cc=(9, 0))\n"
            "    print(*ptx_check.registers(ptx))\n")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300)
    if r.returncode != 0 and "nvvm" in r.stderr.lower():
        pytest.skip(f"could not compile PTX here: {r.stderr.strip().splitlines()[-1:]}")
    assert r.returncode == 0, r.stderr[-2000:]
    (small, s_st, s_ld), (wide, w_st, w_ld) = [tuple(map(int, ln.split()))
                                              for ln in r.stdout.split("\n") if ln]
    assert 0 < small < wide <= 255 and s_st == s_ld == w_st == w_ld == 0


def test_group_for_keeps_threads_within_the_fill_and_rejects_a_bad_setting(monkeypatch):
    from hetflow.errors import ParameterError
    from hetflow.systems.coop_cuda import FILL_THREADS_ENV, group_for
    monkeypatch.setenv(FILL_THREADS_ENV, "1000")
    for n in (10, 100, 400):
        g = group_for(n)
        assert g >= 1 and g & (g - 1) == 0 and (n * g <= 1000 or g == 1)
        assert 2 * g * n > 1000 or g == group_for(1)  # the largest that fits
    assert group_for(2000) == 1
    monkeypatch.setenv(FILL_THREADS_ENV, "lots")
    with pytest.raises(ParameterError, match=FILL_THREADS_ENV):
        group_for(10)


def test_group_for_gives_no_lane_without_a_row(monkeypatch):
    """A query walking `rows` cell rows gets at most that many lanes (a power of two): the
    fluid grid's 9 rows 8 lanes, a hash grid's 25 rows 16; the fill still caps it."""
    from hetflow.systems import coop_cuda
    monkeypatch.setattr(coop_cuda, "simulator_enabled", lambda: False)  # the real-GPU rule
    monkeypatch.setenv(coop_cuda.MAX_GROUP_ENV, "16")
    monkeypatch.setenv(coop_cuda.FILL_THREADS_ENV, str(1 << 20))
    assert coop_cuda.group_for(1000, rows=coop_cuda.FLUID_GRID_ROWS) == 8
    assert coop_cuda.group_for(1000, rows=25) == 16
    assert coop_cuda.group_for(1000, rows=1) == 1
    assert coop_cuda.group_for(1 << 17, rows=25) == 8  # 2^17 x 8 = the fill


def test_the_sph_group_fills_what_the_card_keeps_resident_of_its_kernel(monkeypatch, capsys):
    """coop_cuda.kernel_fill: SMs x the 128-thread blocks an SM holds at the kernel's
    registers (a warp's registers in 256s, 65,536 an SM), at most its threads an SM; the SPH
    launches take their group from it, so 65,536 particles of a 96-register kernel get one
    thread each where the device's 2,048 threads an SM would give four. A kernel whose
    registers cannot be read keeps the device rule, said on stderr."""
    from types import SimpleNamespace

    import numba.cuda
    from hetflow.systems import coop_cuda
    dev = SimpleNamespace(MULTIPROCESSOR_COUNT=132, MAX_THREADS_PER_MULTI_PROCESSOR=2048,
                          MAX_REGISTERS_PER_MULTIPROCESSOR=65536)
    monkeypatch.setattr(numba.cuda, "get_current_device", lambda: dev, raising=False)
    monkeypatch.setattr(coop_cuda, "_resident", [132 * 2048])  # the device's thread limit
    assert coop_cuda.resident_at(96) == 132 * 640   # 5 blocks
    assert coop_cuda.resident_at(80) == 132 * 768   # 6
    assert coop_cuda.resident_at(56) == 132 * 1152  # 9
    assert coop_cuda.resident_at(48) == 132 * 1280  # 10
    assert coop_cuda.resident_at(16) == 132 * 2048  # the thread limit
    monkeypatch.setattr(coop_cuda, "simulator_enabled", lambda: False)
    monkeypatch.delenv(coop_cuda.FILL_THREADS_ENV, raising=False)
    monkeypatch.setenv(coop_cuda.MAX_GROUP_ENV, "16")

    class Kernel:
        py_func = SimpleNamespace(__name__="forces_like")

        def __init__(self, regs):
            self.regs, self.compiled = regs, []

        def typeof_pyval(self, value):
            return type(value).__name__

        def compile(self, types):
            if self.regs is None:
                raise RuntimeError("no cufunc")
            self.compiled.append(types)
            return SimpleNamespace(regs_per_thread=self.regs)
    heavy = Kernel(96)
    fill = coop_cuda.kernel_fill(heavy, (np.zeros(3), 1.5))
    assert fill == 132 * 640 and heavy.compiled == [("ndarray", "float", "int")]
    assert coop_cuda.kernel_fill(heavy, ()) == fill and len(heavy.compiled) == 1  # once
    rows = coop_cuda.FLUID_GRID_ROWS
    assert coop_cuda.group_for(65536, rows, fill) == 1
    assert coop_cuda.group_for(65536, rows) == 4     # the device's threads alone
    assert coop_cuda.group_for(8192, rows, fill) == 8  # S4's fluid: unchanged
    assert coop_cuda.kernel_fill(Kernel(None), ()) == 132 * 2048
    assert "no register count for forces_like" in capsys.readouterr().err
    monkeypatch.setenv(coop_cuda.FILL_THREADS_ENV, "1000")  # tuning overrides the kernel's
    assert coop_cuda.kernel_fill(Kernel(96), ()) == 1000


def test_device_bytes_account_for_the_fluid_columns():
    """`hetflow bench gpu` reports bytes per particle on the device (issue 17) from
    CudaContext.device_bytes: at least the fluid's float32 x, v, a, rho, p device copies."""
    world = fluid_block(particles=FLUID_PARTICLES, backend="cuda")
    world.substep(world.loop.stable_dt(0.0) * 0.5)
    b = world.cuda.device_bytes(world.tables)
    n = len(world.fluid)
    assert b["columns"] >= n * 4 * (3 + 3 + 3 + 1 + 1)
    assert b["total"] == b["columns"] + b["scratch"] + b["constants"] and b["scratch"] > 0
