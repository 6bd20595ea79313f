"""Rerun recordings (issue 6): recorded .rrd files are read back with rerun's own reader."""
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pytest

from hetflow import scenes
from hetflow.errors import ParameterError, RecordingError
from hetflow.recording_layout import LUT, check_writable, colormap, grpc_url, path_part

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

ASSET = Path(__file__).resolve().parent.parent / "assets" / "teapot_76.npz"


def tiny_world(**kw):
    return scenes.make("dam-break", resolution=4, depth_cells=2, **kw)


def read_rrd(path):
    """{entity_path: {"static": [record batches], "temporal": [record batches]}}."""
    out = defaultdict(lambda: {"static": [], "temporal": []})
    for chunk in RrdReader(path).stream().to_chunks():
        out[chunk.entity_path]["static" if chunk.is_static else "temporal"].append(
            chunk.to_record_batch())
    return out


def column(batches, name):
    """Concatenate one column of a list of record batches, rows sorted by the frame index."""
    rows = []
    for b in batches:
        frames = b.column("frame").to_pylist() if "frame" in b.schema.names else [0] * b.num_rows
        rows.extend(zip(frames, b.column(name).to_pylist()))
    return [v for _, v in sorted(rows, key=lambda r: r[0])]


def frames_of(batches, timeline="frame"):
    """Sorted index values (sequence numbers, or durations in ns) of the rows of batches."""
    return sorted(v for b in batches for v in b.column(timeline).cast(pa.int64()).to_pylist())


