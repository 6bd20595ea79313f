"""Compile every CUDA kernel, with the argument types it is launched with, to PTX for sm_90
(no GPU needed: NVVM only), and list the lines that use float64.

`python -m hetflow.tools.ptx_check` runs in two processes:
1. under numba's CUDA simulator (a child process), a small world that reaches every stage
   of the step on CUDA (scenes.rigid.every_contact, with and without the debug checks, and
   the broad phase's pair list, the fluid-outside-the-world count) and record each launch
   of a kernel made by `jit.cuda_kernel`: its name and the numba types of its arguments;
2. without the simulator, each recorded (kernel, types) compiled for sm_90 as the card would
   compile it: a kernel that does not type or lower there fails here, and a float64 line
   (a bare Python float in float32 arithmetic runs 12x slower) is listed.
It prints the kernels that did not compile, those with float64 and those that were made but
never launched, and exits 1 on any of the first two. `--registers` instead prints each
launched kernel's registers and spill bytes for sm_90 (nvJitLink's ptxas report).
"""
import hashlib
import json
import os
import pickle
import subprocess
import sys
import tempfile

# Factories that make the CUDA kernels (modules with cuda_kernels(), and those below).
FACTORY_MODULES = ("grid_cuda", "sph_cuda", "integrate_cuda", "checks", "broadphase_cuda",
                   "rigid_cuda", "rigidgrid_cuda", "dem_cuda", "reduce_cuda", "boundary_cuda",
                   "fluid_box_cuda", "body_bins_cuda")


def launch_worlds():
    """Step a small world on CUDA (the simulator in practice: every thread a Python thread,
    so one world of a few hundred particles and two substeps), so that every kernel of the
    step is launched with the types the engine gives it: the fluid's and every rigid stage's
    (scenes.rigid.every_contact), the debug checks, the broad phase's pair list and the
    frame's count of fluid outside the world (bounds.py), and the SPH passes' split form."""
    from hetflow import bounds
    from hetflow.scenes.rigid import every_contact
    from hetflow.systems import broadphase_cuda, sph_cuda
    w = every_contact("cuda")
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    w.scheduler.debug_checks = True
    w.substep(dt)
    body = w.tables["body"]
    broadphase_cuda.pairs_cuda(w.cuda, body["aabb_min"].on("cuda"), body["aabb_max"].on("cuda"))
    bounds.count_outside_cuda(w, w.fluid["x"].on("cuda"), *bounds.world_bounds_m(w.params))
    before = os.environ.get(sph_cuda.FORM_ENV)
    os.environ[sph_cuda.FORM_ENV] = "split"  # the SPH passes' form for many particles
    try:
        sph_cuda.density_system_cuda(w, dt)
        sph_cuda.forces_system_cuda(w, dt)
    finally:
        if before is None:
            del os.environ[sph_cuda.FORM_ENV]
        else:
            os.environ[sph_cuda.FORM_ENV] = before


def record_launches(path):
    """Run launch_worlds with CudaContext.launch_blocks recording (kernel name, argument
    types) for each kernel made by jit.cuda_kernel; pickle the distinct ones to `path`."""
    import numba
    from hetflow.cuda_graph import CudaContext
    from hetflow.systems import jit
    seen, launch = {}, CudaContext.launch_blocks

    def recording(self, kernel, blocks, block, *args):
        names = {id(k): name for name, k in jit.CUDA_KERNELS.items()}
        if id(kernel) in names:
            types = tuple(numba.typeof(getattr(a, "_ary", a)) for a in args)
            seen.setdefault((names[id(kernel)], types), None)
        return launch(self, kernel, blocks, block, *args)
    CudaContext.launch_blocks = recording
    try:
        launch_worlds()
    finally:
        CudaContext.launch_blocks = launch
    with open(path, "wb") as f:
        pickle.dump({"launched": list(seen), "made": sorted(jit.CUDA_KERNELS)}, f)


def make_every_kernel():
    """{name: kernel} of every kernel the factories make (jit.CUDA_KERNELS once built)."""
    import importlib
    from hetflow import bounds
    from hetflow.systems import jit
    for mod in FACTORY_MODULES:
        importlib.import_module(f"hetflow.systems.{mod}").cuda_kernels()
    bounds._cuda_count_kernel()
    return dict(jit.CUDA_KERNELS)


class _Sm90:
    compute_capability = (9, 0)


def _pretend_sm90():
    """Without a GPU, device functions that ask for the current device's compute capability
    get sm_90's."""
    from numba import cuda
    from numba.cuda import dispatcher
    if not cuda.is_available():
        dispatcher.get_current_device = lambda: _Sm90()


