"""The flagged prefix of rigid_sorted (systems/rigidgrid.py): the CPU loops stop at it, the
CPU sort gathers only `particle` and `body` into the culled tail, and nothing on either
device reads the tail's x or v. every_contact's world: an F box in the fluid, two R/S boxes
on a static plate, one culled box far away."""
import numpy as np
import pytest

from hetflow.scenes.rigid import every_contact
from hetflow.systems.grid import counting_sort_cpu
from hetflow.systems.rigidgrid import counting_sort_sentinel_cpu, flagged_rows

# Placement of the mixed run: the rigid sort on the CPU (culled tail's x, v left stale),
# the narrow phase that reads rigid_sorted on CUDA (fixed launch shapes: every slot).
CPU_SORT_CUDA_NARROW = {
    **{s: "cpu" for s in ("broad_phase", "transform_bodies", "sort_rigid", "bin_body_particles")},
    **{s: "cuda" for s in ("sort_fluid", "sph_density", "boundary_density", "sph_forces",
                           "dem_fluid", "boundary_pressure_fluid", "dem_rigid",
                           "boundary_pressure_rigid", "reduce_bodies", "integrate_fluid",
                           "integrate_bodies")}}
STATE = {"body": ("x", "v", "q", "w", "force", "torque"),
         "rigid_particle": ("force", "force_fluid"), "fluid": ("x", "v", "a")}
GARBAGE_N = 7.0  # planted in the culled particles' forces: dem_rigid must zero it


def _substep(world):
    world.substep(world.loop.stable_dt(0.2) * 0.5)


def _tail(world):
    srt = world.tables["rigid_sorted"]
    return slice(int(flagged_rows(world.tables["rigid_grid"].host("cell_start"))), len(srt))


def _culled_rows(world):
    body_of = world.tables["rigid_particle"].host("body")
    return np.flatnonzero(world.tables["body"].host("flags")[body_of] == 0)


def test_cpu_sort_prefix_holds_flagged_particles_and_tail_the_culled_in_row_order():
    w = every_contact("cpu")
    _substep(w)
    srt, rp = w.tables["rigid_sorted"], w.tables["rigid_particle"]
    flagged = w.tables["body"].host("flags")[rp.host("body")] != 0
    tail = _tail(w)
    assert 0 < tail.start < tail.stop, "the scene must have flagged and culled particles"
    assert tail.start == flagged.sum()
    part = srt.host("particle")
    assert sorted(part[:tail.start]) == list(np.flatnonzero(flagged))
    np.testing.assert_array_equal(srt.host("x")[:tail.start], rp.host("x")[part[:tail.start]])
    np.testing.assert_array_equal(srt.host("v")[:tail.start], rp.host("v")[part[:tail.start]])
    np.testing.assert_array_equal(part[tail], np.flatnonzero(~flagged))  # stable: row order
    np.testing.assert_array_equal(srt.host("body")[tail], rp.host("body")[part[tail]])


def _poisoned_pair(backend):
    """Two like worlds one substep in, then one more: in `a` the culled tail's sorted x, v
    are NaN before it (the CPU sort leaves them), in both the culled particles' forces hold
    GARBAGE_N. Returns (a, b, tail rows of a's second substep)."""
    a, b = every_contact(backend), every_contact(backend)
    for w in (a, b):
        _substep(w)
        rp = w.tables["rigid_particle"]
        for key in ("force", "force_fluid"):
            rp[key].on("cpu")[_culled_rows(w)] = GARBAGE_N
            rp[key].written("cpu")
    srt = a.tables["rigid_sorted"]
    for key in ("x", "v"):
        srt[key].on("cpu")[_tail(a)] = np.nan
        srt[key].written("cpu")
    for w in (a, b):
        _substep(w)
    return a, b, _tail(a)


@pytest.mark.parametrize("placement", ["cpu", "cpu-sort-cuda-narrow"])
def test_nothing_reads_the_culled_tail_and_its_forces_are_zeroed(placement):
    """The tail's x, v as NaN change no bit of the step (CPU prefix loops; CUDA kernels of
    every slot after a CPU sort return on the body flag), they stay NaN (the CPU sort skips
    them), and dem_rigid zeroes the culled particles' forces on both devices."""
    a, b, tail = _poisoned_pair("cpu" if placement == "cpu" else CPU_SORT_CUDA_NARROW)
    assert tail.start < tail.stop
    assert np.isnan(a.tables["rigid_sorted"].host("x")[tail]).all()
    for table, keys in STATE.items():
        for key in keys:
            np.testing.assert_array_equal(a.tables[table].host(key), b.tables[table].host(key),
                                          err_msg=f"{table}.{key}")
    for w in (a, b):
        rp = w.tables["rigid_particle"]
        culled = _culled_rows(w)
        assert len(culled) > 0
        for key in ("force", "force_fluid"):
            assert not rp.host(key)[culled].any(), key


@pytest.mark.parametrize("culled_share", [0.0, 0.8, 1.0])
def test_sentinel_counting_sort_equals_the_plain_counting_sort(culled_share):
    """The rigid sort's counting sort (sentinel bucket counted in registers) gives the plain
    one's cell_start and order exactly: 64 buckets, the sentinel 64, some keys culled."""
    rng = np.random.default_rng(13)
    buckets, n = 64, 1000
    key = rng.integers(0, buckets, n).astype(np.int32)
    key[rng.random(n) < culled_share] = buckets  # the sentinel bucket
    want_start, got_start = np.zeros(buckets + 2, np.int32), np.zeros(buckets + 2, np.int32)
    want, got = np.empty(n, np.int32), np.empty(n, np.int32)
    counting_sort_cpu(key, want_start, want)
    counting_sort_sentinel_cpu(key, got_start, got)
    np.testing.assert_array_equal(got_start, want_start)
    np.testing.assert_array_equal(got, want)
    assert flagged_rows(got_start) == (key < buckets).sum()
