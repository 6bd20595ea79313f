"""Bodies and fluid never leave the world silently (issue 14, engine/bounds.py): whatever gets
outside the world's bounds is a `left_world` event (once per crossing) or, with
on_leave_world="error", an EntityLeftWorldError naming it, in the frame it happened."""
import numpy as np
import pytest

from hetflow.bounds import world_bounds_m
from hetflow.errors import EntityLeftWorldError, ParameterError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.scenes.fluid import lattice_block
from hetflow.world import World

S_M = 0.02  # fluid spacing
H_M = FluidMaterial.water(S_M, 0.1).smoothing_length_m
BOX = ((0.0, 0.0, 0.0), (0.3, 0.3, 0.3))


def falling_world(on_leave="event", backend="cpu"):
    """A body over a wall-less container (rigid_walls off, no static): it falls out."""
    box = BoxContainer(*BOX, rigid_walls=False, on_leave_world=on_leave)
    world = World(WorldParams(FluidMaterial.water(S_M, 0.1), box), backend=backend)
    body = world.add_body(box_shape((2, 2, 2), 0.01), (0.15, 0.05, 0.15))
    return world, body


def moved_world(on_leave="event"):
    """Two fluid blocks and no systems: positions move only when the test writes them."""
    box = BoxContainer(*BOX, on_leave_world=on_leave)
    world = World(WorldParams(FluidMaterial.water(S_M, 0.1), box), systems=[])
    a = world.add_fluid_block(lattice_block((0.05, 0.05, 0.05), (2, 2, 2), S_M))
    b = world.add_fluid_block(lattice_block((0.15, 0.05, 0.15), (2, 2, 2), S_M))
    return world, a, b


def put(world, pid, x):
    f = world.fluid
    row = int(np.flatnonzero(f.host("id") == pid)[0])
    f.host("x")[row] = x
    f["x"].written("cpu")


def test_default_bounds_are_the_container_pushed_out_by_h():
    lo, hi = world_bounds_m(WorldParams(FluidMaterial.water(S_M, 0.1), BoxContainer(*BOX)))
    assert np.allclose(lo, -H_M) and np.allclose(hi, 0.3 + H_M)


def test_a_body_falling_out_is_one_event_with_its_id_and_position():
    world, body = falling_world()
    assert world.events() == []
    lo_y = world_bounds_m(world.params)[0][1]
    seen, frame_out = [], None
    for _ in range(40):
        world.step()
        seen += [e for e in world.events() if e.kind == "left_world"]
        if frame_out is None and world.body_state(body)[0][1] < lo_y:
            frame_out = world.frame  # the first frame to end with the centre outside
    assert frame_out is not None, "the body should have fallen out of the container"
    assert len(seen) == 1, seen  # once per crossing, though it stays outside
    e = seen[0]
    assert (e.a, e.b, e.frame) == (body, None, frame_out)
    assert e.point_m[1] < lo_y
    assert world.outside_world()[0][:2] == (body, None)
    assert world.bounds_watch.left_count == 1


def test_error_mode_raises_in_the_crossing_frame_naming_the_body():
    world, body = falling_world()
    twin, _ = falling_world("error")
    world.events()
    frame_out = None
    while frame_out is None:
        world.step()
        frame_out = next((e.frame for e in world.events() if e.kind == "left_world"), None)
    with pytest.raises(EntityLeftWorldError, match=f"body {body} left the world") as err:
        for _ in range(frame_out + 1):
            twin.step()
    assert (err.value.entity, err.value.particle, err.value.frame) == (body, None, frame_out)
    assert twin.frame == frame_out
    assert err.value.position_m[1] < world_bounds_m(twin.params)[0][1]


def test_fluid_particles_leaving_returning_and_renumbered():
    world, a, b = moved_world()
    world.events()
    pid_b = world.entities[b].start + 3
    put(world, pid_b, (0.5, 0.1, 0.1))          # out through +x
    world.step()
    ev = [e for e in world.events() if e.kind == "left_world"]
    assert [(e.a, e.b) for e in ev] == [(b, pid_b)] and ev[0].point_m[0] == pytest.approx(0.5)
    world.step()
    assert world.events() == []                  # still out: nothing new
    world.despawn(a)                             # b's ids shift down by a's 8 particles
    world.step()
    assert world.events() == []                  # the same particle, not a new crossing
    pid_b -= 8
    [(ent, pid, x)] = world.outside_world()
    assert (ent, pid) == (b, pid_b) and np.allclose(x, (0.5, 0.1, 0.1))
    put(world, pid_b, (0.1, 0.1, 0.1))           # back inside, then out through -y
    world.step()
    assert world.events() == [] and world.outside_world() == []
    put(world, pid_b, (0.1, -0.5, 0.1))
    world.step()
    assert [(e.kind, e.a, e.b) for e in world.events()] == [("left_world", b, pid_b)]
    assert world.bounds_watch.left_count == 2


def test_not_finite_counts_as_outside():
    """(The state checks name a NaN first; the bounds test does not pass one as inside.)"""
    from hetflow.bounds import outside_rows
    x = np.array([[0.1, 0.1, 0.1], [np.nan, 0.1, 0.1], [0.1, np.inf, 0.1], [0.3, 0.3, 0.3]],
                 np.float32)
    assert outside_rows(x, np.zeros(3, np.float32), np.full(3, 0.3, np.float32)).tolist() == [1, 2]


def test_error_mode_names_the_fluid_particle():
    world, a, b = moved_world("error")
    put(world, 5, (0.1, 0.1, -0.2))
    with pytest.raises(EntityLeftWorldError, match=r"fluid particle 5 \(entity 0\)") as err:
        world.step()
    assert (err.value.entity, err.value.particle) == (a, 5)


def test_a_fast_particle_through_a_wall_is_reported():
    """Penalty walls stop particles at ordinary speeds; one shot at 150 m/s runs past the
    face by more than h before they turn it round: reported, though it comes back."""
    box = BoxContainer(*BOX)
    world = World(WorldParams(FluidMaterial.water(S_M, 0.1), box,
                              SolverParams(gravity_m_s2=(0, 0, 0), max_substeps=4000)))
    world.add_fluid_block(np.array([[0.15, 0.15, 0.15]]), velocities_m_s=[[150.0, 0, 0]])
    world.events()
    out = []
    for _ in range(3):
        world.step()
        out += [e for e in world.events() if e.kind == "left_world"]
    assert [e.b for e in out] == [0]
    x = np.array(out[0].point_m)
    assert ((x < -H_M) | (x > 0.3 + H_M)).any()  # past a face by more than h


def test_explicit_bounds_and_bad_options():
    box = BoxContainer(*BOX, world_min_m=(-1, -1, -1), world_max_m=(2, 2, 2))
    lo, hi = world_bounds_m(WorldParams(FluidMaterial.water(S_M, 0.1), box))
    assert lo.tolist() == [-1, -1, -1] and hi.tolist() == [2, 2, 2]
    for bad in (dict(world_min_m=(0, 0, 0)), dict(world_min_m=(1, 1, 1), world_max_m=(0, 2, 2)),
                dict(on_leave_world="despawn"), dict(on_leave_world=None),
                dict(world_min_m=(0, 0, np.nan), world_max_m=(1, 1, 1))):
        with pytest.raises(ParameterError):
            BoxContainer(*BOX, **bad)
