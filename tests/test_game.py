"""The game-loop API (issue 15): scale-aware contact defaults, CFLError naming its bound,
tick's budget / cap / pause / time scale, interpolation, batched reads, kinematic bodies,
forces and impulses, spawn and despawn."""
import math

import numpy as np
import pytest

from hetflow.errors import CFLError, ParameterError
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import ContactParams, DemParams, box_shape, contact_dt_bound
from hetflow.scenes.fluid import lattice_block
from hetflow.scenes.rigid import plate
from hetflow.world import World

R_M = 0.01
IMPULSE_RTOL = 1e-6   # float32 velocity: m dv = J to float32 rounding


def empty_world(gravity=(0, -9.81, 0), **solver):
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.3, 0.3, 0.3), rigid_walls=False),
                         SolverParams(gravity_m_s2=gravity, **solver))
    return World(params)


def floor_world(**solver):
    """A static plate and two boxes resting on it, contact laws from the defaults."""
    world = empty_world(**solver)
    world.add_static(plate((0.0, 0.0), (0.3, 0.3), 2 * R_M, 0.0), R_M)
    shape = box_shape((2, 2, 2), R_M)
    a = world.add_body(shape, (0.1, 3 * R_M, 0.1), density_kg_m3=500.0)
    b = world.add_body(shape, (0.2, 3 * R_M, 0.2), density_kg_m3=500.0)
    return world, a, b


# --- scale-aware defaults -----------------------------------------------------------------
def test_default_contacts_scale_with_the_particles_and_do_not_bind_the_substep():
    world, a, b = floor_world()
    fluid_dt = min(bound[1] for bound in world.loop.fluid_bounds(0.0))
    assert world.dem_auto
    assert world.rigid.dt_bound_s[0] >= fluid_dt  # contacts never need more substeps
    m_p = 500.0 * (2 * R_M) ** 3
    c = world.rigid.dem.rigid_static
    assert c.stiffness_n_m == pytest.approx(m_p * (math.pi / (20.0 * fluid_dt)) ** 2)
    report = world.step()
    assert report.substeps == math.ceil(world.params.solver.frame_dt_s / fluid_dt - 1e-9)


def test_for_scale_reproduces_the_paper_recipe():
    m_f, m_p, dt = 1e-3, 4e-4, 2e-4
    d = DemParams.for_scale(m_f, m_p, dt, contact_steps=10.5)
    k = m_p * (math.pi / (10.5 * dt)) ** 2
    assert d.rigid_static == ContactParams(k, 2 * 0.3 * math.sqrt(k * m_p), 0.4,
                                           2 * 0.3 * math.sqrt(k * m_p))
    k_fr = m_f * m_p / (m_f + m_p) * (math.pi / (10.5 * dt)) ** 2
    assert d.fluid_rigid == ContactParams(k_fr, 2 * 0.2 * math.sqrt(k_fr * m_f))


def test_custom_fluid_scene_with_default_parameters_runs():
    """The issue's report: tank, fluid block and bodies from code, no tuning."""
    s = 0.02
    mat = FluidMaterial.water(s, 0.1)
    world = World(WorldParams(mat, BoxContainer((0, 0, 0), (0.2, 0.3, 0.2)), SolverParams()))
    world.add_fluid_block(lattice_block((0.04, 0.0, 0.04), (4, 3, 4), s))
    world.add_body(box_shape((2, 2, 2), 0.5 * s), (0.1, 0.12, 0.1), density_kg_m3=700.0)
    report = world.step()
    assert report.substeps <= world.params.solver.max_substeps
    assert world.rigid.dt_bound_s[1] >= 0.99 * world.loop.stable_dt(0.0)


def test_cfl_error_names_the_binding_bound_and_the_fix():
    world = empty_world(max_substeps=4)
    world.add_static(plate((0.0, 0.0), (0.1, 0.1), 2 * R_M, 0.0), R_M)
    stiff = ContactParams(1e7, 0.0)
    world.rigid.dem = DemParams(rigid_static=stiff, rigid_rigid=stiff)
    world.dem_auto = False
    world.add_body(box_shape((2, 2, 2), R_M), (0.05, 3 * R_M, 0.05), density_kg_m3=500.0)
    with pytest.raises(CFLError, match="contact rigid-static bound binds") as info:
        world.step()
    err = info.value
    assert err.bound == "contact rigid-static" and err.substeps > 4
    k_max = float(str(err).split("stiffness_n_m <= ")[1].split(" ")[0])
    m_p = 500.0 * (2 * R_M) ** 3
    want = world.params.solver.frame_dt_s / 4
    assert contact_dt_bound(k_max, 0.0, m_p, 20.0) == pytest.approx(want, rel=1e-3)


