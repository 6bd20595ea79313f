"""Device residency of columns: device double buffers, device-only state, counted moves."""
import numpy as np
import pytest

from hetflow.schema import FLUID
from hetflow.table import CPU, CUDA, TRANSFERS, Table


@pytest.fixture
def table():
    t = Table("fluid", FLUID)
    t.append(5, x=np.arange(15).reshape(5, 3), id=np.arange(5))
    return t


def test_column_moves_only_when_other_side_wrote(table):
    TRANSFERS.reset()
    col = table["x"]
    dev = col.on(CUDA)
    assert TRANSFERS.to_device == 1
    col.on(CUDA)
    assert TRANSFERS.to_device == 1  # already current
    col.written(CUDA)
    np.testing.assert_array_equal(col.on(CPU), np.arange(15).reshape(5, 3))
    assert TRANSFERS.to_host == 1 and TRANSFERS.bytes_to_host == 60
    assert col.on(CUDA) is dev


def test_replace_device_swaps_without_touching_host(table):
    col = table["x"]
    col.on(CUDA)
    spare = col.spare_device()
    spare.copy_to_device(np.full((5, 3), 7, np.float32))
    TRANSFERS.reset()
    host_before = col.host.copy()
    col.replace_device(spare)
    assert col.current == {CUDA} and TRANSFERS.to_host == 0
    np.testing.assert_array_equal(col.host, host_before)  # stale, not overwritten
    assert col.spare is not None and col.spare is not spare
    np.testing.assert_array_equal(col.on(CPU), 7)


def test_len_and_append_with_device_only_state(table):
    cs = Table("fluid_grid", {"cell_start": FLUID["id"]})
    dev = cs["cell_start"].device_out((9,))
    dev.copy_to_device(np.arange(9, dtype=np.int32))
    cs["cell_start"].written(CUDA)
    assert len(cs) == 9  # the device copy's length; the host array is still empty
    np.testing.assert_array_equal(cs.host("cell_start"), np.arange(9))
    for key in ("x", "id"):
        table[key].on(CUDA)
        table[key].written(CUDA)
    table.append(2, x=np.ones((2, 3)))
    assert len(table) == 7
    np.testing.assert_array_equal(table.host("id"), [0, 1, 2, 3, 4, 0, 0])
    np.testing.assert_array_equal(table.host("x")[5:], 1)


def test_resize_for_a_cpu_writer_gives_host_rows_after_a_device_writer():
    """A grid the CUDA sort wrote (device copy of n rows, host array still empty) resized
    by the CPU sort: the host array it writes into has n rows (it once kept 0 rows, and
    the CPU counting sort wrote past its end after a switch from CUDA to CPU)."""
    from hetflow.schema import GRID
    grid = Table("fluid_grid", GRID)
    grid["cell_start"].device_out((9,))
    assert len(grid["cell_start"]) == 9 and len(grid["cell_start"].host) == 0
    grid.resize(9)
    col = grid["cell_start"]
    assert col.host.shape == (9,) and col.current == {CPU}
    np.testing.assert_array_equal(col.host, 0)  # zeroed for the writer, not device data
