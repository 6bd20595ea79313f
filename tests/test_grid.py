"""The fluid grid finds exactly the neighbour pairs a brute-force search finds, including
particles on cell boundaries and outside the grid's nominal box."""
import numba
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hetflow.systems import grid
from hetflow.systems.grid import GridSpec
from hetflow.table import ColumnSpec, Table

H = 0.1


@numba.njit
def grid_pairs(x, cell_start, grid_f, grid_i, h2):
    out = []
    for i in range(x.shape[0]):
        x0, x1, y0, ny, z0, rows = grid.grid_rows(x[i, 0], x[i, 1], x[i, 2], 1, grid_f, grid_i)
        for r in range(rows):
            base = grid_i[0] * (y0 + r % ny + grid_i[1] * (z0 + r // ny))
            for j in range(cell_start[base + x0], cell_start[base + x1 + 1]):
                d = x[i] - x[j]
                if j != i and d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < h2:
                    out.append((i, j))
    return out


def sorted_table(points):
    t = Table("p", {"x": ColumnSpec(np.float32, (3,)), "tag": ColumnSpec(np.int32)})
    t.append(len(points), x=points, tag=np.arange(len(points)))
    g = Table("g", {"cell_start": ColumnSpec(np.int32)})
    spec = GridSpec.covering((0, 0, 0), (1, 1, 1), H, margin_cells=0)
    order = grid.sort_by_cell(t, spec, g)
    return t, g, spec, order


def brute_pairs(x):
    d = x[:, None, :] - x[None, :, :]
    r2 = np.einsum("ijk,ijk->ij", d, d)
    i, j = np.nonzero((r2 < np.float32(H * H)) & ~np.eye(len(x), dtype=bool))
    return set(zip(i.tolist(), j.tolist()))


def check(points):
    t, g, spec, order = sorted_table(np.asarray(points, np.float32))
    x = t.host("x")
    grid_f, grid_i = spec.packed()
    found = grid_pairs(x, g["cell_start"].host, grid_f, grid_i, np.float32(H * H))
    assert len(found) == len(set(found)), "a pair was visited twice"
    assert set(found) == brute_pairs(x)
    np.testing.assert_array_equal(t.host("tag"), order)  # columns moved with the sort


coord = st.one_of(
    st.floats(-0.25, 1.25, width=32),                          # inside and outside the box
    st.integers(-3, 13).map(lambda k: np.float32(k * H)),   # exactly on cell boundaries
)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(coord, coord, coord), min_size=2, max_size=120))
def test_grid_pairs_equal_brute_force(points):
    check(points)


def test_dense_cloud_with_outliers():
    rng = np.random.default_rng(3)
    pts = np.concatenate([rng.uniform(0, 1, (1500, 3)), rng.uniform(-2, 3, (200, 3)),
                          np.round(rng.uniform(0, 1, (200, 3)) / H) * H])
    check(pts)


def test_sort_is_stable_and_cell_start_is_a_scan():
    rng = np.random.default_rng(0)
    t, g, spec, order = sorted_table(rng.uniform(-0.2, 1.2, (500, 3)))
    cs = g["cell_start"].host
    assert cs[0] == 0 and cs[-1] == 500 and np.all(np.diff(cs) >= 0)
    grid_f, grid_i = spec.packed()
    cells = np.empty(500, np.int32)
    grid.cell_index_cpu(t.host("x"), grid_f, grid_i, cells)
    assert np.all(np.diff(cells) >= 0)
    for c in np.unique(cells):  # stable: rows of one cell keep their old relative order
        assert np.all(np.diff(order[cells == c]) > 0)


def test_a_grid_over_max_cells_is_refused_before_it_is_allocated():
    """GridSpec.covering names the cells a box needs past MAX_CELLS (a ParameterError, no
    allocation); the 16M-particle block's grid (bench gpu, 1.72e7 cells) fits."""
    from hetflow.errors import ParameterError
    from hetflow.systems.grid import MAX_CELLS
    big = GridSpec.covering((0, 0, 0), (5.12, 5.12, 5.12), 0.02)
    assert big.ncells == 258 ** 3 <= MAX_CELLS
    edge = 0.02 * (round(MAX_CELLS ** (1 / 3)) + 8)
    with pytest.raises(ParameterError, match="cells, more than"):
        GridSpec.covering((0, 0, 0), (edge, edge, edge), 0.02)
