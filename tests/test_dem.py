"""DEM contacts (eq. 12-13): the pure pair force, head-on restitution against the
spring-dashpot formula (validation.md), contact resolution in time, parameter validation."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hetflow.errors import ParameterError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import ContactParams, DemParams, box_shape, make_shape, quat_about
from hetflow.scenes.rigid import plate
from hetflow.schema import BODY_R, BODY_S, EMPTY_BOX
from hetflow.systems import dem
from hetflow.systems.rigidgrid import hash_cell, marked, near_static_marks
from hetflow.systems.dem import K_RR, contact_force, pack_dem
from hetflow.world import World

RESTITUTION_RTOL = 0.02    # validation.md: measured e within 2% of the formula
# Semi-implicit Euler resolves contact entry/exit to a step: e's error depends on where the
# contact starts and ends inside a step (~1/steps). With the damper at the half-step
# velocity it is < 1.2% for zeta <= 0.2 from ~60 steps per contact (3-8% at 10-20).
ACCURATE_STEPS_PER_CONTACT = 60
ELASTIC_TOL = 1e-3         # zeta = 0 gives e = 1 within 1e-3
MIN_STEPS_PER_CONTACT = 10

R_M, RHO, K_N_M, V0 = 0.01, 1000.0, 1.0e4, 0.1


def expected_e(zeta):
    return math.exp(-math.pi * zeta / math.sqrt(1 - zeta * zeta))


def two_spheres(zeta, steps_per_contact=DemParams().steps_per_contact):
    m = RHO * (2 * R_M) ** 3
    m_eff = 0.5 * m
    eta = 2 * zeta * math.sqrt(K_N_M * m_eff)
    c = ContactParams(K_N_M, eta)
    dem = DemParams(rigid_rigid=c, rigid_static=c, steps_per_contact=steps_per_contact)
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.2, 0.2, 0.2)),
                         SolverParams(gravity_m_s2=(0, 0, 0), frame_dt_s=1 / 240))
    world = World(params, dem=dem)
    sphere = make_shape([[0.0, 0.0, 0.0]], R_M, "sphere")
    a = world.add_body(sphere, (0.1 - 1.5 * R_M, 0.1, 0.1), velocity_m_s=(V0, 0, 0))
    b = world.add_body(sphere, (0.1 + 1.5 * R_M, 0.1, 0.1), velocity_m_s=(-V0, 0, 0))
    return world, a, b, m_eff, eta


def run_collision(world, a, b):
    """0.1 s: the spheres meet after 0.05 s, touch ~2 ms and separate; returns
    e = -(vb' - va') / (vb - va)."""
    for _ in range(24):
        world.step()
    gap = world.body_state(b)[0][0] - world.body_state(a)[0][0] - 2 * R_M
    va, vb = world.body_state(a)[2][0], world.body_state(b)[2][0]
    assert gap > 0 and vb > va, "the spheres did not collide and separate"
    return (vb - va) / (2 * V0)


@pytest.mark.parametrize("zeta", [0.05, 0.1, 0.2])
def test_head_on_restitution_matches_spring_dashpot(zeta):
    world, a, b, m_eff, eta = two_spheres(zeta, steps_per_contact=ACCURATE_STEPS_PER_CONTACT)
    e = run_collision(world, a, b)
    assert e == pytest.approx(expected_e(zeta), rel=RESTITUTION_RTOL)


def test_zero_damping_is_elastic():
    world, a, b, _, _ = two_spheres(0.0)
    e = run_collision(world, a, b)
    assert abs(e - 1.0) < ELASTIC_TOL


def test_contact_resolved_in_at_least_ten_steps():
    world, a, b, m_eff, eta = two_spheres(0.2)
    t_c = math.pi / math.sqrt(K_N_M / m_eff - (eta / (2 * m_eff)) ** 2)
    dt = world.loop.stable_dt(0.0)
    assert t_c / dt >= MIN_STEPS_PER_CONTACT
    # and count them: substeps of the world's own size while the spheres overlap
    steps = 0
    for _ in range(2000):
        world.substep(dt)
        xa, xb = world.body_state(a)[0], world.body_state(b)[0]
        if xb[0] - xa[0] < 2 * R_M:
            steps += 1
        elif steps:
            break
    assert steps >= MIN_STEPS_PER_CONTACT


def test_pair_force_is_exactly_antisymmetric():
    dem = pack_dem(DemParams(rigid_rigid=ContactParams(1e4, 3.0, 0.5, 2.0)), 0.005, 1e-3,
                   0.01, 0.01)
    rng = np.random.default_rng(1)
    for _ in range(200):
        d = rng.normal(size=3).astype(np.float32) * np.float32(0.008)
        dv = rng.normal(size=3).astype(np.float32)
        f_ab = contact_force(*d, *dv, np.float32(0.02), dem, K_RR, np.float32(0.01))
        f_ba = contact_force(*(-d), *(-dv), np.float32(0.02), dem, K_RR, np.float32(0.01))
        assert f_ab == tuple(-c for c in f_ba)


def test_pair_force_spring_and_damper_values():
    dem = pack_dem(DemParams(rigid_rigid=ContactParams(100.0, 2.0)), 0.005, 1e-3, 0.01, 0.01)
    # overlap 0.002 along +x, b approaching a at 0.5 m/s: f = k*0.002 + eta*0.5 along +x
    fx, fy, fz = contact_force(np.float32(0.018), np.float32(0), np.float32(0),
                               np.float32(0.5), np.float32(0), np.float32(0),
                               np.float32(0.02), dem, K_RR, np.float32(0.0))
    assert fx == pytest.approx(100.0 * 0.002 + 2.0 * 0.5, rel=1e-5)
    assert fy == 0 and fz == 0
    assert contact_force(np.float32(0.021), np.float32(0), np.float32(0), np.float32(1),
                         np.float32(0), np.float32(0), np.float32(0.02), dem, K_RR, np.float32(0.0)) == (0, 0, 0)


@pytest.mark.parametrize("bad", [dict(stiffness_n_m=0.0), dict(stiffness_n_m=-1.0),
                                 dict(stiffness_n_m=float("nan")),
                                 dict(stiffness_n_m=1.0, damping_n_s_m=-1.0),
                                 dict(stiffness_n_m=1.0, friction=float("inf"))])
def test_contact_params_reject_bad_values(bad):
    with pytest.raises(ParameterError):
        ContactParams(**bad)


def test_dem_params_reject_bad_values():
    with pytest.raises(ParameterError, match="steps_per_contact"):
        DemParams(steps_per_contact=0.5)
    with pytest.raises(ParameterError, match="rigid_rigid"):
        DemParams(rigid_rigid=1e4)
    with pytest.raises(ParameterError, match="restitution"):
        ContactParams.for_restitution(1e4, 1.5, 1e-3)


def test_for_restitution_inverts_the_formula():
    c = ContactParams.for_restitution(1e4, 0.5, 4e-3)
    zeta = c.damping_n_s_m / (2 * math.sqrt(1e4 * 4e-3))
    assert expected_e(zeta) == pytest.approx(0.5, rel=1e-12)



# --- coincident particles (issue 14): a defined normal at r = 0 ----------------------------
SEPARATED_GAP_M = 0.0      # coincident spheres end apart: centre distance >= 2 R + this
MOMENTUM_ATOL = 1e-7       # |m va + m vb| (kg m/s) after they separate (float32 velocities)


def test_coincident_pair_pushes_along_the_defined_normal_both_ways():
    """At r = 0 the pair force is the full spring k t_rad along COINCIDENT_NORMAL for a, and
    the other side of the pair (the same call, negated) gets exactly the opposite."""
    from hetflow.systems.dem import COINCIDENT_NORMAL
    k = 100.0
    dem = pack_dem(DemParams(rigid_rigid=ContactParams(k, 0.0)), 0.005, 1e-3, 0.01, 0.01)
    z = np.float32(0.0)
    f = contact_force(z, z, z, z, z, z, np.float32(0.02), dem, K_RR, z)
    np.testing.assert_allclose(f, np.array(COINCIDENT_NORMAL) * k * 0.02, rtol=1e-6)
    # the b side of the same pair, from its own coordinates (d = 0 too): the same arithmetic,
    # so rigid_rigid_at's negation of it is exactly -f
    assert contact_force(-z, -z, -z, z, z, z, np.float32(0.02), dem, K_RR, z) == f


def coincident_spheres(backend="cpu"):
    c = ContactParams(K_N_M, 2 * 0.2 * math.sqrt(K_N_M * 0.5 * RHO * (2 * R_M) ** 3))
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.2, 0.2, 0.2)),
                         SolverParams(gravity_m_s2=(0, 0, 0), frame_dt_s=1 / 240))
    world = World(params, dem=DemParams(rigid_rigid=c, rigid_static=c), backend=backend)
    sphere = make_shape([[0.0, 0.0, 0.0]], R_M, "sphere")
    a = world.add_body(sphere, (0.1, 0.1, 0.1))
    b = world.add_body(sphere, (0.1, 0.1, 0.1))
    return world, a, b


def test_two_bodies_added_at_one_position_separate_deterministically():
    runs = []
    for _ in range(2):
        world, a, b = coincident_spheres()
        dt = world.loop.stable_dt(0.0)
        for _ in range(15):  # the full overlap's spring throws them apart in ~10 substeps
            world.substep(dt)
        runs.append((world.body_state(a), world.body_state(b)))
        (xa, _, va, _), (xb, _, vb, _) = runs[-1]
        assert np.linalg.norm(xb - xa) >= 2 * R_M + SEPARATED_GAP_M
        m = RHO * (2 * R_M) ** 3
        assert np.abs(m * (va + vb)).max() < MOMENTUM_ATOL  # Newton's third law
    for s0, s1 in zip(*runs):
        for c0, c1 in zip(s0, s1):
            np.testing.assert_array_equal(c0, c1)


def test_coincident_separation_on_cuda_matches_cpu():
    """Same pair physics on both targets (simulator in CI)."""
    out = {}
    for backend in ("cpu", "cuda"):
        world, a, b = coincident_spheres(backend)
        for _ in range(3):
            world.substep(world.loop.stable_dt(0.0))
        out[backend] = np.concatenate([world.body_state(a)[2], world.body_state(b)[2]])
    assert np.abs(out["cpu"]).max() > 0
    np.testing.assert_allclose(out["cuda"], out["cpu"], rtol=1e-5, atol=1e-7)


def tilted_pile():
    """9 pairs of boxes of 3x3x3 particles, the two of a pair closer than their width along
    x, each box turned a little, the pairs apart: each box touches its partner's face, and
    its AABB overlaps only its partner's, on one side."""
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.3, 0.3, 0.3)),
                         SolverParams(gravity_m_s2=(0, 0, 0)))
    world = World(params)
    shape = box_shape((3, 3, 3), 0.005)  # 0.03 m wide
    rng = np.random.default_rng(5)
    for i, j, k in np.ndindex(2, 3, 3):
        world.add_body(shape, (0.1 + 0.029 * i, 0.06 + 0.08 * j, 0.06 + 0.08 * k),
                       orientation=quat_about(rng.normal(size=3), rng.uniform(0.0, 0.1)))
    return world


