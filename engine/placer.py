"""The adaptive placement (Joselli et al. 2009): which device each group of systems runs on.

`placement="auto"` (or HETFLOW_BACKEND=auto) hands the choice to an AutoPlacer. The
pipeline is cut into groups of contiguous systems (placement_groups; System.own_group marks
one that stands alone) that exchange large columns every substep, so a group is judged as
one unit and its data does not bounce between devices: the fluid pipeline is one group;
the rigid pipeline is the broad phase (the paper runs it on the CPU cores while the GPU
sorts, Fig. 5) and the rest.
A candidate is one device per group; candidates that would leave a CPU reader with a column
CUDA does not produce are dropped (Scheduler's PlacementError).

Without a CUDA device every candidate is the CPU one: auto is then "cpu", said in the log.
With one, the placer measures each candidate for real: `warmup_frames` frames (the
columns' one-time move) and then every frame that is not settled (a kernel compiled, or a
CUDA segment ran plainly or was captured into its graph: a placement's first two or three
frames; at most `settle_frames` of them) do not count; then `probe_frames` frames timed from
the first substep to the end of the frame with the device synchronised, in seconds per
substep (frames differ in substep count); one over `far_ratio` times the best so far needs
no more frames. It takes the fastest. While running it keeps the current candidate's
running time per substep (the median of its last `drift_frames` frames) and measures the
other candidates again every `retest_frames` frames, when the workload changes (fluid,
body, static particle counts) or when the running time grows past `drift` over what was
measured (a placement that got faster is still the best:
its measurement follows it down instead); except on a workload change it leaves out the
candidates over far_ratio times slower (a game should not stall on a CPU frame of a million
particles every few seconds). It switches only to a candidate faster by more than `margin`
(hysteresis), so that noise does not make it flap. Every measurement and decision goes to
the scheduler's log, which the Rerun recording shows.
"""
from dataclasses import dataclass

from .errors import ParameterError, PlacementError
from .table import CPU, CUDA


