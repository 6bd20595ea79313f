"""Cooperative gathers on CUDA: a group of threads shares one particle's neighbour query.

A gather over a hash grid visits ~125 cells per particle (reach h = 4 cells of the rigid
particle diameter, rigidgrid.hash_rows). With one thread per particle the few thousand
fluid particles of the paper scenes leave the GPU idle while each thread walks its cells one
after another (latency-bound: S4's boundary density took ~0.12 ms for 8,192 particles on an
H200). Here `group` consecutive threads take one particle, each every group-th cell row, and
their partial sums meet in shared memory (`group_sum`, a fixed tree: deterministic). The
physics is the CPU's function called with (lane, group) instead of (0, 1).

The group (`group_for`) is at most the rows one query walks (a lane with no row adds only the
reduction: the fluid grid's 9 rows took 16 lanes before, 7 of them idle), and it shrinks as
the particle count grows: once one thread per particle fills what the card keeps resident
(SMs x threads per SM: 270k on an H100), splitting a query only adds the reduction. (Measured
on an H100 under the old rule, a 4x fill and no row cap: 65,536 fluid particles 0.117 ->
0.174 ms at 16 lanes, 262,144 0.307 -> 0.433 ms at 4 lanes; the paper scenes' hash-grid
gathers gained at 16 lanes with 8,192 particles, 0.5x the resident threads.)
"""
import functools
import os

import numpy as np

from hetflow.cuda_graph import simulator_enabled
from hetflow.errors import ParameterError

MAX_GROUP = 16         # threads per particle at most (powers of two dividing BLOCK)
SIM_MAX_GROUP = 2      # under the simulator (each thread is a Python thread): still > 1 lane
BLOCK = 128
MAX_GROUP_ENV = "HETFLOW_CUDA_MAX_GROUP"
FILL_THREADS = 132 * 2048  # what an H100 keeps resident; the device's own count where known
FILL_THREADS_ENV = "HETFLOW_CUDA_FILL_THREADS"  # for tuning
FLUID_GRID_ROWS = 9  # a fluid-grid query (cell = h): 3 x 3 rows of 3 cells (gather.py)

_resident = []


def resident_threads():
    """Threads the current device keeps resident (SMs x max threads per SM); FILL_THREADS
    under the simulator or where the driver does not say."""
    if not _resident:
        n = FILL_THREADS
        if not simulator_enabled():
            from numba import cuda
            dev = cuda.get_current_device()
            n = (getattr(dev, "MULTIPROCESSOR_COUNT", 0) *
                 getattr(dev, "MAX_THREADS_PER_MULTI_PROCESSOR", 0)) or FILL_THREADS
        _resident.append(int(n))
    return _resident[0]


def fill_threads():
    """$HETFLOW_CUDA_FILL_THREADS (for tuning), else resident_threads()."""
    fill = os.environ.get(FILL_THREADS_ENV)
    if fill is not None and (not fill.isdigit() or int(fill) < 1):
        raise ParameterError(f"{FILL_THREADS_ENV}={fill!r}: must be a whole number >= 1")
    return int(fill) if fill is not None else resident_threads()


def divides_block(lanes):
    """Whether `lanes` threads can share an item: a power of two dividing BLOCK."""
    return lanes >= 1 and not lanes & (lanes - 1) and BLOCK % lanes == 0


def group_for(particles, rows=MAX_GROUP, fill=None):
    """Threads per particle: the largest power of two <= MAX_GROUP (or
    $HETFLOW_CUDA_MAX_GROUP, for tuning) and <= rows (the cell rows one query walks), keeping
    particles * group <= `fill` (default: the resident threads, fill_threads)."""
    g = SIM_MAX_GROUP if simulator_enabled() else int(os.environ.get(MAX_GROUP_ENV, MAX_GROUP))
    if not divides_block(g):
        raise ParameterError(f"{MAX_GROUP_ENV}={g}: threads per particle must be a power of "
                             f"two dividing {BLOCK}")
    fill = fill_threads() if fill is None else fill
    while g > 1 and (particles * g > fill or g > rows):
        g //= 2
    return g


