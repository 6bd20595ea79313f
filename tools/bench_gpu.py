"""`hetflow bench gpu`: the CUDA step at scale, and the paper scenes S1-S4.

For each case: ms per step (one substep of every system, after warm-up, graphs captured),
particle-steps/s, kernels per step (kernel nodes of the captured graph, or launches of a
plain step), host time per step and its share of the step (what the Python side costs to
issue the step: launches, or one graph launch), and a per-kernel split from a profiled
pass (CUDA events around each plain launch). `--json` prints one JSON object.

    hetflow bench gpu --fluid 65536,262144,1048576 --teapots 0,1000,10000 --paper
"""
import datetime
import json
import platform
import time

import numpy as np


def add_bench_cli(bench_sub):
    p = bench_sub.add_parser("gpu", help="CUDA scaling series and paper scenes on the GPU")
    p.add_argument("--fluid", default="65536,262144,1048576",
                   help="comma-separated fluid particle counts")
    p.add_argument("--teapots", default="0", help="comma-separated teapot counts per size")
    p.add_argument("--paper", action="store_true", help="also the paper scenes S1-S4")
    p.add_argument("--scenes", default="1,2,3,4", help="which paper scenes with --paper")
    p.add_argument("--steps", type=int, default=200, help="timed steps per case")
    p.add_argument("--graphs", choices=("on", "off", "both"), default="on")
    p.add_argument("--no-profile", action="store_true", help="skip the per-kernel pass")
    p.add_argument("--checks", choices=("on", "off", "both"), default="on",
                   help="device NaN/speed checks in the step (off: to see what they cost)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="also write the JSON object here after "
                   "every case (partial results survive a timeout)")
    p.set_defaults(func=run)


def _device():
    from numba import cuda
    dev = cuda.get_current_device()
    name = getattr(dev, "name", "CUDA simulator")
    name = name.decode() if isinstance(name, bytes) else str(name)
    return {"name": name, "compute_capability": list(getattr(dev, "compute_capability", ()))}


def _sync(world):
    if getattr(world, "cuda", None) is not None:
        world.cuda.synchronize()


def _particles(world):
    n = len(world.fluid)
    for name in ("rigid_particle", "rigid"):
        if name in world.tables:
            n += len(world.tables[name])
    return n


def measure(world, steps, graphs=True, profile=True, checks=True):
    """Time `steps` substeps of `world` (already built with backend cuda)."""
    from hetflow.cuda_graph import CudaContext
    world.cuda = CudaContext(use_graphs=graphs)
    world.scheduler.check_finite = checks
    dt = world.loop.stable_dt(world.loop.max_speed()) * 0.5
    t0 = time.perf_counter()
    world.substep(dt)
    compile_s = time.perf_counter() - t0
    ctx = world.cuda
    n0 = ctx.launches
    world.loop._advance(dt)
    _sync(world)
    plain_kernels = ctx.launches - n0
    for _ in range(4):  # capture both double-buffer graphs
        world.loop._advance(dt)
    _sync(world)
    seg = [t for name, t in world.scheduler.timings.items() if name.startswith("cuda:")]
    world.scheduler.end_frame(world)
    for t in world.scheduler.timings.values():
        t.reset()
        t.host_s = 0.0
    l0, g0, m0 = ctx.launches, ctx.graph_launches, ctx.memcpys
    t1 = time.perf_counter()
    for _ in range(steps):
        world.loop._advance(dt)
    host_issue_s = time.perf_counter() - t1
    _sync(world)
    wall = time.perf_counter() - t1
    world.scheduler.end_frame(world)
    host_seg_s = sum(getattr(t, "host_s", 0.0) for t in seg)
    gpu_seg_ms = sum(t.mean_ms for t in seg)
    n = _particles(world)
    flagged = {}
    if "body" in world.tables and len(world.tables["body"]):
        f = world.tables["body"].host("flags")
        flagged = {"bodies": int(len(f)), "flagged_F": int(np.count_nonzero(f & 1)),
                   "flagged_R": int(np.count_nonzero(f & 2)),
                   "flagged_S": int(np.count_nonzero(f & 4)),
                   "culled": int(np.count_nonzero(f == 0))}
    out = {"particles": n, "bodies": flagged, "checks": bool(checks), "fluid_particles": len(world.fluid), "steps": steps,
           "graphs": bool(ctx.use_graphs),
           "ms_per_step": 1e3 * wall / steps, "steps_per_s": steps / wall,
           "particle_steps_per_s": n * steps / wall,
           "gpu_ms_per_step": gpu_seg_ms,
           "kernels_per_step": ctx.kernels_per_replay() if ctx.use_graphs else plain_kernels,
           "plain_launches_per_step": plain_kernels,
           "python_launches_per_step": (ctx.launches - l0) / steps,
           "graph_launches_per_step": (ctx.graph_launches - g0) / steps,
           "memcpys_per_step": (ctx.memcpys - m0) / steps,
           "host_ms_per_step": 1e3 * host_issue_s / steps,
           "host_launch_ms_per_step": 1e3 * host_seg_s / steps,
           "host_launch_share": host_seg_s / wall,
           "compile_s": compile_s,
           "lanes": [ln for ln in world.scheduler.log if ln.startswith("CUDA lanes")],
           "device_bytes": ctx.device_bytes(world.tables),
           "device_bytes_per_particle": ctx.device_bytes(world.tables)["total"] / max(n, 1),
           "driver_used_bytes": _driver_used_bytes(),
           "devices": sorted(set(world.scheduler.device_of.values()))}
    if profile:
        ctx.profile_kernels = []
        saved = ctx.use_graphs
        ctx.use_graphs = False
        k = 20
        for _ in range(k):
            world.loop._advance(dt)
        times = ctx.kernel_times_ms()
        ctx.profile_kernels, ctx.use_graphs = None, saved
        world.scheduler.end_frame(world)
        out["kernel_ms"] = {name: float(np.sum(v)) / k for name, v in times.items()}
        out["kernel_launches"] = {name: len(v) / k for name, v in times.items()}
        out["profile_floor_ms"] = ctx.profile_floor_ms()
    return out