def test_import_never_imports_rerun():
    code = ("import sys, hetflow, hetflow.recording, hetflow.commands, hetflow.cli\n"
            "from hetflow import scenes\n"
            "w = scenes.make('dam-break', resolution=4, depth_cells=2)\n"
            "hetflow.cli.build_parser()\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rerun', 'rerun_bindings')]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


class _BlockRerun:
    """A meta-path finder that records and refuses any import of rerun."""

    def __init__(self):
        self.attempts = []

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("rerun", "rerun_bindings"):
            self.attempts.append(name)
            raise ImportError(f"blocked import of {name}")
        return None


def test_stepping_never_imports_rerun(monkeypatch):
    world = tiny_world()
    for name in [m for m in sys.modules if m.split(".")[0] in ("rerun", "rerun_bindings")]:
        monkeypatch.delitem(sys.modules, name)
    blocker = _BlockRerun()
    monkeypatch.setattr(sys, "meta_path", [blocker] + sys.meta_path)
    world.step()
    world.step()
    assert blocker.attempts == []


def test_fluid_recording_paths_timelines_and_counts(tmp_path):
    world = tiny_world()
    out = tmp_path / "fluid.rrd"
    frames = 4
    with scenes_recorder(world, out, every=1) as rec:
        for _ in range(frames):
            world.step()
    assert rec.frames_recorded == frames + 1  # the state at attach (frame 0) and every frame
    data = read_rrd(out)
    for path in ("/world", "/world/container"):
        assert data[path]["static"], path
    for path in ("/world/fluid", "/world/broadphase/fluid", "/stats/kinetic_energy_J",
                 "/stats/density_error_max", "/stats/max_speed_m_s"):
        assert frames_of(data[path]["temporal"]) == list(range(frames + 1)), path
    for name in world.scheduler.timings:
        assert frames_of(data[f"/timing/{name}"]["temporal"]) == list(range(frames + 1))
        assert column(data[f"/devices/{name}"]["temporal"], "Scalars:scalars")[-1] == [0.0]
    # substeps and dt exist only for stepped frames
    assert frames_of(data["/stats/substeps"]["temporal"]) == list(range(1, frames + 1))
    # sim_time (duration, ns) matches world time at each recorded frame
    sim = frames_of(data["/world/fluid"]["temporal"], "sim_time")
    dt_frame_ns = world.params.solver.frame_dt_s * 1e9
    assert np.allclose(np.diff(np.array(sim, np.float64)), dt_frame_ns, rtol=1e-6)
    # every recorded frame holds every fluid particle, with one colour each
    positions = column(data["/world/fluid"]["temporal"], "Points3D:positions")
    colors = column(data["/world/fluid"]["temporal"], "Points3D:colors")
    assert [len(p) for p in positions] == [len(world.fluid)] * (frames + 1)
    assert [len(c) for c in colors] == [len(world.fluid)] * (frames + 1)
    np.testing.assert_allclose(np.array(positions[-1]), world.fluid.host("x"), atol=1e-6)
    # scheduler decisions arrive as text lines, each once
    lines = [t for b in data["/scheduler/log"]["temporal"]
             for t in b.column("TextLog:text").to_pylist()]
    assert len(lines) == len(world.scheduler.log)
    # a blueprint is stored beside the recording
    assert RrdReader(out).blueprints()


def scenes_recorder(world, out, **kw):
    from hetflow.recording import Recorder
    return Recorder(world, path=out, **kw)


def test_record_every_n_and_observer_detached(tmp_path):
    world = tiny_world()
    out = tmp_path / "every.rrd"
    rec = scenes_recorder(world, out, every=3, color_by="speed")
    for _ in range(7):
        world.step()
    rec.close()
    assert rec not in world.loop.observers
    world.step()  # after close nothing is logged and nothing fails
    data = read_rrd(out)
    assert frames_of(data["/world/fluid"]["temporal"]) == [0, 3, 6]
    assert frames_of(data["/world/fluid"]["temporal"], "sim_time") == sorted(
        frames_of(data["/world/fluid"]["temporal"], "sim_time"))
    assert len(frames_of(data["/world/fluid"]["temporal"], "sim_time")) == 3


def test_batches_flush_by_frames_and_by_time(tmp_path):
    world = tiny_world()
    rec = scenes_recorder(world, tmp_path / "a.rrd", batch=3)
    assert rec.flush_s is None  # a file alone: no wall-time flushes
    world.step()
    assert rec._buffered == 2 and rec._columns  # frames 0 and 1 wait for the third
    world.step()
    assert rec._buffered == 0 and not rec._columns
    rec.close()
    rec = scenes_recorder(world, tmp_path / "b.rrd", batch=100, flush_s=0.0)
    world.step()
    assert rec._buffered == 0 and not rec._columns  # flushed on time, every frame
    rec.close()
    assert frames_of(read_rrd(tmp_path / "b.rrd")["/stats/kinetic_energy_J"]["temporal"]) == [
        world.frame - 1, world.frame]


def test_unwritable_path_fails_at_start(tmp_path):
    world = tiny_world()
    with pytest.raises(RecordingError, match="does not exist"):
        scenes_recorder(world, tmp_path / "no" / "such" / "dir" / "x.rrd")
    with pytest.raises(RecordingError, match="directory"):
        scenes_recorder(world, tmp_path)
    assert [h for h in world.loop.observers if h not in world.own_hooks()] == []  # none added
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        with pytest.raises(RecordingError, match="permission|Permission"):
            check_writable(locked / "x.rrd")


def test_connect_without_viewer_fails_at_start():
    import socket
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    world = tiny_world()
    with pytest.raises(RecordingError, match="no Rerun viewer is listening"):
        from hetflow.recording import Recorder
        Recorder(world, connect=f"127.0.0.1:{port}")
    assert [h for h in world.loop.observers if h not in world.own_hooks()] == []  # none added


def test_cli_record_fails_before_running(tmp_path, capsys):
    from hetflow.cli import main
    rc = main(["run", "dam-break", "-o", "resolution=4", "-o", "depth_cells=2", "--frames", "2",
               "--record", str(tmp_path / "missing" / "x.rrd")])
    assert rc == 2
    assert "RecordingError" in capsys.readouterr().err


def test_cli_record_every(tmp_path):
    from hetflow.cli import main
    out = tmp_path / "cli.rrd"
    rc = main(["run", "dam-break", "-o", "resolution=4", "-o", "depth_cells=2", "--frames", "4",
               "--record", str(out), "--record-every", "2", "--json"])
    assert rc == 0
    assert frames_of(read_rrd(out)["/world/fluid"]["temporal"]) == [0, 2, 4]


def test_bad_options():
    world = tiny_world()
    with pytest.raises(ParameterError):
        scenes_recorder(world, None)  # no sink
    for kw in ({"every": 0}, {"every": 1.5}, {"color_by": "viscosity"}, {"detail": "medium"},
               {"color_by": "neighbours"}):  # neighbours: full detail only
        with pytest.raises(ParameterError):
            scenes_recorder(world, "x.rrd", **kw)


def test_colormap_and_urls():
    assert LUT.shape == (256, 3) and LUT.dtype == np.uint8
    c = colormap(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]), 0.0, 1.0)
    assert (c[0] == LUT[0]).all() and (c[1] == LUT[0]).all()
    assert (c[3] == LUT[255]).all() and (c[4] == LUT[255]).all()
    assert path_part("cuda: sort_fluid..integrate_fluid") == "cuda_sort_fluid..integrate_fluid"
    assert path_part("sph_forces") == "sph_forces"
    assert grpc_url("") == "rerun+http://127.0.0.1:9876/proxy"
    assert grpc_url("10.0.0.2:9000") == "rerun+http://10.0.0.2:9000/proxy"
    assert grpc_url("rerun+http://h:1/proxy") == "rerun+http://h:1/proxy"


