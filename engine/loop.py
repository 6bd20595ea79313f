"""Fixed-timestep frame loop.

step(): one frame of frame_dt_s, split into n equal substeps with n the smallest count that
keeps each substep within the stability bound
    dt <= lambda * h / (c + |v|max)          (CFL, c = sqrt(k))
    dt <= lambda / sqrt(k_wall)              (penalty wall spring)
    dt <= 0.125 * h^2 * rho0 / mu            (viscous diffusion)
Needing more than max_substeps is a CFLError (never a silently larger step).

tick(real_dt): accumulates real time and runs whole frames, at most max_catch_up_frames per
call; time beyond that is dropped and counted in `dropped_s` (never silently). Returns the
render interpolation alpha = leftover / frame_dt.
"""
import math
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import FRAME_START, CFLError, NonFiniteStateError, ParameterError
from .params import check_number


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
                f"systems (speed limit {limit} m/s)", system=FRAME_START, entity=entity,
                index=row, frame=w.frame, table="fluid", particle=int(w.fluid.host("id")[row]))
        return vmax

    def _device_max_speed(self):
        """|v|max by a reduction on the GPU when the velocities live there (4 bytes move,
        not the column); None (use the host path) when they are on the host, or when the
        result is non-finite or over the limit, so the host path names the particle."""
        w = self.world
        v_col, x_col = w.fluid["v"], w.fluid["x"]
        if getattr(w, "cuda", None) is None or "cpu" in v_col.current \
                or "cuda" not in v_col.current or "cuda" not in x_col.current:
            return None
        from hetflow.systems.checks import max_speed_cuda
        vmax = max_speed_cuda(w, v_col.on("cuda"), x_col.on("cuda"))
        if math.isfinite(vmax) and vmax <= w.params.solver.speed_limit_m_s:
            return vmax
        return None

    def stable_dt(self, vmax_m_s):
        """The largest stable substep for the current state (see module doc)."""
        p = self.world.params
        f, s = p.fluid, p.solver
        bounds = [s.cfl_lambda * f.smoothing_length_m / (f.sound_speed_m_s + vmax_m_s),
                  s.cfl_lambda / math.sqrt(p.container.wall_stiffness_1_s2)]
        if f.viscosity_pa_s > 0:
            bounds.append(0.125 * f.smoothing_length_m ** 2 * f.rest_density_kg_m3
                          / f.viscosity_pa_s)
        bounds.extend(extra(self.world) for extra in getattr(self.world, "dt_bounds", ()))
        return min(bounds)

    def substep(self, dt_s):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise ParameterError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        self.world.scheduler.begin_frame(self.world)  # checks the starting state if due
        bound = self.stable_dt(self.max_speed())
        if dt_s > bound * (1 + 1e-9):
            raise CFLError(f"dt {dt_s:.3e} s exceeds the stability bound {bound:.3e} s "
                           "(CFL dt <= lambda h / (c + |v|max)); use a smaller dt or world.step()")
        self._advance(dt_s)
        w = self.world
        w.scheduler.end_frame(w)

    def _advance(self, dt_s):
        w = self.world
        w.scheduler.run(w, dt_s)
        w.time_s += dt_s
        w.substeps += 1

    def step(self):
        w = self.world
        frame_dt = w.params.solver.frame_dt_s
        w.scheduler.begin_frame(w)  # checks the starting state if due (check_finite_every)
        vmax = self.max_speed()
        n = max(1, math.ceil(frame_dt / self.stable_dt(vmax) - 1e-9))
        if n > w.params.solver.max_substeps:
            raise CFLError(
                f"frame {w.frame} needs {n} substeps of at most {self.stable_dt(vmax):.3e} s "
                f"(|v|max {vmax:.3g} m/s) but max_substeps is {w.params.solver.max_substeps}; "
                "raise SolverParams.max_substeps, lower frame_dt_s or stiffness")
        dt = frame_dt / n
        for _ in range(n):
            self._advance(dt)
        w.scheduler.end_frame(w)  # CUDA: segment timings, device-side NaN/limit flags
        w.frame += 1
        self.last_report = FrameReport(w.frame, n, dt, vmax)
        for observer in self.observers:
            observer(w, self.last_report)
        return self.last_report

    def tick(self, real_dt_s):
        real_dt_s = check_number("real_dt_s", real_dt_s, 0.0, float32=False)  # numpy too
        s = self.world.params.solver
        self.accumulator_s += real_dt_s
        frames = 0
        while self.accumulator_s >= s.frame_dt_s and frames < s.max_catch_up_frames:
            self.step()
            self.accumulator_s -= s.frame_dt_s
            frames += 1
        if self.accumulator_s >= s.frame_dt_s:
            drop = self.accumulator_s - self.accumulator_s % s.frame_dt_s
            self.dropped_s += drop
            self.accumulator_s -= drop
            warnings.warn(f"tick: fell behind, dropped {drop:.4f} s of simulation time after "
                          f"{frames} catch-up frames (total dropped {self.dropped_s:.4f} s)",
                          RuntimeWarning, stacklevel=3)
        return self.accumulator_s / s.frame_dt_s
