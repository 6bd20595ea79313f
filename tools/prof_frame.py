"""Where an all-CUDA frame's host time goes: `python -m hetflow.tools.prof_frame [CF RB
[PLACEMENT]]` (default 8192 400 cuda; any of bench paper's placements: cpu, gpu-bound,
paper, cuda, auto).

bench paper drives its frames with `world.substep`; on an H200 (2026-12-24 20:06) each
all-CUDA S4 frame took 1.3-1.7 ms of wall time over 0.16-0.25 ms of GPU work. This times
frames (world.substep: max-speed read, step, end of frame) against bare substeps
(world.loop._advance, the graph launch alone), then prints cProfile's top functions of
100 frames, by cumulative and by own time. Run on the GPU machine (gpu_check.sh frame).
"""
import cProfile
import io
import pstats
import sys
import time


def main(argv=None):
    from hetflow.scenes.rigid import paper_scene
    from hetflow.tools.bench_sched import backend_of
    argv = sys.argv[1:] if argv is None else argv
    cf, rb = (int(v) for v in argv[:2]) if len(argv) >= 2 else (8192, 400)
    placement = argv[2] if len(argv) > 2 else "cuda"
    w = paper_scene(cf, rb, backend=backend_of(placement))
    w.rigid.culling = placement != "gpu-bound"
    dt = w.loop.stable_dt(0.0)
    for _ in range(20):  # compiles, first runs, the captures
        w.substep(dt)
    t = time.perf_counter()
    for _ in range(100):
        w.substep(dt)
    print(f"frame (world.substep): {1e3 * (time.perf_counter() - t) / 100:.3f} ms")
    t = time.perf_counter()
    for _ in range(100):
        w.loop._advance(dt)
    if getattr(w, "cuda", None) is not None:
        w.cuda.synchronize()
    print(f"substep alone (loop._advance): {1e3 * (time.perf_counter() - t) / 100:.3f} ms")
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(100):
        w.substep(dt)
    prof.disable()
    for key, count in (("cumulative", 45), ("tottime", 25)):
        text = io.StringIO()
        pstats.Stats(prof, stream=text).sort_stats(key).print_stats(count)
        print(text.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
