"""Placement "auto" inside the scheduler (a mixin of engine/scheduler.py's Scheduler): at
each frame's end the frame's wall time goes to the placer (engine/placer.py), which may
switch the placement; the cost model's per-system proposal (engine/costmodel.py) is built
here from the per-system times the scheduler measured, the columns' sizes and the link."""
from .placer import describe
from .table import CPU, CUDA


class AutoScheduling:
    """The Scheduler's auto side (`self.auto` is the AutoPlacer, None unless auto)."""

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

    def _auto_frame(self, world, wall_s, substeps, settled=True):
        new, lines = self.auto.frame_done(world, wall_s, substeps, profiled=self._profiling,
                                          settled=settled)
        self.log.extend(lines)
        if new is not None and new != self.device_of:
            to_host(world)
            self._place(new)
            self.log.append(f"auto: frame {self.auto.frames_seen}: now "
                            f"{describe(self.auto.groups, self.device_of)}")


def to_host(world):
    """Make every column current on the host (before a placement switch: the systems that
    move to the CPU then find whole, correctly shaped host arrays, however they write)."""
    for table in world.tables.values():
        for col in table.columns.values():
            col.on(CPU)