def test_cfl_error_names_the_fluid_bound():
    mat = FluidMaterial.water(0.01, 0.1)
    world = World(WorldParams(mat, BoxContainer((0, 0, 0), (1, 1, 1)),
                              SolverParams(max_substeps=1)))
    world.add_fluid_block([[0.5, 0.5, 0.5]])
    with pytest.raises(CFLError, match="bound binds: FluidMaterial.stiffness_m2_s2 <= "):
        world.step()


# --- tick ---------------------------------------------------------------------------------
class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def ticking_world(frame_cost_s, **solver):
    """A world whose frames cost frame_cost_s of (fake) wall time and do no physics."""
    world = empty_world(**solver)
    clock = world.loop.clock = FakeClock()

    def step():
        clock.t += frame_cost_s
        world.frame += 1
    world.loop.step = step
    return world, clock


def test_tick_never_runs_past_its_budget_and_counts_what_it_drops():
    world, clock = ticking_world(0.004, frame_dt_s=0.01, max_catch_up_frames=10)
    with pytest.warns(RuntimeWarning, match="budget"):
        alpha = world.tick(0.105, budget_ms=10.0)  # 10 frames due, 2.5 fit
    t = world.loop.last_tick
    assert t.wall_s <= 0.010 and t.frames == 2 and t.stopped_by == "budget"
    assert world.loop.dropped_frames == 8
    assert world.loop.dropped_budget_s == pytest.approx(0.08)
    assert alpha == pytest.approx(0.5) and 0 <= alpha < 1
    for budget in (0.5, 3.9, 4.0, 7.99, 12.0, 100.0):
        before = clock.t
        with _maybe_warn():
            world.tick(0.05, budget_ms=budget)
        assert (clock.t - before) * 1e3 <= budget + 1e-9
        assert world.loop.last_tick.frames <= world.params.solver.max_catch_up_frames


class _maybe_warn:
    def __enter__(self):
        import warnings
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def test_min_frames_keeps_a_scene_slower_than_its_budget_moving():
    world, clock = ticking_world(0.004, frame_dt_s=0.01, max_catch_up_frames=10)
    with _maybe_warn():
        for _ in range(5):
            world.tick(0.02, budget_ms=1.0, min_frames=1)
            assert world.loop.last_tick.frames == 1
    assert world.frame == 5 and world.loop.dropped_frames == 5
    world.tick(0.0, budget_ms=1.0, min_frames=1)  # nothing due: nothing runs
    assert world.loop.last_tick.frames == 0
    with pytest.raises(ParameterError, match="min_frames"):
        world.tick(0.01, min_frames=2)


def test_tick_never_runs_past_the_catch_up_cap_and_alpha_stays_below_one():
    world, _ = ticking_world(0.0, frame_dt_s=0.01, max_catch_up_frames=3)
    rng = np.random.default_rng(1)
    with _maybe_warn():
        for _ in range(200):
            frame0 = world.frame
            alpha = world.tick(float(rng.uniform(0, 0.05)))
            assert world.frame - frame0 <= 3
            assert 0.0 <= alpha < 1.0
    assert world.loop.dropped_frames > 0


def test_pause_ignores_time_and_time_scale_scales_it():
    world, _ = ticking_world(0.0, frame_dt_s=0.01)
    world.paused = True
    assert world.tick(1.0) == 0.0 and world.frame == 0 and world.loop.dropped_s == 0
    assert world.loop.last_tick.stopped_by == "paused"
    world.paused = False
    world.time_scale = 0.5
    world.tick(0.04)
    assert world.frame == 2
    with pytest.raises(ParameterError):
        world.time_scale = 0.0
    with pytest.raises(ParameterError):
        world.tick(0.01, budget_ms=-1)


