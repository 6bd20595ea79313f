"""`hetflow bench paper --placements cpu,gpu-bound,paper,cuda,auto` (issue 16): the paper's
Tables 1-3 layout, one run per placement, with the scheduler's per-frame figures.

Placements: cpu (every system on the CPU cores), gpu-bound (all CUDA, broad-phase culling
off: the paper's GPU column, which "processes all elements in the scene at each frame"),
paper (the broad phase on the CPU cores, the rest on CUDA, culling on: the paper's
heterogeneous column; the CUDA fluid sort runs beside the broad phase, engine/overlap.py),
cuda (all CUDA, culling on), auto (the adaptive placement: its probing frames are run and
reported apart, then the same timed frames). One frame is one substep of the stable size,
as the paper's one step per frame. Per placement: FPS, ms per frame, CPU busy, GPU busy,
wall and overlap per frame (engine/frame_stats.py), bytes crossing per frame; per scene the
speed-ups over gpu-bound next to the paper's Table 3, and auto next to the best fixed
placement (within 5%?). `--render-load-ms` runs the stand-in renderer (engine/render_load.py)
on the GPU each frame. Scenes: S1-S4 or CFxRB (e.g. 512x10: fluid particles x teapots).
"""
import json
import time

from hetflow.errors import ParameterError

PLACEMENTS = ("cpu", "gpu-bound", "paper", "cuda", "auto")
# the paper's Table 2 (FPS: GPU-bound, CPU, heterogeneous) and Table 3 speed-ups
PAPER_FPS = {"S1": (29.5, 1.6, 53.4), "S2": (22.0, 0.9, 52.6), "S3": (19.7, 1.2, 28.2),
             "S4": (14.9, 0.7, 27.6)}
PAPER_SPEEDUP = {"S1": 1.81, "S2": 2.39, "S3": 1.43, "S4": 1.85}


def scene_size(tag):
    from hetflow.scenes.rigid import PAPER_SCENES
    if tag in PAPER_SCENES:
        return PAPER_SCENES[tag]
    try:
        cf, rb = (int(v) for v in tag.lower().split("x"))
    except ValueError:
        raise ParameterError(f"scene {tag!r}: expected S1-S4 or CFxRB (e.g. 512x10)") from None
    return cf, rb


def backend_of(placement):
    """The world's backend for a placement name of PLACEMENTS (gpu-bound: all CUDA, its
    culling turned off by the caller; paper: the broad phase on the CPU, the rest CUDA)."""
    from hetflow.pipeline import rigid_system_names
    if placement == "paper":
        return {n: "cpu" if n == "broad_phase" else "cuda" for n in rigid_system_names()}
    return {"gpu-bound": "cuda"}.get(placement, placement)


def run_placement(tag, placement, frames, warmup, render_ms=0.0, auto_cap=60):
    from hetflow.frame_stats import summary
    from hetflow.placer import describe
    from hetflow.render_load import RenderLoad
    from hetflow.scenes.rigid import paper_scene
    cf, rb = scene_size(tag)
    world = paper_scene(cf, rb, backend=backend_of(placement))
    world.rigid.culling = placement != "gpu-bound"
    sched = world.scheduler
    sched.cuda_timing_every = 1
    if render_ms:
        sched.render_load = RenderLoad(render_ms)
    dt = world.loop.stable_dt(0.0)
    t0 = time.perf_counter()
    world.substep(dt)
    compile_s = time.perf_counter() - t0
    probing = 0
    if sched.auto is not None:  # until its first decision (reported apart)
        t1 = time.perf_counter()
        while len(sched.auto.keys) > 1 and not sched.auto.decisions and probing < auto_cap:
            world.substep(dt)
            probing += 1
        probe_s = time.perf_counter() - t1
    for _ in range(warmup):
        world.substep(dt)
    skip = len(sched.frames.history)
    t1 = time.perf_counter()
    for _ in range(frames):
        world.substep(dt)
    wall = time.perf_counter() - t1
    s = summary(list(sched.frames.history)[-frames:]) if len(sched.frames.history) > skip \
        else {}
    out = {"scene": tag, "placement": placement, "CF": len(world.fluid),
           "RB": len(world.tables["body"]), "CRP": len(world.tables["rigid_particle"]),
           "frames": frames, "fps": frames / wall, "ms_per_frame": 1e3 * wall / frames,
           "compile_s": compile_s, "render_load_ms": render_ms, "frame_stats": s,
           "devices": dict(sched.device_of)}
    if sched.auto is not None:
        out.update(placement_now=describe(sched.auto.groups, sched.device_of),
                   probing_frames=probing, probing_s=probe_s,
                   decisions=[list(d) for d in sched.auto.decisions],
                   measured_ms={k: 1e3 * v for k, v in sched.auto.measured_s.items()},
                   log=[line for line in sched.log if line.startswith(("auto", "overlap"))])
    return out


