"""Issue 18: the voxelizer's asset keeps its source mesh, the Shape carries it (body space), and
a recording draws bodies as their mesh with the particles as a hidden-by-default layer."""
import numpy as np
import pytest
import trimesh

from hetflow.asset import load_asset, save_asset
from hetflow.errors import AssetError
from hetflow.rigid import shape_from_asset
from hetflow.tools import voxelize as vz


@pytest.fixture(scope="module")
def box_asset(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "box.obj"
    trimesh.creation.box((0.4, 0.2, 0.2)).export(str(path))
    return vz.voxelize_file(path, radius_m=0.05)[0]


def test_asset_keeps_its_mesh_bit_for_bit(tmp_path, box_asset):
    assert box_asset.mesh_vertices_m.dtype == np.float64
    assert box_asset.mesh_faces.dtype == np.int32 and box_asset.mesh_faces.shape == (12, 3)
    loaded = load_asset(save_asset(box_asset, tmp_path / "box.npz"))
    assert loaded == box_asset
    assert loaded.mesh_vertices_m.tobytes() == box_asset.mesh_vertices_m.tobytes()
    assert not loaded.mesh_faces.flags.writeable


def test_old_assets_without_mesh_still_load(tmp_path, box_asset):
    path = save_asset(box_asset, tmp_path / "box.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if not k.startswith("mesh_") or k == "mesh_sha256"}
    np.savez(tmp_path / "old.npz", **arrays)
    old = load_asset(tmp_path / "old.npz")
    assert old.mesh_vertices_m is None and old.mesh_faces is None
    assert shape_from_asset(old).mesh_vertices_m is None


def test_bad_mesh_in_asset_is_refused(tmp_path, box_asset):
    path = save_asset(box_asset, tmp_path / "box.npz")
    with np.load(path) as data:
        good = {k: data[k] for k in data.files}
    cases = {"faces only": ({k: v for k, v in good.items() if k != "mesh_vertices_m"},
                            "come together"),
             "index out of range": ({**good, "mesh_faces": good["mesh_faces"] + 100},
                                    "outside"),
             "nan vertex": ({**good, "mesh_vertices_m": good["mesh_vertices_m"] * np.nan},
                            "non-finite")}
    for name, (arrays, message) in cases.items():
        np.savez(tmp_path / "bad.npz", **arrays)
        with pytest.raises(AssetError, match=message):
            load_asset(tmp_path / "bad.npz")


def test_shape_carries_the_mesh_in_body_space(box_asset):
    shape = shape_from_asset(box_asset, radius_m=0.025)  # half size
    verts = shape.mesh_vertices_m
    assert verts.dtype == np.float32
    expected = (box_asset.mesh_vertices_m - box_asset.com_mesh_m) * 0.5
    np.testing.assert_allclose(verts, expected, atol=1e-7)
    np.testing.assert_allclose(verts.max(0), [0.1, 0.05, 0.05], atol=1e-6)
    assert (np.abs(shape.offsets_m).max(0) <= verts.max(0)).all()  # particles inside the mesh
    assert (shape.mesh_faces == box_asset.mesh_faces).all()


# --- hetflow voxelize --record -------------------------------------------------------------
def test_voxelize_record_has_view_blueprint_and_peel_layers(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader
    from test_recording import column, frames_of, read_rrd
    from test_recording_detail import blueprint_rows, views
    from hetflow.cli import main
    mesh_path, out, rrd = tmp_path / "box.obj", tmp_path / "box.npz", tmp_path / "box.rrd"
    trimesh.creation.box((0.4, 0.2, 0.2)).export(str(mesh_path))
    assert main(["voxelize", str(mesh_path), "-o", str(out), "--radius", "0.05", "--axes",
                 "x,z", "--record", str(rrd), "--record-up", "y"]) == 0
    asset = load_asset(out)
    data = read_rrd(rrd)
    import rerun as rr
    up_y = rr.ViewCoordinates.RIGHT_HAND_Y_UP.as_arrow_array().to_pylist()[0]
    assert column(data["/"]["static"], "ViewCoordinates:xyz") == [[up_y]]  # --record-up y
    assert len(column(data["/mesh"]["static"], "Mesh3D:triangle_indices")[0]) == 12
    assert len(column(data["/particles"]["static"], "Points3D:positions")[0]) == asset.count
    # a box: every ray enters once and leaves once, so two layers per axis
    for axis in ("x", "z"):
        layer = data[f"/peel/{axis}/layer"]["temporal"]
        fill = data[f"/peel/{axis}/fill"]["temporal"]
        assert frames_of(layer, "layer") == [0, 1] and frames_of(fill, "layer") == [0, 1]
        entry, exit_ = (np.array(p) for p in column(layer, "Points3D:positions"))
        w = "xyz".index(axis)
        np.testing.assert_allclose(entry[:, w], -asset.mesh_vertices_m[:, w].max(), atol=1e-6)
        np.testing.assert_allclose(exit_[:, w], asset.mesh_vertices_m[:, w].max(), atol=1e-6)
        fills = column(fill, "Points3D:positions")
        assert len(fills[0]) == 0 and len(fills[1]) == asset.count  # filled when the ray exits
    rows = blueprint_rows(rrd)
    assert {"mesh and particles", "peel x", "peel z", "voxelize"} <= set(views(rows))
    assert RrdReader(rrd).blueprints()