# --- bodies ------------------------------------------------------------------------------
def fake_body_world(n_bodies=3):
    """A fluid world with a body table of the agreed columns and a system that moves it
    (stand-in until a real rigid scene lands: see test_real_body_scene)."""
    from hetflow import schema
    from hetflow.asset import load_asset
    from hetflow.pipeline import fluid_pipeline
    from hetflow.scheduler import System
    from hetflow.table import Table
    from hetflow.world import World
    F32, I32 = np.float32, np.int32
    body_schema = schema.BODY  # every column a real body has (the frame-start checks read them)

    def move(world, dt_s):
        b = world.tables["body"]
        x = b.host("x")
        x[:, 0] += np.float32(0.5 * dt_s)  # 0.5 m/s along +x
        half = np.float32(0.01)
        b.host("aabb_min")[:] = x - half
        b.host("aabb_max")[:] = x + half
        b.host("flags")[:] = (np.arange(len(b)) + world.frame) % 4

    mover = System("move_bodies", reads=("body.x",), writes=("body.x", "body.aabb_min",
                                                              "body.aabb_max", "body.flags"),
                   cpu=move)
    params = tiny_world().params
    world = World(params, systems=fluid_pipeline() + [mover])
    src = tiny_world()
    world.add_fluid_block(src.fluid_state()[0])
    world.tables["body"] = Table("body", body_schema)
    asset = load_asset(ASSET)
    tetra = SimpleNamespace(vertices=np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0],
                                               [0, 0, 0.02]]) + asset.com_mesh_m,
                            faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    world.shapes = [SimpleNamespace(centres_body_m=asset.centres_body_m, radius_m=asset.radius_m,
                                    count=asset.count, com_mesh_m=asset.com_mesh_m, mesh=tetra)]
    q = np.zeros((n_bodies, 4), F32)
    q[:, 0] = 1.0
    x = np.column_stack([np.linspace(0.1, 0.4, n_bodies), np.full(n_bodies, 0.3),
                         np.full(n_bodies, 0.01)]).astype(F32)
    world.tables["body"].append(n_bodies, x=x, q=q, entity=100 + np.arange(n_bodies),
                                shape=np.zeros(n_bodies, I32), mass_kg=np.ones(n_bodies, F32))
    return world