def bench_placements(tags, placements, frames, warmup, render_ms=0.0, out_path=None,
                     auto_cap=60):
    rows = []
    for tag in tags:
        runs = {}
        for p in placements:
            try:
                runs[p] = run_placement(tag, p, frames, warmup, render_ms, auto_cap)
            except Exception as exc:  # noqa: BLE001 - a placement that fails is reported
                runs[p] = {"error": f"{type(exc).__name__}: {exc}"}
        rows.append(compare(tag, runs))
        if out_path:
            with open(out_path, "w") as f:
                json.dump({"bench": "paper-placements", "results": rows}, f)
    return rows


def compare(tag, runs):
    ok = {p: r for p, r in runs.items() if "error" not in r}
    row = {"scene": tag, "runs": runs}
    if "gpu-bound" in ok:
        base = ok["gpu-bound"]["fps"]
        row["speedup_over_gpu_bound"] = {p: r["fps"] / base for p, r in ok.items()}
    if tag in PAPER_FPS:
        row["paper_fps"] = dict(zip(("gpu-bound", "cpu", "paper"), PAPER_FPS[tag]))
        row["paper_speedup"] = PAPER_SPEEDUP[tag]
    fixed = {p: r for p, r in ok.items() if p not in ("auto", "gpu-bound")}
    if fixed:
        best = min(fixed, key=lambda p: fixed[p]["ms_per_frame"])
        row["best_fixed"] = best
        if "auto" in ok:
            ratio = ok["auto"]["ms_per_frame"] / fixed[best]["ms_per_frame"]
            row["auto_vs_best"] = {"ratio": ratio, "within_5pct": ratio <= 1.05,
                                   "auto_decision": ok["auto"]["placement_now"]}
    return row


def print_rows(rows):
    for row in rows:
        print(f"== {row['scene']}")
        for p, r in row["runs"].items():
            if "error" in r:
                print(f"  {p:<10} error: {r['error']}")
                continue
            s = r["frame_stats"]
            sp = row.get("speedup_over_gpu_bound", {}).get(p)
            print(f"  {p:<10} {r['fps']:8.1f} FPS {r['ms_per_frame']:8.3f} ms/frame"
                  f"  cpu {1e3 * s.get('cpu_s_mean', 0):7.3f} gpu {1e3 * s.get('gpu_s_mean', 0):7.3f}"
                  f" overlap {1e3 * s.get('overlap_s_mean', 0):+7.3f} ms"
                  f"  {s.get('bytes_to_device_mean', 0) + s.get('bytes_to_host_mean', 0):9.0f} B"
                  + (f"  x{sp:.2f} vs gpu-bound" if sp else ""))
        if "paper_fps" in row:
            print(f"  paper: FPS {row['paper_fps']}, het. speed-up {row['paper_speedup']}x")
        if "auto_vs_best" in row:
            a = row["auto_vs_best"]
            print(f"  auto chose {a['auto_decision']}; best fixed {row['best_fixed']}; "
                  f"auto/best {a['ratio']:.3f} ({'within' if a['within_5pct'] else 'NOT within'} 5%)")


def run(args):
    tags = [s.strip() for s in str(args.scenes).split(",") if s.strip()]
    placements = [p.strip() for p in str(args.placements).split(",") if p.strip()]
    bad = [p for p in placements if p not in PLACEMENTS]
    if bad or not placements:
        raise ParameterError(f"--placements must list some of {PLACEMENTS}, got {bad}")
    for t in tags:
        scene_size(t)
    rows = bench_placements(tags, placements, args.steps, args.warmup,
                            args.render_load_ms, getattr(args, "out", None))
    if args.json:
        print(json.dumps({"bench": "paper-placements", "results": rows}))
    else:
        print_rows(rows)
    return 0
