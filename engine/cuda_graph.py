"""CUDA execution context: one stream, counted launches, reusable scratch buffers, device-side
checks, and CUDA-graph capture and replay of the GPU part of a step.

Every hetflow CUDA launcher launches through `ctx.launch(kernel, n_threads, *args)` on
`ctx.stream`, passes only device arrays (never numpy arrays, which numba would copy) and reads
per-substep values (dt, gravity) from `ctx.step`, a small device array that
`ctx.begin_substep` refreshes by one 52-byte copy when it changes. A launcher is then
*capturable*: a run of contiguous CUDA systems is recorded once into a CUDA graph
(cuStreamBeginCapture on the numba stream, cuStreamEndCapture, cuGraphInstantiate) and
replayed by one cuGraphLaunch per substep.

A graph is keyed by everything its launches baked in: the device pointers of the columns the
systems touch, the row counts, and `ctx.generation` (bumped whenever a scratch buffer or a
constant array is re-allocated or re-uploaded). A new key runs plainly once (compiling,
allocating), is captured on its second occurrence, then replayed. Launchers may swap column
buffers (`Column.replace_device`); the column state after capture is stored with the graph and
restored after each replay, so double buffers alternate between two graphs.

`HETFLOW_CUDA_GRAPHS=0` (or `CudaContext(use_graphs=False)`) selects the plain path: the
same launches, one by one; under numba's simulator graphs are always off.
"""
import os

import numpy as np

from .errors import BackendError

GRAPHS_ENV = "HETFLOW_CUDA_GRAPHS"
LANES_ENV = "HETFLOW_CUDA_LANES"
BLOCK = 256
NO_FLAG = np.int32(2 ** 31 - 1)  # the flag record's slot while nothing is flagged
PROFILE_SPIN = 1000  # nanosleep(1000) calls before each profiled launch (hides host time)


def simulator_enabled():
    from numba.cuda import config
    return bool(config.ENABLE_CUDASIM)


class GraphError(BackendError):
    """A CUDA graph call failed (capture, instantiate or launch)."""


def _check(result, what):
    err = result[0] if isinstance(result, tuple) else result
    from cuda.bindings import driver
    if err != driver.CUresult.CUDA_SUCCESS:
        raise GraphError(f"{what} failed: {err!r}")
    return result[1] if isinstance(result, tuple) and len(result) > 1 else None


def _same_state(a, b):
    return a[0] is b[0] and a[1] is b[1] and a[2] == b[2]


def _kernel_name(kernel):
    fn = getattr(kernel, "py_func", None)
    return getattr(fn, "__name__", None) or getattr(kernel, "__name__", repr(kernel))


class CapturedStep:
    """An instantiated graph of one step's launches and the column state it leaves behind."""

    def __init__(self, graph, exec_, end_state, kernels):
        self.graph, self.exec, self.end_state, self.kernels = graph, exec_, end_state, kernels
        self.replays = 0

    def launch(self, stream_handle):
        from cuda.bindings import driver
        _check(driver.cuGraphLaunch(self.exec, stream_handle), "cuGraphLaunch")
        self.replays += 1

    def destroy(self):
        from cuda.bindings import driver
        driver.cuGraphExecDestroy(self.exec)
        driver.cuGraphDestroy(self.graph)


