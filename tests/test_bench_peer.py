"""Issue 17: `hetflow bench peer` sets both engines up at equal particle count and layout
(tools/bench_peer.py). Warp itself is not a test dependency: its timing runs in the benchmark."""
import sys

import numpy as np
import pytest

from hetflow.errors import BackendError, ParameterError
from hetflow.tools import bench_peer


@pytest.mark.parametrize("layout,ratio", [("warp", 1.0), ("hetflow", 2.0)])
def test_warp_lattice_matches_warp_seeding(layout, ratio):
    s, h, count = bench_peer.warp_lattice(62500, layout)
    assert h / s == pytest.approx(ratio)
    # Warp's own example: h = 0.8, 62,500 particles (25 x 100 x 25) at spacing h.
    if layout == "warp":
        assert s == pytest.approx(0.8) and count == 25 * 100 * 25


@pytest.mark.parametrize("layout", bench_peer.LAYOUTS)
def test_hetflow_world_has_the_count_and_layout(layout):
    _, _, count = bench_peer.warp_lattice(5000, layout)
    world = bench_peer.hetflow_world(count, layout, "cpu")
    mat = world.params.fluid
    assert len(world.fluid) == count
    want = bench_peer.WARP_H_OVER_S if layout == "warp" else 2.0
    assert mat.smoothing_length_m / mat.particle_spacing_m == pytest.approx(want)
    x = world.fluid.host("x")
    d = np.sort(np.abs(np.diff(np.unique(x[:, 0]))))
    assert d[0] == pytest.approx(mat.particle_spacing_m, rel=1e-5)


def test_missing_warp_is_a_typed_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "warp", None)  # import warp -> ImportError
    with pytest.raises(BackendError, match="warp-lang"):
        bench_peer._import_warp()


def test_bad_options_are_typed_errors():
    from hetflow.cli import build_parser
    for argv in (["bench", "peer", "--particles", "10"], ["bench", "peer", "--layouts", "x"]):
        args = build_parser().parse_args(argv + ["--device", "cpu"])
        with pytest.raises(ParameterError):
            args.func(args)
