"""Snapshots (issue 15): save at frame k, load, and the continued run equals the
uninterrupted one byte for byte on the CPU; pickle goes through the same format; a bad
file or an unsaveable world is a SnapshotError."""
import hashlib
import pickle

import numpy as np
import pytest

from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.scenes.fluid import lattice_block
from hetflow.scenes.rigid import plate
from hetflow.snapshot import SnapshotError
from hetflow.world import World

S_M = 0.02


def small_world():
    """Fluid, a static plate, a body in the fluid, one on the plate, a kinematic one."""
    mat = FluidMaterial.water(S_M, 0.1)
    world = World(WorldParams(mat, BoxContainer((0, 0, 0), (0.24, 0.3, 0.24)),
                              SolverParams(gravity_ramp_s=0.05)))
    world.add_fluid_block(lattice_block((0.0, 0.0, 0.0), (4, 3, 4), S_M))
    world.add_static(plate((0.14, 0.14), (0.22, 0.22), S_M, 0.01), 0.5 * S_M)
    shape = box_shape((2, 2, 2), 0.5 * S_M)
    world.add_body(shape, (0.04, 0.07, 0.04), density_kg_m3=600.0)
    world.add_body(shape, (0.18, 0.04, 0.18), angular_velocity_rad_s=(0, 1, 0))
    paddle = world.add_body(shape, (0.1, 0.2, 0.1))
    world.set_kinematic(paddle)
    world.set_body_velocity(paddle, (0.1, 0.0, 0.0))
    world.scene_info = {"name": "small", "seed": 7}
    return world


def state_hash(world):
    h = hashlib.sha256()
    for tname, table in sorted(world.tables.items()):
        for cname, col in sorted(table.columns.items()):
            h.update(f"{tname}.{cname}".encode())
            h.update(np.ascontiguousarray(col.on("cpu")).tobytes())
    h.update(repr((world.time_s, world.frame, world.substeps,
                   world.loop.accumulator_s)).encode())
    return h.hexdigest()


def drive(world, frames):
    for k in range(frames):
        world.apply_force(3, (0.0, 0.01 * k, 0.0))  # host input on every frame
        world.tick(1 / 60 + 0.004)


def test_snapshot_at_frame_k_then_replay_equals_the_uninterrupted_run(tmp_path):
    ref = small_world()
    drive(ref, 3)
    path = ref.save(tmp_path / "k3.npz")
    saved_hash = state_hash(ref)
    drive(ref, 4)
    loaded = World.load(path)
    assert state_hash(loaded) == saved_hash
    assert loaded.entities == small_world().entities
    assert loaded.scene_info == {"name": "small", "seed": 7}
    drive(loaded, 4)
    assert state_hash(loaded) == state_hash(ref)
    assert loaded.frame == ref.frame and loaded.rigid.dem == ref.rigid.dem


def test_a_snapshot_older_than_a_derived_column_loads_and_continues(tmp_path):
    """A derived column added after the snapshot was made (here body.overlap_box, dropped
    from the file) loads as zeros of its table's length; the next step fills it, and the
    continued run equals the uninterrupted one."""
    ref = small_world()
    drive(ref, 3)
    path = ref.save(tmp_path / "k3.npz")
    with np.load(path) as npz:
        older = {k: npz[k] for k in npz.files if k != "table/body/overlap_box"}
    np.savez(tmp_path / "older.npz", **older)
    loaded = World.load(tmp_path / "older.npz")
    assert loaded.tables["body"].host("overlap_box").shape == (3, 6)
    drive(ref, 2)
    drive(loaded, 2)
    assert state_hash(loaded) == state_hash(ref)


def test_same_inputs_give_the_same_bytes():
    a, b = small_world(), small_world()
    drive(a, 3)
    drive(b, 3)
    assert state_hash(a) == state_hash(b)


def test_pickle_round_trips_through_the_snapshot_format():
    world = small_world()
    world.step()
    world.despawn(1)  # a registry with a gap
    clone = pickle.loads(pickle.dumps(world))
    assert state_hash(clone) == state_hash(world)
    assert sorted(clone.entities) == sorted(world.entities)
    assert clone.add_body(clone.shapes[0], (0.1, 0.25, 0.1)) == world.next_entity_id
    world.step()
    clone.step()
    world.add_body(world.shapes[0], (0.1, 0.25, 0.1))
    clone_ids = clone.tables["body"].host("entity").tolist()
    assert clone_ids == world.tables["body"].host("entity").tolist()


def test_bad_snapshots_are_refused(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a snapshot")
    with pytest.raises(SnapshotError, match="not a hetflow snapshot"):
        World.load(junk)
    with pytest.raises(SnapshotError, match="cannot read"):
        World.load(tmp_path / "missing.npz")
    from hetflow.pipeline import fluid_pipeline
    custom = World(small_world().params, systems=fluid_pipeline())
    with pytest.raises(SnapshotError, match="systems"):
        custom.save(tmp_path / "custom.npz")
    with pytest.raises(SnapshotError):
        pickle.dumps(custom)


def test_cuda_snapshot_continues_within_tolerance(tmp_path):
    """A world run on CUDA (the simulator in CI) saved and loaded continues as the run that
    was not interrupted, within the CUDA tolerance; backend= overrides the saved one."""
    from test_game import controlled
    ref = controlled("cuda")
    path = ref.save(tmp_path / "cuda.npz")
    loaded = World.load(path)
    assert loaded.scheduler.device_of["integrate_bodies"] == "cuda"
    on_cpu = World.load(path, backend="cpu")
    dt = ref.loop.stable_dt(0.0)
    for w in (ref, loaded, on_cpu):
        w.substep(dt)
    for key in ("x", "q", "v", "w"):
        want = ref.tables["body"].host(key)
        np.testing.assert_array_equal(loaded.tables["body"].host(key), want, err_msg=key)
        np.testing.assert_allclose(on_cpu.tables["body"].host(key), want, rtol=1e-5,
                                   atol=1e-7, err_msg=key)


def test_a_damaged_snapshot_is_refused_not_loaded(tmp_path):
    """A flipped value (a NaN inertia) or a wrong dtype is named, never run."""
    import io
    import json as js
    from hetflow.snapshot import to_bytes
    data = np.load(io.BytesIO(to_bytes(small_world())))
    arrays = {k: data[k] for k in data.files}
    for key, value, match in (("table/body/inertia_body", np.full((3, 3, 3), np.nan,
                                                                  np.float32), "non-finite"),
                              ("table/body/mass_kg", np.ones(3, np.complex64), "complex"),
                              ("table/rigid_particle/body", np.full(24, 9, np.int32),
                               "does not exist")):
        broken = dict(arrays, **{key: value})
        buf = io.BytesIO()
        np.savez(buf, **broken)
        path = tmp_path / "broken.npz"
        path.write_bytes(buf.getvalue())
        with pytest.raises(SnapshotError, match=match):
            World.load(path)
    assert js.loads(bytes(arrays["meta"]).decode())["format"] == "hetflow-snapshot"


def test_an_emitter_continues_after_a_snapshot(tmp_path):
    from test_game import water_world
    ref = water_world(gravity_m_s2=(0, 0, 0))
    ref.add_emitter((0.15, 0.3, 0.15), radius_m=0.03, speed_m_s=0.7, max_particles=60)
    for _ in range(3):
        ref.step()
    loaded = World.load(ref.save(tmp_path / "em.npz"))
    for _ in range(10):
        ref.step()
        loaded.step()
    assert len(loaded.fluid) == len(ref.fluid) == 60  # capped by max_particles
    assert state_hash(loaded) == state_hash(ref)
