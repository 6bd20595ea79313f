"""Systems and the scheduler that dispatches them in order.

A System is a plain function over components with the columns it reads and writes declared
("table.column") and one implementation per backend. The scheduler runs the ordered list
each substep: it makes the declared reads current on the system's device (columns move only
when the other side wrote them last), runs the system, marks its writes, keeps per-system
timings, and checks the written columns for non-finite values so a NaN is reported by the
system and the entity that produced it, in the frame it happened.

Contiguous systems placed on CUDA form a segment that runs as one unit on the CUDA context's
stream (`engine/cuda_graph.py`): its columns are made current on the device once, systems
with no hazard between them (declared reads and writes, `System.must_follow`) go on
separate streams ("lanes", `lane_plan`) forked and joined by events, its launches are
captured into a CUDA graph (parallel branches where lanes overlap) and replayed, and it is
timed with CUDA events (one entry "cuda: first..last" in `timings`). Each CUDA system's
written float columns are checked on the device (`systems/checks.py`: a check launch, or
inside the system's own kernel); the flag record is read back once per frame (`end_frame`).
`profile_cuda=True` (or HETFLOW_CUDA_PROFILE=1) runs the CUDA systems one by one instead,
synchronising after each so that each gets its own time (slower: for attributing time).
"""
import os
import time
from dataclasses import dataclass, field

from .system import System  # first: the systems' modules import it from here too
from .backend import AUTO, cuda_available, resolve_backend
from .errors import ParameterError, PlacementError
from .frame_stats import FrameClock
from .overlap import describe_plan, substep_plan
from .placer import AutoParams, AutoPlacer, describe, placement_groups
from .table import CPU, CUDA
from hetflow.systems.checks import (check_columns_cuda, check_state, check_step_state,
                                    check_written, non_finite_error)
from hetflow.systems.integrate import step_constants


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
            check_finite(world, system)

    # --- CUDA segments -------------------------------------------------------------------
    def cuda_context(self, world):
        ctx = getattr(world, "cuda", None)
        if ctx is None:
            from .cuda_graph import CudaContext
            ctx = world.cuda = CudaContext()
            self.log.append(f"CUDA context: graphs {'on' if ctx.use_graphs else 'off'}"
                            f"{' (simulator)' if ctx.simulator else ''}")
        return ctx

    def _segment_columns(self, world, group):
        """The columns a CUDA segment's kernels read or write (System.reads_on, written_on):
        made current on the device before it runs (never during a capture), and nothing
        else: a column no kernel of the segment reads does not cross."""
        names = []
        for system in group:
            for name in system.reads_on(CUDA) + system.written_on(CUDA):
                if name not in names:
                    names.append(name)
        return [world.column(n) for n in names]

    def _run_cuda(self, world, dt_s, group, seg_name):
        ctx = self.cuda_context(world)
        consts = (dt_s, world.gravity_m_s2())
        if consts != self._step_consts.get(id(ctx)):  # dt changes per frame at most
            ctx.begin_substep(step_constants(world, dt_s))
            self._step_consts[id(ctx)] = consts
        cached = self._columns_of.get(seg_name)
        if cached is None or cached[0] and cached[0][0] is not world.column(cached[0][0].name):
            writes = [world.column(n) for sys_ in group for n in sys_.written_on(CUDA)]
            cached = self._columns_of[seg_name] = (self._segment_columns(world, group), writes)
        cols, written = cached
        t_up = time.perf_counter()
        for col in cols:
            if CUDA not in col.current:
                col.on(CUDA, stream=ctx.stream)  # behind the GPU work already queued
        self.frames.xfer_s += time.perf_counter() - t_up
        debug = self.debug_now
        if self.profile_cuda or self._profiling:
            for system in group:
                self._run_one(world, dt_s, system, CUDA)
                if debug:
                    check_columns_cuda(ctx, world, system.checked, system.name)
            return

        plan = self._lane_plan(group)

        def launch_all():
            ctx.fork()
            for k, (system, (lane, waits)) in enumerate(zip(group, plan)):
                ctx.enter_lane(lane, [(seg_name, j) for j in waits])
                system.impl(CUDA)(world, dt_s)
                if debug:  # the debug pass: what the system wrote, under its name
                    check_columns_cuda(ctx, world, system.checked, system.name)
                ctx.mark_done((seg_name, k))
            ctx.join()

        key = (debug,) + tuple((id(c.device), id(c.spare), len(c)) for c in cols)
        timed = self._timed_now
        if timed:
            ev0, ev1 = self._events(ctx)
            ev0.record(ctx.stream)
            t0 = time.perf_counter()
        ctx.run(key, launch_all, cols)
        if timed:
            host_s = time.perf_counter() - t0
            ev1.record(ctx.stream)
            self._pending_events.append((seg_name, ev0, ev1, host_s))
        for col in written:
            col.written(CUDA)
        if len(self._pending_events) >= 64:
            self._drain_events(world)

    def _lane_plan(self, group):
        """Streams for a CUDA segment (cached): [(lane, earlier systems to wait for)] per
        system, so that systems with no hazard between them (`System.must_follow`) run on
        separate lanes and overlap in the captured graph (fork/join by events)."""
        key = tuple(s.name for s in group)
        plan = self._plans.get(key)
        if plan is None:
            plan = self._plans[key] = lane_plan(group, self.max_lanes)
            self.log.append("CUDA lanes: " + ", ".join(
                f"{s.name}@{lane}" for s, (lane, _) in zip(group, plan)))
        return plan

    def _events(self, ctx):
        if self._event_pool:
            return self._event_pool.pop()
        return ctx.event(), ctx.event()

    def _drain_events(self, world):
        if not self._pending_events:
            return
        world.cuda.synchronize()
        for name, ev0, ev1, host_s in self._pending_events:
            t = self.timings[name]
            seconds = 1e-3 * ev0.elapsed_time(ev1)
            t.add(seconds)
            self.frames.gpu_sampled_s += seconds
            t.host_s = getattr(t, "host_s", 0.0) + host_s
            self._event_pool.append((ev0, ev1))
        self._pending_events.clear()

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
            self._auto_frame(world, wall_s, substeps)

    def _propose(self, world):
        """The cost model's best per-system placement (engine/costmodel.py) from the
        per-system times measured so far, the columns' sizes and the measured link; None
        (said in the log) while a system lacks a time on a device."""
        from .costmodel import CostModel, explain, measure_link, search
        both = [s for s in self.systems if s.cuda is not None and s.name not in self._pins]
        missing = [f"{s.name}@{d}" for s in both for d in (CPU, CUDA)
                   if (s.name, d) not in self.system_s]
        if missing:
            self.log.append(f"auto: no model yet (not timed: {', '.join(missing[:4])}"
                            f"{' ...' if len(missing) > 4 else ''})")
            return None
        if getattr(self, "link", None) is None:
            self.link = measure_link(self.cuda_context(world))
            self.log.append("auto: link " + ", ".join(
                f"{k} {v:.3g}" for k, v in vars(self.link).items()))
        sizes = {c.name: int(c.host.nbytes if CPU in c.current or c.device is None
                             else c.device.nbytes)
                 for t in world.tables.values() for c in t.columns.values()}
        load = self.render_load
        render_s = 0.0 if load is None else load.ms * 1e-3 / max(self._frame_substeps_mean(), 1)
        model = CostModel(self.systems, self.system_s, sizes, self.link, render_s,
                          self.overlap)
        starts = [dict(c) for c in self.auto.options]
        best, pred = search(model, starts, pins=self._pins, valid=self._check_placement)
        if best is None:
            return None
        self.model = model
        self.log.append(f"auto: model best {describe(self.auto.groups, best)}: predicted "
                        f"{1e3 * pred.wall_s:.3f} ms/substep (cpu {1e3 * pred.cpu_s:.3f}, gpu "
                        f"{1e3 * pred.gpu_s:.3f}, crossing {pred.bytes} B "
                        f"{1e3 * pred.crossing_s:.3f} ms)")
        self.log.extend("auto:   " + line for line in explain(model, best))
        return best

    def _frame_substeps_mean(self):
        rows = list(self.frames.history)[-10:]
        return sum(r.substeps for r in rows) / len(rows) if rows else 1

    def _auto_frame(self, world, wall_s, substeps):
        new, lines = self.auto.frame_done(world, wall_s, substeps, profiled=self._profiling)
        self.log.extend(lines)
        if new is not None and new != self.device_of:
            to_host(world)
            self._place(new)
            self.log.append(f"auto: frame {world.frame}: now "
                            f"{describe(self.auto.groups, self.device_of)}")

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


