"""`hetflow run SCENE` and `hetflow info`."""
import json
import time

from hetflow.systems import kcache

from .errors import ParameterError


def add_cli(sub):
    run = sub.add_parser("run", help="run a named scene and print timings and physics stats")
    run.add_argument("scene", help="scene name (hetflow info lists them) or a TOML scene "
                     "file (NAME.toml: a path or a packaged scene file)")
    run.add_argument("--frames", type=int, default=200, help="frames to run (default 200)")
    run.add_argument("--backend", default=None,
                     help="cpu, cuda or auto (measure both, run the faster; default: "
                          "$HETFLOW_BACKEND or cpu)")
    run.add_argument("--json", action="store_true", help="print one JSON object of the results")
    run.add_argument("--option", "-o", action="append", default=[], metavar="KEY=VALUE",
                     help="scene option, e.g. -o resolution=20 (repeatable)")
    for hook in RUN_HOOKS:
        hook.add_arguments(run)
    run.set_defaults(func=run_scene)
    info = sub.add_parser("info", help="what hardware and scenes hetflow found; with a scene "
                          "name, that scene's options (defaults, ranges, units)")
    info.add_argument("scene", nargs="?", help="list this scene's options")
    info.add_argument("--json", action="store_true")
    cache = sub.add_parser("cache", help="the kernel cache on disk: where it is, its size; "
                           "--clear empties it (the next start compiles again)")
    cache.add_argument("--clear", action="store_true", help="remove hetflow's kernel folders")
    cache.add_argument("--warm", nargs="*", metavar="SCENE",
                       help="compile ahead (at install or build time): one frame of each "
                            "SCENE, a name or a TOML scene file (default: every named "
                            "scene), so that later starts load every "
                            "kernel it launches, and round alike (docs/physics.md)")
    cache.add_argument("--backend", default=None,
                       help="with --warm: cpu, cuda or auto (both); default $HETFLOW_BACKEND "
                            "or cpu")
    cache.add_argument("--json", action="store_true")
    cache.set_defaults(func=kernel_cache)
    info.set_defaults(func=show_info)


# Extensions of `run` (recording): objects with add_arguments(parser) and attach(world, args),
# whose attach returns a closer or None; a run that raises calls closer(error=exc) first.
RUN_HOOKS = []


def parse_options(pairs):
    options = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            from .errors import SceneError
            raise SceneError(f"scene option {pair!r} is not KEY=VALUE")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def make_world(args):
    return build_scene(args.scene, args.backend, args.option)


def build_scene(name, backend=None, option_pairs=()):
    """A named scene, or a TOML scene file (a name ending in .toml: a path, or one of the
    scene files shipped in hetflow.scenes; engine/scenefile.py); option_pairs: -o KEY=VALUE."""
    from . import scenes
    if name.endswith(".toml"):
        from .errors import SceneError
        from .scenefile import load_scene, resolve
        if option_pairs:
            raise SceneError(f"{name}: -o options apply to named scenes; a scene file "
                             "holds its own values (edit the file)")
        return load_scene(resolve(name), backend=backend)
    return scenes.make_with_backend(name, backend, parse_options(option_pairs))


def check_scene_name(name):
    """SceneError unless `name` is a known scene or an existing TOML scene file."""
    from . import scenes
    from .scenefile import resolve
    return resolve(name) if name.endswith(".toml") else scenes.options(name)


def run_scene(args):
    from .progress import Progress
    from .stats import world_stats
    if args.frames < 1:
        raise ParameterError(f"--frames must be >= 1, got {args.frames}")
    world = make_world(args)
    closers = [close for close in (hook.attach(world, args) for hook in RUN_HOOKS) if close]
    bar = None
    try:
        t0 = time.perf_counter()
        world.step()  # first frame compiles the kernels
        compile_s = time.perf_counter() - t0
        bar = Progress(args.frames, f"{args.scene}")
        t1 = time.perf_counter()
        for k in range(1, args.frames):
            world.step()
            bar.update(k + 1)
        bar.close()
        run_s = time.perf_counter() - t1
    except KeyboardInterrupt:  # Ctrl-C: recordings closed as they stand, cli.main says so
        if bar is not None:
            bar.close()
        for close in closers:
            close()
        raise
    except Exception as exc:  # the recording keeps the error at the frame that broke
        for close in closers:
            close(error=exc)
        raise
    for close in closers:
        close()
    stats = world_stats(world)
    result = {"scene": args.scene, "scene_info": world.scene_info,
              "frames": args.frames, "first_frame_s": compile_s,
              "wall_s_after_first": run_s,
              "ms_per_frame": 1e3 * run_s / max(args.frames - 1, 1), "stats": stats,
              "kernels": kcache.compile_stats(),
              "systems": {n: {"device": t.device, "calls": t.calls, "ms_per_call": t.mean_ms}
                          for n, t in world.scheduler.timings.items()},
              "placement_log": [line for line in world.scheduler.log
                                if line.startswith("auto:")]}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"scene {args.scene}: {args.frames} frames, {world.substeps} substeps, "
          f"{stats['time_s']:.3f} s simulated")
    compiled = result["kernels"]
    cache_note = (f"compiled {compiled['compiled']} kernels in {compiled['compile_s']:.1f} s, "
                  "cached for later runs" if compiled["compiled"] else "kernels from the cache")
    print(f"first frame {compile_s:.2f} s ({cache_note}); then "
          f"{result['ms_per_frame']:.1f} ms/frame")
    print(world.scheduler.timing_table())
    for line in result["placement_log"]:
        print(line)
    print("physics:")
    print(stats_table(stats))
    return 0


