"""Contact impulses on events (issue 15): the impulse reported for a pair changes each
body's momentum by exactly that impulse (no fluid, no gravity: the contact is the only
force), the two sides are equal and opposite, and the began/ended events carry the frame's
impulse."""
import numpy as np
import pytest

from hetflow.errors import ParameterError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.scenes.rigid import plate
from hetflow.world import World

R_M = 0.01
V0 = 0.3
FRAMES = 40
# |delta p - J| / |J|. Body velocities are float32: each substep's v += dt F / m rounds by
# <= 6e-8 |v|, and the DEM sums particle and body forces in float32 (~1e-7 each); over the
# substeps a contact lasts (< 100 here) that is <~1e-5 of m |v| ~ |J| / 2. Measured: <= 1.2e-7
# on these three runs.
IMPULSE_RTOL = 1e-5
MIN_IMPULSE_FRACTION = 0.5  # |J| > this * m V0: a real collision was measured


def world():
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.4, 0.4, 0.4)),
                         SolverParams(gravity_m_s2=(0, 0, 0), frame_dt_s=1 / 120))
    return World(params)


def momentum(w, e):
    b = w.tables["body"]
    row = w._entity(e, "body").start
    return float(b.host("mass_kg")[row]) * w.body_state(e)[2]


def run(w, frames=FRAMES):
    """Frames with the impulses of each frame summed per pair, and the events."""
    total, events = {}, []
    w.track_events()
    for _ in range(frames):
        w.step()
        frame_j = w.contact_impulses()
        new = w.events()
        for ev in new:
            if ev.kind.startswith("contact"):
                assert ev.impulse_n_s == frame_j.get((ev.a, ev.b), (0.0, 0.0, 0.0))
        events += new
        for pair, j in frame_j.items():
            total[pair] = total.get(pair, 0.0) + np.array(j)
    return total, events


def assert_impulse_is_momentum_change(j, dp):
    assert np.linalg.norm(dp - j) <= IMPULSE_RTOL * np.linalg.norm(j), (dp, j)


def test_body_body_impulse_is_each_bodys_momentum_change():
    w = world()
    shape = box_shape((2, 2, 2), R_M)
    # off-centre (torque, a tangential slip: friction acts) and unequal masses
    a = w.add_body(shape, (0.15, 0.2, 0.2), velocity_m_s=(V0, 0.05, 0), density_kg_m3=500.0)
    b = w.add_body(shape, (0.25, 0.2 + 1.2 * R_M, 0.2), velocity_m_s=(-V0, 0, 0.02))
    p0 = momentum(w, a), momentum(w, b)
    total, events = run(w)
    assert set(total) == {(a, b)}
    j = total[(a, b)]
    assert np.linalg.norm(j) > MIN_IMPULSE_FRACTION * np.linalg.norm(p0[0])
    dp_a, dp_b = momentum(w, a) - p0[0], momentum(w, b) - p0[1]
    assert_impulse_is_momentum_change(j, dp_a)
    assert_impulse_is_momentum_change(-j, dp_b)   # the other side: equal and opposite
    kinds = [(e.kind, e.a, e.b) for e in events]
    assert kinds == [("contact_began", a, b), ("contact_ended", a, b)]
    assert w.body_state(b)[2][0] > w.body_state(a)[2][0]  # they bounced apart


def test_body_static_impulse_is_the_bodys_momentum_change():
    w = world()
    floor = w.add_static(plate((0.1, 0.1), (0.3, 0.3), 2 * R_M, 0.05), R_M)
    body = w.add_body(box_shape((2, 2, 2), R_M), (0.2, 0.1, 0.2),
                      velocity_m_s=(0.1, -V0, 0.0), angular_velocity_rad_s=(0, 0, 2.0))
    p0 = momentum(w, body)
    total, events = run(w)
    assert set(total) == {(body, floor)}
    j = total[(body, floor)]
    assert j[1] > MIN_IMPULSE_FRACTION * abs(p0[1])  # pushed up by the floor
    assert_impulse_is_momentum_change(j, momentum(w, body) - p0)
    assert [(e.kind, e.a, e.b) for e in events] == [("contact_began", body, floor),
                                                    ("contact_ended", body, floor)]


def test_impulses_off_and_a_changed_mind_are_explicit():
    w = world()
    w.add_body(box_shape((2, 2, 2), R_M), (0.2, 0.2, 0.2))
    w.track_events(impulses=False)
    own = w.own_hooks()  # the world's own (Model upkeep, diagnostics)
    assert [h for h in w.loop.post_substep if h not in own] == []  # no meter to pay for
    with pytest.raises(ParameterError, match="impulses=False"):
        w.contact_impulses()
    with pytest.raises(ParameterError, match="tracked already"):
        w.track_events(impulses=True)
    with pytest.raises(ParameterError, match="True or False"):
        w.track_events(impulses="yes")


FORCE_RTOL = 1e-5  # meter vs DEM per body: float32 particle sums in the DEM (~1e-7 each)


@pytest.mark.parametrize("backend", ["cpu", "cuda"])
def test_meter_forces_are_the_dem_forces_on_each_body(backend):
    """One substep with two overlapping boxes, one of them also on a static plate: per body,
    the meter's pair forces add up to the DEM's rigid_particle.force sum (CPU and CUDA)."""
    from hetflow.contact_impulse import substep_forces
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.4, 0.4, 0.4)),
                         SolverParams(gravity_m_s2=(0, 0, 0), frame_dt_s=1 / 120))
    w = World(params, backend=backend)
    floor = w.add_static(plate((0.1, 0.1), (0.3, 0.3), 2 * R_M, 0.05), R_M)
    shape = box_shape((2, 2, 2), R_M)
    a = w.add_body(shape, (0.2, 0.05 + 1.8 * R_M, 0.2), velocity_m_s=(0.1, -0.2, 0))
    b = w.add_body(shape, (0.2 + 3.6 * R_M, 0.05 + 3.2 * R_M, 0.2), velocity_m_s=(-0.2, 0, 0))
    dt = w.loop.stable_dt(0.0)
    w.substep(dt)
    pairs = substep_forces(w, dt)
    assert set(pairs) == {(a, floor), (a, b)}
    rp = w.tables["rigid_particle"]
    force, owner = rp["force"].on("cpu").astype(np.float64), rp["body"].on("cpu")
    ents = w.tables["body"].host("entity")
    for e in (a, b):
        dem_sum = force[ents[owner] == e].sum(0)
        meter = sum((f if p[0] == e else -f) for p, f in pairs.items() if e in p)
        scale = np.linalg.norm(dem_sum)
        assert scale > 0 and np.linalg.norm(meter - dem_sum) <= FORCE_RTOL * scale, \
            (e, meter, dem_sum)
