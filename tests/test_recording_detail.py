"""Issue 18: recordings a physics programmer debugs with. Each test records a small world and
reads the .rrd back (entities, components, timelines, blueprint views)."""
import numpy as np
import pytest

from hetflow import recording_detail as D
from hetflow.errors import CFLError, NonFiniteStateError

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402
from test_recording import column, fake_body_world, frames_of, read_rrd, tiny_world  # noqa: E402


def record(world, out, frames, **kw):
    from hetflow.recording import Recorder
    with Recorder(world, path=out, **kw) as rec:
        for _ in range(frames):
            world.step()
    return rec


def blueprint_rows(path):
    """{blueprint entity path: {column: first value}} of the recording's blueprint."""
    reader = RrdReader(path)
    out = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            row = out.setdefault(chunk.entity_path, {})
            for name in batch.schema.names:
                if ":" in name:
                    row[name] = batch.column(name).to_pylist()[-1]
    return out


def views(rows):
    """{view name: view id path} of a blueprint."""
    return {r["ViewBlueprint:display_name"][0]: p for p, r in rows.items()
            if "ViewBlueprint:display_name" in r}


def colour_mappings(rows, view_path):
    """{entity: source component of Points3D:colors} of a view's visualizer overrides."""
    out = {}
    for path, r in rows.items():
        if path.startswith(view_path + "/ViewContents/overrides/") and \
                "VisualizerInstruction:component_map" in r:
            entity = path.split("/overrides")[1].rsplit("/visualizers", 1)[0]
            for m in r["VisualizerInstruction:component_map"]:
                if m["target"] == "Points3D:colors":
                    out[entity] = m["sources"][0]["source"]
    return out


def hidden(rows, view_path):
    """Entities a view hides by default (EntityBehavior visible = false)."""
    return {p.split("/overrides")[1].rsplit("/visualizers", 1)[0] for p, r in rows.items()
            if p.startswith(view_path + "/ViewContents/overrides/")
            and r.get("EntityBehavior:visible") == [False]}


def last(data, path, name):
    return np.array(column(data[path]["temporal"], name)[-1])


# --- fluid ---------------------------------------------------------------------------------
def test_neighbour_counts_match_brute_force():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 0.1, (300, 3)).astype(np.float32)
    h = 0.02
    d2 = ((x[:, None, :].astype(np.float64) - x[None, :, :]) ** 2).sum(-1)
    expected = (d2 < h * h).sum(1) - 1
    assert (D.neighbour_counts(x, h) == expected).all()
    assert D.neighbour_counts(np.zeros((0, 3)), h).shape == (0,)


def test_full_detail_fluid_values_hover_and_colour_channels(tmp_path):
    world = tiny_world()
    out = tmp_path / "full.rrd"
    frames = 2
    record(world, out, frames, detail="full", color_by="pressure")
    data = read_rrd(out)
    fluid = "/world/fluid"
    assert frames_of(data[fluid]["temporal"]) == list(range(frames + 1))
    n, f = len(world.fluid), world.fluid
    np.testing.assert_array_equal(last(data, fluid, "FluidValues:id"), f.host("id"))
    np.testing.assert_allclose(last(data, fluid, "FluidValues:density_kg_m3"), f.host("rho"))
    np.testing.assert_allclose(last(data, fluid, "FluidValues:pressure_pa"), f.host("p"))
    speed = np.linalg.norm(f.host("v"), axis=1)
    np.testing.assert_allclose(last(data, fluid, "FluidValues:speed_m_s"), speed, rtol=1e-6)
    h = world.params.fluid.smoothing_length_m
    np.testing.assert_array_equal(last(data, fluid, "FluidValues:neighbours"),
                                  D.neighbour_counts(f.host("x"), h))
    assert last(data, fluid, "FluidValues:neighbours").max() > 0
    for channel in ("density", "pressure", "speed", "neighbours"):
        assert len(last(data, fluid, f"FluidColors:{channel}")) == n
    # the points' own colours are the --color-by channel's
    np.testing.assert_array_equal(last(data, fluid, "Points3D:colors"),
                                  last(data, fluid, "FluidColors:pressure"))
    # velocity arrows, one per particle, scaled by a fixed factor
    vel = last(data, "/world/velocity/fluid", "Arrows3D:vectors")
    np.testing.assert_allclose(vel, f.host("v") * D.velocity_scale_s(world), rtol=1e-5,
                               atol=1e-9)
    # blueprint: a 3D tab per colour channel, mapping Points3D:colors to its FluidColors
    rows = blueprint_rows(out)
    names = views(rows)
    main = names["world (fluid by pressure)"]
    assert colour_mappings(rows, main) == {"/world/fluid": "FluidColors:pressure"}
    for channel in ("density", "speed", "neighbours"):
        assert colour_mappings(rows, names[f"fluid by {channel}"]) == {
            "/world/fluid": f"FluidColors:{channel}"}
    assert {"/world/velocity/fluid", "/world/velocity/bodies"} <= hidden(rows, main)
    assert "events" in names and "scheduler" in names