def test_overlap_box_gate_drops_no_rigid_contact():
    """dem_rigid searches other bodies only near its body's overlap box (body.overlap_box):
    the forces equal those of the search everywhere (the box as the whole space), bit for
    bit, while the gate leaves out a good share of the R particles."""
    world = tilted_pile()
    dt = world.loop.stable_dt(0.0)
    world.substep(dt)
    body, rp = world.tables["body"], world.tables["rigid_particle"]
    assert (body.host("flags") & BODY_R).all()
    dem.dem_rigid_cpu(world, dt)
    gated = rp.host("force").copy()
    obox = body.host("overlap_box")
    srt = world.tables["rigid_sorted"]
    b, x = srt.host("body"), srt.host("x")
    pad = 2 * 0.005
    inside = ((obox[b, :3] - pad <= x) & (x <= obox[b, 3:] + pad)).all(1)
    obox[:, :3], obox[:, 3:] = EMPTY_BOX[3], EMPTY_BOX[0]  # the whole space
    dem.dem_rigid_cpu(world, dt)
    touched = np.abs(rp.host("force")).max(1) > 0
    np.testing.assert_array_equal(gated, rp.host("force"))
    assert touched.sum() > 100  # face contacts in every pair
    assert (~inside).mean() > 0.2  # the gate skips these


