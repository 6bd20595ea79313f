"""Systems and the scheduler that dispatches them in order.

A System is a plain function over components with the columns it reads and writes declared
("table.column") and one implementation per backend. The scheduler runs the ordered list
each substep: it makes the declared reads current on the system's device (columns move only
when the other side wrote them last), runs the system, marks its writes, keeps per-system
timings, and checks the written columns for non-finite values so a NaN is reported by the
system and the entity that produced it, in the frame it happened.

Contiguous systems placed on CUDA form a segment that runs as one unit (captured into a
CUDA graph, lanes forked by events: engine/cuda_segment.py); placement "auto" measures and
switches at frames' ends (engine/scheduler_auto.py, engine/placer.py). Diagnostics are a
pass of their own (systems/checks.py): the State at a checked frame's start and end, and in
debug mode every system's writes after it, on the host or on the device (its flag record is
read back once per frame, `end_frame`).
"""
import os
import time
from dataclasses import dataclass, field

from .system import System  # first: the systems' modules import it from here too
from .backend import AUTO, cuda_available, resolve_backend
from .errors import ParameterError, PlacementError
from .frame_stats import FrameClock
from .overlap import describe_plan, substep_plan
from .cuda_segment import CudaSegments
from .placer import AutoParams, AutoPlacer, describe, placement_groups
from .scheduler_auto import AutoScheduling
from .table import CPU, CUDA
from hetflow.systems.checks import check_state, check_step_state, check_written, non_finite_error
from hetflow.systems.kcache import compile_count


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
class Scheduler(CudaSegments, AutoScheduling):
    """Runs `systems` in order. `placement` is "cpu", "cuda", or a dict of system name to
    device (systems not named take `default`). Explicit CUDA without a device is an error."""
    systems: list
    placement: object = None
    check_finite: bool = True
    profile_cuda: bool = None
    timings: dict = field(default_factory=dict)
    log: list = field(default_factory=list)
    later_systems: tuple = ()  # names a placement dict may pin before they join the pipeline
    auto_params: AutoParams = None  # how placement "auto" measures (engine/placer.py)
    # The state checks run on every SolverParams.check_finite_every-th frame, at its start
    # and end (systems/checks.py); debug_checks (default: HETFLOW_DEBUG_CHECKS=1) checks
    # every frame and, after every system, what it wrote. check_finite=False: no checks.
    debug_checks: bool = None

    def __post_init__(self):
        if self.profile_cuda is None:
            self.profile_cuda = os.environ.get("HETFLOW_CUDA_PROFILE", "0") == "1"
        if self.debug_checks is None:
            self.debug_checks = os.environ.get("HETFLOW_DEBUG_CHECKS", "0") == "1"
        self._checks_due, self._begun_frame, self._last_checked_frame = True, None, None
        self._pending_events = []
        self._event_pool = []
        self._step_consts = {}
        self.max_lanes = 4  # CUDA streams a segment may fork into (1: one stream, in order)
        self.cuda_timing_every = 4  # CUDA-event timing of every 4th substep (host cost)
        self.clock = time.perf_counter  # what "auto" times frames with (tests replace it)
        # hoist CUDA work with no hazard against a CPU segment before it, so the two
        # overlap (engine/overlap.py; HETFLOW_OVERLAP=0: every segment in pipeline order)
        self.overlap = os.environ.get("HETFLOW_OVERLAP", "1").strip() not in ("0", "off")
        self.frames = FrameClock(self)  # per-frame CPU busy, GPU busy, wall, overlap
        self.render_load = None  # engine/render_load.py: a stand-in renderer on the GPU
        self.set_systems(self.systems)

    def set_systems(self, systems):
        """Run `systems` from now on (the world's pipeline grows from the fluid's to the
        rigid one on its first body): placed by the same placement, with the same settings
        (checks, profiling, lanes), timings and log; "auto" starts measuring anew."""
        try:
            self.systems = list(systems)
        except TypeError:
            raise ParameterError(f"systems must be a list of System, got "
                                 f"{type(self.systems).__name__}") from None
        odd = [s for s in self.systems if not isinstance(s, System)]
        if odd:
            raise ParameterError(f"systems must be System objects (hetflow.scheduler), got "
                                 f"{type(odd[0]).__name__} {odd[0]!r}")
        names = [s.name for s in self.systems]
        if len(set(names)) != len(names):
            raise ParameterError(f"duplicate system names in {names}")
        self._columns_of = {}
        self._substep_count, self._timed_now, self._profiling = 0, False, False
        self.system_s = {}  # (system, device) -> moving average of seconds per call
        self._plans = {}
        self.auto, self._frame_t0, self._frame_substeps = None, None, 0
        self._frame_settled, self._frame_compiles = True, 0
        device_of = self._resolve(self.placement)
        if AUTO in device_of.values():
            pins = {s.name: CPU if device_of[s.name] == AUTO else device_of[s.name]
                    for s in self.systems if device_of[s.name] != AUTO or s.cuda is None}
            self.auto = AutoPlacer(placement_groups(self.systems), pins, cuda_available(),
                                   self.auto_params, validate=self._check_placement,
                                   propose=self._propose)
            self._pins = pins
            self.log.extend(self.auto.intro())
            device_of = self.auto.first()
        self._place(device_of)
        if self.auto is None:
            self.log.extend(f"placed {s.name} on {self.device_of[s.name]}" for s in self.systems)

    def _place(self, device_of):
        """Put each system on device_of[name]: its implementation, its timing entry (a new
        one where the device changed), the segments of contiguous systems on one device."""
        self._check_placement(device_of)
        for s in self.systems:
            s.impl(device_of[s.name])  # fails now, not mid-frame, if a kernel is missing
            old = self.timings.get(s.name)
            if old is None or old.device != device_of[s.name]:
                self.timings[s.name] = SystemTiming(device_of[s.name])
        self.device_of = dict(device_of)
        # for the frame stats (engine/frame_stats.py): made once per placement, not per frame
        self.placement_text = describe(placement_groups(self.systems), self.device_of)
        # [(device, [systems], timing name or None)], CUDA work hoisted beside CPU work
        self.plan = substep_plan(self.systems, self.device_of, self.overlap)
        self.segments, self._fetch_before = [], {}
        for step in self.plan:
            name = None
            if step.device == CUDA:
                name = f"cuda: {step.systems[0].name}..{step.systems[-1].name}"
                self.timings.setdefault(name, SystemTiming(CUDA))
                if step.overlaps:
                    self._fetch_before[name] = step.overlaps
            self.segments.append((step.device, list(step.systems), name))
        if self._fetch_before:
            self.log.append(f"overlap: {describe_plan(self.plan)}")
        segment_names = {name for _, _, name in self.segments}
        for name in [n for n in self.timings if n.startswith("cuda: ")]:
            if name not in segment_names:  # a segment of an earlier (auto) placement
                del self.timings[name]

    def _check_placement(self, device_of):
        """A system on CPU must not read a column that a system placed on CUDA leaves out
        (System.cuda_omits): it would read stale rows."""
        for w in self.systems:
            if device_of[w.name] != CUDA or not w.cuda_omits:
                continue
            for s in self.systems:
                stale = sorted(set(s.reads) & set(w.cuda_omits))
                if device_of[s.name] == CPU and stale:
                    raise PlacementError(
                        f"{s.name!r} on cpu reads {stale}, which {w.name!r} on cuda does not "
                        f"produce; place {s.name!r} on cuda too, or {w.name!r} on cpu")

    def _resolve(self, placement):
        pins = placement if isinstance(placement, dict) else {}
        default = resolve_backend(None if isinstance(placement, dict) else placement)
        unknown = set(pins) - {s.name for s in self.systems} - set(self.later_systems)
        if unknown:
            raise ParameterError(f"placement names unknown systems {sorted(unknown)}")
        return {s.name: resolve_backend(pins.get(s.name, default)) for s in self.systems}

    @property
    def checks_now(self):
        """Whether this frame's state is checked (check_finite and a due frame)."""
        return self.check_finite and self._checks_due

    @property
    def debug_now(self):
        """Whether every system's writes are checked after it (debug_checks)."""
        return self.check_finite and self.debug_checks

    def begin_frame(self, world):
        """Once per frame, before its first substep: decide whether the frame is checked
        (every check_finite_every-th frame, or every frame with debug_checks) and, if so,
        check the state it starts from (systems/checks.py check_state), so a value set from
        outside the step or produced by unchecked frames is named as found here."""
        if world.frame == self._begun_frame:
            return
        self._begun_frame = world.frame
        every = world.params.solver.check_finite_every
        self._checks_due = self.debug_checks or world.frame % every == 0
        if self.checks_now:
            check_state(world, self._last_checked_frame)
            self._last_checked_frame = world.frame

    def run(self, world, dt_s):
        frames = self.frames
        if self._frame_t0 is None:
            self._frame_t0 = self.clock()
            frames.begin(world)
            # settled: no kernel compiled and every CUDA segment replayed its graph (a
            # placement's first frames run plainly and capture: not its steady time)
            self._frame_settled, self._frame_compiles = True, compile_count()
            self._profiling = self.auto is not None and self.auto.wants_profile()
            if self.render_load is not None:  # the host game's GPU work of this frame
                self.render_load.launch(world, self.cuda_context(world))
        self._frame_substeps += 1
        self._timed_now = self._substep_count % self.cuda_timing_every == 0
        self._substep_count += 1
        if self._timed_now and any(dev == CUDA for dev, _, _ in self.segments):
            frames.timed += 1
        for device, group, seg_name in self.segments:
            if device == CPU:
                t0 = time.perf_counter()
                for system in group:
                    self._run_one(world, dt_s, system, CPU)
                frames.cpu_s += time.perf_counter() - t0
            else:
                if seg_name in self._fetch_before:
                    self._fetch_reads(world, self._fetch_before[seg_name])
                self._run_cuda(world, dt_s, group, seg_name)
        frames.substeps += 1

    def _fetch_reads(self, world, cpu_systems):
        """Bring what the CPU systems after a hoisted segment read to the host before that
        segment is launched (engine/overlap.py): the copy then waits only for the work
        that produced it, and the CPU systems run while the hoisted work executes."""
        cols = [world.column(n) for s in cpu_systems for n in s.reads_on(CPU)]
        stale = [c for c in cols if CPU not in c.current]
        if not stale:
            return
        t0 = time.perf_counter()
        world.cuda.synchronize()
        self.frames.wait_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        for col in stale:
            col.on(CPU)
        self.frames.xfer_s += time.perf_counter() - t0

    def _run_one(self, world, dt_s, system, device):
        for name in system.reads_on(device):
            world.column(name).on(device)
        t0 = time.perf_counter()
        system.impl(device)(world, dt_s)
        if device == CUDA:
            world.cuda.synchronize()
        seconds = time.perf_counter() - t0
        self.timings[system.name].add(seconds)
        key = (system.name, device)
        # not a compiling first call (a profiled CUDA frame follows a plain warm-up frame)
        if self.timings[system.name].calls or device == CUDA:
            old = self.system_s.get(key)
            self.system_s[key] = seconds if old is None else 0.7 * old + 0.3 * seconds
        for name in system.written_on(device):
            world.column(name).written(device)
        if self.debug_now and device == CPU:
            check_written(world, system)  # names the system, row, entity, particle

    def end_frame(self, world):
        """Once per frame: collect CUDA segment times; in debug mode read the device-side
        flags of the per-system checks (12 bytes: NonFiniteStateError naming the system that
        wrote a bad value first); on a checked frame check the State the step left
        (systems/checks.py check_step_state)."""
        on_cuda = getattr(world, "cuda", None) is not None
        if on_cuda:
            self._drain_events(world)
        bad = world.cuda.read_flags() if on_cuda and self.debug_now else None
        if bad is not None:
            self._frame_t0, self._frame_substeps = None, 0  # not a frame to time
            system, column, row, _ = bad  # entity and particle: from the row, on the host
            raise non_finite_error(world, system, column, row, "non-finite or over-limit",
                                   f"written by system {system!r} on CUDA")
        if self.checks_now:
            try:
                check_step_state(world)
            except Exception:
                self._frame_t0, self._frame_substeps = None, 0
                raise
        if self._frame_t0 is not None:
            self._end_frame_clock(world)

    def _end_frame_clock(self, world):
        """The frame's wall time (device and render load synchronised) into frame_stats;
        hand it to the placer (auto), switching if it says."""
        if getattr(world, "cuda", None) is not None:
            world.cuda.synchronize()
            if self.render_load is not None:
                self.render_load.wait()
        wall_s = self.clock() - self._frame_t0
        self.frames.end(world, wall_s)
        substeps = self._frame_substeps
        self._frame_t0, self._frame_substeps = None, 0
        if self.auto is not None:
            settled = self._frame_settled and compile_count() == self._frame_compiles
            self._auto_frame(world, wall_s, substeps, settled)

    def timing_table(self):
        rows = [(name, t.device, t.calls, t.mean_ms) for name, t in self.timings.items()]
        total = sum(r[3] for r in rows)
        w = max([len("step total")] + [len(r[0]) for r in rows]) + 2  # the longest name
        d = max([len("device")] + [len(r[1]) for r in rows]) + 2
        lines = [f"{'system':<{w}}{'device':<{d}}{'calls':>8}{'ms/call':>10}{'share':>8}"]
        for name, device, calls, ms in rows:
            share = 100 * ms / total if total else 0.0
            lines.append(f"{name:<{w}}{device:<{d}}{calls:>8}{ms:>10.3f}{share:>7.1f}%")
        lines.append(f"{'step total':<{w}}{'':<{d}}{'':>8}{total:>10.3f}")
        return "\n".join(lines)
