"""Per-system placement by a cost model of the substep (issue 16).

`CostModel` predicts one substep's wall time for any device-per-system placement from
measured figures: each system's seconds on each device (`system_s`), each column's bytes
(from the declared columns' current sizes) and the link (`Link`: latency + bytes /
bandwidth per direction, timed on the device by `measure_link`). It replays the
scheduler's own plan (engine/overlap.py substep_plan: segments, hoisted CUDA work) on two
timelines, the host's and the GPU's, with the columns' residency as the scheduler keeps it
(a read where the column is not current crosses, counted in bytes and seconds; a write
leaves it current only where written): a CUDA segment's uploads and kernels queue on the
GPU while the host goes on; a fetch to the host waits for the GPU; CPU systems take host
time. A render load adds GPU time at the start. Two passes, the second reported, so the
residency is the steady state's.

`search` finds the placement with the least predicted time by local search from the fixed
candidates: moving one system, or any contiguous run of systems, to the other device, while
that lowers the prediction. A system therefore leaves its neighbours exactly when its own
gain beats the crossings it causes; `explain` says, per system, what moving it alone would
save in compute and cost in crossings, so the log shows why each group was kept.
"""
import time
from dataclasses import dataclass, field

from .errors import PlacementError
from .overlap import substep_plan
from .table import CPU, CUDA


@dataclass(frozen=True)
class Link:
    """Seconds to copy n bytes: latency + n * seconds-per-byte, per direction."""
    h2d_latency_s: float = 10e-6
    h2d_s_per_byte: float = 1 / 12e9
    d2h_latency_s: float = 10e-6
    d2h_s_per_byte: float = 1 / 12e9
    launch_s: float = 10e-6  # host time to launch one CUDA segment (a graph)

    def seconds(self, nbytes, to_device):
        if to_device:
            return self.h2d_latency_s + nbytes * self.h2d_s_per_byte
        return self.d2h_latency_s + nbytes * self.d2h_s_per_byte


def _fit(sizes, seconds):
    """Least-squares latency and seconds per byte of t = a + b n."""
    n = len(sizes)
    mx, my = sum(sizes) / n, sum(seconds) / n
    sxx = sum((x - mx) ** 2 for x in sizes)
    b = sum((x - mx) * (y - my) for x, y in zip(sizes, seconds)) / sxx if sxx else 0.0
    return max(my - b * mx, 0.0), max(b, 0.0)