def test_rigid_rigid_forces_are_the_brute_force_pair_sums():
    """dem_rigid's rigid-rigid part (buckets of the particle's own body passed over,
    dem.own_bucket; the overlap-box gate) against every pair of particles of two bodies,
    summed in float64 in canonical order (the lower row is a, Newton's third law): the
    tilted pile with a body despawned and two spawned touching others, so that rows and
    buckets mix bodies in more than one order."""
    world = tilted_pile()
    world.despawn([e for e, ent in world.entities.items() if ent.kind == "body"][4])
    shape = box_shape((3, 3, 3), 0.005)
    for pos in ((0.1 + 0.029 * 2, 0.06, 0.06), (0.1, 0.06 + 0.08 * 2 + 0.029, 0.06)):
        world.add_body(shape, pos, orientation=quat_about((0.3, 1.0, 0.2), 0.07))
    dt = world.loop.stable_dt(0.0)
    world.substep(dt)
    body, rp, srt = world.tables["body"], world.tables["rigid_particle"], \
        world.tables["rigid_sorted"]
    flags = body.host("flags")
    flags &= BODY_R  # the rigid-rigid part alone
    dem.dem_rigid_cpu(world, dt)
    got = rp.host("force").astype(np.float64)
    spart, sbody = srt.host("particle"), srt.host("body")
    n = len(spart)
    x, v, owner = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, int)
    x[spart], v[spart], owner[spart] = srt.host("x"), srt.host("v"), sbody
    radius, mass = body.host("radius_m")[owner], dem.damper_mass_kg(body)[owner]
    packed, half_dt = world.rigid.packed, np.float32(0.5 * dt)
    want = np.zeros((n, 3))
    d = np.linalg.norm(x[:, None].astype(np.float64) - x[None], axis=2)
    pairs = 0
    for a, b in zip(*np.nonzero(d < 1.01 * (radius[:, None] + radius[None]))):
        if a >= b or owner[a] == owner[b] or not (flags[owner[a]] and flags[owner[b]]):
            continue
        hm = half_dt * (np.float32(1) / mass[a] + np.float32(1) / mass[b])
        g = np.array(contact_force(*(x[a] - x[b]), *(v[b] - v[a]), radius[a] + radius[b],
                                   packed, K_RR, hm))
        want[a] += g
        want[b] -= g
        pairs += np.abs(g).max() > 0
    assert pairs > 60  # face contacts in every pair of boxes, the spawned ones too
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())


