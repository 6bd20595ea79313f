"""`hetflow bench broadphase`: the broad phase's body grid (systems/broadphase.py, one
algorithm on both devices) against the forms it replaced, timed on the same AABBs in one
process, alternating, medians (issue 13: the fastest form overall, CPU within 10%).

CPU (--backend cpu): flags F|R|S and pairs by
  sweep      the former CPU form: sweep and prune along x (pairs + flags),
  all_pairs  the former CUDA form under prange: every body scans all others until its first
             hit (R flags only, no pairs),
  grid       the body grid (flags, pair counts and the sorted pair list).
CUDA (--backend cuda): the GPU time of each form's launches (CUDA events around each launch,
the host's issue time hidden: CudaContext.profile_kernels), summed per substep:
  tiled      the former form: narrow.box reset + tiled all-pairs flags (coop groups),
  grid       bin_bodies (one block) + flag_bodies (one thread per body).

Scenes: `lattice` (--bodies N on a jittered lattice of pitch 1.6 radii: every body touches
its neighbours), `pile` (N bodies uniform in a cube 4 radii wide per body^(1/3): random
overlaps), and the paper scenes S1-S4 (the bodies' AABBs, the fluid box and the static
bounds after one substep)."""
import json

import numpy as np

from hetflow.tools.bench import alternate

from . import bench_broadphase_former as former


def add_bench_cli(bench_sub):
    p = bench_sub.add_parser("broadphase", help="broad phase: body grid vs the former forms")
    p.add_argument("--bodies", type=int, default=10000, help="bodies of lattice/pile")
    p.add_argument("--scenes", default="lattice,pile,S1,S2,S3,S4",
                   help="comma-separated: lattice, pile, S1..S4")
    p.add_argument("--backend", default="cpu", help="cpu or cuda")
    p.add_argument("--reps", type=int, default=9, help="alternating repetitions")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


NONE3 = np.zeros((0, 3), np.float32)


def synthetic(kind, n, seed=1):
    """(x, bound, fluid lo/hi, static lo/hi, walls) of n bodies of radius 0.5, no fluid."""
    from hetflow.systems.broadphase import NO_WALLS
    rng = np.random.default_rng(seed)
    if kind == "lattice":
        side = int(np.ceil(n ** (1 / 3)))
        g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
        x = g * 1.6 + rng.uniform(-0.35, 0.35, (n, 3))
    else:
        x = rng.uniform(0, 2.0 * n ** (1 / 3), (n, 3))
    return (x.astype(np.float32), np.full(n, 0.5, np.float32), NONE3, NONE3, NONE3, NONE3,
            NO_WALLS)


def paper(tag):
    """The same inputs from paper scene `tag` after one substep (on the CPU)."""
    from hetflow.scenes.rigid import PAPER_SCENES, paper_scene
    from hetflow.systems import broadphase as bp
    world = paper_scene(*PAPER_SCENES[tag], backend="cpu")
    world.substep(world.loop.stable_dt(0.0))
    body, r = world.tables["body"], world.rigid
    flo, fhi = bp.fluid_aabb(world, r.fluid_radius_m)
    return (body["x"].host.copy(), body["bound_m"].host.copy(), flo, fhi,
            r.static_lo.reshape(-1, 3), r.static_hi.reshape(-1, 3), bp.container_walls(world))


def cpu_forms(inputs, reps):
    from hetflow.systems import broadphase as bp
    x, bound, flo, fhi, slo, shi, walls = inputs
    n = len(x)
    lo, hi = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    bp.body_aabb_cpu(x, bound, lo, hi)
    out = {k: np.zeros(n, np.int32) for k in ("sweep", "all_pairs", "grid")}
    obox = np.empty((n, 6), np.float32)
    pairs = {}

    def sweep():
        pairs["sweep"] = former.sweep_and_prune(lo, hi, flo, fhi, slo, shi, True, out["sweep"],
                                                walls)

    def all_pairs():
        former.all_pairs_flags_cpu(lo, hi, flo, fhi, slo, shi, walls, out["all_pairs"])

    def grid():
        pairs["grid"] = bp.grid_pairs(lo, hi, flo, fhi, slo, shi, True, out["grid"], obox,
                                      walls)
    ms = alternate({"sweep": sweep, "all_pairs": all_pairs, "grid": grid}, reps)
    return {"bodies": n, "pairs": len(pairs["grid"]), "ms": ms,
            "flags_equal": bool((out["grid"] == out["sweep"]).all()
                                and (out["all_pairs"] == out["sweep"]).all()),
            "pairs_equal": bool(np.array_equal(pairs["grid"].reshape(-1, 2),
                                               pairs["sweep"].reshape(-1, 2))),
            "grid_over_sweep": ms["grid"] / ms["sweep"],
            "grid_over_all_pairs": ms["grid"] / ms["all_pairs"],
            "all_pairs_over_sweep": ms["all_pairs"] / ms["sweep"]}


