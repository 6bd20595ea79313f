"""Broad phase (section 5.2): flags and pairs equal a brute-force AABB test; only flagged
bodies are compacted and narrow-phased; bodies far from everything never are."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape, make_shape
from hetflow.schema import BODY_F, BODY_R, BODY_S
from hetflow.systems import broadphase
from hetflow.world import World


def brute_flags(lo, hi, flo, fhi, slo, shi):
    n = len(lo)
    ov = lambda a0, a1, b0, b1: np.all((a0 <= b1) & (b0 <= a1), axis=-1)  # noqa: E731
    flags = np.zeros(n, np.int32)
    for b in range(n):
        if len(flo) and ov(lo[b], hi[b], flo[0], fhi[0]):
            flags[b] |= BODY_F
        if len(slo) and ov(lo[b][None], hi[b][None], slo, shi).any():
            flags[b] |= BODY_S
        others = np.delete(np.arange(n), b)
        if len(others) and ov(lo[b][None], hi[b][None], lo[others], hi[others]).any():
            flags[b] |= BODY_R
    return flags


def run_kernels(lo, hi, flo, fhi, slo, shi, culling=True):
    n = len(lo)
    flags, count = np.empty(n, np.int32), np.empty(n, np.int32)
    broadphase.flag_bodies_cpu(lo, hi, flo, fhi, slo, shi, broadphase.NO_WALLS, culling, flags,
                               count)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(count, out=start[1:])
    pairs = np.empty((int(start[-1]), 2), np.int32)
    broadphase.write_pairs_cpu(lo, hi, start, pairs)
    return flags, pairs


boxes = st.integers(1, 60).flatmap(lambda n: st.tuples(
    st.lists(st.tuples(*[st.floats(0, 1, width=32)] * 3), min_size=n, max_size=n),
    st.lists(st.floats(0.0, 0.25, width=32), min_size=n, max_size=n)))


@settings(max_examples=60, deadline=None)
@given(boxes, st.booleans())
def test_flags_and_pairs_equal_brute_force(data, with_fluid):
    centres, half = data
    c = np.array(centres, np.float32)
    hw = np.array(half, np.float32)[:, None]
    lo, hi = (c - hw).astype(np.float32), (c + hw).astype(np.float32)
    flo = np.array([[0.4, 0.4, 0.4]] if with_fluid else np.zeros((0, 3)), np.float32)
    fhi = np.array([[0.6, 0.6, 0.6]] if with_fluid else np.zeros((0, 3)), np.float32)
    slo = np.array([[0, 0, 0], [0.9, 0, 0]], np.float32)
    shi = np.array([[1, 0.05, 1], [1, 1, 1]], np.float32)
    flags, pairs = run_kernels(lo, hi, flo, fhi, slo, shi)
    np.testing.assert_array_equal(pairs, broadphase.brute_force_pairs(lo, hi))
    np.testing.assert_array_equal(flags, brute_flags(lo, hi, flo, fhi, slo, shi))
    sweep_flags = np.empty(len(lo), np.int32)
    sweep_pairs = broadphase.sweep_and_prune(lo, hi, flo, fhi, slo, shi, True, sweep_flags)
    np.testing.assert_array_equal(sweep_pairs.reshape(-1, 2),
                                  broadphase.brute_force_pairs(lo, hi))
    np.testing.assert_array_equal(sweep_flags, flags)


def test_touching_boxes_overlap_and_culling_off_flags_all():
    lo = np.array([[0, 0, 0], [1, 0, 0], [5, 5, 5]], np.float32)
    hi = np.array([[1, 1, 1], [2, 1, 1], [6, 6, 6]], np.float32)
    empty = np.zeros((0, 3), np.float32)
    flags, pairs = run_kernels(lo, hi, empty, empty, empty, empty)
    assert pairs.tolist() == [[0, 1]]
    assert flags.tolist() == [BODY_R, BODY_R, 0]
    flags, _ = run_kernels(lo, hi, empty, empty, empty, empty, culling=False)
    assert flags.tolist() == [BODY_F | BODY_R | BODY_S] * 3
    sweep_flags = np.empty(3, np.int32)
    pairs = broadphase.sweep_and_prune(lo, hi, empty, empty, empty, empty, True, sweep_flags)
    assert pairs.tolist() == [[0, 1]] and sweep_flags.tolist() == [BODY_R, BODY_R, 0]


def scattered_world():
    """Two boxes about to touch, one box near the floor, two boxes far from everything."""
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.3, 0.3, 0.3), rigid_walls=False),
                         SolverParams(gravity_m_s2=(0, 0, 0)))
    world = World(params)
    shape = box_shape((2, 2, 2), 0.01)
    floor = np.stack(np.meshgrid(np.arange(10), [0], np.arange(10), indexing="ij"),
                     -1).reshape(-1, 3) * 0.02
    world.add_static(floor, 0.01)
    ids = [world.add_body(shape, (0.5, 0.5, 0.5)), world.add_body(shape, (0.535, 0.5, 0.5)),
           world.add_body(shape, (0.1, 0.035, 0.1)),
           world.add_body(shape, (2.0, 2.0, 2.0)), world.add_body(shape, (-2.0, 3.0, 1.0))]
    return world, ids


def test_far_bodies_are_never_narrow_phased():
    world, ids = scattered_world()
    for _ in range(30):
        world.substep(world.loop.stable_dt(0.0))
        flags = world.tables["body"].host("flags")
        active = world.tables["active_body"].host("body")
        assert flags[3] == 0 and flags[4] == 0
        assert 3 not in active and 4 not in active
        rows = world.tables["active_particle"].host("row").tolist()
        assert sorted(rows) == rows
    steps = world.rigid_counters.narrow_steps
    assert steps[3] == 0 and steps[4] == 0
    assert steps[0] == steps[1] == 30 and steps[2] == 30
    stats = world.rigid_counters.stages["narrow_phase"]
    assert stats[1] == 3 and stats[2] == 3 * 8  # bodies, particles in the last step


def test_compacted_arrays_follow_fig7():
    world, ids = scattered_world()
    world.substep(world.loop.stable_dt(0.0))
    act = world.tables["active_body"]
    body = world.tables["body"]
    assert act.host("body").tolist() == [0, 1, 2]
    assert act.host("offset").tolist() == [0, 8, 16]
    assert act.host("count").tolist() == [8, 8, 8]
    first = body.host("first_particle")
    expect = np.concatenate([np.arange(first[b], first[b] + 8) for b in (0, 1, 2)])
    np.testing.assert_array_equal(world.tables["active_particle"].host("row"), expect)
    flags = body.host("flags")
    assert flags[0] == BODY_R and flags[1] == BODY_R and flags[2] == BODY_S


def test_culling_off_narrow_phases_every_particle():
    world, ids = scattered_world()
    world.rigid.culling = False
    world.substep(world.loop.stable_dt(0.0))
    assert len(world.tables["active_particle"]) == len(world.tables["rigid_particle"])
    assert (world.tables["body"].host("flags") == BODY_F | BODY_R | BODY_S).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 300), st.floats(0.0, 0.05))
def test_fluid_aabb_is_the_padded_min_max(n, pad):
    x = np.random.default_rng(n).uniform(-1, 2, (n, 3)).astype(np.float32)
    lo, hi = np.empty((1, 3), np.float32), np.empty((1, 3), np.float32)
    broadphase.aabb_cpu(x, np.float32(pad), lo, hi)
    np.testing.assert_array_equal(lo[0], x.min(0) - np.float32(pad))
    np.testing.assert_array_equal(hi[0], x.max(0) + np.float32(pad))
