"""`hetflow bench voxelize`: a ~100k-triangle mesh to ~100k particles (issue 5 target: under 10 s
on the 2-core dev machine). The mesh is the Newell teapot tessellated at 40x40 cells per patch
(102 720 triangles with the tube caps: three intersecting closed shells), so the winding pairing is exercised too.

    hetflow bench voxelize [--segments 40] [--particles 100000] [--repeat 3] [--json]
"""
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path


def machine() -> dict:
    import numpy as np

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__}


def bench_voxelize(args) -> int:
    from hetflow.tools import voxelize
    from hetflow.tools.teapot import build_teapot

    mesh, _ = build_teapot(args.segments)
    volume_m3 = float(mesh.volume)
    radius_m = 0.5 * (volume_m3 / args.particles) ** (1.0 / 3.0)
    end_to_end, core, result = [], [], None
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "teapot_bench.obj"
        mesh.export(str(path))
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            asset, report = voxelize.voxelize_file(path, radius_m=radius_m, mode=args.mode,
                                                   axes=args.axes)
            end_to_end.append(time.perf_counter() - t0)
            core.append(report["seconds"])
            result = (asset, report)
    asset, report = result
    figures = {
        "benchmark": "voxelize", "mesh": f"newell teapot, {args.segments}x{args.segments} per patch",
        "triangles": report["triangles"], "particles": asset.count, "radius_m": radius_m,
        "mode": args.mode, "axes": asset.axes, "lattice": list(report["dims"]),
        "layers": report["layers"], "repeat": args.repeat,
        "end_to_end_s_median": statistics.median(end_to_end), "end_to_end_s_min": min(end_to_end),
        "depth_peel_s_median": statistics.median(core), "depth_peel_s_min": min(core),
        "target_s": 10.0, "machine": machine(),
    }
    if args.json:
        print(json.dumps(figures))
    else:
        print(f"voxelize: {figures['triangles']} triangles -> {figures['particles']} particles "
              f"(radius {radius_m:.4g}, {args.mode}, axes {asset.axes}): end to end "
              f"{figures['end_to_end_s_median']:.2f} s median of {args.repeat} (read + check + "
              f"peel + asset), depth peeling {figures['depth_peel_s_median']:.2f} s; "
              f"{figures['machine']['cpu_count']} CPUs", file=sys.stdout)
    return 0


def add_bench_cli(bench_subparsers) -> None:
    p = bench_subparsers.add_parser("voxelize", help="mesh -> particles speed (100k triangles)")
    p.add_argument("--segments", type=int, default=40, help="teapot cells per patch side")
    p.add_argument("--particles", type=int, default=100_000, help="about this many particles")
    p.add_argument("--mode", choices=("solid", "shell"), default="solid")
    p.add_argument("--axes", default="x,y,z")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", action="store_true", help="print one JSON object of the figures")
    p.set_defaults(func=bench_voxelize)
