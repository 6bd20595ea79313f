"""Which CUDA work runs while a CPU system works (issue 16; paper Fig. 5).

A substep's systems run in pipeline order, cut into segments of contiguous systems on one
device. A CUDA segment is launched asynchronously (one graph launch), so the host is free
while the GPU executes it; a CPU segment then runs on the cores while the GPU is still busy
only if the CUDA work queued before it does not produce what it reads. `substep_plan`
arranges that: the CUDA systems right after a CPU segment that have no hazard against it
(`independent`: neither writes what the other reads or writes) and none against the
systems they pass are hoisted into a segment of their own, launched before the CPU segment
runs. The scheduler first brings the CPU segment's reads to the host (they were made by
the work before, so the copy waits only for that), then launches the hoisted segment,
runs the CPU systems, and the segment after them waits for the CPU's writes (uploaded on
the stream). In the paper's layout: fluid_box on the GPU, its 24 bytes and body.x to the
host, then the GPU sorts the fluid (and takes its density) while the CPU cores run the
broad phase.
"""
from dataclasses import dataclass

from .table import CPU, CUDA


def independent(a, b, dev_a=None, dev_b=None):
    """a (on dev_a) and b (on dev_b) may run in either order or at once: neither writes a
    column (or resource) the other reads there (System.reads_on) or writes."""
    wa, wb = set(a.writes), set(b.writes)
    ra = set(a.reads_on(dev_a) if dev_a else a.reads)
    rb = set(b.reads_on(dev_b) if dev_b else b.reads)
    return not (wa & (rb | wb) or wb & ra or set(a.resources) & set(b.resources))


@dataclass
class Step:
    """One segment of the substep: `systems` on `device`; for a hoisted CUDA segment,
    `overlaps` names the CPU systems it runs beside (their reads are fetched first)."""
    device: str
    systems: list
    overlaps: tuple = ()


def segments(systems, device_of):
    """Contiguous runs of systems on one device, in pipeline order."""
    out = []
    for s in systems:
        dev = device_of[s.name]
        if out and out[-1].device == dev:
            out[-1].systems.append(s)
        else:
            out.append(Step(dev, [s]))
    return out


def substep_plan(systems, device_of, hoist=True):
    """The substep as Steps (module doc): segments, with the CUDA systems after each CPU
    segment that are independent of it hoisted into a segment launched before it."""
    plan = segments(systems, device_of)
    if not hoist:
        return plan
    out, k = [], 0
    while k < len(plan):
        step = plan[k]
        nxt = plan[k + 1] if k + 1 < len(plan) else None
        if step.device != CPU or nxt is None or nxt.device != CUDA:
            out.append(step)
            k += 1
            continue
        hoisted, kept = [], []
        for s in nxt.systems:
            free = all(independent(s, c, CUDA, CPU) for c in step.systems) and \
                all(independent(s, t, CUDA, CUDA) for t in kept)
            (hoisted if free else kept).append(s)
        if hoisted:
            out.append(Step(CUDA, hoisted, overlaps=tuple(step.systems)))
        out.append(step)
        if kept:
            out.append(Step(CUDA, kept))
        k += 2
    return out


def describe_plan(plan):
    """'cuda[fluid_box] > cuda[sort_fluid, sph_density] || cpu[broad_phase] > cuda[...]'."""
    parts = []
    for step in plan:
        text = f"{step.device}[{', '.join(s.name for s in step.systems)}]"
        parts.append(text + (" ||" if step.overlaps else ""))
    return " > ".join(parts).replace("|| >", "||")
