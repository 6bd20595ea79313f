"""BoxContainer.rigid_walls: the container faces hold rigid bodies (each body particle meets a
face as a rigid-static DEM contact along the face's normal, systems/dem.py wall_at). A box
dropped on the floor face rests at the height the contact springs predict, one thrown at a
side face comes back, bodies fall through only when the option is off (on by default), and the
CUDA path (simulator in CI) matches the CPU."""
import math

import numpy as np
import pytest

from hetflow.errors import ParameterError
from hetflow.params import BoxContainer, FluidMaterial
from hetflow.rigid import box_shape, contact_dt_bound
from hetflow.scenes.rigid import BOX_COUNTS, BOX_RADIUS_M, _rigid_world, box_dem
from hetflow.schema import BODY_S

R = BOX_RADIUS_M
STIFFNESS_N_M = 1e4      # box_dem's rigid-static spring
REST_TOL_M = 0.02 * R    # resting height vs the spring balance
REST_SPEED_M_S = 0.01
POSE_ATOL_M = 1e-5       # CUDA vs CPU body positions after the substeps
VEL_ATOL_M_S = 1e-4


def walled(backend="cpu", rigid_walls=True, position_m=(0.15, 0.1, 0.15),
           velocity_m_s=(0.0, 0.0, 0.0)):
    box = BoxContainer((0.0, 0.0, 0.0), (0.3, 0.4, 0.3), rigid_walls=rigid_walls)
    # no fluid: a coarse fluid grid (cell h = 0.1 m) keeps the simulator's sort cheap
    w = _rigid_world(box, box_dem(), backend, fluid=FluidMaterial.water(0.05, 0.1))
    w.add_body(box_shape(BOX_COUNTS, R), position_m, velocity_m_s=velocity_m_s)
    return w


def state(w):
    return w.body_state(int(w.tables["body"].host("entity")[0]))


def test_box_rests_on_the_floor_face_at_the_spring_balance():
    w = walled()
    for _ in range(60):  # 1 s
        w.step()
    x, _, v, _ = state(w)
    m = float(w.tables["body"].host("mass_kg")[0])
    bottom = BOX_COUNTS[0] * BOX_COUNTS[2]  # particles on the floor
    sink = m * 9.81 / (bottom * STIFFNESS_N_M)
    # bottom particle centres 3R below the centre, each R - sink above the face
    assert x[1] == pytest.approx(4 * R - sink, abs=REST_TOL_M)
    assert np.linalg.norm(v) < REST_SPEED_M_S


def test_box_thrown_at_a_side_face_comes_back():
    w = walled(position_m=(0.2, 0.25, 0.15), velocity_m_s=(1.0, 0.0, 0.0))
    rebound, furthest = 0.0, 0.0
    for _ in range(10):  # 1/6 s: reaches x = 0.3 - 4R after ~0.06 s, still in the air
        w.step()
        x, _, v, _ = state(w)
        rebound, furthest = min(rebound, v[0]), max(furthest, x[0])
    # back out at ~e = exp(-pi zeta / sqrt(1 - zeta^2)) = 0.16 of 1 m/s (box_dem, zeta 0.5)
    assert rebound < -0.1
    assert furthest < 0.3 - 3 * R  # never through the face


def test_faces_hold_bodies_by_default():
    assert BoxContainer().rigid_walls is True  # issue 14: bodies never leave silently


def test_faces_hold_no_bodies_when_turned_off():
    w = walled(rigid_walls=False)
    for _ in range(30):
        w.step()
    assert state(w)[0][1] < 0.0  # fell through the floor face


def test_a_body_thrown_hard_at_a_face_stays_in_the_box():
    """A body at 5 m/s (its particle radius crossed in 2 ms) into the floor face: the face
    acts on every particle centre short of R past it, from any depth, so it comes back."""
    w = walled(position_m=(0.15, 0.2, 0.15), velocity_m_s=(0.0, -5.0, 0.0))
    lowest = 1.0
    for _ in range(30):  # 0.5 s
        w.step()
        lowest = min(lowest, state(w)[0][1])
    x = state(w)[0]
    assert lowest > 0.0 and np.all(x > 0.0) and np.all(x < (0.3, 0.4, 0.3))


def test_broad_phase_flags_bodies_at_the_faces():
    near, far = walled(position_m=(0.15, 0.045, 0.15)), walled(position_m=(0.15, 0.2, 0.15))
    off = walled(rigid_walls=False, position_m=(0.15, 0.045, 0.15))
    flags = {}
    for name, w in (("near", near), ("far", far), ("off", off)):
        w.substep(w.loop.stable_dt(0.0) * 0.5)
        flags[name] = int(w.tables["body"].host("flags")[0])
    assert flags["near"] & BODY_S and not flags["far"] & BODY_S and not flags["off"] & BODY_S


def test_faces_bound_the_substep_like_static_particles():
    """The face contacts are rigid-static contacts: they bound the substep as such."""
    held, free = walled(), walled(rigid_walls=False)
    assert math.isinf(free.rigid.dt_bound_s[0])  # one body, nothing to touch
    c, m_p = held.rigid.dem.rigid_static, float(held.tables["body"].host("mass_kg")[0]) / 64
    want = contact_dt_bound(c.stiffness_n_m, c.damping_n_s_m, m_p,
                            held.rigid.dem.steps_per_contact)
    assert held.rigid.dt_bound_s[0] == pytest.approx(want)


def test_rigid_walls_must_be_a_bool():
    with pytest.raises(ParameterError, match="rigid_walls"):
        BoxContainer(rigid_walls=1)


def test_cuda_matches_cpu_at_the_faces():
    out = {}
    for backend in ("cpu", "cuda"):
        # starts 3 mm into the +x face (its outer particles' centres 7 mm from it, R = 10 mm)
        w = walled(backend, position_m=(0.263, 0.045, 0.15), velocity_m_s=(0.1, -0.2, 0.0))
        dt = w.loop.stable_dt(0.5) * 0.5
        for _ in range(4):  # in contact with the face throughout (v_x turns at the second)
            w.substep(dt)
        out[backend] = state(w)
    np.testing.assert_allclose(out["cuda"][0], out["cpu"][0], rtol=0, atol=POSE_ATOL_M)
    np.testing.assert_allclose(out["cuda"][2], out["cpu"][2], rtol=0, atol=VEL_ATOL_M_S)
    assert out["cpu"][2][0] < 0.0  # the side face sent it back within these substeps


@pytest.mark.parametrize("many", [False, True])
def test_a_body_placed_outside_faces_that_hold_bodies_is_refused(many):
    """A body whose particles reach outside a container whose faces hold bodies would be
    thrown in by the wall contacts (or held out): add_body and add_bodies refuse it, naming
    the particle and the box, and add nothing; with rigid_walls off it is placed."""
    w = walled()
    shape = box_shape(BOX_COUNTS, R)
    before = len(w.tables["body"]), len(w.tables["rigid_particle"])
    outside = (0.15, 0.4 - 0.5 * R, 0.15)  # centre inside, top particles past the ceiling
    add = (lambda: w.add_bodies(shape, [(0.15, 0.1, 0.15), outside])) if many else \
        (lambda: w.add_body(shape, outside))
    with pytest.raises(ParameterError, match=r"outside the container .*rigid_walls=True"):
        add()
    assert (len(w.tables["body"]), len(w.tables["rigid_particle"])) == before
    free = walled(rigid_walls=False)
    free.add_body(shape, outside)
    assert len(free.tables["body"]) == 2
