"""A kinematic body is infinite mass to the DEM damper (issue 15): a pair with a kinematic
paddle damps with m_eff = the dynamic body's mass (h_over_m = dt/2 * 1/m_dynamic), on the
CPU and on CUDA (simulator), and a ball bouncing off a moving paddle rebounds exactly as
off static matter with the same contact law."""
import math

import numpy as np
import pytest

from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import ContactParams, DemParams, make_shape
from hetflow.systems.dem import K_RR, contact_force
from hetflow.world import World

R_M, RHO, K_N_M, V0 = 0.01, 1000.0, 1.0e4, 0.1
ZETA = 0.3            # damping ratio against m_eff = m (strong, so the damper's mass shows)
STEPS_PER_CONTACT = 12  # coarse: the half-step damper (h_over_m) changes e by several %
FORCE_RTOL_CPU = 0.0  # the same float32 arithmetic as the kernel: bit-equal
FORCE_RTOL_SIM = 1e-6  # the simulator evaluates the device functions in numpy float32
# e off the paddle vs off static matter: measured 1.3e-4 apart (float32 positions round
# differently); the old damper (paddle as its own mass, m_eff = m/2) was 7.4e-3 apart.
E_MATCH_TOL = 1e-3


def ball_mass_kg():
    return RHO * (2 * R_M) ** 3


def contact_law():
    m = ball_mass_kg()
    return ContactParams(K_N_M, 2 * ZETA * math.sqrt(K_N_M * m))


def world(backend="cpu"):
    c = contact_law()
    dem = DemParams(rigid_rigid=c, rigid_static=c, steps_per_contact=STEPS_PER_CONTACT)
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.2, 0.2, 0.2)),
                         SolverParams(gravity_m_s2=(0, 0, 0), frame_dt_s=1 / 240))
    return World(params, dem=dem, backend=backend)


def sphere():
    return make_shape([[0.0, 0.0, 0.0]], R_M, "sphere")


def ball_and_paddle(backend="cpu", gap_m=0.5 * R_M, paddle_v=-V0):
    """A resting ball (row 0) and a kinematic paddle sphere of the same mass moving at it."""
    w = world(backend)
    ball = w.add_body(sphere(), (0.1, 0.1, 0.1))
    paddle = w.add_body(sphere(), (0.1 + 2 * R_M + gap_m, 0.1, 0.1))
    w.set_kinematic(paddle)
    w.set_body_velocity(paddle, (paddle_v, 0.0, 0.0))
    return w, ball, paddle


def expected_force(w, ball, paddle, h_over_m):
    xa, _, va, _ = (np.float32(c) for c in w.body_state(ball))
    xb, _, vb, _ = (np.float32(c) for c in w.body_state(paddle))
    d, dv = (xa - xb).astype(np.float32), (vb - va).astype(np.float32)
    return np.array(contact_force(*d, *dv, np.float32(2 * R_M), w.rigid.packed, K_RR,
                                  np.float32(h_over_m)))


@pytest.mark.parametrize("backend,rtol", [("cpu", FORCE_RTOL_CPU), ("cuda", FORCE_RTOL_SIM)])
def test_damper_uses_the_dynamic_mass_against_a_kinematic_paddle(backend, rtol):
    w, ball, paddle = ball_and_paddle(backend, gap_m=-0.3 * R_M)  # overlapping, closing
    dt = w.loop.stable_dt(0.0) * 0.5
    half_dt = np.float32(0.5 * dt)
    inv_m = np.float32(1.0) / np.float32(w.tables["body"].host("mass_kg")[0])
    right = expected_force(w, ball, paddle, half_dt * inv_m)            # m_eff = m_ball
    wrong = expected_force(w, ball, paddle, half_dt * (inv_m + inv_m))  # paddle's own mass
    w.substep(dt)
    # both devices take 0.5 * step[S_DT] (float32 dt): half_dt's float32 value
    got = w.tables["rigid_particle"]["force"].on("cpu")[0]
    scale = np.abs(right).max()
    assert np.abs(got - right).max() <= rtol * scale, (got, right)
    assert np.abs(wrong - right).max() > 100 * max(rtol, 1e-7) * scale  # the test can tell


def restitution(w, ball, obstacle_x_m, obstacle_v, dt):
    """Substeps until the ball has touched its obstacle and left it (centre distance back
    above 2 R); e = -(relative velocity after / before). obstacle_x_m(): its x now."""
    v_before, touched = w.body_state(ball)[2][0] - obstacle_v, False
    for _ in range(4000):
        w.substep(dt)
        gap = abs(obstacle_x_m() - w.body_state(ball)[0][0]) - 2 * R_M
        touched = touched or gap < 0
        if touched and gap > 0:
            return -(w.body_state(ball)[2][0] - obstacle_v) / v_before
    raise AssertionError("the ball never left its obstacle")


def test_ball_rebounds_off_a_kinematic_paddle_as_off_static_matter():
    paddle_world, ball, paddle = ball_and_paddle()
    dt = paddle_world.loop.stable_dt(0.0)
    e_paddle = restitution(paddle_world, ball, lambda: paddle_world.body_state(paddle)[0][0],
                           -V0, dt)
    assert paddle_world.body_state(paddle)[2][0] == pytest.approx(-V0)  # never pushed back
    static_world = world()
    ball_s = static_world.add_body(sphere(), (0.1, 0.1, 0.1), velocity_m_s=(V0, 0, 0))
    static_world.add_static([[0.1 + 2.5 * R_M, 0.1, 0.1]], R_M)
    e_static = restitution(static_world, ball_s, lambda: 0.1 + 2.5 * R_M, 0.0, dt)
    assert 0.2 < e_static < 0.9  # a damped bounce happened
    assert abs(e_paddle - e_static) < E_MATCH_TOL, (e_paddle, e_static)
