"""The command line as a user meets it: version, scene options, Ctrl-C, tables, JSON output,
output names, progress in a log."""
import io
import json

import pytest

import hetflow
from hetflow import scenes
from hetflow.cli import main
from hetflow.progress import Progress
from hetflow.scheduler import SystemTiming

SMALL = ["-o", "resolution=4", "-o", "depth_cells=2"]


def test_version(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"hetflow {hetflow.__version__}"


def test_public_api_names_resolve():
    missing = [name for name in hetflow.__all__ if not hasattr(hetflow, name)]
    assert not missing
    from hetflow import BoxContainer, DemParams, FluidMaterial, Recorder, SolverParams, World
    from hetflow import WorldParams, load_asset, scenes as s
    assert World.__module__ == "hetflow.world" and s is scenes
    assert all(callable(x) for x in (BoxContainer, DemParams, FluidMaterial, Recorder,
                                     SolverParams, WorldParams, load_asset))


def test_info_under_the_cuda_simulator(capsys):
    assert main(["info", "--json"]) == 0  # the suite runs with NUMBA_ENABLE_CUDASIM=1
    found = json.loads(capsys.readouterr().out)
    assert found["cuda"] and found["cuda_simulator"] and "simulator" in found["cuda_device"]
    assert found["cpu_cores"] >= 1 and "paper-s1" in found["scenes"]
    assert "box-drop.toml" in found["scene_files"] and "hetflow-" in found["kernel_cache"]


def test_info_scene_lists_its_options_with_defaults_and_units(capsys):
    assert main(["info", "dam-break"]) == 0
    text = capsys.readouterr().out
    line = next(ln for ln in text.splitlines() if ln.split()[:1] == ["L_m"])
    assert "0.146" in line and " m " in line  # default and unit
    assert main(["info", "dam-break", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["options"]}
    assert rows["resolution"]["default"] == 16 and rows["resolution"]["type"] == "int"
    assert main(["info", "no-such-scene"]) == 2
    assert main(["info", "paper-s1", "--json"]) == 0  # a registered wrapper shows its defaults
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)["options"]}
    assert rows["into_fluid"]["default"] == 0.1 and rows["seed"]["default"] == 0


def test_ctrl_c_ends_the_run_with_130_and_closes_the_recording(tmp_path, monkeypatch, capsys):
    make = scenes.make

    def interrupted_after_two_frames(*args, **kwargs):
        world = make(*args, **kwargs)
        step = world.step

        def step_or_interrupt():
            if world.frame >= 2:
                raise KeyboardInterrupt
            step()
        world.step = step_or_interrupt
        return world
    monkeypatch.setattr(scenes, "make", interrupted_after_two_frames)
    out = tmp_path / "cut.rrd"
    rc = main(["run", "dam-break", *SMALL, "--frames", "50", "--record", str(out)])
    assert rc == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "hetflow: interrupted (run)"
    rr = pytest.importorskip("rerun")
    from rerun.chunk import RrdReader
    paths = {c.entity_path for c in RrdReader(out).stream().to_chunks()}
    assert any("fluid" in p for p in paths)  # frames before the interrupt were written
    assert rr is not None


def test_timing_table_columns_align_for_long_names():
    from hetflow.scheduler import Scheduler
    table = Scheduler.timing_table(type("S", (), {"timings": {
        "sort": SystemTiming("cpu"), "a_very_long_system_name_indeed": SystemTiming("cuda")}})())
    lines = table.splitlines()
    starts = {ln.index(dev) for ln, dev in zip(lines[1:3], ("cpu", "cuda"))}
    assert len(starts) == 1 and lines[0].index("device") in starts


def test_physics_lines_align_for_long_names():
    from hetflow.commands import stats_table
    lines = stats_table({"culling": True, "broad_phase_particles_mean": 15200.5,
                         "dt_s": 2.25e-4}).splitlines()
    assert len({len(ln) - len(ln.split()[-1]) for ln in lines}) == 1  # values start together
    assert lines[1].split() == ["broad_phase_particles_mean", "15200.5"]


def test_voxelize_json_and_output_suffix(tmp_path, capsys):
    trimesh = pytest.importorskip("trimesh")
    mesh = tmp_path / "cube.obj"
    trimesh.creation.box((1.0, 1.0, 1.0)).export(str(mesh))
    assert main(["voxelize", str(mesh), "-o", str(tmp_path / "cube.npz"), "--radius", "0.1",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["particles"] == 125 and result["radius_m"] == 0.1
    assert main(["voxelize", str(mesh), "-o", str(tmp_path / "cube.obj2"), "--radius",
                 "0.1"]) == 2
    assert "must end in .npz" in capsys.readouterr().err
    assert not (tmp_path / "cube.obj2").exists()


def test_progress_is_sparse_in_a_log():
    log = io.StringIO()
    bar = Progress(1000, "job", delay_s=0.0, stream=log, tty=False, log_every_s=0.0)
    for k in range(1, 1001):
        bar.update(k)
    bar.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 10 and "\r" not in log.getvalue()
    assert lines[-1].startswith("job: 1000/1000 (100%)")


def test_tick_takes_numpy_scalars():
    import numpy as np
    from hetflow.errors import ParameterError
    world = scenes.make("dam-break", resolution=4, depth_cells=2)
    alpha = world.tick(np.float32(0.25 * world.params.solver.frame_dt_s))
    assert alpha == pytest.approx(0.25, rel=1e-6) and world.frame == 0
    with pytest.raises(ParameterError, match="real_dt_s"):
        world.tick("0.01")


def test_backend_as_a_scene_option_and_record_names(tmp_path, capsys):
    assert main(["run", "dam-break", *SMALL, "--frames", "1", "-o", "backend=cpu",
                 "--backend", "cuda"]) == 2
    assert "backend given twice" in capsys.readouterr().err
    assert main(["run", "dam-break", *SMALL, "--frames", "1", "--record",
                 str(tmp_path / "out.txt")]) == 2
    assert "must end in .rrd" in capsys.readouterr().err
    device = tmp_path / "dev.rrd"
    device.symlink_to("/dev/null")  # an .rrd name that is a character device
    assert main(["run", "dam-break", *SMALL, "--frames", "1", "--record", str(device)]) == 2
    assert "not a regular file" in capsys.readouterr().err