class CudaContext:
    """Per-world CUDA state (see module doc)."""

    def __init__(self, use_graphs=None, use_lanes=None):
        from numba import cuda
        self.cuda = cuda
        self.simulator = simulator_enabled()
        if use_graphs is None:
            use_graphs = os.environ.get(GRAPHS_ENV, "1").strip() not in ("0", "false", "off")
        self.use_graphs = bool(use_graphs) and not self.simulator
        self.stream = cuda.stream()
        if use_lanes is None:
            use_lanes = os.environ.get(LANES_ENV, "1").strip() not in ("0", "false", "off")
        self.use_lanes = bool(use_lanes)
        self.lane = self.stream    # the stream launches go to (see enter_lane)
        self._lanes = [self.stream]
        self._lanes_used = set()
        self._events_by_key = {}
        self._handle = None
        self.launches = 0          # kernel launches issued from Python (plain or while capturing)
        self.graph_launches = 0
        self.memcpys = 0           # small host->device copies of step constants
        self.generation = 0
        self.scratch = {}
        self.consts = {}
        self.graphs = {}
        self.seen = set()
        self.capturing = False
        self.log = []
        self.step = None
        self._step_bytes = None
        self.check_slots = []  # device-side checks, see check_slot
        self.profile_kernels = None  # a list: record (kernel, start, end) events per launch
        # the frame record: [first flagged check slot, its row, its entity, |v|max^2 of the
        # fluid as float32 bits], 16 bytes that come back once a frame (read_record) into
        # pinned memory; flags and max_speed2 are views of it that kernels write
        self._flags_init = np.full(3, NO_FLAG, np.int32)
        self.record = cuda.to_device(np.append(self._flags_init, np.int32(0)))
        self.flags = self.record[:3]
        self.max_speed2 = self.record[3:].view(np.float32)
        self._host_record = cuda.pinned_array(4, np.int32)
        self.speed = None  # (stamp of the fluid's v and x, |v|max m/s) the last probe found

    # --- launching ----------------------------------------------------------------------
    def launch(self, kernel, n, *args, block=BLOCK):
        self.launch_blocks(kernel, (int(n) + block - 1) // block, block, *args)

    def launch_blocks(self, kernel, blocks, block, *args):
        if self.profile_kernels is not None and not self.capturing:
            if not self.simulator:  # keep the GPU busy (~0.5-1 ms) while the host issues the
                self._spin()[1, 1, self.lane](PROFILE_SPIN)  # launch: events time the kernel
            ev0, ev1 = self.event(), self.event()
            ev0.record(self.lane)
            kernel[max(1, int(blocks)), block, self.lane](*args)
            ev1.record(self.lane)
            self.profile_kernels.append((_kernel_name(kernel), ev0, ev1))
        else:
            kernel[max(1, int(blocks)), block, self.lane](*args)
        self.launches += 1

    # --- lanes: systems without hazards between them on separate streams -----------------
    def fork(self):
        """Start of a step segment: lanes opened from here on begin after what the main
        stream holds so far."""
        self.lane = self.stream
        self._lanes_used = {0}
        self._start = self._dep_event(("fork",))
        self._start.record(self.stream)

    def enter_lane(self, lane, wait_for=()):
        """Issue the next launches on lane `lane` after the events `mark_done` recorded
        under the keys `wait_for`. Profiled runs and use_lanes=False stay on the main stream."""
        if not self.use_lanes or self.profile_kernels is not None:
            lane, wait_for = 0, ()
        while len(self._lanes) <= lane:
            self._lanes.append(self.cuda.stream())
        stream = self._lanes[lane]
        if lane not in self._lanes_used:
            self._start.wait(stream)
            self._lanes_used.add(lane)
        for key in wait_for:
            self._events_by_key[key].wait(stream)
        self.lane = stream

    def mark_done(self, key):
        """Record, on the current lane, the event later lanes wait for under `key`."""
        self._dep_event(key).record(self.lane)

    def join(self):
        """End of a segment: the main stream waits for every lane opened since fork."""
        for lane in sorted(self._lanes_used - {0}):
            ev = self._dep_event(("join", lane))
            ev.record(self._lanes[lane])
            ev.wait(self.stream)
        self._lanes_used = {0}
        self.lane = self.stream

    def _dep_event(self, key):
        ev = self._events_by_key.get(key)
        if ev is None:
            ev = self.cuda.event() if self.simulator else self.cuda.event(timing=False)
            self._events_by_key[key] = ev
        return ev

    def _spin(self):
        if getattr(self, "_spin_kernel", None) is None:
            from numba import cuda

            @cuda.jit
            def spin_cuda(micro_s):
                for _ in range(micro_s):
                    cuda.nanosleep(1000)
            self._spin_kernel = spin_cuda
        return self._spin_kernel

    def profile_floor_ms(self, repeats=20):
        """What the profiler reports for an empty one-block kernel (the events' own floor)."""
        from numba import cuda

        @cuda.jit
        def empty_cuda():
            pass
        saved, self.profile_kernels = self.profile_kernels, []
        for _ in range(repeats):
            self.launch_blocks(empty_cuda, 1, 32)
        times = self.kernel_times_ms().get("empty_cuda", [0.0])
        self.profile_kernels = saved
        return float(np.median(times))

    def event(self):
        """A timing event (the simulator's events take no arguments and time nothing)."""
        return self.cuda.event() if self.simulator else self.cuda.event(timing=True)

    def kernel_times_ms(self):
        """{kernel name: [ms per launch]} of the launches since profile_kernels = []."""
        self.synchronize()
        out = {}
        for name, ev0, ev1 in self.profile_kernels or ():
            out.setdefault(name, []).append(ev0.elapsed_time(ev1))
        return out

    def stream_handle(self):
        from cuda.bindings import driver
        h = self.stream.handle
        if isinstance(h, driver.CUstream):
            return h
        return driver.CUstream(int(getattr(h, "value", h)))

    def synchronize(self):
        self.stream.synchronize()

    # --- buffers ------------------------------------------------------------------------
    def scratch_array(self, name, shape, dtype):
        """A device buffer reused across steps; re-allocated (and graphs dropped) on resize."""
        shape = tuple(int(s) for s in (shape if isinstance(shape, tuple) else (shape,)))
        arr = self.scratch.get(name)
        if arr is None or arr.shape != shape or arr.dtype != np.dtype(dtype):
            self._changing(f"scratch {name} {shape}")
            arr = self.cuda.device_array(shape, dtype)
            self.scratch[name] = arr
        return arr

    def const(self, name, host):
        """A small constant array on the device, re-uploaded only when its bytes change."""
        host = np.ascontiguousarray(host)
        entry = self.consts.get(name)
        if entry is None or entry[0] != host.tobytes():
            self._changing(f"const {name}")
            entry = (host.tobytes(), self.cuda.to_device(host))
            self.consts[name] = entry
        return entry[1]

    def device_bytes(self, tables):
        """Bytes this world holds on the device, by kind: the device copies of the columns of
        `tables` (name -> Table), the scratch buffers and the constants."""
        cols = sum(c.device.nbytes for t in tables.values() for c in t.columns.values()
                   if c.device is not None)
        scratch = sum(a.nbytes for a in self.scratch.values())
        consts = sum(e[1].nbytes for e in self.consts.values())
        return {"columns": int(cols), "scratch": int(scratch), "constants": int(consts),
                "total": int(cols + scratch + consts)}

    def const_ref(self, name, host):
        """Like `const` for a large array that is replaced, never edited, when it changes:
        re-uploaded only when `host` is another object (no byte comparison per call)."""
        entry = self.consts.get(name)
        if entry is None or entry[0] is not host:
            self._changing(f"const {name}")
            entry = (host, self.cuda.to_device(np.ascontiguousarray(host)))
            self.consts[name] = entry
        return entry[1]

    def _changing(self, what):
        if self.capturing:
            raise GraphError(f"{what} changed while capturing a CUDA graph; a launcher must "
                             "allocate and upload on its first (plain) call")
        self.generation += 1
        self._drop_graphs()

    def _drop_graphs(self):
        for g in self.graphs.values():
            g.destroy()
        self.graphs.clear()
        self.seen.clear()

    # --- per-substep constants ----------------------------------------------------------
    def begin_substep(self, step_host):
        """Upload the packed step constants (dt, gravity, walls...) if they changed. The copy
        is asynchronous on the stream from pageable memory (staged at once, so the host
        array may be reused immediately)."""
        b = step_host.tobytes()
        if self.step is None or self.step.shape != step_host.shape:
            self.step = self.cuda.to_device(step_host)
            self.generation += 1
            self._drop_graphs()
        elif b != self._step_bytes:
            self.step.copy_to_device(step_host, stream=self.stream)
            self.memcpys += 1
        self._step_bytes = b

    # --- device-side checks -------------------------------------------------------------
    def check_slot(self, system_name, column):
        """Index of (system, column) among the checked slots; the device flag record is
        [first flagged slot, its row, its entity] (systems/checks.py)."""
        key = (system_name, column)
        if key not in self.check_slots:
            self.check_slots.append(key)
        return self.check_slots.index(key)

    def read_record(self):
        """Copy the frame record back (16 bytes into pinned memory; synchronises the stream)
        and reset its flag if set. Returns (None or (system, column, row, entity) of the
        first value flagged, the |v|max^2 the last speed probe wrote)."""
        self.record.copy_to_host(self._host_record, stream=self.stream)
        self.stream.synchronize()
        slot, row, entity = (int(v) for v in self._host_record[:3])
        speed2 = float(self._host_record[3:].view(np.float32)[0])
        if slot == NO_FLAG:
            return None, speed2
        self.flags.copy_to_device(self._flags_init, stream=self.stream)
        return (*self.check_slots[slot], row, entity), speed2

    def read_flags(self):
        """The flag of the frame record (see read_record): None or (system, column, row,
        entity) of the first value flagged."""
        return self.read_record()[0]

    # --- graphs -------------------------------------------------------------------------
    def run(self, key, launch_all, columns):
        """Run `launch_all()` (the launches of one step segment): plainly, or captured once
        per `key` and replayed. `columns` are the Column objects the launches touch.
        Returns how: "plain", "captured" (captured now, then launched) or "graph"."""
        if not self.use_graphs:
            launch_all()
            return "plain"
        key = (key, self.generation)
        entry, how = self.graphs.get(key), "graph"
        if entry is None:
            if key not in self.seen:
                self.seen.add(key)
                launch_all()
                return "plain"
            entry, how = self._capture(key, launch_all, columns), "captured"
            if entry is None:
                return "plain"
        entry.launch(self._handle or self.stream_handle())
        self.graph_launches += 1
        for col, state in entry.end_state:
            col.restore_device_state(state)
        return how

    def _capture(self, key, launch_all, columns):
        from cuda.bindings import driver
        handle = self.stream_handle()
        mode = driver.CUstreamCaptureMode.CU_STREAM_CAPTURE_MODE_GLOBAL
        n0 = self.launches
        start = [c.device_state() for c in columns]
        _check(driver.cuStreamBeginCapture(handle, mode), "cuStreamBeginCapture")
        self.capturing = True
        try:
            launch_all()
        except BaseException:
            self.capturing = False
            res = driver.cuStreamEndCapture(handle)
            if res[0] == driver.CUresult.CUDA_SUCCESS and res[1] is not None:
                driver.cuGraphDestroy(res[1])
            raise
        self.capturing = False
        graph = _check(driver.cuStreamEndCapture(handle), "cuStreamEndCapture")
        exec_ = _check(driver.cuGraphInstantiate(graph, 0), "cuGraphInstantiate")
        kernels = self.launches - n0
        self.launches = n0  # launches made while capturing ran nothing; count replays instead
        changed = [(c, c.device_state()) for c, st in zip(columns, start)
                   if not _same_state(st, c.device_state())]  # replays restore only these
        entry = CapturedStep(graph, exec_, changed, kernels)
        self._handle = handle
        self.graphs[key] = entry
        self.log.append(f"captured a CUDA graph of {kernels} kernels ({len(self.graphs)} held)")
        return entry

    def kernels_per_replay(self):
        return max((g.kernels for g in self.graphs.values()), default=0)