def test_light_detail_stays_light(tmp_path):
    world = tiny_world()
    out = tmp_path / "light.rrd"
    record(world, out, 1)
    data = read_rrd(out)
    names = set()
    for b in data["/world/fluid"]["temporal"]:
        names |= set(b.schema.names)
    assert not any(n.startswith(("FluidValues", "FluidColors")) for n in names)
    assert not [p for p in data if p.startswith(("/world/velocity", "/world/forces",
                                                  "/world/contacts", "/world/labels"))]


# --- bodies --------------------------------------------------------------------------------
def test_full_detail_bodies_labels_forces(tmp_path):
    world = fake_body_world(3)
    b = world.tables["body"]
    b.host("force")[:] = [[0.0, 2.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -3.0]]
    b.host("mass_kg")[:] = 0.5
    b.host("bound_m")[:] = 0.02
    world.shapes[0].name = "tetra"
    out = tmp_path / "bodies.rrd"
    frames = 2
    record(world, out, frames, detail="full")
    data = read_rrd(out)
    flags = b.host("flags")
    labels = column(data["/world/labels"]["temporal"], "Points3D:labels")[-1]
    letters = ["".join(c for bit, c in ((1, "F"), (2, "R"), (4, "S")) if fl & bit) or "-"
               for fl in flags]
    assert labels == [f"tetra #{100 + i} {letters[i]}" for i in range(3)]
    assert len(set(letters)) == 3  # the mover gives flags (row + frame) % 4
    np.testing.assert_allclose(last(data, "/world/labels", "Points3D:positions"), b.host("x"),
                               atol=1e-6)
    scale = 2 * 0.02 / (0.5 * 9.81)  # twice the bound radius per body weight
    force = b.host("force")
    arrows = {k: last(data, f"/world/forces/{k}", "Arrows3D:vectors") for k in ("fluid", "contact")}
    # no rigid particles, so no share from the fluid: all of it is contact force
    np.testing.assert_allclose(arrows["contact"], force * scale, rtol=1e-5)
    np.testing.assert_allclose(arrows["fluid"], 0.0)
    np.testing.assert_allclose(last(data, "/world/forces/contact", "Arrows3D:origins"),
                               b.host("x"), atol=1e-6)
    assert frames_of(data["/world/forces/contact"]["temporal"]) == list(range(frames + 1))
    assert frames_of(data["/world/contacts/normals"]["temporal"]) == list(range(frames + 1))


def test_light_labels_are_static_per_body(tmp_path):
    world = fake_body_world(2)
    out = tmp_path / "labels.rrd"
    record(world, out, 1)
    data = read_rrd(out)
    for e in (100, 101):
        pos = column(data[f"/world/bodies/{e}/label"]["static"], "Points3D:positions")
        labels = column(data[f"/world/bodies/{e}/label"]["static"], "Points3D:labels")
        assert pos == [[[0.0, 0.0, 0.0]]] and labels[0][0].endswith(f"#{e}")


