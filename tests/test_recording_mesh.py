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