def measure_link(ctx, sizes=(24, 65536, 1 << 20, 8 << 20), repeats=5):
    """Time host->device and device->host copies of `sizes` bytes (pageable host memory,
    as the columns are; the median of `repeats`) and fit a Link."""
    import numpy as np
    cuda = ctx.cuda
    up, down = [], []
    for n in sizes:
        host = np.ones(n // 4 or 1, np.float32)
        dev = cuda.to_device(host)
        for out, fn in ((up, lambda: dev.copy_to_device(host)),
                        (down, lambda: dev.copy_to_host(host))):
            times = []
            for _ in range(repeats):
                ctx.synchronize()
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            out.append(sorted(times)[len(times) // 2])
    (a_up, b_up), (a_dn, b_dn) = _fit(sizes, up), _fit(sizes, down)
    return Link(a_up, b_up, a_dn, b_dn)


@dataclass
class Prediction:
    wall_s: float
    cpu_s: float
    gpu_s: float
    crossings: list = field(default_factory=list)  # (column, "to cuda"/"to cpu", bytes, s)

    @property
    def bytes(self):
        return sum(c[2] for c in self.crossings)

    @property
    def crossing_s(self):
        return sum(c[3] for c in self.crossings)


class CostModel:
    """See module doc. system_s: {(system name, device): seconds per substep};
    column_bytes: {qualified column: bytes}."""

    def __init__(self, systems, system_s, column_bytes, link=None, render_s=0.0, hoist=True):
        self.systems, self.system_s = list(systems), dict(system_s)
        self.column_bytes, self.link = dict(column_bytes), link or Link()
        self.render_s, self.hoist = render_s, hoist

    def cost(self, name, device):
        return self.system_s.get((name, device), float("inf"))

    def predict(self, device_of):
        plan = substep_plan(self.systems, device_of, self.hoist)
        current = {}
        for _ in range(2):
            pred = self._pass(plan, current)
        return pred

    def _pass(self, plan, current):
        link, host, gpu = self.link, 0.0, self.render_s
        cpu_s = gpu_s = 0.0
        crossings = []

        def cross(name, device):
            nonlocal host, gpu
            nbytes = self.column_bytes.get(name, 0)
            s = link.seconds(nbytes, device == CUDA)
            if device == CUDA:   # queued on the stream behind the GPU's work
                gpu = max(gpu, host) + s
            else:                # the host waits for the GPU, then copies
                host = max(host, gpu) + s
                gpu = max(gpu, host)
            crossings.append((name, f"to {device}", nbytes, s))
            current[name] = {CPU, CUDA}

        for step in plan:
            if step.device == CUDA:
                for c in step.overlaps:  # the CPU systems' reads come first
                    for name in c.reads_on(CPU):
                        if CPU not in current.get(name, {CPU}):
                            cross(name, CPU)
                for s in step.systems:
                    for name in s.reads_on(CUDA):
                        if CUDA not in current.get(name, {CPU}):
                            cross(name, CUDA)
                host += link.launch_s
                t = sum(self.cost(s.name, CUDA) for s in step.systems)
                gpu, gpu_s = max(gpu, host) + t, gpu_s + t
                for s in step.systems:
                    for name in s.written_on(CUDA):
                        current[name] = {CUDA}
            else:
                for s in step.systems:
                    for name in s.reads_on(CPU):
                        if CPU not in current.get(name, {CPU}):
                            cross(name, CPU)
                    t = self.cost(s.name, CPU)
                    host, cpu_s = host + t, cpu_s + t
                    for name in s.writes:
                        current[name] = {CPU}
        return Prediction(max(host, gpu), cpu_s, gpu_s, crossings)


def _flip(device_of, names):
    out = dict(device_of)
    for n in names:
        out[n] = CPU if out[n] == CUDA else CUDA
    return out


def search(model, starts, pins=(), valid=None, max_rounds=50):
    """The placement with the least predicted wall time (module doc) and its prediction.
    starts: placements to begin from; pins: names that keep their device; valid(device_of)
    raises PlacementError for a placement the scheduler refuses."""
    names = [s.name for s in model.systems
             if s.name not in pins and s.cuda is not None]
    order = [s.name for s in model.systems]

    def ok(c):
        if valid is None:
            return True
        try:
            valid(c)
            return True
        except PlacementError:
            return False
    best, best_p = None, None
    for c in starts:
        if ok(c):
            p = model.predict(c)
            if best_p is None or p.wall_s < best_p.wall_s:
                best, best_p = dict(c), p
    if best is None:
        return None, None
    # the moves: one movable system, or a contiguous run of them in pipeline order
    moves = [[n] for n in names]
    idx = [order.index(n) for n in names]
    for a in range(len(idx)):
        for b in range(a + 1, len(idx)):
            run = order[idx[a]:idx[b] + 1]
            if all(n in names for n in run):
                moves.append(run)
    for _ in range(max_rounds):
        improved = None
        for move in moves:
            c = _flip(best, move)
            if not ok(c):
                continue
            p = model.predict(c)
            if p.wall_s < best_p.wall_s * (1 - 1e-9):
                improved, best_p = c, p
        if improved is None:
            break
        best = improved
    return best, best_p


def explain(model, device_of):
    """One line per system: where it runs, its time on each device, and what moving it
    alone to the other device would save in compute and cost in crossings."""
    base = model.predict(device_of)
    lines = []
    for s in model.systems:
        dev = device_of[s.name]
        other = CPU if dev == CUDA else CUDA
        here, there = model.cost(s.name, dev), model.cost(s.name, other)
        line = (f"{s.name}@{dev}: {1e3 * here:.3f} ms here, {1e3 * there:.3f} ms on {other}")
        if s.cuda is not None and there != float("inf"):
            alt = model.predict(_flip(device_of, [s.name]))
            extra = alt.crossing_s - base.crossing_s
            line += (f"; alone on {other}: {1e3 * (alt.wall_s - base.wall_s):+.3f} ms/substep "
                     f"(compute {1e3 * (there - here):+.3f} ms, crossings "
                     f"{alt.bytes - base.bytes:+d} B {1e3 * extra:+.3f} ms)")
        lines.append(line)
    return lines
