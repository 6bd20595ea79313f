"""An access spy for systems (issue 13): run one system alone and record every column it
touches, every column whose contents it changes, every world attribute it reads or sets and
every Model array it changes, so a test can compare them with the system's declaration.

Columns: `Column.__getattribute__` is wrapped while the system runs (any attribute of a
column counts as touching it); writes are found by comparing every column's host and device
copies (contents and array identity) before and after. World: the system gets a proxy that
records attribute reads (the Model resources: `rigid`, `material`, `fluid_grid_spec`,
`params`; runtime: `tables`, `fluid`, `column`, `cuda`; the entries of `resources` it
looks up) and refuses nothing, so the test sees all of them at once. `rigid` (the rigid Model) is a proxy too: setting one of its
attributes, or changing one of its arrays, is a write to the Model, which no system may do.
"""
from contextlib import contextmanager

import numpy as np

from hetflow.table import CUDA, Column, Table

# world attributes and the resource each stands for; anything else a system reads is
# undeclared state ("frame", "substeps", "_sph_neighbours", ...)
RUNTIME = {"tables": None, "fluid": None, "column": None, "cuda": "cuda", "resources": None}
MODEL = {"rigid": "rigid", "material": "material", "fluid_grid_spec": "fluid_grid_spec",
         "params": "params", "gravity_m_s2": "params"}


class Record:
    def __init__(self):
        self.touched, self.changed = set(), set()
        self.world_reads, self.world_sets = set(), set()
        self.model_sets, self.model_changed = set(), set()
        self.sized = set()  # tables whose row count it read (len(table))
        self.resources = set()  # world.resources entries it looked up or set


class _ModelProxy:
    def __init__(self, obj, rec, name):
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_rec", rec)
        object.__setattr__(self, "_name", name)

    def __getattr__(self, key):
        return getattr(self._obj, key)

    def __setattr__(self, key, value):
        self._rec.model_sets.add(f"{self._name}.{key}")
        setattr(self._obj, key, value)


class _ResourcesProxy(dict):
    """world.resources as the system sees it: every entry looked up or set is recorded."""
    def __init__(self, real, rec):
        super().__init__(real)
        self._real, self._rec = real, rec

    def __getitem__(self, key):
        self._rec.resources.add(key)
        return self._real[key]

    def __setitem__(self, key, value):
        self._rec.resources.add(key)
        self._real[key] = value


class _WorldProxy:
    def __init__(self, world, rec):
        object.__setattr__(self, "_world", world)
        object.__setattr__(self, "_rec", rec)

    def __getattr__(self, key):
        self._rec.world_reads.add(key)
        value = getattr(self._world, key)
        if key == "resources":
            return _ResourcesProxy(value, self._rec)
        return _ModelProxy(value, self._rec, key) if key == "rigid" else value

    def __setattr__(self, key, value):
        self._rec.world_sets.add(key)
        setattr(self._world, key, value)


def _copies(col):
    """(host array, host copy, device array, device copy) of a column."""
    d = object.__getattribute__(col, "__dict__")
    host, dev = d["host"], d["device"]
    dcopy = dev.copy_to_host() if dev is not None else None
    return host, np.array(host, copy=True), dev, dcopy


def _changed(before, col):
    host0, hcopy, dev0, dcopy = before
    host1, _, dev1, _ = after = _copies(col)
    if host1 is not host0 or dev1 is not dev0:
        return True
    same = hcopy.shape == after[1].shape and np.array_equal(hcopy, after[1], equal_nan=True)
    if dcopy is not None:
        same = same and np.array_equal(dcopy, after[3], equal_nan=True)
    return not same


def _model_arrays(world):
    return {k: np.array(v, copy=True) for k, v in vars(world.rigid).items()
            if isinstance(v, np.ndarray)}


METADATA = ("__dict__", "__class__", "name", "spec")  # not the column's data


@contextmanager
def _column_spy(rec):
    original, table_len = Column.__getattribute__, Table.__len__
    quiet = []

    def spy(self, key):
        if key not in METADATA and not quiet:
            rec.touched.add(original(self, "name"))
        return original(self, key)

    def sized(self):
        rec.sized.add(self.name)
        quiet.append(1)
        try:
            return table_len(self)
        finally:
            quiet.pop()

    Column.__getattribute__, Table.__len__ = spy, sized
    try:
        yield
    finally:
        Column.__getattribute__, Table.__len__ = original, table_len


def run_spied(world, system, device, dt_s):
    """Run `system` once on `device` (its declared reads made current first, as the
    scheduler does) and return the Record of what it did."""
    for name in system.reads_on(device):
        world.column(name).on(device)
    cols = [c for t in world.tables.values() for c in t.columns.values()]
    before = {c.name: _copies(c) for c in cols}
    model_before = _model_arrays(world)
    rec = Record()
    with _column_spy(rec):
        system.impl(device)(_WorldProxy(world, rec), dt_s)
        if device == CUDA:
            world.cuda.synchronize()
    for c in [c for t in world.tables.values() for c in t.columns.values()]:
        if c.name not in before or _changed(before[c.name], c):
            rec.changed.add(c.name)
    for k, v in _model_arrays(world).items():
        if k not in model_before or not np.array_equal(v, model_before[k], equal_nan=True):
            rec.model_changed.add(f"rigid.{k}")
    for name in system.written_on(device):
        world.column(name).written(device)
    return rec


def violations(system, rec, device):
    """What `system` did that its declaration does not say, as readable lines."""
    writes = set(system.written_on(device))
    declared = set(system.reads_on(device)) | writes
    out = [f"touches undeclared column {c}" for c in sorted(rec.touched - declared)]
    out += [f"writes undeclared column {c}" for c in sorted(rec.changed - writes)]
    tables = {c.split(".")[0] for c in declared}
    out += [f"reads the row count of table {t} (no column of it declared)"
            for t in sorted(rec.sized - tables)]
    allowed = {k for k, v in RUNTIME.items() if v is None or (v == "cuda" and device == CUDA)}
    allowed |= {k for k, v in MODEL.items() if v in system.model}
    out += [f"reads world.{k} (undeclared: not in System.model)"
            for k in sorted(rec.world_reads - allowed)]
    out += [f"sets world.{k} at run time" for k in sorted(rec.world_sets)]
    out += [f"uses world.resources[{k!r}] (not in System.resources)"
            for k in sorted(rec.resources - set(system.resources))]
    out += [f"writes the Model: {k}" for k in sorted(rec.model_sets | rec.model_changed)]
    return out
