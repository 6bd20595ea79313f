"""Systems and the scheduler that dispatches them in order.

A System is a plain function over components with the columns it reads and writes declared
("table.column") and one implementation per backend. The scheduler runs the ordered list
each substep: it makes the declared reads current on the system's device (columns move only
when the other side wrote them last), runs the system, marks its writes, keeps per-system
timings, and checks the written columns for non-finite values so a NaN is reported by the
system and the entity that produced it, in the frame it happened.
"""
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from .backend import resolve_backend
from .errors import BackendError, NonFiniteStateError, ParameterError
from .table import CPU, CUDA


@dataclass(frozen=True)
class System:
    name: str
    reads: tuple
    writes: tuple
    cpu: Callable
    cuda: Optional[Callable] = None
    doc: str = ""

    def impl(self, backend):
        fn = self.cpu if backend == CPU else self.cuda
        if fn is None:
            raise BackendError(f"system {self.name!r} has no {backend} implementation")
        return fn


@dataclass
class SystemTiming:
    """Wall time per call on its device. The first call (compilation) is kept apart in
    first_s and left out of calls/total_s/mean_ms/ema_s."""
    device: str
    first_s: float = None
    calls: int = 0
    total_s: float = 0.0
    last_s: float = 0.0
    ema_s: float = 0.0

    def add(self, seconds, alpha=0.1):
        self.last_s = seconds
        if self.first_s is None:
            self.first_s = seconds
            return
        self.calls += 1
        self.total_s += seconds
        self.ema_s = seconds if self.calls == 1 else (1 - alpha) * self.ema_s + alpha * seconds

    def reset(self):
        self.calls, self.total_s, self.ema_s = 0, 0.0, 0.0

    @property
    def mean_ms(self):
        return 1e3 * self.total_s / max(self.calls, 1)


@dataclass
class Scheduler:
    """Runs `systems` in order. `placement` is "cpu", "cuda", or a dict of system name to
    device (systems not named take `default`). Explicit CUDA without a device is an error."""
    systems: list
    placement: object = None
    check_finite: bool = True
    timings: dict = field(default_factory=dict)
    log: list = field(default_factory=list)

    def __post_init__(self):
        self.systems = list(self.systems)
        names = [s.name for s in self.systems]
        if len(set(names)) != len(names):
            raise ParameterError(f"duplicate system names in {names}")
        self.device_of = self._resolve(self.placement)
        for s in self.systems:
            s.impl(self.device_of[s.name])  # fails now, not mid-frame, if a kernel is missing
            self.timings[s.name] = SystemTiming(self.device_of[s.name])
            self.log.append(f"placed {s.name} on {self.device_of[s.name]}")

    def _resolve(self, placement):
        pins = placement if isinstance(placement, dict) else {}
        default = resolve_backend(None if isinstance(placement, dict) else placement)
        unknown = set(pins) - {s.name for s in self.systems}
        if unknown:
            raise ParameterError(f"placement names unknown systems {sorted(unknown)}")
        return {s.name: resolve_backend(pins.get(s.name, default)) for s in self.systems}

    def run(self, world, dt_s):
        for system in self.systems:
            device = self.device_of[system.name]
            for name in system.reads:
                world.column(name).on(device)
            t0 = time.perf_counter()
            system.impl(device)(world, dt_s)
            if device == CUDA:
                from numba import cuda
                cuda.synchronize()
            self.timings[system.name].add(time.perf_counter() - t0)
            for name in system.writes:
                world.column(name).written(device)
            if self.check_finite and device == CPU:
                check_finite(world, system)

    def timing_table(self):
        rows = [(name, t.device, t.calls, t.mean_ms) for name, t in self.timings.items()]
        total = sum(r[3] for r in rows)
        lines = [f"{'system':<22}{'device':<8}{'calls':>8}{'ms/call':>10}{'share':>8}"]
        for name, device, calls, ms in rows:
            share = 100 * ms / total if total else 0.0
            lines.append(f"{name:<22}{device:<8}{calls:>8}{ms:>10.3f}{share:>7.1f}%")
        lines.append(f"{'step total':<22}{'':<8}{'':>8}{total:>10.3f}")
        return "\n".join(lines)


def check_finite(world, system):
    """Raise NonFiniteStateError if a float column `system` wrote holds NaN/inf, or a
    velocity column exceeds the solver's speed limit; names the system, row and entity."""
    limit = world.params.solver.speed_limit_m_s
    for name in system.writes:
        arr = world.column(name).host
        if arr.dtype.kind != "f" or arr.size == 0:
            continue
        bad = ~np.isfinite(arr)
        what = "non-finite"
        if name.endswith(".v") and not bad.any():
            bad = np.einsum("ij,ij->i", arr, arr) > limit * limit
            what = f"speed above {limit} m/s"
        if bad.any():
            row = int(np.argmax(bad.reshape(len(arr), -1).any(axis=1)))
            entity = world.entity_of_row(name.split(".")[0], row)
            raise NonFiniteStateError(
                f"{what} value in {name} written by system {system.name!r} at row {row} "
                f"(entity {entity}) in frame {world.frame}", system=system.name,
                entity=entity, index=row, frame=world.frame)
