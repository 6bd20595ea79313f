"""Attach the CUDA paths of the rigid-body systems (systems/*_cuda.py) to the System objects
their CPU files declare, so the scheduler can place every system on either device."""


def with_cuda(systems):
    """The same systems in the same order, each rigid one replaced by its CUDA-capable twin."""
    from . import boundary_cuda
    twins = {s.name: s for s in boundary_cuda.systems()}
    return [twins.get(s.name, s) if s.cuda is None else s for s in systems]
