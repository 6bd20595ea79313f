"""A stand-in renderer: the host game's GPU work each frame (issue 16).

Joselli et al.'s scheduler moves work to whichever processor is free, the GPU being also
the renderer. `RenderLoad(ms)` makes the GPU not free: at the first substep of every frame
it launches, on a stream of its own, a kernel that keeps every SM busy (a dependent chain
of float32 multiply-adds per thread, `blocks_per_sm` blocks of 128 threads per SM) for
about `ms` milliseconds, and the frame ends only when it is done (Scheduler waits for it).
The physics kernels share the card with it, as they would with a game's draw calls, and a
CPU system runs beside it. The iteration count is calibrated on the device (CUDA events,
a linear fit of two sizes); `last_s()` is the measured time of the last frame's launch.

    world.scheduler.render_load = RenderLoad(4.0)   # or: hetflow bench paper --render-load-ms 4
"""
import numpy as np

from .errors import ParameterError

_kernel = {}


def render_kernel():
    if "k" not in _kernel:
        global cuda  # a module global, as the simulator expects of a kernel's `cuda`
        from numba import cuda

        @cuda.jit
        def render_load_cuda(iters, out):
            i = cuda.grid(1)
            acc = np.float32(i)
            for _ in range(iters):
                acc = acc * np.float32(0.999999) + np.float32(1.0)
            if i < out.shape[0]:
                out[i] = acc
        _kernel["k"] = render_load_cuda
    return _kernel["k"]


class RenderLoad:
    def __init__(self, ms, blocks_per_sm=8, threads=128):
        if not (isinstance(ms, (int, float)) and ms >= 0):
            raise ParameterError(f"render load must be a number of ms >= 0, got {ms!r}")
        self.ms, self.blocks_per_sm, self.threads = float(ms), blocks_per_sm, threads
        self.iters, self.stream, self._events, self._ctx = None, None, None, None
        self.launches = 0

    def _setup(self, ctx):
        cuda = ctx.cuda
        self._ctx, self.stream = ctx, cuda.stream()
        if ctx.simulator:  # one thread, a few iterations: the simulator runs it in Python
            self.blocks, self.threads = 1, 1
        else:
            sms = cuda.get_current_device().MULTIPROCESSOR_COUNT
            self.blocks = sms * self.blocks_per_sm
        self.out = cuda.device_array(self.blocks * self.threads, np.float32)
        self._events = (ctx.event(), ctx.event())
        self.iters = 0 if self.ms == 0 else self._calibrate(ctx)

    def _launch(self, iters):
        """The kernel on the render stream, between the two events (asynchronous)."""
        ev0, ev1 = self._events
        ev0.record(self.stream)
        render_kernel()[self.blocks, self.threads, self.stream](np.int32(iters), self.out)
        ev1.record(self.stream)

    def _time_ms(self, iters):
        self._launch(iters)
        self._events[1].synchronize()
        return self._events[0].elapsed_time(self._events[1])

    def _calibrate(self, ctx):
        if ctx.simulator:
            return 4
        self._time_ms(1000)  # compile and warm up
        n0, n1 = 20000, 200000
        t0, t1 = min(self._time_ms(n0) for _ in range(3)), min(self._time_ms(n1) for _ in range(3))
        per_iter = max((t1 - t0) / (n1 - n0), 1e-9)
        return max(1, int(round(n0 + (self.ms - t0) / per_iter)))

    def launch(self, world, ctx):
        """This frame's render work, on its own stream (asynchronous)."""
        if self.iters is None or self._ctx is not ctx:
            self._setup(ctx)
        if self.iters == 0:
            return
        self._launch(self.iters)
        self.launches += 1

    def wait(self):
        if self.stream is not None:
            self.stream.synchronize()

    def last_s(self):
        """GPU time of the last launch (after wait), 0 before any."""
        if not self.launches or self._ctx is None or self._ctx.simulator:
            return 0.0
        ev0, ev1 = self._events
        return 1e-3 * ev0.elapsed_time(ev1)
