"""Rigid bodies: a dropped box comes to rest without sinking or gaining energy, a stack of
three stays up, exact free fall, torque-free rotation, the per-body reduction and transform,
determinism, and typed errors for bad input."""
import hashlib
import math

import numpy as np
import pytest

from hetflow.errors import NonFiniteStateError, ParameterError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import (box_shape, cluster_shape, make_shape, quat_about, quat_matrix,
                           teapot_shape)
from hetflow.scenes import make
from hetflow.systems.reduce import segment_sums
from hetflow.world import World

ENERGY_RTOL = 1e-3       # KE + PE may never exceed its initial value by more than this
REST_SPEED_M_S = 0.01    # "at rest"
FREE_FALL_RTOL = 1e-5    # float32 state
STACK_DRIFT_M = 0.015    # each box's centre stays this close to where it started
QUAT_NORM_TOL = 1e-5


def energy(world):
    b = world.tables["body"]
    m, v, w = b.host("mass_kg").astype(float), b.host("v").astype(float), b.host("w").astype(float)
    y = b.host("x")[:, 1].astype(float)
    g = -world.params.solver.gravity_m_s2[1]
    ke = 0.5 * m * (v * v).sum(1)
    rot = 0.0
    for i in range(len(b)):
        R = quat_matrix(b.host("q")[i])
        inertia = R @ b.host("inertia_body")[i].astype(float) @ R.T
        rot += 0.5 * w[i] @ inertia @ w[i]
    return float((ke + m * g * y).sum() + rot)


def test_box_dropped_on_floor_comes_to_rest_without_sinking_or_gaining_energy():
    world = make("box-drop", height_m=0.15)
    info = world.scene_info
    e0 = energy(world)
    highest = e0
    for _ in range(80):
        world.step()
        highest = max(highest, energy(world))
    assert highest <= e0 * (1 + ENERGY_RTOL)
    x, q, v, w = world.body_state(int(world.tables["body"].host("entity")[0]))
    assert np.linalg.norm(v) < REST_SPEED_M_S and np.linalg.norm(w) < 10 * REST_SPEED_M_S / 0.04
    # resting on the floor: its lowest particles in the floor lattice's pockets at most
    # (centre r*sqrt(2) above the floor's particle centres), never below
    lowest = world.tables["rigid_particle"].host("x")[:, 1].min()
    assert lowest >= info["floor_top_m"] * math.sqrt(2) - 0.1 * info["floor_top_m"]
    assert x[1] > info["half_height_m"]  # its centre is above the floor by its half height


def test_stack_of_three_boxes_stays_up():
    world = make("box-stack")
    start = world.tables["body"].host("x").copy()
    for _ in range(60):
        world.step()
    b = world.tables["body"]
    x = b.host("x")
    assert np.abs(x - start).max() < STACK_DRIFT_M
    assert (np.diff(x[:, 1]) > 0.9 * world.scene_info["side_m"]).all()  # still stacked
    assert np.linalg.norm(b.host("v"), axis=1).max() < REST_SPEED_M_S
    for q in b.host("q"):  # upright: rotated by less than 5 degrees
        assert 2 * math.degrees(math.acos(min(1.0, abs(float(q[0]))))) < 5


def empty_world(gravity=(0, -9.81, 0), frame_dt_s=1 / 60):
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.3, 0.3, 0.3), rigid_walls=False),
                         SolverParams(gravity_m_s2=gravity, frame_dt_s=frame_dt_s))
    return World(params)


def test_free_fall_matches_semi_implicit_euler_exactly():
    world = empty_world()
    x0, v0 = np.array([0.1, 2.0, 0.1]), np.array([0.3, 1.0, 0.0])
    world.add_body(cluster_shape(10, 0.01), x0, velocity_m_s=v0)
    g = np.array(world.params.solver.gravity_m_s2)
    dt, n = 5e-4, 400
    for _ in range(n):
        world.substep(dt)
    t = n * dt
    expect = x0 + v0 * t + 0.5 * g * t * t + 0.5 * g * t * dt
    # semi-implicit Euler: v_k = v0 + k g dt, x_n = x0 + dt sum_{k=1..n} v_k
    np.testing.assert_allclose(world.body_state(0)[0], expect, rtol=FREE_FALL_RTOL)
    np.testing.assert_allclose(world.body_state(0)[2], v0 + g * t, rtol=FREE_FALL_RTOL)


def test_torque_free_spin_keeps_unit_quaternion_and_angular_momentum():
    world = empty_world(gravity=(0, 0, 0))
    shape = box_shape((4, 2, 1), 0.01)  # three different principal moments
    w0 = np.array([0.5, 8.0, 0.3])
    world.add_body(shape, (0.1, 0.1, 0.1), velocity_m_s=(0, 0, 0), angular_velocity_rad_s=w0)
    def momentum():
        x, q, v, w = world.body_state(0)
        R = quat_matrix(q)
        return R @ world.tables["body"].host("inertia_body")[0].astype(float) @ R.T @ w
    l0 = momentum()
    for _ in range(2000):
        world.substep(2e-4)
    q = world.body_state(0)[1]
    assert abs(np.linalg.norm(q) - 1) < QUAT_NORM_TOL
    np.testing.assert_allclose(momentum(), l0, rtol=1e-3, atol=1e-3 * np.linalg.norm(l0))
    assert not np.allclose(world.body_state(0)[3], w0, rtol=1e-2)  # it precesses


