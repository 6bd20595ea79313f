"""The frame, as an ordered list of systems (paper Fig. 3-5).

Fluid only (no bodies, no static particles): sort, density, forces, integrate.

With rigid bodies (paper Fig. 5, section 5): the broad phase (CPU cores, 5.2) runs first and
decides which bodies enter the narrow phase; while the GPU would sort the fluid, the flagged
bodies are transformed (5.3) and sorted into the dynamic rigid grid (section 4; the static
grid is rebuilt only when static bodies change). SPH density and forces (3.1) run on the
fluid, and the rigid and static particles add their share to the fluid density (boundary
particles after Akinci et al. 2012, systems/boundary.py); the DEM contacts (5.4, eq. 12-13)
then add the fluid-rigid and fluid-static forces into fluid.a and store each rigid
particle's force, and the boundary pressure adds its pair forces to both sides (the fluid
side and the rigid side are separate systems with no hazard between them, so on CUDA they
run on separate lanes); the segmented reduction (5.5) sums them per body, and both
integrators (5.5) advance.
"""
import functools

from hetflow.systems import (body_bins, boundary, boundary_list, broadphase, dem, fluid_box,
                             grid, integrate, reduce, rigid, rigidgrid, sph)


@functools.cache
def rigid_system_names():
    """The rigid pipeline's system names (what a placement dict may pin before bodies)."""
    return tuple(s.name for s in rigid_pipeline())


def make_resources():
    """The pipelines' shared CPU products that are not table rows (System.resources), by
    name: what world.resources starts with."""
    return {"sph.neighbours": sph.NeighbourList(),
            "boundary.neighbours": boundary_list.BoundaryList()}


def fluid_pipeline():
    return [
        grid.SORT_FLUID,         # cell index, counting sort, reorder (section 4)
        sph.DENSITY,             # eq. 4, eq. 9
        sph.FORCES,              # eq. 7, 8, 10
        integrate.INTEGRATE_FLUID,  # section 5.5, semi-implicit Euler, box walls
    ]


def rigid_pipeline():
    return [
        fluid_box.FLUID_BOX,         # the fluid's AABB, reduced where the fluid lives
        broadphase.BROAD_PHASE,      # 5.2, Fig. 6-7: AABB flags F/R/S, compacted arrays
        rigid.TRANSFORM_BODIES,      # 5.3: flagged bodies' particles to world space
        grid.SORT_FLUID,             # section 4: fluid grid, cell h
        rigidgrid.SORT_RIGID,        # section 4: dynamic rigid grid (+ static grid if changed)
        body_bins.BIN_BODY_PARTICLES,  # F bodies' particles by fluid cell (boundary queries)
        sph.DENSITY,                 # eq. 4, 9
        boundary.BOUNDARY_DENSITY,   # Akinci 2012: += rigid/static share of rho; eq. 9 again
        sph.FORCES,                  # eq. 7, 8, 10 -> fluid.a
        dem.DEM_FLUID,               # 5.4, eq. 12-13: += fluid.a (rigid and static contacts)
        boundary.BOUNDARY_PRESSURE_FLUID,  # Akinci 2012: boundary pressure += fluid.a
        dem.DEM_RIGID,               # 5.4, eq. 12-13: rigid_particle.force
        boundary.BOUNDARY_PRESSURE_RIGID,  # Akinci 2012: its opposite += rigid_particle.force
        reduce.REDUCE_BODIES,        # 5.5: segmented reduction -> body force, torque
        integrate.INTEGRATE_FLUID,   # 5.5: fluid semi-implicit Euler
        rigid.INTEGRATE_BODIES,      # 5.5: bodies, quaternion update + renormalisation
    ]


def _code_list(names):
    """`a`, `b`, ... (or - for none): a markdown cell of declared names."""
    return ", ".join(f"`{n}`" for n in names) or "-"


def data_flow_markdown(systems=None):
    """The frame as data flowing through declared state: one row per system in order, with
    the columns it reads and writes, the Model and the resources it reads (from the
    systems' declarations; docs/architecture.md holds this table, tests/test_pipeline.py
    keeps it current)."""
    systems = rigid_pipeline() if systems is None else systems
    rows = ["| # | system | reads | writes | Model | resources |", "|---|---|---|---|---|---|"]
    for k, s in enumerate(systems, 1):
        rows.append(f"| {k} | `{s.name}` | {_code_list(s.reads)} | {_code_list(s.writes)} | "
                    f"{_code_list(s.model)} | {_code_list(s.resources)} |")
    return "\n".join(rows)


def consumers_markdown(systems=None):
    """Each declared product of the frame and the later systems that read it (until a system
    writes it again): the edges of the data flow, one line a (system, column)."""
    systems = rigid_pipeline() if systems is None else systems
    lines = []
    for k, s in enumerate(systems):
        for col in s.writes:
            readers = []
            for later in systems[k + 1:]:
                if col in later.reads:
                    readers.append(later.name)
                if col in later.writes:
                    break
            if readers:
                lines.append(f"- `{s.name}` → `{col}` → {_code_list(readers)}")
    return "\n".join(lines)