@dataclass(frozen=True)
class AutoParams:
    """How the auto placement measures and when it switches (see module doc)."""
    warmup_frames: int = 1
    settle_frames: int = 4  # unsettled frames (compiles, first runs, captures) skipped at most
    probe_frames: int = 3
    retest_frames: int = 300
    margin: float = 0.15   # switch only to a candidate at least 15% faster per substep
    drift: float = 0.5     # re-test when the running time grows past +50% of the measured
    # the running time: the median of the last drift_frames frames (at least 3), so that one
    # slow frame (a GC pause, the OS) is no drift (an average of 0.1 weight re-tested S1 on
    # an H200 after one spike: 2.2x the all-CUDA frame over the run)
    drift_frames: int = 8
    far_ratio: float = 3.0  # a candidate this many times the best so far: one frame is enough
    # after the fixed candidates: time each CUDA candidate's systems one by one (a frame that
    # does not count) and measure the cost model's per-system placement too
    per_system: bool = True

    def __post_init__(self):
        for name in ("probe_frames", "retest_frames", "drift_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ParameterError(f"AutoParams.{name} must be an integer >= 1, got {value!r}")
        for name in ("warmup_frames", "settle_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ParameterError(f"AutoParams.{name} must be an integer >= 0, got "
                                     f"{value!r}")
        if not (isinstance(self.far_ratio, (int, float)) and self.far_ratio > 1.0):
            raise ParameterError(f"AutoParams.far_ratio must be a number > 1, got "
                                 f"{self.far_ratio!r}")
        for name in ("margin", "drift"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 < value < 1.0):
                raise ParameterError(f"AutoParams.{name} must be in (0, 1), got {value!r}")


def placement_groups(systems):
    """System names in contiguous groups, each System.own_group one alone. Substeps repeat,
    so the first group follows the last one (fluid_box reads what integrate_fluid wrote):
    the two are one group unless either stands alone."""
    groups, alone = [], False
    own = {s.name for s in systems if s.own_group}
    for s in systems:
        if not groups or s.own_group or alone:
            groups.append([s.name])
        else:
            groups[-1].append(s.name)
        alone = s.own_group
    if len(groups) > 2 and not own & set(groups[0] + groups[-1]):
        groups = groups[1:-1] + [groups[0] + groups[-1]]
    return groups


def candidates(groups, pins, cuda_present):
    """Every device-per-group assignment as {system name: device}, pinned systems keeping
    their pin, the most CUDA first (so that a slow CPU candidate measured after it needs one
    frame, far_ratio). Without CUDA only the all-CPU one."""
    devices = (CUDA, CPU) if cuda_present else (CPU,)
    out = [{}]
    for group in groups:
        out = [dict(c, **{name: pins.get(name, dev) for name in group})
               for c in out for dev in devices]
    unique = []
    for c in out:
        if c not in unique:
            unique.append(c)
    return unique


def describe(groups, device_of):
    """'broad_phase@cpu, transform_bodies..integrate_bodies@cuda' for the log."""
    parts = []
    for group in groups:
        devs = [device_of[n] for n in group]
        name = group[0] if len(group) == 1 else f"{group[0]}..{group[-1]}"
        parts.append(f"{name}@{devs[0]}" if len(set(devs)) == 1
                     else ", ".join(f"{n}@{device_of[n]}" for n in group))
    return ", ".join(parts)


def choose(current, measured_s, margin):
    """The candidate to run: the fastest measured one if it beats `current` by more than
    `margin` (fraction of current's time per substep), else `current`. measured_s maps a
    candidate key to seconds per substep; current None (nothing runs yet) takes the fastest."""
    best = min(measured_s, key=measured_s.get)
    if current is None or current not in measured_s:
        return best
    return best if measured_s[best] < (1.0 - margin) * measured_s[current] else current


def workload(world):
    """What a re-test watches for: particle and body counts."""
    t = world.tables
    return tuple(len(t[name]) for name in ("fluid", "body", "static_particle") if name in t)


class AutoPlacer:
    """Measures the candidates and picks the placement (module doc). Driven by the
    Scheduler: `frame_done` after every frame with its wall time and substep count."""

    def __init__(self, groups, pins, cuda_present, params: AutoParams = None, validate=None,
                 propose=None):
        self.groups, self.params = groups, params or AutoParams()
        # propose(world) -> a per-system placement from the cost model (engine/costmodel.py)
        # or None; asked once per workload after the fixed candidates were measured, and
        # measured for real like them before it can be chosen
        self.propose, self._proposed_for, self.validate = propose, None, validate
        self.profiled = set()  # candidate keys whose systems were timed one by one
        self.options, self.rejected = [], []
        for c in candidates(groups, pins, cuda_present):
            try:
                if validate is not None:
                    validate(c)
                self.options.append(c)
            except PlacementError as e:
                self.rejected.append((c, str(e)))
        self.keys = [describe(groups, c) for c in self.options]
        self.current = None        # key chosen to run
        self.measured_s = {}       # key -> seconds per substep, last measurement
        self.round_s = {}          # this round's measurements (what a decision compares)
        self.queue = list(self.keys) if len(self.keys) > 1 else []  # keys left to measure
        self.running_s = None      # running time of the current key (median of `recent`)
        self.recent = []           # its last drift_frames frames, seconds per substep
        self.frames_in, self.samples = 0, []  # frames on the running key since it started
        self.unsettled = 0         # of those, frames skipped as not settled
        self.since_test, self.load = 0, None
        self.decisions = []        # (frame, key, reason) at the end of every round
        self.frames_seen = 0       # frames handed to frame_done (world.step frames, or the
        # substeps of a world driven by world.substep: each is a frame to the scheduler)

    def first(self):
        """The placement to start with: the first to measure, or the only candidate."""
        return self.options[self.keys.index(self.queue[0] if self.queue else self.keys[0])]

    def intro(self):
        lines = [f"auto: candidates {'; '.join(self.keys)}"]
        lines += [f"auto: not a candidate ({describe(self.groups, c)}): {why}"
                  for c, why in self.rejected]
        if len(self.keys) == 1:
            cuda = any(CUDA in c.values() for c in self.options)
            lines.append(f"auto: one candidate, {self.keys[0]}{'' if cuda else ' (no CUDA)'}")
        return lines

    def wants_profile(self):
        """Whether the coming frame should time the CUDA systems one by one (the cost
        model's per-system figures): once per candidate with CUDA systems, right after its
        warm-up; that frame is not counted."""
        if self.propose is None or not self.params.per_system or not self.queue \
                or len(self.keys) == 1:
            return False
        key = self.queue[0]
        return (key not in self.profiled and self.frames_in == self.params.warmup_frames
                and CUDA in self.options[self.keys.index(key)].values())

    def frame_done(self, world, wall_s, substeps, profiled=False, settled=True):
        """Account one frame run on the placement this placer last asked for; `settled`:
        no kernel compiled in it and every CUDA segment replayed its graph. Returns (the
        placement to switch to or None, log lines)."""
        if not substeps or len(self.keys) == 1:
            return None, []
        self.frames_seen += 1
        if profiled:
            self.profiled.add(self.queue[0] if self.queue else self.current)
            return None, []
        self.frames_in += 1
        if self.frames_in <= self.params.warmup_frames:
            return None, []  # the columns' move: not steady state
        if not settled and self.unsettled < self.params.settle_frames:
            self.unsettled += 1
            return None, []  # compiles, a first plain run, a capture
        if self.queue:
            return self._probe(world, wall_s / substeps)
        return self._watch(world, wall_s / substeps)

    def _probe(self, world, per_substep):
        p = self.params
        self.samples.append(per_substep)
        best = min(self.round_s.values(), default=None)
        hopeless = best is not None and per_substep > p.far_ratio * best
        if len(self.samples) < p.probe_frames and not hopeless:
            return None, []
        key = self.queue.pop(0)
        self.round_s[key] = self.measured_s[key] = sorted(self.samples)[len(self.samples) // 2]
        lines = [f"auto: measured {key}: {1e3 * self.round_s[key]:.3f} ms/substep"
                 + (f" (over {p.far_ratio:g}x the best: one frame)" if hopeless else "")]
        if self.queue:
            return self._start(self.queue[0]), lines
        proposal = self._proposal(world, lines)
        if proposal is not None:
            return self._start(proposal), lines
        keep = self.current
        self.current = choose(keep, self.round_s, p.margin)
        reason = ("fastest" if keep is None else
                  f"kept: no other {100 * p.margin:.0f}% faster" if self.current == keep else
                  f"faster than {keep} by over {100 * p.margin:.0f}%")
        self.decisions.append((self.frames_seen, self.current, reason))
        lines.append(f"auto: frame {self.frames_seen}: {self.current} ({reason})")
        self.running_s, self.recent = self.round_s[self.current], []
        self.since_test, self.load = 0, workload(world)
        return self._start(self.current, keep_frames=self.current == key), lines

    def _proposal(self, world, lines):
        """The cost model's placement as a new candidate to measure (None: nothing new)."""
        load = workload(world)
        if self.propose is None or not self.params.per_system or self._proposed_for == load:
            return None
        self._proposed_for = load
        c = self.propose(world)
        if c is None:
            return None
        key = describe(self.groups, c)
        if key in self.round_s:
            lines.append(f"auto: the model's best is {key}, measured already")
            return None
        if key not in self.keys:
            self.options.append(dict(c))
            self.keys.append(key)
        self.queue = [key]
        lines.append(f"auto: the model proposes {key}: measuring it")
        return key

    def _watch(self, world, per_substep):
        p = self.params
        self.recent = (self.recent + [per_substep])[-p.drift_frames:]
        if len(self.recent) >= min(3, p.drift_frames):
            self.running_s = sorted(self.recent)[len(self.recent) // 2]
        self.since_test += 1
        base = self.measured_s[self.current]
        if self.running_s < (1 - p.drift) * base:  # faster than measured: still the best
            base = self.measured_s[self.current] = self.running_s
        changed = workload(world) != self.load
        why = ("workload changed" if changed else
               "time drifted" if self.running_s > (1 + p.drift) * base else
               f"{p.retest_frames} frames" if self.since_test >= p.retest_frames else None)
        if why is None:
            return None, []
        others = [k for k in self.keys if k != self.current]
        if not changed:  # leave out what was far slower: a stall, not a contender
            others = [k for k in others if self.measured_s[k] <= p.far_ratio * self.running_s]
        self.since_test = 0
        if not others:
            return None, []
        self.round_s = {self.current: self.running_s}
        self.queue = others
        return self._start(others[0]), [f"auto: frame {self.frames_seen}: re-test ({why})"]

    def _start(self, key, keep_frames=False):
        """The placement of `key`, its frame count restarted (None: it is running)."""
        if keep_frames:
            return None
        self.frames_in, self.samples, self.unsettled = 0, [], 0
        return self.options[self.keys.index(key)]
