"""The frame, as an ordered list of systems (paper Fig. 3-5)."""


def fluid_pipeline():
    from hetflow.systems import grid, integrate, sph
    return [
        grid.SORT_FLUID,         # cell index, counting sort, reorder (section 4)
        sph.DENSITY,             # eq. 4, eq. 9
        sph.FORCES,              # eq. 7, 8, 10
        integrate.INTEGRATE_FLUID,  # section 5.5, semi-implicit Euler, box walls
    ]