def test_meshed_bodies_hide_their_particle_layer(tmp_path):
    from hetflow.asset import load_asset
    from hetflow.rigid import Shape
    from test_recording import ASSET
    world = fake_body_world(2)
    asset = load_asset(ASSET)
    tetra = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]], np.float32)
    world.shapes = [Shape("tetra", asset.centres_body_m, asset.radius_m, asset.volume_m3,
                          asset.inertia_com_m5, mesh_vertices_m=tetra,
                          mesh_faces=np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
                                              np.int32))]
    out = tmp_path / "mesh.rrd"
    record(world, out, 2)
    data = read_rrd(out)
    mesh = data["/world/shapes/0/mesh"]
    np.testing.assert_allclose(column(mesh["static"], "Mesh3D:vertex_positions")[0], tetra)
    assert len(column(mesh["temporal"], "InstancePoses3D:translations")[-1]) == 2
    assert data["/world/bodies/100/particles"]["static"]  # still there, as a second layer
    rows = blueprint_rows(out)
    assert {"/world/bodies/100/particles", "/world/bodies/101/particles"} <= hidden(
        rows, views(rows)["world"])


# --- errors and warnings -------------------------------------------------------------------
def test_non_finite_state_is_recorded_at_the_frame_that_broke(tmp_path):
    world = tiny_world()
    out = tmp_path / "nan.rrd"
    row = 5
    with pytest.raises(NonFiniteStateError) as info:
        from hetflow.recording import Recorder
        with Recorder(world, path=out) as rec:
            world.step()
            world.step()
            good_x = world.fluid.host("x")[row].copy()
            world.fluid.host("v")[row] = np.nan  # set from outside: the next frame refuses it
            world.step()
    assert rec.error_frame == 3 and info.value.index == row
    data = read_rrd(out)
    events = data["/events/log"]["temporal"]
    assert frames_of(events) == [3]
    text = column(events, "TextLog:text")[0][0]
    assert column(events, "TextLog:level")[0] == ["ERROR"]
    assert text.startswith("NonFiniteStateError") and f"row {row}" in text
    mark = data["/world/errors/fluid"]["temporal"]
    assert frames_of(mark) == [3]
    np.testing.assert_allclose(column(mark, "Points3D:positions")[0][0], good_x, atol=1e-6)
    assert f"fluid row {row}" in column(mark, "Points3D:labels")[0][0]
    assert frames_of(data["/world/fluid"]["temporal"]) == [0, 1, 2, 3]  # the broken state too


def test_cli_run_that_fails_keeps_its_error(tmp_path, capsys):
    from hetflow.cli import main
    out = tmp_path / "cfl.rrd"
    rc = main(["run", "dam-break", "-o", "resolution=4", "-o", "depth_cells=2", "-o",
               "max_substeps=1", "--frames", "3", "--record", str(out)])
    assert rc != 0 and "CFLError" in capsys.readouterr().err
    events = read_rrd(out)["/events/log"]["temporal"]
    assert frames_of(events) == [1]
    assert column(events, "TextLog:text")[0][0].startswith("CFLError")


def test_dropped_time_and_placement_switches_are_warnings(tmp_path):
    world = tiny_world()
    out = tmp_path / "warn.rrd"
    from hetflow.recording import Recorder
    with Recorder(world, path=out):
        world.step()
        with pytest.warns(RuntimeWarning, match="dropped"):
            world.tick(100 * world.params.solver.frame_dt_s)  # more than it may catch up
        world.scheduler.log.append("auto: frame 9: now cuda: sort_fluid..integrate_fluid")
        world.step()
    events = read_rrd(out)["/events/log"]["temporal"]
    texts = [t[0] for t in column(events, "TextLog:text")]
    levels = [t[0] for t in column(events, "TextLog:level")]
    assert any("dropped" in t for t in texts) and any("placement switch" in t for t in texts)
    assert set(levels) == {"WARN"}


