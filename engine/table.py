"""Structure-of-arrays component storage with device residency.

A Table holds one numpy column per field (never a Python object per row). Each Column keeps a
host copy and, once a CUDA system has used it, a device copy, with a record of which copies are
current. `col.on(backend)` returns an up-to-date array for that backend, copying only when the
other side wrote last; `col.written(backend)` marks the other copy stale. Every copy is counted
in `TRANSFERS`, so a benchmark can report what moved.
"""
from dataclasses import dataclass, field

import numpy as np

from .errors import BackendError

CPU, CUDA = "cpu", "cuda"
BACKENDS = (CPU, CUDA)


@dataclass(frozen=True)
class ColumnSpec:
    dtype: type
    row_shape: tuple = ()
    unit: str = ""
    doc: str = ""
    derived: bool = False  # recomputed every step from other columns: not carried by re-sorts


@dataclass
class TransferLog:
    to_device: int = 0
    to_host: int = 0
    bytes_to_device: int = 0
    bytes_to_host: int = 0
    by_column: dict = field(default_factory=dict)

    def count(self, name, direction, nbytes):
        if direction == CUDA:
            self.to_device += 1
            self.bytes_to_device += nbytes
        else:
            self.to_host += 1
            self.bytes_to_host += nbytes
        key = (name, direction)
        self.by_column[key] = self.by_column.get(key, 0) + 1

    def reset(self):
        self.__init__()


TRANSFERS = TransferLog()


class Column:
    """One field of a table: host array, optional device array (plus a spare device buffer for
    double-buffered reorders), and which of them is current."""

    def __init__(self, name, spec: ColumnSpec, host: np.ndarray):
        self.name, self.spec = name, spec
        self.host = host
        self.device = None
        self.spare = None
        self.current = {CPU}
        # counts writes (written, replace, device_out, replace_device): what a cached
        # product (a neighbour list, a cell mask) was built from can be told apart
        self.version = 0

    @property
    def shape(self):
        """Shape of the current data (the device copy's when only it is current)."""
        if CPU not in self.current and self.device is not None:
            return tuple(self.device.shape)
        return self.host.shape

    def __len__(self):
        return self.shape[0]

    def on(self, backend, stream=None):
        """The array for `backend`, copied over first if the other side wrote last (to the
        device: on `stream` if given, behind the work queued there; numba's default
        stream otherwise)."""
        if backend == CPU:
            if CPU not in self.current:
                if self.host.shape != self.device.shape:
                    self.host = np.empty(self.device.shape, self.spec.dtype)
                self.device.copy_to_host(self.host)
                TRANSFERS.count(self.name, CPU, self.host.nbytes)
                self.current.add(CPU)
            return self.host
        if backend == CUDA:
            from numba import cuda
            if CUDA in self.current and self.device is not None:
                return self.device
            if self.device is None or self.device.shape != self.host.shape:
                self.device = cuda.device_array(self.host.shape, self.host.dtype)
                self.current.discard(CUDA)
            if self.host.size:
                self.device.copy_to_device(self.host, stream=0 if stream is None else stream)
            TRANSFERS.count(self.name, CUDA, self.host.nbytes)
            self.current.add(CUDA)
            return self.device
        raise BackendError(f"unknown backend {backend!r}; expected one of {BACKENDS}")

    def written(self, backend):
        """Mark `backend`'s copy as the only current one (call after a system wrote it)."""
        if backend not in BACKENDS:
            raise BackendError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
        self.current = {backend}
        self.version += 1

    def replace(self, host: np.ndarray):
        """Swap in a new host array (resize or reorder on the CPU); the device copy goes stale."""
        self.host = host
        self.current = {CPU}
        self.version += 1

    # --- device-only state (CUDA reorders without touching the host) -------------------
    def device_out(self, shape=None):
        """A device array of `shape` (default: the current shape) that the next kernel on the
        stream writes whole; allocated only when the shape changes. From now on the device
        copy is the current one (later readers on the stream see the kernel's result)."""
        from numba import cuda
        shape = tuple(shape) if shape is not None else self.shape
        if self.device is None or tuple(self.device.shape) != shape:
            self.device = cuda.device_array(shape, self.spec.dtype)
        self.current = {CUDA}
        self.version += 1
        return self.device

    def spare_device(self):
        """The second device buffer of the current shape, for a reorder that writes
        out-of-place; `replace_device` then swaps it in. Allocated once."""
        from numba import cuda
        if self.spare is None or tuple(self.spare.shape) != self.shape:
            self.spare = cuda.device_array(self.shape, self.spec.dtype)
        return self.spare

    def replace_device(self, arr):
        """Make `arr` the device copy (the old one becomes the spare); host goes stale."""
        self.spare, self.device = self.device, arr
        self.current = {CUDA}
        self.version += 1

    def device_state(self):
        return (self.device, self.spare, frozenset(self.current))

    def restore_device_state(self, state):
        self.device, self.spare, current = state
        self.current = set(current)


class Table:
    """Rows of one component kind (fluid particles, bodies, rigid particles...)."""

    def __init__(self, name, schema: dict):
        self.name = name
        self.schema = dict(schema)
        self.columns = {k: Column(f"{name}.{k}", s, np.zeros((0, *s.row_shape), s.dtype))
                        for k, s in self.schema.items()}

    def __len__(self):
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def __getitem__(self, key) -> Column:
        return self.columns[key]

    def host(self, key) -> np.ndarray:
        """Current host array of a column (copies back from the device if needed)."""
        return self.columns[key].on(CPU)

    def append(self, n, **values) -> slice:
        """Add n rows; columns not given are zero. Returns the new rows' slice."""
        unknown = set(values) - set(self.columns)
        if unknown:
            raise KeyError(f"table {self.name!r} has no columns {sorted(unknown)}")
        start = len(self)
        for key, col in self.columns.items():
            old = col.on(CPU)
            new = np.zeros((start + n, *col.spec.row_shape), col.spec.dtype)
            new[:start] = old
            if key in values:
                new[start:] = np.asarray(values[key], col.spec.dtype).reshape(
                    (n, *col.spec.row_shape))
            col.replace(new)
        return slice(start, start + n)

    def resize(self, n):
        """Set the host row count to n, for a CPU system about to rewrite a derived table
        (grids, compacted lists): zeroed where the host array had another length, even if
        the device copy (written by a CUDA system) has n rows."""
        for col in self.columns.values():
            if len(col) != n or len(col.host) != n:
                col.replace(np.zeros((n, *col.spec.row_shape), col.spec.dtype))
