"""Fixed-timestep frame loop.

step(): one frame of frame_dt_s, split into n equal substeps with n the smallest count that
keeps each substep within the stability bound
    dt <= lambda * h / (c + |v|max)          (CFL, c = sqrt(k))
    dt <= lambda / sqrt(k_wall)              (penalty wall spring)
    dt <= 0.125 * h^2 * rho0 / mu            (viscous diffusion)
Needing more than max_substeps is a CFLError (never a silently larger step).

tick(real_dt): accumulates real time and runs whole frames, at most max_catch_up_frames per
call; time beyond that is dropped and counted in `dropped_s` (never silently). Returns the
render interpolation alpha = leftover / frame_dt. With budget_ms it also stops when the next
frame would not fit the wall-time budget; paused and time_scale for games (engine/game.py).
A CFLError names the bound that binds (fluid CFL, walls, viscosity, a contact kind) and
the value that would let the frame fit in max_substeps.
"""
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import FRAME_START, CFLError, NonFiniteStateError, ParameterError
from .params import check_number
from hetflow.systems.checks import max_speed_cuda


def cfl_error(message, bound, bound_s, substeps=None):
    """A CFLError carrying the binding bound's name (.bound), its seconds (.bound_s) and the
    substeps a frame would need (.substeps)."""
    err = CFLError(message)
    err.bound, err.bound_s, err.substeps = bound, bound_s, substeps
    return err


@dataclass(frozen=True)
class TickReport:
    """What one tick did: frames run, time dropped (by the budget or the catch-up cap),
    the wall time it took and the alpha it returned."""
    frames: int
    dropped_s: float
    stopped_by: str   # "" (all due frames ran), "budget", "catch-up cap" or "paused"
    wall_s: float
    alpha: float


@dataclass(frozen=True)
class FrameReport:
    frame: int
    substeps: int
    dt_s: float
    max_speed_m_s: float