def lane_plan(group, max_lanes=4):
    """Greedy lane assignment: a system joins the lane whose last system is its latest
    predecessor (or any lane ending in a predecessor), else opens a lane (at most
    `max_lanes`; then it queues on the lane that went idle first). It waits for the
    predecessors on other lanes that are not already implied: each lane keeps a vector
    clock (per lane, the last system known finished), so an order already enforced through
    an earlier wait adds no edge."""
    tails, lane_of, clocks, plan = [], [], [], []
    for k, system in enumerate(group):
        deps = [j for j in range(k) if system.must_follow(group[j])]
        ends = [L for L, t in enumerate(tails) if t in deps]
        if deps and tails[lane_of[max(deps)]] == max(deps):
            lane = lane_of[max(deps)]
        elif ends:
            lane = ends[0]
        elif len(tails) < max_lanes:
            lane = len(tails)
            tails.append(-1)
        else:
            lane = min(range(len(tails)), key=lambda L: tails[L])
        clock = dict(clocks[tails[lane]]) if tails[lane] >= 0 else {}
        waits = []
        for j in sorted(deps, reverse=True):
            if clock.get(lane_of[j], -1) >= j:
                continue  # finished before something this lane already waited for
            waits.append(j)
            for L, t in clocks[j].items():
                clock[L] = max(clock.get(L, -1), t)
        clock[lane] = k
        tails[lane] = k
        lane_of.append(lane)
        clocks.append(clock)
        plan.append((lane, sorted(waits)))
    return plan


def to_host(world):
    """Make every column current on the host (before a placement switch: the systems that
    move to the CPU then find whole, correctly shaped host arrays, however they write)."""
    for table in world.tables.values():
        for col in table.columns.values():
            col.on(CPU)


def check_finite(world, system):
    """Raise NonFiniteStateError if a float column `system` wrote holds NaN/inf, or a
    velocity column exceeds the solver's speed limit; names the system, row, entity and
    particle (systems/checks.py check_written)."""
    check_written(world, system)
