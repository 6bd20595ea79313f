"""`hetflow bench soak`: a busy scene (fluid and 50 bodies, half of them dropped into the
fluid) run for many frames (default 10,000), reporting resident memory (RSS) over time, the
frame rate and every error, to catch leaks, slow drift and failures that only long runs show.

    hetflow bench soak [--frames 10000] [--bodies 50] [--fluid 4096] [--sample-every 100]
                       [--backend cpu] [--json] [--out soak.json]

Spawns and despawns join the soak once the game API has them: `soak(..., on_frame=...)`
calls on_frame(world, frame) before every frame; that is where a churn of bodies (spawn k,
despawn k) goes. `churn` below is the placeholder the CLI will wire to `--churn`.
"""
import datetime
import gc
import json
import os
import platform
import time

from hetflow.errors import HetflowError, ParameterError

DEFAULT_FRAMES = 10_000


def rss_bytes():
    """Current resident set size of this process (Linux /proc; else the peak from
    getrusage, in bytes)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        import resource
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def busy_scene(fluid, bodies, backend=None, into_fluid=0.5, seed=0):
    """The soak's scene: the paper scene's layout (a fluid block in a static tank, teapots
    around and above it) with `bodies` teapots, `into_fluid` of them falling into it."""
    from hetflow.scenes.rigid import paper_scene
    return paper_scene(fluid, bodies, backend=backend, into_fluid=into_fluid, seed=seed)


def churn(world, frame):
    """Placeholder for spawns and despawns (the game API does not have them yet): once it
    does, add and remove a few bodies here every N frames, so the soak also covers table
    growth, shrinking and grid rebuilds."""
    return None


def soak(world, frames, sample_every=100, on_frame=None, clock=time.perf_counter):
    """Run `frames` frames; returns {samples: [{frame, rss_mib, s, ms_per_frame}], errors,
    frames_done}. A HetflowError ends the run (the world is broken) and is reported."""
    samples, errors = [], []
    t0 = last_t = clock()
    last_frame = 0
    done = 0
    for frame in range(frames):
        try:
            if on_frame is not None:
                on_frame(world, frame)
            world.step()
        except HetflowError as exc:
            errors.append({"frame": frame, "error": f"{type(exc).__name__}: {exc}"})
            break
        done = frame + 1
        if done % sample_every == 0 or done == frames:
            now = clock()
            samples.append({"frame": done, "rss_mib": rss_bytes() / 2 ** 20, "s": now - t0,
                            "ms_per_frame": 1e3 * (now - last_t) / max(done - last_frame, 1),
                            "python_objects": len(gc.get_objects())})
            last_t, last_frame = now, done
    return {"samples": samples, "errors": errors, "frames_done": done,
            "wall_s": clock() - t0}


def summarise(result, warmup_samples=2):
    """RSS growth after warm-up (compiles and first allocations) and its rate per 1k frames."""
    s = result["samples"]
    if len(s) <= warmup_samples:
        return {"rss_growth_mib": None, "rss_growth_mib_per_1k_frames": None}
    first, last = s[warmup_samples - 1] if warmup_samples else s[0], s[-1]
    growth = last["rss_mib"] - first["rss_mib"]
    frames = max(last["frame"] - first["frame"], 1)
    return {"rss_start_mib": s[0]["rss_mib"], "rss_end_mib": last["rss_mib"],
            "rss_peak_mib": max(x["rss_mib"] for x in s), "rss_growth_mib": growth,
            "rss_growth_mib_per_1k_frames": 1e3 * growth / frames,
            "python_objects_growth": last["python_objects"] - first["python_objects"]}


def run(args):
    if args.frames < 1 or args.sample_every < 1 or args.bodies < 1 or args.fluid < 8:
        raise ParameterError("--frames, --sample-every, --bodies must be >= 1 and --fluid "
                             ">= 8")
    if args.out:
        from hetflow.atomic import output_path
        output_path(args.out, "bench soak --out")
    rss0 = rss_bytes()
    t0 = time.perf_counter()
    world = busy_scene(args.fluid, args.bodies, backend=args.backend)
    build_s = time.perf_counter() - t0
    result = soak(world, args.frames, args.sample_every, on_frame=churn)
    out = {"bench": "soak", "machine": platform.node(), "processor": platform.processor(),
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "frames": args.frames, "fluid": len(world.fluid),
           "bodies": len(world.tables["body"]), "backend": dict(world.scheduler.device_of),
           "build_s": build_s, "rss_before_build_mib": rss0 / 2 ** 20,
           "simulated_s": world.time_s, "substeps": world.substeps,
           **result, **summarise(result)}
    if args.out:
        from hetflow.atomic import atomic_write_json
        atomic_write_json(args.out, out, what="bench soak --out")
    if args.json:
        print(json.dumps(out))
    else:
        _print(out)
    return 1 if out["errors"] else 0


def _print(out):
    print(f"soak: {out['frames_done']}/{out['frames']} frames of {out['fluid']} fluid + "
          f"{out['bodies']} bodies in {out['wall_s']:.1f} s ({out['substeps']} substeps, "
          f"{out['simulated_s']:.2f} s simulated)")
    for s in out["samples"]:
        print(f"  frame {s['frame']:>7}  rss {s['rss_mib']:8.1f} MiB  "
              f"{s['ms_per_frame']:8.2f} ms/frame  objects {s['python_objects']}")
    if out.get("rss_growth_mib") is not None:
        print(f"rss growth after warm-up: {out['rss_growth_mib']:+.1f} MiB "
              f"({out['rss_growth_mib_per_1k_frames']:+.2f} MiB per 1k frames)")
    for e in out["errors"]:
        print(f"error at frame {e['frame']}: {e['error']}")


def add_bench_cli(bench_sub):
    p = bench_sub.add_parser("soak", help="busy scene for many frames: memory and errors")
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES)
    p.add_argument("--fluid", type=int, default=4096, help="fluid particles")
    p.add_argument("--bodies", type=int, default=50, help="teapots")
    p.add_argument("--sample-every", type=int, default=100, help="frames between samples")
    p.add_argument("--backend", default=None, help="cpu, cuda or auto")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="also write the JSON object here")
    p.set_defaults(func=run)