def test_body_transforms_move_with_bodies(tmp_path):
    world = fake_body_world(3)
    out = tmp_path / "bodies.rrd"
    frames = 5
    with scenes_recorder(world, out, batch=2) as rec:  # batches of 2: flushes mid-run too
        for _ in range(frames):
            world.step()
    assert rec.frames_recorded == frames + 1
    data = read_rrd(out)
    n_particles = world.shapes[0].count
    for e in (100, 101, 102):
        path = f"/world/bodies/{e}"
        assert frames_of(data[path]["temporal"]) == list(range(frames + 1))
        assert frames_of(data[path]["temporal"], "sim_time") == sorted(
            frames_of(data[path]["temporal"], "sim_time"))
        tr = np.array([t[0] for t in column(data[path]["temporal"], "Transform3D:translation")])
        quat = np.array([t[0] for t in column(data[path]["temporal"], "Transform3D:quaternion")])
        assert tr.shape == (frames + 1, 3)
        dx = np.diff(tr[:, 0])
        expected = 0.5 * world.params.solver.frame_dt_s
        np.testing.assert_allclose(dx, expected, rtol=1e-3)  # moves as the body moved
        np.testing.assert_allclose(tr[:, 1:], np.broadcast_to(tr[0, 1:], (frames + 1, 2)), atol=1e-7)
        np.testing.assert_allclose(quat, [[0.0, 0.0, 0.0, 1.0]] * (frames + 1))  # xyzw identity
        np.testing.assert_allclose(tr[-1], world.tables["body"].host("x")[e - 100], atol=1e-6)
        pts = column(data[f"{path}/particles"]["static"], "Points3D:positions")
        assert len(pts) == 1 and len(pts[0]) == n_particles
    boxes = column(data["/world/broadphase/bodies"]["temporal"], "Boxes3D:half_sizes")
    assert [len(b) for b in boxes] == [3] * (frames + 1)
    # the shape's mesh: static, in body space (mesh coordinates minus the com), instanced
    mesh = data["/world/shapes/0/mesh"]
    verts = column(mesh["static"], "Mesh3D:vertex_positions")[0]
    np.testing.assert_allclose(verts[1], [0.02, 0, 0], atol=1e-6)
    poses = column(mesh["temporal"], "InstancePoses3D:translations")
    assert [len(p) for p in poses] == [3] * (frames + 1)
    np.testing.assert_allclose(poses[-1], world.tables["body"].host("x"), atol=1e-6)
    colors = column(data["/world/broadphase/bodies"]["temporal"], "Boxes3D:colors")
    assert len(set(colors[-1])) == 3  # three different flags, three colours


@pytest.mark.slow  # compiles the rigid pipeline (~20-50 s alone; shared with the rigid tests)
def test_real_bodies_fall_in_the_recording(tmp_path):
    """Real rigid bodies (world.add_body, rigid pipeline): teapots dropped into the tank
    fall under gravity, and their recorded transforms follow world.body_state."""
    from hetflow.rigid import teapot_shape
    world = tiny_world()
    shape = teapot_shape(0.01)
    bodies = [world.add_body(shape, (0.15 + 0.2 * i, 0.35, 0.0365)) for i in range(2)]
    out = tmp_path / "teapots.rrd"
    frames = 3
    with scenes_recorder(world, out) as rec:
        for _ in range(frames):
            world.step()
    assert rec.frames_recorded == frames + 1
    data = read_rrd(out)
    for e in bodies:
        path = f"/world/bodies/{e}"
        assert frames_of(data[path]["temporal"]) == list(range(frames + 1))
        tr = np.array([t[0] for t in column(data[path]["temporal"], "Transform3D:translation")])
        assert (np.diff(tr[:, 1]) < 0).all(), tr  # falling: y decreases every frame
        x, q, _, _ = world.body_state(e)
        np.testing.assert_allclose(tr[-1], x, atol=1e-6)
        quat = column(data[path]["temporal"], "Transform3D:quaternion")[-1][0]
        np.testing.assert_allclose(quat, [q[1], q[2], q[3], q[0]], atol=1e-6)  # xyzw
        pts = column(data[f"{path}/particles"]["static"], "Points3D:positions")
        assert len(pts[0]) == shape.count
    boxes = column(data["/world/broadphase/bodies"]["temporal"], "Boxes3D:half_sizes")
    assert [len(b) for b in boxes] == [2] * (frames + 1)
    assert frames_of(data["/timing/broad_phase"]["temporal"]) == list(range(frames + 1))