def cuda_forms(inputs, reps):
    """GPU ms per substep of each form's launches (medians over reps), flags compared."""
    from numba import cuda
    from hetflow.cuda_graph import CudaContext
    from hetflow.schema import EMPTY_BOX
    from hetflow.systems import broadphase as bp, broadphase_cuda as bc
    x, bound, flo, fhi, slo, shi, walls = inputs
    n = len(x)
    ctx = CudaContext()
    fluid = np.array([np.concatenate([flo[0], fhi[0]]) if len(flo) else EMPTY_BOX],
                     np.float32)
    dx, db, part = cuda.to_device(x), cuda.to_device(bound), cuda.to_device(fluid)
    dslo, dshi = cuda.to_device(np.ascontiguousarray(slo)), cuda.to_device(
        np.ascontiguousarray(shi))
    dwalls = cuda.to_device(walls)
    lo, hi = cuda.device_array((n, 3), np.float32), cuda.device_array((n, 3), np.float32)
    fbox = cuda.device_array((1, 6), np.float32)
    flags = {k: cuda.device_array(n, np.int32) for k in ("tiled", "grid")}
    obox = cuda.device_array((n, 6), np.float32)

    def tiled():
        former.launch_tiled_cuda(ctx, dx, db, part, 0.0, dslo, dshi, dwalls, True, 0.0,
                                 lo, hi, flags["tiled"], fbox)

    def grid():
        bc.launch_grid(ctx, dx, db, part, 0.0, dslo, dshi, dwalls, True, 0.0, lo, hi,
                       flags["grid"], obox, fbox)
    tiled(), grid()  # compile
    ctx.synchronize()
    cpu_flags = np.zeros(n, np.int32)
    cpu_pairs = bp.grid_pairs(x - bound[:, None], x + bound[:, None], flo, fhi, slo, shi, True,
                              cpu_flags, np.empty((n, 6), np.float32), walls).reshape(-1, 2)
    ms = {"tiled": [], "grid": []}
    launches = {}
    for r in range(reps):
        for name, fn in ((("tiled", tiled), ("grid", grid)) if r % 2 == 0
                         else (("grid", grid), ("tiled", tiled))):
            ctx.profile_kernels = []
            before = ctx.launches
            fn()
            launches[name] = ctx.launches - before
            ms[name].append(sum(sum(v) for v in ctx.kernel_times_ms().values()))
    ctx.profile_kernels = None
    med = {k: float(np.median(v)) for k, v in ms.items()}
    grid()
    gpu_pairs = bc.pairs_cuda(ctx, lo, hi)
    return {"bodies": n, "ms": med, "launches": launches,
            "flags_equal": bool((flags["grid"].copy_to_host()
                                 == flags["tiled"].copy_to_host()).all()),
            "pairs": len(gpu_pairs), "pairs_equal_cpu": bool(np.array_equal(gpu_pairs, cpu_pairs)),
            "flags_equal_cpu": bool((flags["grid"].copy_to_host() == cpu_flags).all()),
            "grid_over_tiled": med["grid"] / med["tiled"]}


def run(args):
    from hetflow.errors import ParameterError
    from hetflow.scenes.rigid import PAPER_SCENES
    if args.backend not in ("cpu", "cuda"):
        raise ParameterError(f"--backend {args.backend!r}: use cpu or cuda")
    known = ("lattice", "pile", *PAPER_SCENES)
    unknown = [s for s in args.scenes.split(",") if s not in known]
    if unknown:
        raise ParameterError(f"--scenes: unknown {unknown}; known: {', '.join(known)}")
    forms = cpu_forms if args.backend == "cpu" else cuda_forms
    forms(synthetic("lattice", 64), 1)  # compile
    out = {"bench": "broadphase", "backend": args.backend, "reps": args.reps, "scenes": {}}
    for name in args.scenes.split(","):
        inputs = synthetic(name, args.bodies) if name in ("lattice", "pile") else paper(name)
        out["scenes"][name] = forms(inputs, args.reps)
    if args.json:
        print(json.dumps(out))
        return
    for name, v in out["scenes"].items():
        print(name, v)
