"""The package as a user gets it: the wheel built from the sources, installed into a fresh
virtual environment outside the source tree, runs the command line and finds its data.

The fresh environment reuses this environment's dependencies (numba, numpy, ...) through a
.pth line instead of downloading them again; hetflow itself comes only from the wheel (the
test checks where it was imported from). Kernels come from the same disk cache as the rest of
the suite (the cache is keyed by source content, so the installed copy shares it).
"""
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "README.md", "engine", "systems", "tools", "assets")
WHEEL_MUST_HOLD = ("hetflow/__init__.py", "hetflow/scenes/__init__.py", "hetflow/scenes/rigid.py",
                   "hetflow/systems/sph.py", "hetflow/tools/voxelize.py",
                   "hetflow/assets/teapot_76.npz", "hetflow/assets/newell-teapot.txt")


def run(cmd, cwd, env=None, timeout=900):
    done = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, hetflow script, environment, work folder) of a fresh venv holding the wheel."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:  # build from a copy: nothing untracked in the checkout can leak in
        copy = shutil.copytree if (ROOT / name).is_dir() else shutil.copy2
        copy(ROOT / name, src / name, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                         if (ROOT / name).is_dir() else {}))
    run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "-w", tmp / "dist", src], cwd=tmp)
    wheel = next((tmp / "dist").glob("hetflow-*.whl"))
    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp)
    python = venv / "bin" / "python"
    purelib = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_paths()"
                                      "['purelib'])"], cwd=tmp).strip())
    (purelib / "_outer_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    run([sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps",
         "--no-index", wheel], cwd=tmp)
    env = {k: v for k, v in os.environ.items()  # as a user runs it: no source tree, no
           if k not in ("PYTHONPATH", "NUMBA_ENABLE_CUDASIM")}  # simulator
    work = tmp / "work"
    work.mkdir()
    return python, venv / "bin" / "hetflow", env, work, wheel


def test_wheel_holds_every_subpackage_and_the_data(installed):
    names = set(zipfile.ZipFile(installed[4]).namelist())
    missing = [n for n in WHEEL_MUST_HOLD if n not in names]
    assert not missing, f"wheel lacks {missing}"


def test_installed_package_is_the_wheel_and_finds_its_data(installed):
    python, _, env, work, _ = installed
    probe = ("import json, hetflow, numpy as np; from hetflow.rigid import teapot_shape;"
             "from hetflow.tools.teapot import read_newell; s = teapot_shape(0.006);"
             "print(json.dumps({'file': hetflow.__file__, 'name': s.name, 'count': s.count,"
             "'offsets': s.offsets_m.tolist(), 'newell': read_newell()[0].shape,"
             "'all': sorted(hetflow.__all__), 'World': hetflow.World.__module__,"
             "'paper': [(b.name, b.count) for b in hetflow.scenes.make('paper-s1').shapes]}))")
    found = json.loads(run([python, "-c", probe], cwd=work, env=env))
    assert Path(found["file"]).resolve().is_relative_to(python.parent.parent.resolve())
    assert (found["name"], found["count"]) == ("teapot_76", 76)
    from hetflow.rigid import teapot_shape  # the source tree's asset, same scaling
    np.testing.assert_array_equal(np.array(found["offsets"], np.float32),
                                  teapot_shape(0.006).offsets_m)
    assert found["newell"] == [306, 3]
    assert found["World"] == "hetflow.world" and "World" in found["all"]
    assert found["paper"] == [["teapot_76", 76]]  # the paper scene's bodies: the real teapot


@pytest.mark.slow
def test_installed_cli_runs_paper_s1(installed):
    python, hetflow, env, work, _ = installed
    assert "hetflow " in run([hetflow, "--version"], cwd=work, env=env)
    info = json.loads(run([hetflow, "info", "--json"], cwd=work, env=env))
    assert "paper-s1" in info["scenes"]
    result = json.loads(run([hetflow, "run", "paper-s1", "--frames", "2", "--json"],
                            cwd=work, env=env))
    assert result["frames"] == 2
    assert result["scene_info"]["teapot_shape"] == "teapot_76"
    assert result["stats"]["bodies"] == result["scene_info"]["bodies"] == 200  # S1: 200