@functools.cache
def cuda_kernels():
    global cuda  # a module global: the simulator swaps it for its own while a kernel runs
    from numba import cuda

    @cuda.jit(device=True)
    def group_sum(sh, nvals, t, group):
        """Sum rows 0..nvals-1 of sh (nvals x BLOCK) over each group of `group` threads in
        place: the group's totals land in its first thread's column. Every thread of the
        block calls it (it synchronises)."""
        if group == 1:  # one thread per particle: its partial is the total, no barrier
            return
        cuda.syncthreads()
        step = group // 2
        while step > 0:
            if t % group < step:
                for v in range(nvals):
                    sh[v, t] += sh[v, t + step]
            cuda.syncthreads()
            step //= 2

    @cuda.jit(device=True)
    def block_max(sh, t, width):
        """sh[0] := the max of sh[0:width] over the block's `width` threads (a power of two;
        every thread calls it, after writing its own sh[t]; ends synchronised)."""
        cuda.syncthreads()
        step = width // 2
        while step > 0:
            if t < step and sh[t + step] > sh[t]:
                sh[t] = sh[t + step]
            cuda.syncthreads()
            step //= 2

    @cuda.jit(device=True)
    def group_thread(sh, nvals, group, n):
        """(particle, lane, thread of the block, live: particle < n) of this thread with
        `group` threads per particle of n; zeroes its column of rows 0..nvals-1 of the
        shared partials sh. The particle of a thread past the end (not live) is n - 1, a
        valid row: `put_sum` lets such a thread evaluate it and drops the result."""
        t = cuda.threadIdx.x
        for v in range(nvals):
            sh[v, t] = 0.0
        g = cuda.grid(1)
        return min(g // group, n - 1), g % group, t, g // group < n

    @cuda.jit(device=True)
    def put(sh, t, vals):
        """Column t of the shared partials sh := the tuple vals (a gather's partial sums)."""
        for v in range(len(vals)):
            sh[v, t] = vals[v]

    @cuda.jit(device=True)
    def put_sum(sh, t, group, live, vals):
        """A live thread's partials `vals` into column t of sh, then group_sum over them:
        the group's totals in its first thread's column (every thread of the block calls it)."""
        if live:
            put(sh, t, vals)
        group_sum(sh, len(vals), t, group)

    @cuda.jit(device=True)
    def append_block(slots, want, item, out, counter):
        """Append `item` of each thread with `want` to out[counter[0]...] (counter[0] += the
        block's count), with one global atomic per block: the block's threads take their
        places from the shared slots[0] first. Every thread of the block calls it."""
        t = cuda.threadIdx.x
        if t == 0:
            slots[0] = 0
        cuda.syncthreads()
        k = 0
        if want:
            k = cuda.atomic.add(slots, 0, 1)
        cuda.syncthreads()
        if t == 0 and slots[0] > 0:
            slots[1] = cuda.atomic.add(counter, 0, slots[0])
        cuda.syncthreads()
        if want and slots[1] + k < out.shape[0]:  # never past the list (a step cut short)
            out[slots[1] + k] = item

    @cuda.jit(device=True)
    def list_rounds(count, group):
        """Rounds of a launch_list kernel over a list of `count` items (the same in every
        block, so that the rounds' barriers match)."""
        per_round = cuda.gridDim.x * (BLOCK // group)
        return (count + per_round - 1) // per_round

    @cuda.jit(device=True)
    def listed_item(sh, nvals, group, items, count, rnd):
        """group_thread for round rnd of a launch_list kernel: (items[e], lane, thread of
        the block, live: e < count), e the thread's group in the grid, plus rnd times the
        grid's groups. A thread past the list's end gets its last item (a valid row)."""
        t = cuda.threadIdx.x
        for v in range(nvals):
            sh[v, t] = 0.0
        per_block = BLOCK // group
        e = (rnd * cuda.gridDim.x + cuda.blockIdx.x) * per_block + t // group
        return items[min(e, count - 1)], t % group, t, e < count

    @cuda.jit(device=True)
    def last_block_resets(counter):
        """The end of a launch_list kernel: the last block to finish zeroes its list's
        counter ([count, blocks done]) for the next append_block, once every block has read
        the count (each block's first thread counts itself done after the block's barrier)."""
        cuda.syncthreads()
        if cuda.threadIdx.x == 0:
            cuda.threadfence()
            if cuda.atomic.add(counter, 1, 1) == cuda.gridDim.x - 1:
                counter[0] = 0
                counter[1] = 0

    return dict(group_sum=group_sum, group_thread=group_thread, put=put, put_sum=put_sum,
                block_max=block_max, append_block=append_block, list_rounds=list_rounds,
                listed_item=listed_item, last_block_resets=last_block_resets)


def group_tools():
    """(group_sum, group_thread, put, BLOCK): what a cooperative kernel's factory closes
    over."""
    k = cuda_kernels()
    return k["group_sum"], k["group_thread"], k["put"], BLOCK


def put_sum():
    """coop_cuda's `put_sum` device function (see cuda_kernels)."""
    return cuda_kernels()["put_sum"]


def launch(ctx, kernel, particles, *args, rows=MAX_GROUP, occupancy=False):
    """Launch `kernel` with group_for(particles, rows) threads per particle; the kernel's
    last argument is the group size. occupancy: fill what the card keeps resident of this
    kernel (kernel_fill: its registers), not of the device's thread limit."""
    fill = kernel_fill(kernel, args) if occupancy else None
    group = group_for(particles, rows, fill)
    ctx.launch(kernel, particles * group, *args, group, block=BLOCK)


_kernel_fill = {}


def kernel_fill(kernel, args):
    """Threads the card keeps resident of `kernel`: SMs x the BLOCK-thread blocks an SM
    holds at the kernel's registers (compiled here for `args` + the group, as its launch
    would: the same signature, from the disk cache where it is there), at most the device's
    threads per SM. fill_threads() under the simulator or with $HETFLOW_CUDA_FILL_THREADS.
    (The SPH kernels at 80-96 registers: 640-768 threads an SM, not 2048; 65,536 particles
    then fill an H200 at one thread each, 0.163 ms a step against 0.182 at four, measured
    2026-12-24 20:09, docs/results.md.)"""
    if simulator_enabled() or os.environ.get(FILL_THREADS_ENV) is not None:
        return fill_threads()
    fill = _kernel_fill.get(kernel)
    if fill is None:
        try:
            types = tuple(kernel.typeof_pyval(a) for a in args) + (kernel.typeof_pyval(1),)
            fill = resident_at(kernel.compile(types).regs_per_thread)
        except Exception as exc:  # noqa: BLE001 - a tuning figure: the launch says the rest
            import sys
            print(f"hetflow: no register count for {kernel.py_func.__name__} ({exc!r}); its "
                  "threads per particle follow the device's resident threads", file=sys.stderr)
            fill = fill_threads()
        _kernel_fill[kernel] = fill
    return fill


def resident_at(regs):
    """Threads the current device keeps resident of a kernel of `regs` registers a thread
    in BLOCK-thread blocks (registers are given a warp at a time, in 256s), at most
    resident_threads()."""
    from numba import cuda
    dev = cuda.get_current_device()
    per_warp = -(-regs * 32 // 256) * 256
    blocks = getattr(dev, "MAX_REGISTERS_PER_MULTIPROCESSOR", 65536) // (per_warp * BLOCK // 32)
    sms = getattr(dev, "MULTIPROCESSOR_COUNT", 0) or FILL_THREADS // 2048
    return min(resident_threads(), sms * max(blocks, 1) * BLOCK)


def list_tools():
    """(append_block, list_rounds, listed_item, last_block_resets): what a kernel over a
    list that another kernel appends to closes over (launch_list)."""
    k = cuda_kernels()
    return k["append_block"], k["list_rounds"], k["listed_item"], k["last_block_resets"]


def zeroed_counter(ctx, name):
    """An append_block counter [count, blocks done]: zeroed once here, then kept zero by the
    launch_list kernel that reads it (last_block_resets)."""
    if name not in ctx.scratch:
        ctx.scratch_array(name, 2, np.int32).copy_to_device(np.zeros(2, np.int32))
    return ctx.scratch[name]


def launch_list(ctx, kernel, capacity, lanes, *args):
    """Launch a kernel over a list of at most `capacity` items that an earlier kernel
    appended to (its length on the device only): a fixed grid, so that a CUDA graph can hold
    it, of `lanes` threads per item (fewer under the simulator) and as many items per round
    as the card keeps resident (resident_threads, or $HETFLOW_CUDA_FILL_THREADS), at most
    `capacity`; the kernel takes items round after round (list_rounds, listed_item). The
    kernel's last argument is the lanes."""
    if simulator_enabled():
        lanes = min(lanes, SIM_MAX_GROUP)
    groups = max(1, min(int(capacity), fill_threads() // lanes))
    ctx.launch_blocks(kernel, (groups * lanes + BLOCK - 1) // BLOCK, BLOCK, *args, lanes)