def standing_boxes():
    """Boxes of 3x8x3 particles standing on a static plate, each turned a little, their
    lowest particles pressed into it: contacts at their feet only."""
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, -0.1, 0), (0.4, 0.3, 0.4), rigid_walls=False),
                         SolverParams(gravity_m_s2=(0, 0, 0)))
    world = World(params)
    world.add_static(plate((0.02, 0.02), (0.38, 0.38), 0.01, 0.0), 0.005)
    shape = box_shape((3, 8, 3), 0.005)  # 0.08 m tall
    rng = np.random.default_rng(11)
    for i, k in np.ndindex(4, 4):
        world.add_body(shape, (0.06 + 0.09 * i, 0.0445, 0.06 + 0.09 * k),
                       orientation=quat_about(rng.normal(size=3), rng.uniform(0.0, 0.05)))
    return world


def test_static_marks_gate_drops_no_static_contact():
    """dem_rigid searches the static grid only from cells of the static marks
    (rigidgrid.near_static_marks): the forces equal those of the search everywhere (every
    cell marked), bit for bit, while the gate leaves out most of the S particles."""
    world = standing_boxes()
    dt = world.loop.stable_dt(0.0)
    world.substep(dt)
    body, rp, r = world.tables["body"], world.tables["rigid_particle"], world.rigid
    assert (body.host("flags") & BODY_S).all()
    dem.dem_rigid_cpu(world, dt)
    gated = rp.host("force").copy()
    srt = world.tables["rigid_sorted"]
    inv, mask = r.static_marks_f[0], r.static_marks_i[0]
    x = srt.host("x")
    cells = np.floor(x * inv).astype(np.int64)
    gate = np.array([marked(r.static_marks, hash_cell(*c, mask)) for c in cells])
    r.static_marks = np.full_like(r.static_marks, 0xFFFFFFFF)
    dem.dem_rigid_cpu(world, dt)
    touched = np.abs(rp.host("force")).max(1) > 0
    np.testing.assert_array_equal(gated, rp.host("force"))
    assert len(np.unique(rp.host("body")[touched])) == 16  # every box stands on the plate
    assert (~gate).mean() > 0.5  # the gate skips these


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), far=st.sampled_from([0.0, 40.0, -300.0]),
       reach=st.floats(0.002, 0.05))
def test_static_marks_hold_every_point_within_reach(seed, far, reach):
    """Brute force: every point within `reach` of a static particle lies in a marked cell,
    near the origin and far from it (float32 rounding), down to a hair inside the reach."""
    rng = np.random.default_rng(seed)
    static_x = (far + rng.uniform(-0.2, 0.2, (60, 3))).astype(np.float32)
    marks, marks_f, marks_i = near_static_marks(static_x, reach)
    assert 1.0 / marks_f[0] >= reach
    d = rng.normal(size=(600, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = np.concatenate([rng.uniform(0, 1, 300), 1 - 10.0 ** -rng.uniform(3, 7, 300)])
    q = (static_x[rng.integers(0, 60, 600)] + d * (u * reach)[:, None]).astype(np.float32)
    near = np.linalg.norm(q[:, None, :].astype(np.float64) - static_x[None], axis=2).min(1)
    q = q[near < reach]
    cells = np.floor(q * marks_f[0]).astype(np.int64)
    assert all(marked(marks, hash_cell(*c, marks_i[0])) for c in cells)
