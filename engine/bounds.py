"""Entities that leave the world (issue 14): reported, never lost.

The world's bounds are a box: BoxContainer.world_min_m / world_max_m, by default the
container's faces pushed out by one smoothing length h (penalty walls let a fast fluid
particle in by a fraction of h, a body resting on a face has its centre inside). A body has
left the world when its centre of mass is outside that box (or not finite); a fluid
particle when its position is. Judged at the end of every frame by an observer the world
installs when it is made, so it runs whether or not the game polls events, as PhysX's
out-of-bounds callback and Havok's broad-phase border do. BoxContainer.on_leave_world:

- "event" (default): a `left_world` Event (engine/events.py) in world.events(): a = the
  body or fluid entity, b = None for a body, the fluid particle's persistent id for a
  fluid particle, point_m = where it was at the end of the frame. Once per crossing: it
  fires again only after the body or particle has come back inside. Events queue only
  while events are tracked (world.events() called once); `world.outside_world()` lists
  what is outside now and `world.bounds_watch.left_count` counts every crossing either way.
- "error": EntityLeftWorldError at the end of the frame it happened in, naming the entity,
  the particle and the position (the world keeps that frame's state).

Cost: the bodies' centres (one small host copy) and, on the CPU, one pass over the fluid's
positions; where they live on the GPU only a count of outside particles crosses (4 bytes),
and the positions only when that count is not zero.
"""
import numpy as np

from .errors import EntityLeftWorldError
from hetflow.systems.jit import cuda_kernel

LEFT_WORLD = "left_world"


def world_bounds_m(params):
    """(lo, hi) float32 arrays of the world's bounds (module doc)."""
    c = params.container
    if c.world_min_m is not None:
        return np.array(c.world_min_m, np.float32), np.array(c.world_max_m, np.float32)
    h = params.fluid.smoothing_length_m
    return (np.array(c.min_m) - h).astype(np.float32), (np.array(c.max_m) + h).astype(np.float32)


def outside_rows(x, lo, hi):
    """Rows of x (n, 3) outside [lo, hi] on some axis, or not finite (NaN compares false)."""
    inside = ((x >= lo) & (x <= hi)).all(axis=1)
    return np.flatnonzero(~inside)


def _cuda_count_kernel():
    global cuda  # a module global (the simulator swaps kernels' globals, not closures)
    from numba import cuda

    @cuda_kernel
    def count_outside_cuda(x, lo, hi, out):
        i = cuda.grid(1)
        if i < x.shape[0]:
            inside = True
            for k in range(3):
                if not (x[i, k] >= lo[k] and x[i, k] <= hi[k]):
                    inside = False
            if not inside:
                cuda.atomic.add(out, 0, 1)
    return count_outside_cuda


_KERNEL = []


def count_outside_cuda(world, x_dev, lo, hi):
    """How many rows of the device array x_dev are outside [lo, hi] (4 bytes move back)."""
    if not _KERNEL:
        _KERNEL.append(_cuda_count_kernel())
    ctx = world.cuda
    out = ctx.scratch_array("outside_count", 1, np.int32)
    box = ctx.scratch_array("world_bounds", 6, np.float32)
    box.copy_to_device(np.concatenate([lo, hi]).astype(np.float32), stream=ctx.stream)
    out.copy_to_device(np.zeros(1, np.int32), stream=ctx.stream)
    ctx.launch(_KERNEL[0], x_dev.shape[0], x_dev, box[:3], box[3:], out)
    host = out.copy_to_host(stream=ctx.stream)
    ctx.stream.synchronize()
    return int(host[0])


class BoundsWatch:
    """The frame observer of the module doc. `outside` maps a key (("body", entity) or
    ("fluid", entity, index within the block)) to (entity, particle id or None, point)."""

    def __init__(self, world):
        self.lo, self.hi = world_bounds_m(world.params)
        self.mode = world.params.container.on_leave_world
        self.outside = {}
        self.left_count = 0

    def __call__(self, world, report=None):
        now = {**self._bodies(world), **self._fluid(world)}
        new = [now[k] for k in now if k not in self.outside]
        self.outside = now
        if not new:
            return
        self.left_count += len(new)
        if self.mode == "error":
            raise _error(world, new)
        tracker = getattr(world, "_event_tracker", None)  # queue only while tracked
        if tracker is not None:
            from .events import Event
            tracker.queue.extend(Event(LEFT_WORLD, world.frame, world.time_s, ent, pid,
                                       tuple(float(c) for c in p)) for ent, pid, p in new)

    def _bodies(self, world):
        b = world.tables["body"]
        if len(b) == 0:
            return {}
        x = b.host("x")
        rows = outside_rows(x, self.lo, self.hi)
        ent = b.host("entity")
        return {("body", int(ent[r])): (int(ent[r]), None, x[r].copy()) for r in rows}

    def _fluid(self, world):
        f = world.fluid
        if len(f) == 0:
            return {}
        col = f["x"]
        if getattr(world, "cuda", None) is not None and "cpu" not in col.current \
                and not self.outside_fluid() \
                and count_outside_cuda(world, col.on("cuda"), self.lo, self.hi) == 0:
            return {}
        x = f.host("x")
        rows = outside_rows(x, self.lo, self.hi)
        ent, pid = f.host("entity"), f.host("id")
        out = {}
        for r in rows:
            e = int(ent[r])
            local = int(pid[r]) - world.entities[e].start  # despawns renumber ids, not this
            out[("fluid", e, local)] = (e, int(pid[r]), x[r].copy())
        return out

    def outside_fluid(self):
        return any(k[0] == "fluid" for k in self.outside)


def _error(world, new):
    ent, pid, p = new[0]
    what = f"body {ent}" if pid is None else f"fluid particle {pid} (entity {ent})"
    more = f" (and {len(new) - 1} more)" if len(new) > 1 else ""
    return EntityLeftWorldError(
        f"{what} left the world at the end of frame {world.frame}: at {np.round(p, 4)} m, "
        f"outside the bounds {np.round(world.bounds_watch.lo, 4)}..{np.round(world.bounds_watch.hi, 4)} m{more}; "
        "BoxContainer.world_min_m/world_max_m set the bounds, rigid_walls=True holds bodies "
        "in the container, on_leave_world='event' reports instead of raising",
        entity=ent, particle=pid, position_m=tuple(float(c) for c in p), frame=world.frame)


class BoundsMixin:
    def outside_world(self):
        """What is outside the world's bounds now (as of the end of the last frame):
        [(entity, fluid particle id or None for a body, position_m)]."""
        return [(e, pid, tuple(float(c) for c in p))
                for e, pid, p in self.bounds_watch.outside.values()]
