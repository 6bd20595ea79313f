"""Events (issue 15): each fires once per crossing, and the stream equals the transitions
of an independent all-pairs reference evaluated after every frame."""
import numpy as np

from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.scenes.fluid import lattice_block
from hetflow.scenes.rigid import plate
from hetflow.world import World

R_M = 0.01
S_M = 0.02


def world_with_plate_and_water():
    mat = FluidMaterial.water(S_M, 0.1)
    world = World(WorldParams(mat, BoxContainer((0, 0, 0), (0.3, 0.3, 0.3)),
                              SolverParams(gravity_m_s2=(0, 0, 0))))
    world.add_fluid_block(lattice_block((0.2, 0.0, 0.2), (3, 2, 3), S_M))
    plate_id = world.add_static(plate((0.02, 0.02), (0.12, 0.12), 2 * R_M, 0.01), R_M)
    shape = box_shape((2, 2, 2), R_M)
    a = world.add_body(shape, (0.06, 0.1, 0.06))
    b = world.add_body(shape, (0.06 + 4 * R_M + 0.004, 0.1, 0.06))
    for e in (a, b):
        world.set_kinematic(e)
    return world, plate_id, a, b


def reference_state(world):
    """All particle pairs by brute force: touching (a, b) pairs and wet bodies."""
    from hetflow.events import particle_world_positions
    b, st, f = world.tables["body"], world.tables["static_particle"], world.fluid
    px, owner = particle_world_positions(world), b.host("entity")[world.tables[
        "rigid_particle"].host("body")]
    pr = b.host("radius_m")[world.tables["rigid_particle"].host("body")].astype(float)
    pairs, wet = set(), set()
    for pts, rad, ent in ((px, pr, owner),
                          (st.host("x").astype(float), st.host("radius_m").astype(float),
                           st.host("entity"))):
        d = np.sqrt(((px[:, None] - pts[None]) ** 2).sum(-1)) < pr[:, None] + rad[None]
        for i, j in zip(*np.nonzero(d)):
            if owner[i] < ent[j] or pts is not px:
                if owner[i] != ent[j]:
                    pairs.add((int(owner[i]), int(ent[j])))
    fx = f.host("x").astype(float)
    d = np.sqrt(((px[:, None] - fx[None]) ** 2).sum(-1)) < pr[:, None] + world.rigid.fluid_radius_m
    wet = {int(owner[i]) for i in np.nonzero(d.any(1))[0]}
    return pairs, wet


def test_each_event_fires_once_per_crossing():
    world, plate_id, a, b = world_with_plate_and_water()
    assert world.events() == []
    # b sideways into a and away; a down onto the plate, held, up again; b into the water
    # and out above it
    xa, xb = world.body_state(a)[0], world.body_state(b)[0]
    path_a = [0.1] * 10 + [0.08, 0.06, 0.04, 0.03, 0.03, 0.03, 0.05, 0.07] + [0.1] * 10
    path_b = [(xb[0] - 0.002 * k, xb[1], xb[2]) for k in range(6)] + \
        [(xb[0] - 0.002 * (8 - k), xb[1], xb[2]) for k in range(4)] + [xb] * 8 + \
        [(0.23, 0.08, 0.23), (0.23, 0.05, 0.23), (0.23, 0.03, 0.23), (0.23, 0.03, 0.23),
         (0.23, 0.06, 0.23), (0.2, 0.1, 0.23), (0.16, 0.14, 0.23), (0.12, 0.18, 0.23),
         (0.1, 0.2, 0.23), (0.1, 0.2, 0.23)]  # into the water, then up and away sideways
    log, prev = [], reference_state(world)
    for ya, pb in zip(path_a, path_b):
        world.move_kinematic(a, (xa[0], ya, xa[2]))
        world.move_kinematic(b, pb)
        world.step()
        now = reference_state(world)
        for pair in sorted(now[0] - prev[0]):
            log.append(("contact_began", *pair))
        for pair in sorted(prev[0] - now[0]):
            log.append(("contact_ended", *pair))
        log += [("entered_fluid", e) for e in sorted(now[1] - prev[1])]
        log += [("left_fluid", e) for e in sorted(prev[1] - now[1])]
        prev = now
    got = [(e.kind, e.a, e.b) if e.kind.startswith("contact") else (e.kind, e.a)
           for e in world.events()]
    assert got == log
    kinds = [g[0] for g in got]
    for pair in ((a, plate_id), (a, b)):
        assert got.count(("contact_began", *pair)) == 1, got
        assert got.count(("contact_ended", *pair)) == 1, got
    assert "entered_fluid" in kinds and "left_fluid" in kinds
    assert world.events() == []  # drained


def test_despawn_ends_its_contacts():
    world, plate_id, a, b = world_with_plate_and_water()
    world.move_kinematic(a, (0.06, 0.03, 0.06))
    world.step()
    world.events()  # starts tracking with a on the plate
    world.despawn(a)
    world.step()
    ended = [(e.kind, e.a, e.b) for e in world.events()]
    assert ended == [("contact_ended", a, plate_id)]


def test_contact_state_reads_the_tracked_state():
    world, plate_id, a, b = world_with_plate_and_water()
    world.move_kinematic(a, (0.06, 0.03, 0.06))
    world.move_kinematic(b, (0.23, 0.03, 0.23))
    world.step()
    touching, wet = world.contact_state()
    assert (a, plate_id) in touching and b in wet and wet[b][0] == 0