def test_cfl_error_helper_frame():
    """Errors raised while stepping are logged at world.frame + 1 (the frame not finished)."""
    from hetflow.recording_events import error_text
    exc = CFLError("frame 4 needs 9 substeps")
    assert error_text(exc) == "CFLError: frame 4 needs 9 substeps"


@pytest.mark.slow  # the rigid pipeline (compiled once per machine, then from the kernel cache)
def test_real_body_contacts_and_forces(tmp_path):
    """A box set on the floor plate: its bottom particles are contact points whose normals
    point up (+y), and its contact force arrow holds it up against gravity."""
    from hetflow import scenes
    from hetflow.scenes.rigid import BOX_RADIUS_M
    r = BOX_RADIUS_M
    world = scenes.make("box-drop")
    world.tables["body"].host("x")[0, 1] = 5 * r - 0.05 * r  # resting height: 5 r
    out = tmp_path / "box.rrd"
    frames = 6  # it bounces once (frames 1-3) and rests from frame 5
    record(world, out, frames, detail="full")
    data = read_rrd(out)
    points = last(data, "/world/contacts", "Points3D:positions")
    normals = last(data, "/world/contacts/normals", "Arrows3D:vectors")
    assert len(points) >= 4 and len(normals) == len(points)
    assert (normals[:, 1] > 0.9 * np.linalg.norm(normals, axis=1)).all()  # up, off the floor
    assert points[:, 1].max() < world.tables["body"].host("x")[0, 1]  # the bottom layer
    contact = last(data, "/world/forces/contact", "Arrows3D:vectors")[0]
    assert contact[1] > 0 and abs(contact[1]) > 10 * abs(contact[[0, 2]]).max()
    fluid = last(data, "/world/forces/fluid", "Arrows3D:vectors")[0]
    np.testing.assert_allclose(fluid, 0.0, atol=1e-9)  # no fluid in this scene
    labels = column(data["/world/labels"]["temporal"], "Points3D:labels")[-1]
    assert labels[0].endswith(" S")  # the box touches static particles only


def test_body_error_marks_the_body(tmp_path):
    world = fake_body_world(2)
    out = tmp_path / "body_nan.rrd"
    from hetflow.recording import Recorder
    with pytest.raises(NonFiniteStateError) as info:
        with Recorder(world, path=out):
            world.step()
            world.tables["body"].host("w")[1] = np.inf
            world.step()
    assert info.value.index == 1
    data = read_rrd(out)
    mark = data["/world/errors/body"]["temporal"]
    assert frames_of(mark) == [2]
    np.testing.assert_allclose(column(mark, "Points3D:positions")[0][0],
                               world.tables["body"].host("x")[1], atol=1e-6)
    text = column(data["/events/log"]["temporal"], "TextLog:text")[0][0]
    assert "body row 1" in text and "entity 101" in text


def test_cli_record_detail_full_and_flag_checks(tmp_path, capsys):
    from hetflow.cli import main
    out = tmp_path / "cli_full.rrd"
    tiny = ["-o", "resolution=4", "-o", "depth_cells=2", "--frames", "2"]
    assert main(["run", "dam-break", *tiny, "--record", str(out), "--record-detail", "full",
                 "--color-by", "neighbours", "--json"]) == 0
    data = read_rrd(out)
    np.testing.assert_array_equal(last(data, "/world/fluid", "Points3D:colors"),
                                  last(data, "/world/fluid", "FluidColors:neighbours"))
    assert main(["run", "dam-break", *tiny, "--record-detail", "full"]) == 2  # no sink
    assert "need --record" in capsys.readouterr().err


def test_bench_record_states_the_detail_and_its_cost():
    from hetflow.tools.bench_record import bench
    r = bench("dam-break", {"resolution": 4, "depth_cells": 2}, frames=2, warmup=1,
              detail="full")
    assert r["detail"] == "full" and r["ms_per_frame_recorder"] > 0
    assert r["recorder_ratio"] == pytest.approx(
        (r["ms_per_frame_bare"] + r["ms_per_frame_recorder"]) / r["ms_per_frame_bare"])
