"""A system's CUDA path, named where the system is declared.

One convention for every system: `systems/X.py` holds the physics (plain functions for both
targets, systems/jit.py), the CPU launcher and the System declaration, including what differs
on CUDA (`checks`, `cuda_unread`, `cpu_unread`, `cuda_omits`); `systems/X_cuda.py` holds the
CUDA kernels and their launcher. The declaration names the launcher, `cuda=cuda_path("X_cuda",
"x_cuda")`, which is imported on its first call: X_cuda imports X (the physics), so X cannot
import X_cuda at its top, and a CPU-only run never imports numba.cuda.
"""
import importlib
from dataclasses import dataclass

_resolved = {}


@dataclass(frozen=True)
class CudaPath:
    """Calls hetflow.systems.<module>.<name>(world, dt_s); picklable, compares by name."""
    module: str
    name: str

    def __call__(self, world, dt_s):
        return self.launcher()(world, dt_s)

    def launcher(self):
        fn = _resolved.get(self)
        if fn is None:
            fn = getattr(importlib.import_module(f"{__package__}.{self.module}"), self.name)
            _resolved[self] = fn
        return fn

    def __repr__(self):
        return f"cuda_path({self.module!r}, {self.name!r})"


def cuda_path(module, name):
    """The CUDA launcher `name` of systems/`module`.py, for a System's `cuda` field."""
    return CudaPath(module, name)