def _driver_used_bytes():
    """Device memory in use by everything on the card, as the driver counts it (pools and
    the context included), or None under the simulator."""
    from numba import cuda
    try:
        free, total = cuda.current_context().get_memory_info()
    except Exception:  # the simulator has no memory info; the world's own count stands
        return None
    return int(total - free)


TEAPOT_RADIUS_M = 0.006   # the bench's teapots: 76 particles of this radius
TEAPOT_PITCH_BOUNDS = 2.2  # lattice pitch in bounding radii (jittered by +-5%)


def teapot_lattice(count, lo, hi, fluid_top_m, bound_m, seed=0):
    """(count, 3) centres of a jittered lattice over the floor area [lo, hi] (x, z), the
    lowest layer just above fluid_top_m (those over the fluid touch it: F), the rest stacked
    above (apart: culled)."""
    rng = np.random.default_rng(seed)
    pitch = TEAPOT_PITCH_BOUNDS * bound_m
    nx = max(1, int((hi[0] - lo[0]) // pitch))
    nz = max(1, int((hi[2] - lo[2]) // pitch))
    k = np.arange(count)
    pos = np.stack([lo[0] + (0.5 + k % nx) * pitch,
                    fluid_top_m + bound_m * 0.8 + (k // (nx * nz)) * pitch,
                    lo[2] + (0.5 + (k // nx) % nz) * pitch], 1)
    return pos + rng.uniform(-0.05, 0.05, pos.shape) * pitch


def teapot_world(n, teapots, backend="cuda"):
    """fluid_block(n) with `teapots` teapots (teapot_lattice) in a tank tall enough for
    their layers: the container's faces hold bodies, so none may start outside it."""
    from hetflow.rigid import teapot_shape
    from hetflow.scenes.fluid import block_counts, fluid_block
    shape, spacing_m = teapot_shape(TEAPOT_RADIUS_M), 0.01
    size = np.array(block_counts(n)) * spacing_m
    probe = teapot_lattice(teapots, (0, 0, 0), 2.0 * size, size[1], shape.bound_m)  # high
    height = max(2.0 * size[1], float(probe[:, 1].max()) + 2.0 * shape.bound_m)
    world = fluid_block(particles=n, spacing_m=spacing_m, backend=backend,
                        tank_height_m=height)
    c, top = world.params.container, float(world.fluid.host("x")[:, 1].max())
    world.add_bodies(shape, teapot_lattice(teapots, c.min_m, c.max_m, top, shape.bound_m))
    return world


def fluid_case(n, teapots, steps, graphs, profile, checks=True):
    from hetflow.scenes.fluid import fluid_block
    world = teapot_world(n, teapots) if teapots else fluid_block(particles=n, backend="cuda")
    r = measure(world, steps, graphs, profile, checks)
    r.update(case=f"fluid {n}" + (f" + {teapots} teapots" if teapots else ""), teapots=teapots)
    return r


def paper_case(k, steps, graphs, profile, checks=True):
    from hetflow import scenes
    world = scenes.make(f"paper-s{k}", backend="cuda")
    r = measure(world, steps, graphs, profile, checks)
    r.update(case=f"S{k}")
    return r


def run(args):
    import warnings
    from hetflow.atomic import atomic_write_json, output_path
    from hetflow.backend import resolve_backend
    from hetflow.errors import ParameterError

    from hetflow.params import check_int

    from .bench_args import int_list
    resolve_backend("cuda")  # CudaUnavailableError here, not a raw driver error later
    if args.out:
        output_path(args.out, "bench gpu --out")
    from numba.core.errors import NumbaPerformanceWarning
    warnings.simplefilter("ignore", NumbaPerformanceWarning)
    sizes = int_list("--fluid", args.fluid, 8)
    pots = int_list("--teapots", args.teapots, 0)
    check_int("--steps", args.steps, 1)
    both = {"on": [True], "off": [False], "both": [True, False]}
    modes = [(g, c) for g in both[args.graphs] for c in both[args.checks]]
    results, errors = [], []
    cases = [("fluid", n, t) for n in sizes for t in pots]
    if args.paper:
        scenes = [k.strip().upper().lstrip("S") for k in str(args.scenes).split(",")]
        if not scenes or any(k not in ("1", "2", "3", "4") for k in scenes):
            raise ParameterError(f"--scenes must list paper scenes 1-4 (or S1-S4), got "
                                 f"{args.scenes!r}")
        cases += [("paper", int(k), 0) for k in scenes]
    for kind, a, b in cases:
        for g, c in modes:
            try:
                if kind == "fluid":
                    r = fluid_case(a, b, args.steps, g, not args.no_profile, c)
                else:
                    r = paper_case(a, args.steps, g, not args.no_profile, c)
                results.append(r)
                if not args.json:
                    _print_row(r)
            except Exception as exc:  # report and go on: one missing scene stops nothing
                errors.append({"case": f"{kind} {a} {b} graphs={g} checks={c}",
                               "error": repr(exc)})
                if not args.json:
                    print(f"{kind} {a} {b}: {exc!r}")
            out = _summary(results, errors)
            if args.out:
                atomic_write_json(args.out, out, what="bench gpu --out")
    out = _summary(results, errors)
    if args.json:
        print(json.dumps(out))
    return 0


def _summary(results, errors):
    return {"bench": "gpu", "device": _device(), "machine": platform.node(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "results": results, "errors": errors}


def _print_row(r):
    split = ", ".join(f"{k} {v:.3f}" for k, v in sorted(r.get("kernel_ms", {}).items(),
                                                          key=lambda kv: -kv[1])[:6])
    print(f"{r['case']:<28} graphs={str(r['graphs']):<5} checks={str(r['checks']):<5} "
          f"{r['ms_per_step']:8.3f} ms/step "
          f"{r['steps_per_s']:9.0f} steps/s {r['particle_steps_per_s']:10.3e} p-steps/s "
          f"{r['kernels_per_step']:3d} kernels  host {100 * r['host_launch_share']:5.1f}%  "
          f"{r['device_bytes_per_particle']:6.0f} B/particle  "
          f"[{split}]")


def to_markdown(outs):
    """A results table (docs/results.md) from `--json` outputs."""
    lines = ["| case | device | graphs | ms/step | steps/s | particle-steps/s | kernels/step "
             "| host ms/step | host share | bodies F/R/S/culled | top kernels (ms, profiled "
             "plain launches) |", "|" + "---|" * 11]
    for out in outs:
        dev = out["device"]["name"]
        for r in out["results"]:
            b = r.get("bodies") or {}
            bodies = (f"{b['flagged_F']}/{b['flagged_R']}/{b['flagged_S']}/{b['culled']}"
                      if b else "-")
            top = ", ".join(f"{k.replace('_cuda', '')} {v:.3f}" for k, v in sorted(
                r.get("kernel_ms", {}).items(), key=lambda kv: -kv[1])[:4])
            lines.append(f"| {r['case']} | {dev} | {'on' if r['graphs'] else 'off'} | "
                         f"{r['ms_per_step']:.3f} | {r['steps_per_s']:.0f} | "
                         f"{r['particle_steps_per_s']:.3g} | {r['kernels_per_step']} | "
                         f"{r['host_ms_per_step']:.3f} | {100 * r['host_launch_share']:.0f}% | "
                         f"{bodies} | {top} |")
        for e in out.get("errors", ()):
            lines.append(f"| {e['case']} | {dev} | error: {e['error'][:80]} |" + " |" * 8)
    return "\n".join(lines)


if __name__ == "__main__":
    import sys
    print(to_markdown([json.load(open(p)) for p in sys.argv[1:]]))
