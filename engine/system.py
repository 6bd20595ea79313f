"""A System: a plain function over components, with the columns it reads and writes and
the Model resources it reads declared, and one implementation per backend (what the
scheduler, engine/scheduler.py, dispatches and tests/test_access.py holds it to)."""
from dataclasses import dataclass
from typing import Callable, Optional

from .errors import BackendError
from .table import CPU, CUDA


@dataclass(frozen=True)
class System:
    name: str
    reads: tuple
    writes: tuple
    cpu: Callable
    cuda: Optional[Callable] = None
    doc: str = ""
    # Columns the debug check pass checks after the system on CUDA (default: its writes;
    # () for a system whose outputs hold rows it did not write, e.g. the sorts' spares).
    checks: Optional[tuple] = None
    renames: tuple = ()  # writes that go to fresh buffers swapped in (no hazard with readers)
    cuda_omits: tuple = ()  # columns the CPU implementation writes and the CUDA one does not
    # Declared reads the CUDA implementation does not read (the CPU path's compacted lists:
    # the CUDA kernels skip unflagged bodies instead). They are not uploaded for it
    # (reads_on): only what a kernel reads crosses to the device.
    cuda_unread: tuple = ()
    cpu_unread: tuple = ()  # likewise for the CPU implementation (a CUDA twin's own inputs)
    # The auto placement may put this system on another device than its neighbours: it
    # exchanges little with them (the broad phase: flags and compacted lists). Others are
    # judged with their contiguous neighbours as one group (engine/placer.py).
    own_group: bool = False
    # The Model resources the system reads (frozen between steps, never written by a
    # system): "params" (WorldParams, gravity), "material" (sph.pack_material),
    # "fluid_grid_spec" (grid.GridSpec), "rigid" (engine/rigid.py RigidState). Checked with
    # reads and writes by tests/test_access.py.
    model: tuple = ()
    # The shared CPU products that are not rows of a table, by name in world.resources
    # (typed objects the pipeline makes, pipeline.make_resources: the SPH neighbour list,
    # the boundary's cell mask). Each holds the versions of the columns it was built from
    # (Column.version), so a reader can tell a current one from a stale one.
    resources: tuple = ()

    def must_follow(self, earlier):
        """True if this system may start only after `earlier` (before it in the step) has
        finished: it reads what `earlier` writes, writes what `earlier` writes, or writes
        in place what `earlier` reads."""
        mine = set(self.writes)
        return bool(set(self.reads) & set(earlier.writes) or mine & set(earlier.writes)
                    or (mine - set(self.renames)) & set(earlier.reads)
                    or set(self.resources) & set(earlier.resources))

    def reads_on(self, device):
        """The columns this system's `device` implementation reads (reads less
        cuda_unread / cpu_unread): what the scheduler makes current there before it runs."""
        skip = self.cuda_unread if device == CUDA else self.cpu_unread
        return tuple(c for c in self.reads if c not in skip) if skip else self.reads

    def written_on(self, device):
        """The columns this system's `device` implementation writes (on CUDA, less the
        CPU-path products in cuda_omits)."""
        if device == CUDA and self.cuda_omits:
            return tuple(c for c in self.writes if c not in self.cuda_omits)
        return self.writes

    @property
    def checked(self):
        return self.writes if self.checks is None else self.checks

    def impl(self, backend):
        fn = self.cpu if backend == CPU else self.cuda
        if fn is None:
            raise BackendError(f"system {self.name!r} has no {backend} implementation")
        return fn