def stats_table(stats):
    """`hetflow run`'s physics lines: the values in one column past the longest name."""
    width = max(map(len, stats), default=0)
    return "\n".join(f"  {key:<{width}} {value:.6g}" if isinstance(value, float)
                     else f"  {key:<{width}} {value}" for key, value in stats.items())


def _kernel_cache_dir():
    return str(kcache.cache_dir()) if kcache.enabled() else None


def warm_kernels(names=None, backend=None):
    """One frame of each scene (a name or a TOML scene file, as `hetflow run` takes; default:
    every named scene) on `backend`: the kernels it launches compile now and are saved, so
    that a later process loads them instead of compiling on its first frame, and runs
    bit-identically to every other process that loads them (a compiling process rounds
    differently: docs/physics.md, rounding and reproducibility). Returns one row per scene:
    kernels compiled and seconds taken."""
    from . import scenes
    names = list(names) if names else scenes.names()
    for name in names:
        check_scene_name(name)  # an unknown scene is a SceneError before anything compiles
    rows = []
    for name in names:
        before, started = kcache.compile_stats()["compiled"], time.perf_counter()
        build_scene(name, backend).step()
        rows.append({"scene": name, "compiled": kcache.compile_stats()["compiled"] - before,
                     "seconds": round(time.perf_counter() - started, 2)})
    return rows


def kernel_cache(args):
    if args.warm is not None and args.clear:
        raise ParameterError("hetflow cache: give --clear or --warm, not both")
    if args.backend is not None and args.warm is None:
        raise ParameterError("hetflow cache: --backend goes with --warm")
    warmed = warm_kernels(args.warm, args.backend) if args.warm is not None else None
    found = kcache.describe()
    if args.clear:
        found["removed_folders"] = kcache.clear()
    if warmed is not None:
        found["warmed"] = warmed
    if args.json:
        print(json.dumps(found))
        return 0
    print(f"kernel cache {'on' if found['enabled'] else 'off (HETFLOW_KERNEL_CACHE=0)'}; "
          f"this version's folder: {found['in_use']}")
    for f in found["folders"]:
        print(f"  {f['path']}: {f['files']} files, {f['bytes'] / 2 ** 20:.1f} MiB")
    if args.clear:
        print(f"removed {found['removed_folders']} folder(s)")
    for row in warmed or ():
        print(f"  warmed {row['scene']}: {row['compiled']} kernels compiled, "
              f"{row['seconds']:.1f} s")
    return 0


def show_scene_options(args):
    from . import scenes
    rows = scenes.options(args.scene)
    if args.json:
        print(json.dumps({"scene": args.scene, "options": rows}))
        return 0
    print(f"scene {args.scene}: options (-o NAME=VALUE); SolverParams fields and backend too")
    table = [(r["name"], r["type"], str(_num(r["default"])), r["unit"] or "", _span(r), r["doc"])
             for r in rows]
    head = ("option", "type", "default", "unit", "range", "")
    widths = [max(len(row[k]) for row in table + [head]) for k in range(5)]
    for row in [head] + table:
        print("  " + "  ".join(f"{cell:<{w}}" for cell, w in zip(row, widths)) + "  " + row[5])
    return 0


def _span(r):
    if r["choices"]:
        return "{" + ", ".join(r["choices"]) + "}"
    if r["min"] is None and r["max"] is None:
        return ""
    return f"{'(' if r['min_exclusive'] else '['}{_num(r['min'])}, {_num(r['max'])}]"


def _num(value):
    if isinstance(value, (list, tuple)):
        return "(" + ", ".join(str(_num(v)) for v in value) + ")"
    return "-" if value is None else (f"{value:g}" if isinstance(value, float) else value)


def show_info(args):
    import os
    from . import scenes
    if args.scene is not None:
        return show_scene_options(args)
    from .backend import ENV_VAR, cuda_available
    found = {"cpu_cores": os.cpu_count(), "cuda": cuda_available(),
             "backend_env": os.environ.get(ENV_VAR), "scenes": scenes.names()}
    from .scenefile import builtin_scene_files
    found["scene_files"] = builtin_scene_files()  # hetflow run NAME.toml
    found["kernel_cache"] = _kernel_cache_dir()
    found["cuda_graphs_env"] = os.environ.get("HETFLOW_CUDA_GRAPHS")
    if found["cuda"]:
        from numba import cuda
        from .cuda_graph import simulator_enabled
        found["cuda_simulator"] = simulator_enabled()
    if found["cuda"] and found["cuda_simulator"]:
        found["cuda_device"] = "numba CUDA simulator (NUMBA_ENABLE_CUDASIM=1)"
    elif found["cuda"]:
        dev = cuda.get_current_device()
        found["cuda_device"] = dev.name.decode() if isinstance(dev.name, bytes) else dev.name
        found["compute_capability"] = list(dev.compute_capability)
        free, total = cuda.current_context().get_memory_info()
        found["cuda_memory_gib"] = round(total / 2 ** 30, 1)
        found["cuda_driver"] = ".".join(map(str, cuda.cudadrv.driver.driver.get_version()))
    try:
        from importlib.metadata import version
        found["numba_cuda"] = version("numba-cuda")
    except Exception:
        found["numba_cuda"] = None
    try:
        import numba
        found["numba"] = numba.__version__
    except ImportError:
        found["numba"] = None
    if args.json:
        print(json.dumps(found))
    else:
        for key, value in found.items():
            print(f"{key:<20} {value}")
    return 0


from .recording import RECORD_HOOK; RUN_HOOKS.append(RECORD_HOOK)  # noqa: E402,E702 (issue 6)
