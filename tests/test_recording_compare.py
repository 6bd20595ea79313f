"""Issue 18: two runs of one scene in one recording (roots a/ and b/) with a diff series."""
import numpy as np
import pytest

pytest.importorskip("rerun")
from hetflow import scenes  # noqa: E402
from test_recording import column, frames_of, read_rrd, tiny_world  # noqa: E402
from test_recording_detail import blueprint_rows, views  # noqa: E402


def diff_series(data, key):
    batches = data[f"/diff/{key}"]["temporal"]
    return frames_of(batches), [v[0] for v in column(batches, "Scalars:scalars")]


def test_two_runs_one_recording_with_a_diff_series(tmp_path):
    from hetflow.recording_compare import CompareRecorder, fluid_max_position_m
    a, b = tiny_world(), tiny_world()
    nudge_m = 1e-3
    b.fluid.host("x")[3, 0] += nudge_m
    out = tmp_path / "ab.rrd"
    frames = 3
    with CompareRecorder(a, b, out, names=("before", "after")) as cmp:
        for _ in range(frames):
            a.step()
    assert a.frame == b.frame == frames  # the comparer stepped the second world
    data = read_rrd(out)
    for root in ("a", "b"):
        assert frames_of(data[f"/{root}/world/fluid"]["temporal"]) == list(range(frames + 1))
        assert data[f"/{root}/world"]["static"] and data[f"/{root}/stats/kinetic_energy_J"]
    np.testing.assert_allclose(column(data["/a/world/fluid"]["temporal"],
                                      "Points3D:positions")[-1], a.fluid.host("x"), atol=1e-6)
    np.testing.assert_allclose(column(data["/b/world/fluid"]["temporal"],
                                      "Points3D:positions")[-1], b.fluid.host("x"), atol=1e-6)
    index, values = diff_series(data, "fluid_max_position_m")
    assert index == list(range(frames + 1))
    assert values[0] == pytest.approx(nudge_m, rel=1e-3)
    assert values[-1] == pytest.approx(fluid_max_position_m(a, b), rel=1e-6)
    assert cmp.max_diff["fluid_max_position_m"] == pytest.approx(max(values), rel=1e-6)
    assert diff_series(data, "body_max_position_m")[1] == [0.0] * (frames + 1)
    names = views(blueprint_rows(out))
    assert {"before (world)", "after (world)", "fluid_max_position_m", "before events"} <= \
        set(names)


def test_cli_record_compare_same_backend_is_identical(tmp_path):
    from hetflow.cli import main
    out = tmp_path / "cmp.rrd"
    rc = main(["run", "dam-break", "-o", "resolution=4", "-o", "depth_cells=2", "--frames", "2",
               "--record", str(out), "--record-compare", "cpu", "--json"])
    assert rc == 0
    data = read_rrd(out)
    index, values = diff_series(data, "fluid_max_position_m")
    assert index == [0, 1, 2] and values == [0.0, 0.0, 0.0]  # deterministic: same run twice
    assert frames_of(data["/b/world/fluid"]["temporal"]) == [0, 1, 2]


def test_compare_refuses_different_scenes(tmp_path):
    from hetflow.errors import ParameterError
    from hetflow.recording_compare import differences
    a = tiny_world()
    b = scenes.make("dam-break", resolution=5, depth_cells=2)
    with pytest.raises(ParameterError, match="same scene"):
        differences(a, b)
