"""Broad phase (section 5.2): flags and pairs equal a brute-force AABB test; only flagged
bodies are compacted and narrow-phased; bodies far from everything never are."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.schema import BODY_F, BODY_R, BODY_S, EMPTY_BOX
from hetflow.systems import broadphase, rigidgrid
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


def brute_overlap_box(lo, hi, culling=True):
    """body.overlap_box by numpy: per body, the bounding box of its AABB's intersections
    with every other overlapping AABB; empty (lo > hi) for none; everything with culling off."""
    n = len(lo)
    out = np.tile(np.float32(EMPTY_BOX), (n, 1))
    if not culling:
        return np.tile(np.float32(EMPTY_BOX[3:] + EMPTY_BOX[:3]), (n, 1))
    for b in range(n):
        ov = np.all((lo[b] <= hi) & (lo <= hi[b]), axis=1)
        ov[b] = False
        if ov.any():
            out[b, :3] = np.maximum(lo[b], lo[ov]).min(0)
            out[b, 3:] = np.minimum(hi[b], hi[ov]).max(0)
    return out


def cpu_broad(x, bound, flo, fhi, slo, shi, culling=True):
    """The CPU broad phase's kernels: (lo, hi, flags, pairs, overlap boxes) of bodies at x
    with radii bound."""
    n = len(x)
    lo, hi = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    broadphase.BODY_AABB.cpu(x, bound, lo, hi)
    flags, obox = np.empty(n, np.int32), np.empty((n, 6), np.float32)
    pairs = broadphase.grid_pairs(lo, hi, flo, fhi, slo, shi, culling, flags, obox)
    return lo, hi, flags, pairs.reshape(-1, 2), obox


def cuda_broad(x, bound, fluid_box, slo, shi, culling=True, pad=0.0, reach=0.0):
    """The CUDA broad phase's two launches and the on-request pair list (simulator in CI):
    (lo, hi, flags, pairs, narrow box, overlap boxes)."""
    from numba import cuda
    from hetflow.cuda_graph import CudaContext
    from hetflow.systems import broadphase_cuda
    ctx, n = CudaContext(), len(x)
    lo, hi = cuda.device_array((n, 3), np.float32), cuda.device_array((n, 3), np.float32)
    flags, obox = cuda.device_array(n, np.int32), cuda.device_array((n, 6), np.float32)
    fbox = cuda.to_device(np.zeros((1, 6), np.float32))

    def dev(a, shape):
        return cuda.to_device(np.asarray(a, np.float32).reshape(shape))
    broadphase_cuda.launch_grid(ctx, dev(x, (n, 3)), dev(bound, (n,)), dev(fluid_box, (-1, 6)),
                                pad, dev(slo, (-1, 3)), dev(shi, (-1, 3)),
                                dev(np.zeros(7), (7,)), culling, reach, lo, hi, flags, obox,
                                fbox)
    pairs = broadphase_cuda.pairs_cuda(ctx, lo, hi)
    return (lo.copy_to_host(), hi.copy_to_host(), flags.copy_to_host(), pairs,
            fbox.copy_to_host()[0], obox.copy_to_host())


def bodies(draw_coord, draw_radius):
    return st.integers(0, 60).flatmap(lambda n: st.tuples(
        st.lists(st.tuples(*[draw_coord] * 3), min_size=n, max_size=n),
        st.lists(draw_radius, min_size=n, max_size=n)))


# Coordinates that make identical and exactly touching boxes (dyadic: exact in float32),
# anywhere in the unit cube, or huge (cells of 2^30 and beyond, the int64 clamp).
COORDS = st.one_of(st.floats(0, 1, width=32), st.sampled_from([0.0, 0.25, 0.5, 0.75]),
                   st.sampled_from([3.0e9, -1.0e7, 1.0e30, -1.0e30]))
RADII = st.one_of(st.floats(0.0, 0.25, width=32), st.sampled_from([0.0, 0.125, 0.25]))
PLATES = (np.array([[0, 0, 0], [0.9, 0, 0]], np.float32),
          np.array([[1, 0.05, 1], [1, 1, 1]], np.float32))


@settings(max_examples=80, deadline=None)
@given(bodies(COORDS, RADII), st.booleans())
def test_grid_flags_and_pairs_equal_brute_force(data, with_fluid):
    x = np.array(data[0], np.float32).reshape(-1, 3)
    bound = np.array(data[1], np.float32)
    flo = np.array([[0.4, 0.4, 0.4]] if with_fluid else np.zeros((0, 3)), np.float32)
    fhi = np.array([[0.6, 0.6, 0.6]] if with_fluid else np.zeros((0, 3)), np.float32)
    lo, hi, flags, pairs, obox = cpu_broad(x, bound, flo, fhi, *PLATES)
    np.testing.assert_array_equal(pairs, broadphase.brute_force_pairs(lo, hi).reshape(-1, 2))
    np.testing.assert_array_equal(flags, brute_flags(lo, hi, flo, fhi, *PLATES))
    np.testing.assert_array_equal(obox, brute_overlap_box(lo, hi))


def test_touching_boxes_overlap_and_culling_off_flags_all():
    x = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [5.5, 5.5, 5.5]], np.float32)
    bound = np.full(3, 0.5, np.float32)
    empty = np.zeros((0, 3), np.float32)
    _, _, flags, pairs, obox = cpu_broad(x, bound, empty, empty, empty, empty)
    assert pairs.tolist() == [[0, 1]]
    assert flags.tolist() == [BODY_R, BODY_R, 0]
    assert obox[0].tolist() == obox[1].tolist() == [1, 0, 0, 1, 1, 1]  # the shared face
    assert (obox[2, :3] > obox[2, 3:]).all()
    _, _, flags, _, obox = cpu_broad(x, bound, empty, empty, empty, empty, culling=False)
    assert flags.tolist() == [BODY_F | BODY_R | BODY_S] * 3
    assert (obox[:, :3] < -1e38).all() and (obox[:, 3:] > 1e38).all()  # the whole space


def test_one_pile_of_identical_boxes_gives_every_pair_in_order():
    n = 40
    x = np.tile(np.float32([0.3, 0.3, 0.3]), (n, 1))
    empty = np.zeros((0, 3), np.float32)
    _, _, flags, pairs, _ = cpu_broad(x, np.full(n, 0.1, np.float32), empty, empty, empty,
                                      empty)
    i, j = np.triu_indices(n, 1)
    assert pairs.tolist() == np.stack([i, j], 1).tolist()
    assert (flags == BODY_R).all()


def test_pair_writer_never_passes_a_bodys_slots():
    """Slots counted for other AABBs than those written from (an auto switch, bodies moved
    since the count): each body writes at most its own slots, pair_start[b]..[b + 1]."""
    n = 6
    x = np.tile(np.float32([0.3, 0.3, 0.3]), (n, 1))  # one pile: body b overlaps every j > b
    lo, hi = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    broadphase.BODY_AABB.cpu(x, np.full(n, 0.1, np.float32), lo, hi)
    nb = rigidgrid.bucket_count(n)
    key, order = np.empty(n, np.int32), np.empty(n, np.int32)
    start, gridf = np.empty(nb + 1, np.int32), np.empty(2, np.float32)
    broadphase.bin_bodies_cpu(lo, hi, nb - 1, gridf, key, start, order)
    pair_start = np.array([0] + [1] * n, np.int64)  # body 0: one slot for its 5 pairs
    pairs = np.full((n, 2), -7, np.int32)  # rows past the slot: guards
    broadphase.BODY_PAIRS.serial(lo, hi, order, start, gridf, nb - 1, pair_start, pairs)
    assert pairs[0, 0] == 0 and 0 < pairs[0, 1] < n
    assert (pairs[1:] == -7).all()


def special_scenes():
    """(name, x, bound): no body, one body, bodies far apart, huge coordinates, a pile of
    identical boxes, and a jittered lattice of more bodies than one block of
    either kernel."""
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(*[np.arange(6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    lattice = (g * 0.1 + rng.uniform(-0.02, 0.02, g.shape)).astype(np.float32)

    def f32(a):
        return np.array(a, np.float32)
    return [("none", f32(np.zeros((0, 3))), f32([])),
            ("one", f32([[0.5, 0.5, 0.5]]), f32([0.1])),
            ("far", f32([[0, 0, 0], [1e3, 0, 0], [0, -1e3, 0], [0.15, 0, 0]]),
             f32([0.1, 0.1, 0.1, 0.05])),
            ("huge", f32([[3e9, 3e9, 0], [3e9, 3e9, 0], [1e30, 0, -1e30], [1e30, 0, -1e30],
                          [-1e7, 0.5, 0.5], [-1e7 + 1.0, 0.5, 0.5], [0.5, 0.5, 0.5]]),
             f32([0.5, 0.25, 0.5, 0.5, 0.5, 0.5, 0.25])),
            ("pile", np.tile(f32([0.5, 0.5, 0.5]), (9, 1)), np.full(9, 0.05, np.float32)),
            ("lattice", lattice, rng.uniform(0.02, 0.07, len(lattice)).astype(np.float32))]


@pytest.mark.parametrize("name,x,bound", special_scenes(),
                         ids=[s[0] for s in special_scenes()])
def test_cuda_grid_equals_cpu_grid_and_brute_force(name, x, bound):
    """The same AABBs, flags, pairs (same order) and narrow box on both devices, equal to
    the brute force: the CUDA scatter's order inside a bucket (atomics) changes nothing."""
    fluid = np.float32([[0.4, 0.4, 0.4, 0.5, 0.6, 0.55],   # two per-block partials of the
                        [0.45, 0.4, 0.42, 0.6, 0.5, 0.6]])  # fluid AABB: [0.4, 0.6]^3
    pad, reach = np.float32(0.01), np.float32(0.02)
    flo = fluid[:, :3].min(0, keepdims=True) - pad
    fhi = fluid[:, 3:].max(0, keepdims=True) + pad
    lo, hi, flags, pairs, obox = cpu_broad(x, bound, flo, fhi, *PLATES)
    glo, ghi, gflags, gpairs, gbox, gobox = cuda_broad(x, bound, fluid, *PLATES, pad=pad,
                                                      reach=reach)
    np.testing.assert_array_equal(glo, lo)
    np.testing.assert_array_equal(ghi, hi)
    np.testing.assert_array_equal(gflags, flags)
    np.testing.assert_array_equal(gpairs, pairs)
    np.testing.assert_array_equal(gobox, obox)
    np.testing.assert_array_equal(obox, brute_overlap_box(lo, hi))
    np.testing.assert_array_equal(pairs, broadphase.brute_force_pairs(lo, hi).reshape(-1, 2))
    np.testing.assert_array_equal(flags, brute_flags(lo, hi, flo, fhi, *PLATES))
    f = (flags & BODY_F) != 0
    if f.any():
        want = np.concatenate([lo[f].min(0) - reach, hi[f].max(0) + reach])
        np.testing.assert_allclose(gbox, want, rtol=0, atol=1e-6)
    else:
        assert (gbox[:3] > gbox[3:]).all()  # empty
    if name == "lattice":
        assert len(x) > 128 and len(pairs) > 20 and f.sum() >= 2  # several blocks of both


def test_nan_body_neither_hangs_the_grid_nor_hides_finite_pairs():
    """A NaN position (the state check names it at the frame's end) must not loop forever
    over cells nor shrink the cell below the widest finite box: bodies 0 and 1 (3 m wide)
    still pair and are R on both devices. (What a NaN body itself gets is not specified:
    the CPU's fastmath comparisons differ from CUDA's.)"""
    x = np.float32([[0, 3, 0], [2.9, 3, 0], [np.nan, 0, 0], [0.5, np.nan, 0.5]])
    bound = np.float32([1.5, 1.5, 0.1, 0.1])
    empty = np.zeros((0, 3), np.float32)
    _, _, flags, pairs, _ = cpu_broad(x, bound, empty, empty, empty, empty)
    _, _, gflags, gpairs, _, _ = cuda_broad(x, bound, np.float32([EMPTY_BOX]), empty, empty)
    for f, p in ((flags, pairs), (gflags, gpairs)):
        assert [q for q in p.tolist() if max(q) < 2] == [[0, 1]]
        assert f[0] & BODY_R and f[1] & BODY_R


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
