"""How the scheduler runs a CUDA segment (a mixin of engine/scheduler.py's Scheduler).

Contiguous systems placed on CUDA form a segment that runs as one unit on the CUDA context's
stream (`engine/cuda_graph.py`): its columns are made current on the device once, systems
with no hazard between them (declared reads and writes, `System.must_follow`) go on
separate streams ("lanes", `lane_plan`) forked and joined by events, its launches are
captured into a CUDA graph (parallel branches where lanes overlap) and replayed, and it is
timed with CUDA events on every `cuda_timing_every`-th substep (one entry "cuda: first..last"
in `timings`, collected once per frame by `_drain_events`). In debug mode each CUDA system's
written float columns are checked on the device after it (`systems/checks.py`).
`profile_cuda=True` (or HETFLOW_CUDA_PROFILE=1) runs the CUDA systems one by one instead,
synchronising after each so that each gets its own time (slower: for attributing time).
"""
import time

from .table import CUDA
from hetflow.systems.checks import check_columns_cuda
from hetflow.systems.integrate import step_constants


class CudaSegments:
    """The Scheduler's CUDA side: its state (`_plans`, `_columns_of`, `_step_consts`,
    `_pending_events`, `_event_pool`) is set up by Scheduler.__post_init__ / set_systems."""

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
        if ctx.run(key, launch_all, cols) != "graph" and ctx.use_graphs:
            self._frame_settled = False  # a first run or a capture: not a steady frame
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


def lane_plan(group, max_lanes=4):
    """Greedy lane assignment: a system joins the lane whose last system is its latest
    predecessor (or any lane ending in a predecessor, or a lane that already ran or waited
    for its latest predecessor), else opens a lane (at most
    `max_lanes`; then it queues on the lane that went idle first). It waits for the
    predecessors on other lanes that are not already implied: each lane keeps a vector
    clock (per lane, the last system known finished), so an order already enforced through
    an earlier wait adds no edge."""
    tails, lane_of, clocks, plan = [], [], [], []
    for k, system in enumerate(group):
        deps = [j for j in range(k) if system.must_follow(group[j])]
        ends = [L for L, t in enumerate(tails) if t in deps]
        known = [L for L, t in enumerate(tails)
                 if deps and t >= 0 and clocks[t].get(lane_of[max(deps)], -1) >= max(deps)]
        if deps and tails[lane_of[max(deps)]] == max(deps):
            lane = lane_of[max(deps)]
        elif ends:
            lane = ends[0]
        elif known:
            lane = known[0]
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
