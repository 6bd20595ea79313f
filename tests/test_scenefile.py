"""TOML scene files (issue 15): the packaged box-drop.toml builds the box-drop scene byte
for byte, a scene from defaults runs, `hetflow run FILE.toml`, and every error names the
file, the key and the problem."""
import json

import numpy as np
import pytest

from hetflow import scenes
from hetflow.cli import main
from hetflow.errors import SceneError
from hetflow.scenefile import build_scene, builtin_scene_files, load_scene, resolve


def test_packaged_scene_files_are_found():
    assert {"box-drop.toml", "teapot-tank.toml"} <= set(builtin_scene_files())
    assert resolve("box-drop.toml").is_file()
    with pytest.raises(SceneError, match="no such scene file"):
        resolve("nothing-here.toml")


def test_box_drop_file_equals_the_named_scene():
    a, b = load_scene(resolve("box-drop.toml")), scenes.make("box-drop")
    assert a.params == b.params and a.rigid.dem == b.rigid.dem
    for name, table in b.tables.items():
        for key, col in table.columns.items():
            np.testing.assert_array_equal(a.tables[name][key].host, col.host,
                                          err_msg=f"{name}.{key}")
    for _ in range(2):
        a.step()
        b.step()
    np.testing.assert_array_equal(a.tables["body"].host("x"), b.tables["body"].host("x"))


def test_teapot_tank_runs_from_defaults(capsys):
    assert main(["run", "teapot-tank.toml", "--frames", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["scene_info"]["name"] == "teapot-tank" and out["stats"]["bodies"] == 3


MINIMAL = {"fluid": {"spacing_m": 0.02, "height_m": 0.1},
           "container": {"min_m": [0, 0, 0], "max_m": [0.2, 0.2, 0.2]}}


def with_(**parts):
    doc = json.loads(json.dumps(MINIMAL))
    doc.update(parts)
    return doc


@pytest.mark.parametrize("doc, key, problem", [
    (with_(colour="red"), "colour", "unknown key"),
    ({"container": MINIMAL["container"]}, "fluid", "missing"),
    (with_(body=[{"shape": "box", "counts": [1, 1, 1], "radius_m": 0.01,
                  "position_m": [0, 1]}]), r"body\[0\].position_m", "3 numbers"),
    (with_(body=[{"shape": "cone", "position_m": [0, 0, 0]}]), r"body\[0\].shape", "teapot"),
    (with_(body=[{"shape": "box", "counts": [1, 1, 1], "radius_m": -1,
                  "position_m": [0.1, 0.1, 0.1]}]), r"body\[0\].radius_m", "> 0"),
    (with_(body=[{"shape": "asset", "asset": "missing.npz", "position_m": [0, 0, 0]}]),
     r"body\[0\].asset", "missing.npz"),
    (with_(fluid_block=[{"min_m": [0, 0, 0], "counts": [2, 0, 2]}]),
     r"fluid_block\[0\].counts", "integers >= 1"),
    (with_(static=[{"kind": "dome", "radius_m": 0.01}]), r"static\[0\].kind", "tank"),
    (with_(solver={"frame_dt_s": -1.0}), "solver", "frame_dt_s"),
    (with_(dem={"rigid_static": {"stiffness_n_m": 0}}), "dem.rigid_static", "stiffness"),
    (with_(backend="gpu"), "backend", "cpu, cuda or auto"),
    (with_(body=[{"shape": "box", "counts": [1, 1, 1], "radius_m": 0.01,
                  "position_m": [0.1, 0.1, 0.1], "kinematic": "yes"}]),
     r"body\[0\].kinematic", "true or false"),
])
def test_errors_name_the_file_the_key_and_the_problem(doc, key, problem):
    with pytest.raises(SceneError, match=rf"^scene.toml: {key}: .*{problem}"):
        build_scene(doc, "scene.toml")


def test_file_level_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fluid\nspacing_m = 1")
    with pytest.raises(SceneError, match="bad.toml: not valid TOML"):
        load_scene(bad)
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "none.toml")
    assert main(["run", str(bad), "--frames", "1"]) != 0