class FrameLoop:
    def __init__(self, world):
        self.world = world
        self.accumulator_s = 0.0
        self.dropped_s = 0.0
        self.last_report = None
        self.observers = []  # callables(world, report) run after every frame (recording)
        self.pre_frame = []  # callables(world) run before every frame (emitters)
        # around every substep, outside the systems: callables(world) before (Model upkeep:
        # systems/rigidgrid.py refresh_model), callables(world, dt_s) after (diagnostics:
        # RigidCounters.count; contact impulses)
        self.pre_substep, self.post_substep = [], []
        # game loop (engine/game.py): pause, time scale, budget accounting
        self.paused = False
        self.time_scale = 1.0
        self.dropped_budget_s = 0.0   # part of dropped_s dropped by tick's budget_ms
        self.dropped_frames = 0       # whole frames dropped (budget or cap)
        self.frame_cost_s = 0.0       # wall time of the last frame tick ran (its prediction)
        self.last_tick = None
        self._warned = set()  # drop reasons warned about (once each)
        self.clock = time.perf_counter  # what tick's budget is measured with (tests replace)

    def max_speed(self):
        """|v|max of the fluid, checking the state the frame starts from: a NaN/inf or an
        over-limit speed put there from outside the systems is reported here, by entity."""
        w = self.world
        if len(w.fluid) == 0:
            return 0.0
        fast = self._device_max_speed()
        if fast is not None:
            return fast
        x, v = w.fluid.host("x"), w.fluid.host("v")
        speed2 = np.einsum("ij,ij->i", v, v)
        vmax = float(np.sqrt(speed2.max()))
        limit = w.params.solver.speed_limit_m_s
        if not (math.isfinite(vmax) and vmax <= limit and np.isfinite(x).all()):
            bad = ~(np.isfinite(speed2) & (speed2 <= limit * limit) & np.isfinite(x).all(axis=1))
            row = int(np.argmax(bad))
            entity = w.entity_of_row("fluid", row)
            raise NonFiniteStateError(
                f"fluid particle id {int(w.fluid.host('id')[row])} (entity {entity}) has "
                f"x={x[row]}, v={v[row]} at the start of frame {w.frame}: set outside the "
                f"systems, or left by a frame that ran without checks (speed limit {limit} "
                f"m/s)", system=FRAME_START, entity=entity,
                index=row, frame=w.frame, table="fluid", particle=int(w.fluid.host("id")[row]))
        return vmax

    def _device_max_speed(self):
        """|v|max by a reduction on the GPU when the velocities live there (16 bytes move,
        not the column; nothing when the last frame's end-of-frame probe found it already:
        systems/checks.py max_speed_cuda); None (use the host path) when they are on the
        host, or when the result is non-finite or over the limit, so the host path names the
        particle."""
        w = self.world
        v_col, x_col = w.fluid["v"], w.fluid["x"]
        if getattr(w, "cuda", None) is None or "cpu" in v_col.current \
                or "cuda" not in v_col.current or "cuda" not in x_col.current:
            return None
        vmax = max_speed_cuda(w, v_col, x_col)
        if math.isfinite(vmax) and vmax <= w.params.solver.speed_limit_m_s:
            return vmax
        return None

    def fluid_bounds(self, vmax_m_s):
        """The fluid's substep bounds as (name, seconds, fix): fix(dt) says what would allow
        a substep dt (see module doc)."""
        p = self.world.params
        f, s = p.fluid, p.solver
        lam, h = s.cfl_lambda, f.smoothing_length_m

        def cfl_fix(dt):
            c_max = lam * h / dt - vmax_m_s
            if c_max <= 0:
                return (f"|v|max {vmax_m_s:.3g} m/s is itself too fast: it must stay below "
                        f"{lam * h / dt:.4g} m/s (or FluidMaterial.smoothing_length_m "
                        f">= {dt * (f.sound_speed_m_s + vmax_m_s) / lam:.4g} m)")
            return (f"FluidMaterial.stiffness_m2_s2 <= {c_max ** 2:.4g} (now "
                    f"{f.stiffness_m2_s2:.4g}: sound speed {f.sound_speed_m_s:.3g} m/s)")
        bounds = [("fluid CFL", lam * h / (f.sound_speed_m_s + vmax_m_s), cfl_fix),
                  ("walls", lam / math.sqrt(p.container.wall_stiffness_1_s2),
                   lambda dt: f"BoxContainer.wall_stiffness_1_s2 <= {(lam / dt) ** 2:.4g} "
                              f"(now {p.container.wall_stiffness_1_s2:.4g})")]
        if f.viscosity_pa_s > 0:
            bounds.append(("viscosity", 0.125 * h ** 2 * f.rest_density_kg_m3 / f.viscosity_pa_s,
                           lambda dt: f"FluidMaterial.viscosity_pa_s <= "
                                      f"{0.125 * h * h * f.rest_density_kg_m3 / dt:.4g} "
                                      f"(now {f.viscosity_pa_s:.4g})"))
        return bounds

    def named_bounds(self, vmax_m_s):
        """Every substep bound as (name, seconds, fix or None): the fluid's, then the
        world's dt_bounds (a callable returns seconds, or a (name, seconds, fix) tuple)."""
        bounds = self.fluid_bounds(vmax_m_s)
        for k, extra in enumerate(getattr(self.world, "dt_bounds", ())):
            b = extra(self.world)
            bounds.append(tuple(b) if isinstance(b, tuple) else
                          (getattr(extra, "__name__", f"dt_bounds[{k}]"), b, None))
        return bounds

    def binding_bound(self, vmax_m_s):
        """The (name, seconds, fix) bound that binds: the smallest."""
        return min(self.named_bounds(vmax_m_s), key=lambda b: b[1])

    def stable_dt(self, vmax_m_s):
        """The largest stable substep for the current state (see module doc)."""
        return self.binding_bound(vmax_m_s)[1]

    def substep(self, dt_s):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise ParameterError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        self.world.scheduler.begin_frame(self.world)  # checks the starting state if due
        name, bound, fix = self.binding_bound(self.max_speed())
        if dt_s > bound * (1 + 1e-9):
            raise cfl_error(f"dt {dt_s:.3e} s exceeds the stability bound {bound:.3e} s set "
                            f"by the {name} bound{'; ' + fix(dt_s) if fix else ''}; use a "
                            "smaller dt or world.step()", name, bound)
        self._advance(dt_s)
        w = self.world
        w.scheduler.end_frame(w)

    def _advance(self, dt_s):
        w = self.world
        for hook in self.pre_substep:
            hook(w)
        w.scheduler.run(w, dt_s)
        w.time_s += dt_s
        w.substeps += 1
        for hook in self.post_substep:
            hook(w, dt_s)

    def step(self):
        w = self.world
        frame_dt = w.params.solver.frame_dt_s
        for hook in list(self.pre_frame):
            hook(w)
        w.scheduler.begin_frame(w)  # checks the starting state if due (check_finite_every)
        vmax = self.max_speed()
        name, bound, fix = self.binding_bound(vmax)
        n = max(1, math.ceil(frame_dt / bound - 1e-9))
        n_max = w.params.solver.max_substeps
        if n > n_max:
            want = frame_dt / n_max
            raise cfl_error(
                f"frame {w.frame} needs {n} substeps of at most {bound:.3e} s (|v|max "
                f"{vmax:.3g} m/s) but max_substeps is {n_max}; the {name} bound binds: "
                f"{fix(want) + ', or ' if fix else ''}SolverParams.max_substeps >= {n}, or "
                f"frame_dt_s <= {n_max * bound:.4g} s", name, bound, n)
        from .game import after_frame, before_frame
        before_frame(w)  # previous poses, kinematic targets (engine/game.py)
        dt = frame_dt / n
        for _ in range(n):
            self._advance(dt)
        w.scheduler.end_frame(w)  # CUDA: segment timings, device-side NaN/limit flags
        w.frame += 1
        after_frame(w)   # kinematic poses land on their targets, external forces cleared
        self.last_report = FrameReport(w.frame, n, dt, vmax)
        for observer in self.observers:
            observer(w, self.last_report)
        return self.last_report

    def tick(self, real_dt_s, budget_ms=None, min_frames=0):
        """Feed real elapsed time (scaled by time_scale; ignored while paused) and run the
        whole frames due, at most max_catch_up_frames, and with budget_ms at most that much
        wall time: a frame starts only if the time spent so far plus the last frame's wall
        time (frame_cost_s, the prediction; the world's first, compiling frame does not set
        it) fits in the budget. min_frames (0 or 1) frames run whatever the budget, so a
        scene whose frame costs more than the budget still advances (then the tick runs
        past the budget by that frame). Due time that could not run is dropped and counted
        (dropped_s, dropped_budget_s, dropped_frames; a RuntimeWarning the first time for
        each reason). Returns alpha = leftover / frame_dt_s in [0, 1)."""
        real_dt_s = check_number("real_dt_s", real_dt_s, 0.0, float32=False)  # numpy too
        if budget_ms is not None:
            budget_ms = check_number("budget_ms", budget_ms, 0.0, lo_open=True, float32=False)
        if min_frames not in (0, 1) or isinstance(min_frames, bool):
            raise ParameterError(f"min_frames must be 0 or 1, got {min_frames!r}")
        s = self.world.params.solver
        frame_dt = s.frame_dt_s
        t0 = self.clock()
        if self.paused:
            return self._tick_done(0, 0.0, "paused", t0)
        self.accumulator_s += real_dt_s * self.time_scale
        frames, stopped_by = 0, ""
        while self.accumulator_s >= frame_dt:
            if frames >= s.max_catch_up_frames:
                stopped_by = "catch-up cap"
                break
            if budget_ms is not None and frames >= min_frames and \
                    (self.clock() - t0 + self.frame_cost_s) * 1e3 > budget_ms:
                stopped_by = "budget"
                break
            t_frame, first = self.clock(), self.world.frame == 0
            self.step()
            if not first:  # the first frame compiles: not a prediction of the next
                self.frame_cost_s = self.clock() - t_frame
            self.accumulator_s -= frame_dt
            frames += 1
        drop = 0.0
        if self.accumulator_s >= frame_dt:
            dropped_frames = int(self.accumulator_s // frame_dt)
            drop = self.accumulator_s - self.accumulator_s % frame_dt
            self.dropped_s += drop
            self.dropped_frames += dropped_frames
            if stopped_by == "budget":
                self.dropped_budget_s += drop
            self.accumulator_s -= drop
            if stopped_by not in self._warned:
                self._warned.add(stopped_by)
                warnings.warn(f"tick: fell behind, dropped {drop:.4f} s of simulation time after "
                              f"{frames} frames ({stopped_by}: "
                              f"{'budget_ms ' + format(budget_ms, 'g') if stopped_by == 'budget' else 'max_catch_up_frames ' + str(s.max_catch_up_frames)}; "
                              f"total dropped {self.dropped_s:.4f} s; later drops for this reason "
                              "are counted in loop.dropped_s without a warning)",
                              RuntimeWarning, stacklevel=3)
        return self._tick_done(frames, drop, stopped_by, t0)

    def alpha(self):
        """Render interpolation factor in [0, 1): the accumulator's share of a frame."""
        a = self.accumulator_s / self.world.params.solver.frame_dt_s
        return a if a < 1.0 else float(np.nextafter(1.0, 0.0))  # rounding of a/b, a < b

    def _tick_done(self, frames, drop, stopped_by, t0):
        alpha = self.alpha()
        self.last_tick = TickReport(frames, drop, stopped_by, self.clock() - t0, alpha)
        return alpha
