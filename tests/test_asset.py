"""Particle asset files: exact round trip, validation of corrupt files, mass properties, cache."""
import dataclasses
import zipfile

import numpy as np
import pytest
import trimesh

from hetflow.asset import (ParticleAsset, asset_from_mesh, cube_mass_properties, load_asset,
                           make_asset, save_asset)
from hetflow.errors import AssetError, MeshError, ParameterError
from hetflow.tools import voxelize as vz

INERTIA_RTOL = 1e-9


@pytest.fixture(scope="module")
def cube_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "cube.obj"
    trimesh.creation.box((1.0, 1.0, 1.0)).export(str(path))
    return path


@pytest.fixture(scope="module")
def cube_asset(cube_file):
    return vz.voxelize_file(cube_file, radius_m=0.05)[0]


def arrays_of(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def write_arrays(path, arrays):
    np.savez(path, **arrays)
    return path


def test_round_trip_bit_for_bit(tmp_path, cube_asset):
    path = save_asset(cube_asset, tmp_path / "a.npz")
    loaded = load_asset(path)
    assert loaded == cube_asset
    for f in dataclasses.fields(ParticleAsset):
        a, b = getattr(cube_asset, f.name), getattr(loaded, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
        else:
            assert type(a) is type(b) and a == b
    again = load_asset(save_asset(loaded, tmp_path / "b.npz"))
    assert again == cube_asset
    assert loaded.centres_body_m.dtype == np.float32
    assert not loaded.centres_body_m.flags.writeable


def test_mass_properties_of_the_unit_cube(cube_asset):
    """Cubes of side pitch tile the unit cube exactly: volume 1, com 0, I = diag(1/6)."""
    assert cube_asset.volume_m3 == pytest.approx(1.0, rel=1e-12)
    assert np.allclose(cube_asset.com_mesh_m, 0.0, atol=1e-12)
    assert np.allclose(cube_asset.inertia_com_m5, np.eye(3) / 6.0, rtol=INERTIA_RTOL, atol=1e-12)
    mass, inertia = cube_asset.mass_properties(1000.0)
    assert mass == pytest.approx(1000.0) and inertia[0, 0] == pytest.approx(1000.0 / 6.0)
    with pytest.raises(ParameterError):
        cube_asset.mass_properties(-1.0)
    assert np.abs(cube_asset.centres_body_m.mean(axis=0)).max() < 1e-6


def test_inertia_of_an_off_centre_bar():
    """Two cubes side by side along x: parallel-axis terms only about y and z."""
    volume, com, inertia = cube_mass_properties(np.array([[1.0, 2, 3], [2.0, 2, 3]]), 1.0)
    assert volume == 2.0 and np.allclose(com, [1.5, 2, 3])
    own = 2.0 / 6.0
    assert np.allclose(inertia, np.diag([own, own + 0.5, own + 0.5]))


def test_loader_rejects_corrupt_files(tmp_path, cube_asset):
    good = arrays_of(save_asset(cube_asset, tmp_path / "good.npz"))
    bad_cases = {
        "missing key": {k: v for k, v in good.items() if k != "inertia_com_m5"},
        "wrong shape": {**good, "centres_body_m": good["centres_body_m"][:, :2]},
        "wrong dtype": {**good, "centres_body_m": good["centres_body_m"].astype(np.float64)},
        "nan centre": {**good, "centres_body_m": np.where(np.arange(3) == 1, np.nan,
                                                          good["centres_body_m"])
                       .astype(np.float32)},
        "zero radius": {**good, "radius_m": np.array(0.0), "pitch_m": np.array(0.0)},
        "negative radius": {**good, "radius_m": np.array(-0.05), "pitch_m": np.array(-0.1)},
        "pitch not 2R": {**good, "pitch_m": np.array(0.3)},
        "not about com": {**good, "centres_body_m": good["centres_body_m"] + np.float32(0.2)},
        "bad inertia": {**good, "inertia_com_m5": -good["inertia_com_m5"]},
        "inf com": {**good, "com_mesh_m": np.array([np.inf, 0, 0])},
        "string is number": {**good, "mode": np.array(3.0)},
        "bad mode": {**good, "mode": np.array("liquid")},
        "empty": {**good, "centres_body_m": np.zeros((0, 3), np.float32)},
        "future format": {**good, "format_version": np.array(99)},
    }
    messages = {}
    for name, arrays in bad_cases.items():
        path = write_arrays(tmp_path / f"{name.replace(' ', '_')}.npz", arrays)
        with pytest.raises(AssetError) as info:
            load_asset(path)
        messages[name] = str(info.value)
    assert "missing keys ['inertia_com_m5']" in messages["missing key"]
    assert "non-finite" in messages["nan centre"]
    assert "radius_m must be positive" in messages["zero radius"]
    assert "centre of mass" in messages["not about com"]


def test_loader_rejects_non_npz_and_pickles(tmp_path, cube_asset):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(AssetError, match="not a readable"):
        load_asset(garbage)
    good = save_asset(cube_asset, tmp_path / "good.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(AssetError):
        load_asset(truncated)
    pickled = write_arrays(tmp_path / "pickled.npz",
                           {**arrays_of(good), "mode": np.array({"a": 1}, dtype=object)})
    with pytest.raises(AssetError):
        load_asset(pickled)
    with pytest.raises(AssetError, match="no such"):
        load_asset(tmp_path / "absent.npz")
    with zipfile.ZipFile(tmp_path / "zip.npz", "w") as z:
        z.writestr("centres_body_m.npy", b"\x93NUMPY garbage")
    with pytest.raises(AssetError):
        load_asset(tmp_path / "zip.npz")


def test_make_asset_validates():
    with pytest.raises(AssetError):
        make_asset(np.zeros((0, 3)), 0.1, mesh_sha256="x", mode="solid", axes="z",
                   pairing="winding", combine="all")


def test_asset_from_mesh_caches(tmp_path, cube_file, monkeypatch):
    cache = tmp_path / "cache"
    first = asset_from_mesh(cube_file, radius=0.05, cache_dir=cache)
    files = list(cache.glob("*.npz"))
    assert first.count == 1000 and len(files) == 1
    calls = []
    monkeypatch.setattr(vz, "voxelize_file", lambda *a, **k: calls.append(1))
    second = asset_from_mesh(cube_file, radius=0.05, cache_dir=cache)
    assert second == first and not calls  # served from the cache
    monkeypatch.undo()
    other = asset_from_mesh(cube_file, radius=0.1, cache_dir=cache)  # new parameters: new entry
    assert other.count == 125 and len(list(cache.glob("*.npz"))) == 2
    env_cache = tmp_path / "env"
    monkeypatch.setenv("HETFLOW_CACHE_DIR", str(env_cache))
    asset_from_mesh(cube_file, count=8)
    assert len(list(env_cache.glob("*.npz"))) == 1
    files[0].write_bytes(b"corrupt")  # a corrupt cache entry is rebuilt
    assert asset_from_mesh(cube_file, radius=0.05, cache_dir=cache) == first
    with pytest.raises(MeshError):
        asset_from_mesh(tmp_path / "none.obj", radius=0.05, cache_dir=cache)
