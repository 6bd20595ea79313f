"""Component schemas: the columns of each table, with dtype, per-row shape and unit."""
import numpy as np

from .table import ColumnSpec

F32, I32 = np.float32, np.int32

FLUID = {
    "x": ColumnSpec(F32, (3,), "m", "position"),
    "v": ColumnSpec(F32, (3,), "m/s", "velocity"),
    "a": ColumnSpec(F32, (3,), "m/s^2", "SPH acceleration, eq. 10 (without gravity and walls)",
                    derived=True),
    "rho": ColumnSpec(F32, (), "kg/m^3", "density, eq. 4", derived=True),
    "p": ColumnSpec(F32, (), "Pa", "pressure, eq. 9", derived=True),
    "id": ColumnSpec(I32, (), "", "persistent particle id; rows are re-sorted every step"),
    "entity": ColumnSpec(I32, (), "", "owning fluid entity"),
}

GRID = {
    "cell_start": ColumnSpec(I32, (), "", "first sorted row of each cell; ncells + 1 entries"),
}