# --- reads and interpolation --------------------------------------------------------------
def test_batched_reads_and_interpolated_poses():
    world = empty_world()
    shape = box_shape((2, 2, 2), R_M)
    ids = world.add_bodies(shape, [(0.1, 0.2, 0.1), (0.2, 0.2, 0.2)],
                           velocities_m_s=[(1, 0, 0), (0, 0, 0)])
    world.step()
    e, x0, q0 = world.body_poses()
    world.step()
    e, x1, q1 = world.body_poses()
    assert e.tolist() == ids
    ie, xi, qi = world.interpolated_poses(0.25)
    np.testing.assert_allclose(xi, x0 + 0.25 * (x1 - x0), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(world.interpolated_poses(0.0)[1], x0)
    np.testing.assert_allclose(world.interpolated_poses(1.0)[1], x1, atol=1e-7)
    v = world.body_velocities()[1]
    assert v[0, 0] == pytest.approx(1.0)


def test_fluid_view_is_the_table_itself():
    world = World(WorldParams(FluidMaterial.water(0.01, 0.1),
                              BoxContainer((0, 0, 0), (0.2, 0.2, 0.2)), SolverParams()))
    world.add_fluid_block(lattice_block((0.05, 0.0, 0.05), (3, 3, 3), 0.01))
    view = world.fluid_view()
    assert view["x"] is world.fluid["x"].host and view["id"] is world.fluid["id"].host


# --- control ------------------------------------------------------------------------------
def test_impulse_changes_momentum_by_exactly_the_impulse():
    world = empty_world(gravity=(0, 0, 0))
    body = world.add_body(box_shape((2, 1, 1), R_M), (0.1, 0.1, 0.1))
    m = float(world.tables["body"].host("mass_kg")[0])
    j = np.array([2e-3, -1e-3, 5e-4])
    world.apply_impulse(body, j)
    v = world.body_state(body)[2]
    np.testing.assert_allclose(m * v, j, rtol=IMPULSE_RTOL)
    # off the centre: the same linear change, plus r x J of angular momentum
    x = world.body_state(body)[0]
    world.apply_impulse(body, j, point_m=x + [0.0, 0.01, 0.0])
    np.testing.assert_allclose(m * world.body_state(body)[2], 2 * j, rtol=IMPULSE_RTOL)
    b = world.tables["body"]
    from hetflow.rigid import quat_matrix
    rot = quat_matrix(b.host("q")[0])
    inertia = rot @ b.host("inertia_body")[0].astype(float) @ rot.T
    np.testing.assert_allclose(inertia @ world.body_state(body)[3],
                               np.cross([0, 0.01, 0], j), rtol=1e-5)


def test_force_acts_for_one_frame_then_is_cleared():
    world = empty_world(gravity=(0, 0, 0))
    body = world.add_body(box_shape((1, 1, 1), R_M), (0.1, 0.1, 0.1))
    m = float(world.tables["body"].host("mass_kg")[0])
    f = np.array([0.0, 1e-3, 0.0])
    world.apply_force(body, f)
    world.step()
    v1 = world.body_state(body)[2]
    np.testing.assert_allclose(v1 * m, f * world.params.solver.frame_dt_s, rtol=1e-5)
    assert not world.tables["body"].host("ext").any()
    world.step()
    np.testing.assert_array_equal(world.body_state(body)[2], v1)
    world.apply_torque(body, (0, 0, 1e-6))
    world.step()
    assert world.body_state(body)[3][2] > 0


def test_kinematic_body_follows_its_path_exactly_and_pushes_a_body():
    world, a, b = floor_world()
    world.set_kinematic(a)
    x0 = world.body_state(a)[0]
    path = [x0 + [0.01 * k, 0.0, 0.01 * k] for k in range(1, 9)]
    for target in path:
        world.move_kinematic(a, target)
        world.step()
        np.testing.assert_array_equal(world.body_state(a)[0],
                                      np.asarray(target, np.float32).astype(np.float64))
    world.set_body_velocity(a, (0.0, 0.0, 0.0))
    # the dynamic one rests on the floor (its particles sink into the plate's pockets)
    assert 2 * R_M < world.body_state(b)[0][1] < 3 * R_M
    with pytest.raises(ParameterError, match="not kinematic"):
        world.move_kinematic(b, x0)
    with pytest.raises(ParameterError, match="kinematic"):
        world.apply_impulse(a, (0, 1, 0))


def test_kinematic_paddle_pushes_a_dynamic_body():
    world = empty_world(gravity=(0, 0, 0))
    shape = box_shape((2, 2, 2), R_M)
    paddle = world.add_body(shape, (0.05, 0.1, 0.1))
    ball = world.add_body(shape, (0.05 + 4.2 * R_M, 0.1, 0.1))
    world.set_kinematic(paddle)
    world.set_body_velocity(paddle, (0.5, 0.0, 0.0))
    for _ in range(6):
        world.step()
    assert world.body_state(ball)[2][0] > 0.1
    assert world.body_state(paddle)[2][0] == pytest.approx(0.5)


# --- spawn / despawn ----------------------------------------------------------------------
def test_despawn_keeps_every_other_entity_intact():
    world = empty_world()
    world.add_fluid_block(lattice_block((0.0, 0.0, 0.0), (2, 2, 2), 0.025))
    shapes = [box_shape((1, 1, 1), R_M), box_shape((2, 1, 1), R_M), box_shape((1, 3, 1), R_M)]
    ids = [world.add_body(s, (0.1 * k + 0.05, 0.2, 0.1), velocity_m_s=(0, k, 0))
           for k, s in enumerate(shapes)]
    fluid2 = world.add_fluid_block(lattice_block((0.2, 0.0, 0.2), (2, 1, 1), 0.025))
    before = {e: world.body_state(e) for e in ids}
    fluid_before = world.fluid_state(fluid2)
    world.despawn(ids[1])
    world.despawn(0)  # the first fluid block
    assert ids[1] not in world.entities and 0 not in world.entities
    for e in (ids[0], ids[2]):
        for got, want in zip(world.body_state(e), before[e]):
            np.testing.assert_array_equal(got, want)
    for got, want in zip(world.fluid_state(fluid2), fluid_before):
        np.testing.assert_array_equal(got, want)
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    assert b.host("first_particle").tolist() == [0, 1] and len(rp) == 4
    assert rp.host("body").tolist() == [0, 1, 1, 1]
    assert sorted(world.fluid.host("id").tolist()) == [0, 1]
    new = world.add_body(shapes[0], (0.2, 0.2, 0.2))
    assert new not in ids  # ids are never reused
    world.step()
    with pytest.raises(ParameterError, match="does not exist"):
        world.despawn(ids[1])


def test_add_bodies_equals_one_by_one():
    shape = box_shape((2, 1, 1), R_M)
    pos = [(0.1, 0.2, 0.1), (0.2, 0.25, 0.1)]
    q = [(1, 0, 0, 0), (math.cos(0.3), math.sin(0.3), 0, 0)]
    one, many = empty_world(), empty_world()
    for p, o in zip(pos, q):
        one.add_body(shape, p, orientation=o)
    many.add_bodies(shape, pos, orientations=q)
    for name in ("body", "rigid_particle"):
        for key, col in one.tables[name].columns.items():
            np.testing.assert_array_equal(col.host, many.tables[name][key].host, err_msg=key)


# --- CUDA (numba's simulator in CI) -------------------------------------------------------
def controlled(backend):
    """A pushed body (force + torque), a spun kinematic body and a free one, no gravity."""
    params = empty_world().params
    world = World(WorldParams(params.fluid, params.container,
                              SolverParams(gravity_m_s2=(0, 0, 0))), backend=backend)
    shape = box_shape((2, 1, 1), R_M)
    pushed = world.add_body(shape, (0.1, 0.1, 0.1))
    kin = world.add_body(shape, (0.2, 0.1, 0.1))
    world.add_body(shape, (0.1, 0.2, 0.2), velocity_m_s=(0.0, -0.1, 0.0))
    world.set_kinematic(kin)
    world.set_body_velocity(kin, (0.0, 0.2, 0.0), (0.0, 0.0, 3.0))
    world.apply_force(pushed, (1e-3, 0.0, 0.0), point_m=(0.1, 0.11, 0.1))
    dt = world.loop.stable_dt(0.0)
    for _ in range(3):
        world.substep(dt)
    return world


def test_external_forces_and_kinematic_bodies_match_on_cuda():
    cpu, gpu = controlled("cpu"), controlled("cuda")
    for key in ("x", "q", "v", "w"):
        np.testing.assert_allclose(gpu.tables["body"].host(key), cpu.tables["body"].host(key),
                                   rtol=1e-5, atol=1e-7, err_msg=key)
    v = cpu.tables["body"].host("v")
    assert v[0, 0] > 0 and v[1].tolist() == pytest.approx([0.0, 0.2, 0.0])
    assert cpu.tables["body"].host("w")[0, 2] < 0  # r = +y, F = +x: torque about -z


# --- emitters and fluid -------------------------------------------------------------------
def water_world(**solver):
    mat = FluidMaterial.water(0.02, 0.1)
    return World(WorldParams(mat, BoxContainer((0, 0, 0), (0.3, 0.4, 0.3)),
                             SolverParams(**solver)))


def test_emitter_emits_at_its_rate_and_is_exhausted_once():
    world = water_world(gravity_m_s2=(0, 0, 0))
    events_on = world.events()
    nozzle = world.add_emitter((0.15, 0.3, 0.15), direction=(0, -1, 0), radius_m=0.03,
                               speed_m_s=0.6, max_particles=100)
    per_layer = len(nozzle.layer)
    assert per_layer == 9  # 3 x 3 lattice points within 3 cm at 2 cm spacing... minus corners
    world.step()  # front 1 cm: no layer yet
    assert len(world.fluid) == 0
    world.step()  # front 2 cm: one layer
    assert len(world.fluid) == per_layer
    v = world.fluid_state()[1]
    assert v[:, 1].max() < 0  # moving down, out of the nozzle
    for _ in range(40):
        world.step()
    assert len(world.fluid) == 100 and nozzle.emitted == 100 and not nozzle.active
    kinds = [e.kind for e in world.events()]
    assert events_on == [] and kinds.count("emitter_exhausted") == 1


def paddle_in_water(speed_m_s):
    world = water_world(gravity_m_s2=(0, 0, 0))
    world.add_fluid_block(lattice_block((0.1, 0.0, 0.1), (5, 3, 5), 0.02))
    paddle = world.add_body(box_shape((1, 3, 3), 0.01), (0.08, 0.03, 0.15))
    world.set_kinematic(paddle)
    world.set_body_velocity(paddle, (speed_m_s, 0.0, 0.0))
    for _ in range(10):
        world.step()
    return world, paddle


def test_kinematic_body_pushes_fluid():
    moving, paddle = paddle_in_water(0.3)
    still, _ = paddle_in_water(0.0)
    push = moving.fluid_state()[1][:, 0].mean() - still.fluid_state()[1][:, 0].mean()
    assert push > 0.01  # m/s of the whole block, along the paddle's motion
    assert moving.body_state(paddle)[2][0] == pytest.approx(0.3)
    assert moving.body_state(paddle)[0][0] == pytest.approx(0.08 + 0.3 * 10 / 60, rel=1e-5)


def test_the_readme_game_loop_runs_with_default_parameters():
    """The README's 'Game loop' example, run for two rendered frames of 1/30 s."""
    from pathlib import Path
    text = (Path(__file__).parents[1] / "README.md").read_text()
    code = text.split("## Game loop", 1)[1].split("```python\n", 1)[1].split("```", 1)[0]
    code = code.replace("while running:", "for _ in range(2):")
    scope = {"real_dt_s": 1 / 30, "target_m": (0.12, 0.15, 0.1)}
    with _maybe_warn():
        exec(compile(code, "README.md", "exec"), scope)
    world = scope["world"]
    assert world.frame >= 2 and world.loop.last_tick.frames >= 1
    assert world.rigid.dt_bound_s[1] >= 0.99 * world.loop.stable_dt(0.0)


def spawn_into_water(grow_frames):
    world = water_world()
    world.add_fluid_block(lattice_block((0.0, 0.0, 0.0), (10, 4, 10), 0.02))
    world.step()
    body = world.add_body(box_shape((3, 3, 3), 0.01), (0.1, 0.04, 0.1), density_kg_m3=800.0,
                          grow_frames=grow_frames)
    peak = 0.0
    for _ in range(6):
        peak = max(peak, float(np.linalg.norm(world.fluid_state()[1], axis=1).max()))
        world.step()
    return world, body, peak


def test_a_body_grown_into_the_fluid_pushes_it_aside_gently():
    _, _, at_once = spawn_into_water(0)
    world, body, grown = spawn_into_water(5)
    assert grown < 0.6 * at_once
    row = world.entities[body].start
    assert world.tables["body"].host("radius_m")[row] == np.float32(0.01)  # full size
    assert not world.game.growing