def test_transform_and_segmented_reduction_match_references():
    world = make("box-stack")
    for _ in range(3):
        world.step()
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    first, count = b.host("first_particle"), b.host("particle_count")
    for i in range(len(b)):
        sl = slice(first[i], first[i] + count[i])
        R = quat_matrix(b.host("q")[i])
        # positions are those of the step's start; recompute from the last transform input
        arm = rp.host("x")[sl].astype(float) - rp.host("x")[sl].astype(float).mean(0)
        np.testing.assert_allclose(arm, rp.host("offset")[sl].astype(float) @ R.T, atol=2e-4)
    f = segment_sums(rp.host("force"), first, count)
    np.testing.assert_allclose(b.host("force"), f, rtol=1e-5, atol=1e-5 * np.abs(f).max())
    arms = [rp.host("x")[s:s + c].astype(float) - rp.host("x")[s:s + c].astype(float).mean(0)
            for s, c in zip(first, count)]
    tau = np.stack([np.cross(a, rp.host("force")[s:s + c]).sum(0)
                    for a, s, c in zip(arms, first, count)])
    np.testing.assert_allclose(b.host("torque"), tau, atol=1e-4 * max(np.abs(f).max(), 1e-9))


def state_hash(world):
    h = hashlib.sha256()
    for name in ("body", "rigid_particle", "fluid"):
        for key, col in sorted(world.tables[name].columns.items()):
            h.update(np.ascontiguousarray(col.host).tobytes())
    return h.hexdigest()


def test_cpu_runs_are_bit_identical():
    hashes = []
    for _ in range(2):
        world = make("box-stack")
        for _ in range(10):
            world.step()
        hashes.append(state_hash(world))
    assert hashes[0] == hashes[1]


def test_fluid_only_world_runs_only_fluid_systems():
    world = make("fluid-block", particles=512)
    names = [s.name for s in world.scheduler.systems]
    assert names == ["sort_fluid", "sph_density", "sph_forces", "integrate_fluid"]
    assert world.dt_bounds == [] and world.stats_providers == []


def test_teapot_shape_has_76_particles():
    shape = teapot_shape(0.006)
    assert shape.count == 76 and shape.radius_m == pytest.approx(0.006)
    assert abs(shape.offsets_m.astype(float).mean(0)).max() < 1e-6
    assert np.linalg.eigvalsh(shape.inertia_m5).min() > 0


# --- bad input ----------------------------------------------------------------------------
def test_shape_with_no_particles_is_rejected():
    with pytest.raises(ParameterError, match="N>0"):
        make_shape(np.zeros((0, 3)), 0.01)
    with pytest.raises(ParameterError, match="radius"):
        make_shape([[0, 0, 0]], 0.0)
    with pytest.raises(ParameterError):
        box_shape((0, 1, 1), 0.01)


@pytest.mark.parametrize("density", [0.0, -5.0, float("nan"), float("inf")])
def test_non_positive_density_is_rejected(density):
    world = empty_world()
    with pytest.raises(ParameterError, match="density"):
        world.add_body(box_shape((2, 2, 2), 0.01), (0.1, 0.1, 0.1), density_kg_m3=density)
    assert len(world.tables["body"]) == 0


@pytest.mark.parametrize("q", [(1, 1, 0, 0), (0, 0, 0, 0), (0.9, 0, 0, 0), (1, 0, 0)])
def test_non_unit_quaternion_is_rejected(q):
    with pytest.raises(ParameterError, match="quaternion"):
        empty_world().add_body(box_shape((2, 2, 2), 0.01), (0.1, 0.1, 0.1), orientation=q)


@pytest.mark.parametrize("kw", [dict(position_m=(np.nan, 0, 0)),
                                dict(position_m=(0, np.inf, 0)),
                                dict(position_m=(0, 0, 0), velocity_m_s=(0, np.nan, 0)),
                                dict(position_m=(0, 0, 0), orientation=(np.nan, 0, 0, 0))])
def test_non_finite_pose_is_rejected(kw):
    with pytest.raises(NonFiniteStateError):
        empty_world().add_body(box_shape((2, 2, 2), 0.01), **kw)


def test_bad_static_input_is_rejected():
    world = empty_world()
    with pytest.raises(ParameterError):
        world.add_static(np.zeros((0, 3)), 0.01)
    with pytest.raises(ParameterError, match="radius"):
        world.add_static(np.zeros((4, 3)), -0.01)
    with pytest.raises(NonFiniteStateError):
        world.add_static([[0, 0, 0], [np.nan, 0, 0]], 0.01)
    with pytest.raises(ParameterError, match="shape index"):
        world.add_body(3, (0, 0, 0))


def test_non_finite_body_state_is_reported_in_the_frame_it_happens():
    world = empty_world()
    world.add_body(box_shape((2, 2, 2), 0.01), (0.1, 0.1, 0.1))
    world.step()
    world.tables["body"]["v"].host[0, 1] = np.nan
    with pytest.raises(NonFiniteStateError) as err:
        world.step()
    assert err.value.entity == 0


def test_rotation_helpers_agree():
    q = quat_about((0, 0, 1), math.pi / 2)
    np.testing.assert_allclose(quat_matrix(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
