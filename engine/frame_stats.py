"""Per-frame CPU busy, GPU busy, wall time and their overlap (issue 16, paper Fig. 5).

The scheduler's FrameClock adds up, for each frame: `cpu_s`, the wall time of its CPU
segments (the systems on the cores); `gpu_s`, the CUDA segments' time on the GPU (CUDA
events around each segment, on every `Scheduler.cuda_timing_every`-th substep, scaled to
the frame's substeps: set it to 1 for exact figures); `xfer_s`, host time in the copies it
issued; `wait_s`, host time waiting for the GPU before a fetch; the bytes that crossed; and
`wall_s`, the frame from its first substep to the end with the device synchronised.
`overlap_s = cpu_s + gpu_s - wall_s`: above 0 when the two sides worked at once (the
serial sum would be longer than the frame), below 0 by the idle gaps and host overheads
when they did not. `render_s`: the stand-in renderer's GPU time that frame (render_load).
"""
from collections import deque
from dataclasses import asdict, dataclass

from .table import TRANSFERS


@dataclass(frozen=True)
class FrameStats:
    frame: int
    substeps: int
    wall_s: float
    cpu_s: float
    gpu_s: float
    overlap_s: float
    xfer_s: float
    wait_s: float
    bytes_to_device: int
    bytes_to_host: int
    render_s: float = 0.0
    placement: str = ""


class FrameClock:
    """What the scheduler adds into while a frame runs; `history` keeps the last `keep`
    frames' FrameStats."""

    def __init__(self, scheduler, keep=1000):
        self.scheduler = scheduler
        self.history = deque(maxlen=keep)
        self.begin(None)

    def begin(self, world):
        self.cpu_s = self.gpu_sampled_s = self.xfer_s = self.wait_s = 0.0
        self.substeps = self.timed = 0
        self._bytes0 = (TRANSFERS.bytes_to_device, TRANSFERS.bytes_to_host)

    def end(self, world, wall_s):
        has_cuda = any(dev == "cuda" for dev, _, _ in self.scheduler.segments)
        gpu_s = (self.gpu_sampled_s * self.substeps / self.timed if self.timed else 0.0) \
            if has_cuda else 0.0
        load = self.scheduler.render_load
        render_s = load.last_s() if load is not None else 0.0
        stats = FrameStats(
            frame=getattr(world, "frame", 0), substeps=self.substeps, wall_s=wall_s,
            cpu_s=self.cpu_s, gpu_s=gpu_s, overlap_s=self.cpu_s + gpu_s - wall_s,
            xfer_s=self.xfer_s, wait_s=self.wait_s,
            bytes_to_device=TRANSFERS.bytes_to_device - self._bytes0[0],
            bytes_to_host=TRANSFERS.bytes_to_host - self._bytes0[1], render_s=render_s,
            placement=self.scheduler.placement_text)
        self.history.append(stats)
        return stats


def summary(history, skip=0):
    """Means over the frames of `history` after the first `skip` (a dict of FrameStats'
    numeric fields, plus frames and the per-substep wall time)."""
    rows = list(history)[skip:]
    if not rows:
        return {"frames": 0}
    out = {"frames": len(rows)}
    for key, value in asdict(rows[0]).items():
        if isinstance(value, (int, float)) and key != "frame":
            out[f"{key}_mean"] = sum(getattr(r, key) for r in rows) / len(rows)
    out["wall_ms_per_substep"] = 1e3 * sum(r.wall_s for r in rows) / max(
        sum(r.substeps for r in rows), 1)
    return out