def compile_launched(launched):
    """{name + types: float64 lines} for each (name, types) launched; a kernel that does not
    compile is {..: ["does not compile: ..."]}."""
    from numba import cuda
    _pretend_sm90()
    kernels, out = make_every_kernel(), {}
    for name, types in launched:
        label = f"{name}{types}"
        kernel = kernels.get(name)
        if kernel is None:
            out[label] = [f"does not compile: no factory in FACTORY_MODULES makes {name}"]
            continue
        fastmath = kernel.targetoptions.get("fastmath", False)
        path = _answer_path(kernel, str(types), fastmath)
        if path is not None and path.exists():
            out[label] = json.loads(path.read_text())
            continue
        try:
            ptx, _ = cuda.compile_ptx(kernel.py_func, types, cc=(9, 0), fastmath=fastmath)
        except Exception as exc:  # any typing or lowering error: that is the finding
            out[label] = [f"does not compile: {type(exc).__name__}: {exc}"[:2000]]
            continue
        out[label] = [ln.strip() for ln in ptx.splitlines()
                      if ".f64" in ln and not ln.strip().startswith("//")]
        if path is not None:
            _keep(path, out[label])
    return out


def registers(ptx, max_registers=None):
    """(registers, spill store bytes, spill load bytes) of one kernel's PTX once linked for
    sm_90 by the venv's nvJitLink with ptxas' report (-Xptxas=-v), no GPU needed: how many
    threads an SM keeps resident (65,536 registers) and whether it spills (2026-12-24: the
    SPH kernels' 48 -> 88 registers halved them, docs/results.md)."""
    import re
    from cuda.bindings import nvjitlink
    data = ptx.encode()
    options = ["-arch=sm_90", "-Xptxas=-v"] + (
        [f"-maxrregcount={max_registers}"] if max_registers else [])
    handle = nvjitlink.create(len(options), options)
    try:
        nvjitlink.add_data(handle, nvjitlink.InputType.PTX, data, len(data), "kernel.ptx")
        nvjitlink.complete(handle)
        log = bytearray(nvjitlink.get_info_log_size(handle))
        nvjitlink.get_info_log(handle, log)
    finally:
        nvjitlink.destroy(handle)
    text = log.decode(errors="replace")
    found = [re.search(pattern, text) for pattern in (
        r"Used (\d+) registers", r"(\d+) bytes spill stores", r"(\d+) bytes spill loads")]
    if not all(found):
        raise RuntimeError(f"no register report in nvJitLink's log: {text[-500:]}")
    return tuple(int(m.group(1)) for m in found)


def register_table(launched):
    """{name + types: registers()} for each (name, types) launched (`--registers`)."""
    from numba import cuda
    _pretend_sm90()
    kernels, out = make_every_kernel(), {}
    for name, types in launched:
        kernel = kernels[name]
        ptx, _ = cuda.compile_ptx(kernel.py_func, types, cc=(9, 0),
                                  fastmath=kernel.targetoptions.get("fastmath", False))
        out[f"{name.rsplit('.', 1)[-1]}{types}"] = registers(
            ptx, kernel.targetoptions.get("max_registers"))
    return out


def _answer_path(kernel, sig, fastmath):
    from hetflow.systems import kcache
    if not kcache.enabled():
        return None
    key = hashlib.sha256(f"{kcache.closure_key(kernel.py_func)} {sig} {fastmath} sm_90"
                         .encode()).hexdigest()[:24]
    return kcache.cache_dir() / "ptx64" / f"{kernel.py_func.__name__}-{key}.json"


def _keep(path, lines):
    """Write the answer (temporary + rename: two test runs at once are safe); a cache
    folder that cannot be written just means compiling again next time."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(lines))
        os.replace(tmp, path)
    except OSError:
        pass


def recorded_launches():
    """Run record_launches in a child process under the simulator; its pickle."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "launched.pkl")
        env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1")
        r = subprocess.run([sys.executable, "-m", "hetflow.tools.ptx_check", "--record", path],
                           env=env, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"recording the launches failed:\n{r.stderr[-3000:]}")
        with open(path, "rb") as f:
            return pickle.load(f)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--record"]:
        record_launches(argv[1])
        return 0
    rec = recorded_launches()
    if argv[:1] == ["--registers"]:  # registers and spills of each launched kernel
        for label, (regs, stores, loads) in register_table(rec["launched"]).items():
            print(f"{regs:4d} registers, spills {stores}/{loads} B stored/loaded: {label}")
        return 0
    answers = compile_launched(rec["launched"])
    broken = {k: v for k, v in answers.items() if v and v[0].startswith("does not compile")}
    f64 = {k: v for k, v in answers.items() if v and k not in broken}
    for label, lines in broken.items():
        print(f"{label}: {lines[0]}")
    for label, lines in f64.items():
        print(f"{label}: {len(lines)} float64 lines, e.g. {lines[:3]}")
    launched = {name for name, _ in rec["launched"]}
    print(f"compiled {len(answers)} launches of {len(launched)} kernels for sm_90")
    print("never launched:", sorted(set(rec["made"]) - launched) or "none")
    print("not compiling:", sorted(broken) or "none")
    print("float64 in:", sorted(f64) or "none")
    return 1 if broken or f64 else 0


if __name__ == "__main__":
    sys.exit(main())
