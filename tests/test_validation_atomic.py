"""Issue 14, robustness: file outputs are atomic, replace only regular files, leave no
temporaries behind and fail with OutputError (engine/atomic.py, used by every writer)."""
import os
import stat

import numpy as np
import pytest

from hetflow.asset import load_asset, make_asset, save_asset
from hetflow.atomic import atomic_write, atomic_write_json
from hetflow.errors import OutputError


def tiny_asset():
    return make_asset(np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]]), 0.01, mesh_sha256="0",
                      mode="solid", axes="x,y,z", pairing="winding", combine="all")


def test_device_node_is_refused_and_left_alone():
    before = os.stat("/dev/full")
    with pytest.raises(OutputError, match="not a regular file"):
        save_asset(tiny_asset(), "/dev/full")
    after = os.stat("/dev/full")
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev


def test_directory_is_refused(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match="directory"):
        atomic_write_json(tmp_path / "d", {"a": 1})
    assert (tmp_path / "d").is_dir()


def test_missing_directory_and_file_as_directory_are_output_errors(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        atomic_write_json(tmp_path / "no" / "x.json", {})
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError):
        atomic_write_json(tmp_path / "f" / "x.json", {})
    with pytest.raises(OutputError):
        save_asset(tiny_asset(), tmp_path / "f" / "x.npz")  # save_asset makes directories
    with pytest.raises(OutputError):
        atomic_write_json(None, {})


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")

    def broken(fh):
        fh.write("half")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError, match="writer failed"):
        atomic_write(target, broken, binary=False)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_failed_serialisation_leaves_no_temporary(tmp_path):
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "x.json", {"a": object()})
    assert list(tmp_path.iterdir()) == []


def test_replace_keeps_the_mode_and_follows_symlinks(tmp_path):
    real = tmp_path / "real.npz"
    save_asset(tiny_asset(), real)
    real.chmod(0o640)
    link = tmp_path / "link.npz"
    link.symlink_to(real)
    save_asset(tiny_asset(), link)
    assert link.is_symlink() and load_asset(link) == tiny_asset()
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.npz", "real.npz"]


def test_voxelize_cli_refuses_dev_full_before_any_work(tmp_path):
    from hetflow.cli import main
    mesh = tmp_path / "cube.obj"
    import trimesh
    trimesh.creation.box((1.0, 1.0, 1.0)).export(str(mesh))
    assert main(["voxelize", str(mesh), "-o", "/dev/full", "--radius", "0.1"]) == 2
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)
    assert main(["voxelize", str(mesh), "-o", str(tmp_path), "--radius", "0.1"]) == 2
    out = tmp_path / "sub" / "cube.npz"
    assert main(["voxelize", str(mesh), "-o", str(out), "--radius", "0.1"]) == 0
    assert load_asset(out).count > 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["cube.npz"]
