"""A headless host game loop around hetflow (issue 15; README "Game loop").

It loads the packaged teapot-tank scene, adds a kinematic paddle steered by scripted
"input", drops a teapot every second, feeds the loop with (fake) real time through a
wall-time budget, renders nothing but prints the events, and can record to Rerun.

    python examples/game_loop.py [--seconds 4] [--record out.rrd] [--backend cpu|cuda]
"""
import argparse
import math

from hetflow.rigid import box_shape, teapot_shape
from hetflow.scenefile import load_scene, resolve

RENDER_DT_S = 1 / 50        # the game's own frame (not the physics frame)
BUDGET_MS = 12.0            # at most this much simulation per rendered frame (but one
                            # frame always runs, so a slow machine still moves: min_frames)


def paddle_input(t_s):
    """Scripted steering: the paddle sweeps across the tank's water surface."""
    return 0.16 + 0.1 * math.sin(1.5 * t_s), 0.15, 0.16 + 0.08 * math.cos(1.5 * t_s)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--record", default=None, help="write a Rerun recording (.rrd)")
    ap.add_argument("--backend", default=None)
    args = ap.parse_args(argv)

    world = load_scene(resolve("teapot-tank.toml"), backend=args.backend)
    paddle = world.add_body(box_shape((4, 1, 4), 0.01), paddle_input(0.0), density_kg_m3=900.0)
    world.set_kinematic(paddle)
    teapot = teapot_shape(0.008)
    recorder = None
    if args.record:
        from hetflow.recording import Recorder
        recorder = Recorder(world, args.record)
    world.events()  # start listening

    t, next_drop, dropped = 0.0, 1.0, 0
    while t < args.seconds:
        t += RENDER_DT_S
        if t >= next_drop:  # game logic: a new teapot every second
            world.add_body(teapot, (0.16, 0.42, 0.16), density_kg_m3=700.0)
            next_drop += 1.0
            dropped += 1
        world.move_kinematic(paddle, paddle_input(t))
        alpha = world.tick(RENDER_DT_S, budget_ms=BUDGET_MS, min_frames=1)
        ids, x, q = world.interpolated_poses(alpha)  # what a renderer would draw
        for e in world.events():
            other = "" if e.b is None else f" {e.b}"
            j = "" if e.impulse_n_s is None else \
                f" impulse {sum(c * c for c in e.impulse_n_s) ** 0.5:.3g} N s"
            print(f"t={t:5.2f}s frame {e.frame:4d}: {e.kind:<17} body {e.a}{other}{j}")
    if recorder is not None:
        recorder.close()
    loop = world.loop
    print(f"{world.frame} frames, {dropped} teapots dropped, {len(ids)} bodies; dropped "
          f"{loop.dropped_s:.3f} s of simulation ({loop.dropped_budget_s:.3f} s by the "
          f"{BUDGET_MS:g} ms budget)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
