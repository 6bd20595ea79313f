"""Issue 14: the fuzz runner catches what it must (untyped exceptions, hangs, silent
garbage) and the soak loop reports memory and errors (tools/bench_fuzz.py, bench_soak.py)."""
import argparse
import json
import time

import numpy as np
import pytest

from hetflow.errors import ParameterError
from hetflow.tools import bench_fuzz, bench_soak


def fake_target(monkeypatch, check):
    from hypothesis import strategies as st
    monkeypatch.setitem(bench_fuzz.TARGETS, "fake", (lambda: st.tuples(st.integers(0, 9)),
                                                      check, 5000))


def test_untyped_exception_fails_the_target(monkeypatch):
    def check(i):
        bench_fuzz.typed(lambda: [][i])  # IndexError is not a HetflowError
    fake_target(monkeypatch, check)
    r = bench_fuzz.run_target("fake", 20, seed=1)
    assert not r["ok"] and "IndexError" in r["failure"] and "fuzz(" in r["failure"]


def test_typed_errors_pass(monkeypatch):
    def check(i):
        assert bench_fuzz.typed(lambda: (_ for _ in ()).throw(ParameterError("bad"))) is None
    fake_target(monkeypatch, check)
    assert bench_fuzz.run_target("fake", 20, seed=1)["ok"]


def test_hang_is_interrupted(monkeypatch):
    monkeypatch.setattr(bench_fuzz, "HANG_S", 0.2)
    with pytest.raises(bench_fuzz.FuzzHang):
        with bench_fuzz.watchdog():
            time.sleep(2.0)


def test_silent_garbage_is_caught():
    world = bench_fuzz.small_world()
    world.add_fluid_block(np.zeros((3, 3)))
    world.fluid["x"].host[1, 0] = np.inf
    with pytest.raises(AssertionError, match="silent garbage"):
        bench_fuzz.assert_state_sane(world)


def test_bench_fuzz_cli_writes_json(tmp_path, capsys):
    out = tmp_path / "fuzz.json"
    args = argparse.Namespace(examples=10, targets="params,water", seed=3, json=True,
                              out=str(out))
    assert bench_fuzz.run(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text()) and printed["failed"] == []
    with pytest.raises(ParameterError, match="targets"):
        bench_fuzz.run(argparse.Namespace(examples=10, targets="nope", seed=0, json=True,
                                          out=None))


def soak_world():
    from hetflow.params import BoxContainer, FluidMaterial, WorldParams
    from hetflow.world import World
    world = World(WorldParams(FluidMaterial.water(0.01, 0.1),
                              BoxContainer((0, 0, 0), (0.2, 0.2, 0.2))), systems=[])
    world.add_fluid_block(np.full((4, 3), 0.1))
    return world


def test_soak_samples_memory_and_reports_errors():
    r = bench_soak.soak(soak_world(), 9, sample_every=4)
    assert [s["frame"] for s in r["samples"]] == [4, 8, 9] and r["errors"] == []
    assert all(s["rss_mib"] > 0 for s in r["samples"])

    def spoil(world, frame):  # the spawn/despawn hook: here it plants a NaN at frame 5
        if frame == 5:
            world.fluid["x"].host[2] = np.nan
    r = bench_soak.soak(soak_world(), 9, sample_every=4, on_frame=spoil)
    assert r["frames_done"] == 5 and len(r["errors"]) == 1
    assert r["errors"][0]["frame"] == 5 and "NonFiniteStateError" in r["errors"][0]["error"]
    assert bench_soak.summarise(r)["rss_growth_mib"] is None  # too few samples to judge


def test_bench_gpu_teapots_start_inside_a_tank_tall_enough_and_apart():
    """bench gpu's 'fluid N + T teapots' (tools/bench_gpu.teapot_world): the tank grows to
    hold every layer (its faces hold bodies: add_bodies refuses one outside), and after a
    frame the stack is still mostly culled (apart, in the air: the case measured on
    2026-12-13), a few over the fluid F; no body thrown (|v| well below the fall speed)."""
    from hetflow.schema import BODY_F
    from hetflow.tools.bench_gpu import teapot_world
    w = teapot_world(4096, 600, backend="cpu")
    c, x = w.params.container, w.tables["body"].host("x")
    assert len(x) == 600 and c.max_m[1] > 2 * w.fluid.host("x")[:, 1].max()
    w.step()
    flags, v = w.tables["body"].host("flags"), w.tables["body"].host("v")
    assert (flags == 0).mean() > 0.8 and ((flags & BODY_F) != 0).any()
    assert np.abs(v).max() < 1.0  # m/s: one frame of free fall is ~0.16


def test_bench_gpu_without_a_device_is_cuda_unavailable(monkeypatch):
    from hetflow import backend
    from hetflow.errors import CudaUnavailableError
    from hetflow.tools import bench_gpu
    monkeypatch.setattr(backend, "cuda_available", lambda: False)
    args = argparse.Namespace(fluid="64", teapots="0", paper=False, scenes="1", steps=1,
                              graphs="on", no_profile=True, checks="on", json=True, out=None)
    with pytest.raises(CudaUnavailableError):
        bench_gpu.run(args)


@pytest.mark.parametrize("bad, says", [
    ({"scenes": "S5"}, "--scenes must list some of .* got \\['S5'\\]"),
    ({"steps": 0}, "--steps must be an integer >= 1, got 0"),
    ({"warmup": -1}, "--warmup must be an integer >= 0, got -1"),
    ({"settle_frames": -2}, "--settle-frames must be an integer >= 0, got -2")])
def test_bench_paper_names_the_bad_argument(bad, says):
    from hetflow.tools import bench_paper
    args = argparse.Namespace(**{"placements": None, "scenes": "S1", "steps": 1, "warmup": 0,
                                 "settle_frames": 0, "backend": None, "json": True, **bad})
    with pytest.raises(ParameterError, match=says):
        bench_paper.run(args)  # refused before any scene is built


@pytest.mark.parametrize("argv, says", [
    (["bench", "fluid", "--particles", "abc"], "--particles must be comma-separated integers"),
    (["bench", "fluid", "--particles", "8192,4"], "--particles must be an integer >= 8, got 4"),
    (["bench", "fluid", "--steps", "0"], "--steps must be an integer >= 1, got 0"),
    (["bench", "peer", "--particles", "1e5", "--device", "cpu"], "comma-separated integers"),
    (["bench", "paper", "--placements", "cpu", "--steps", "0"], "--steps must be an integer >= 1"),
    (["bench", "validate", "--resolutions", "16,x"], "--resolutions must be comma-sep"),
    (["bench", "soak", "--fluid", "2"], "--fluid must be an integer >= 8, got 2"),
    (["bench", "startup", "--repeats", "0"], "--repeats must be an integer >= 1, got 0")])
def test_bench_arguments_are_refused_by_name(argv, says):
    from hetflow.cli import build_parser
    args = build_parser().parse_args(argv)
    with pytest.raises(ParameterError, match=says):
        args.func(args)


def test_bench_outputs_refuse_device_nodes():
    from hetflow.errors import OutputError
    args = argparse.Namespace(frames=1, sample_every=1, bodies=1, fluid=8, backend=None,
                              json=True, out="/dev/full")
    with pytest.raises(OutputError):
        bench_soak.run(args)


def test_soak_churn_spawns_and_despawns_through_the_game_api():
    from hetflow.params import BoxContainer, FluidMaterial, WorldParams
    from hetflow.rigid import box_shape
    from hetflow.scenes.fluid import lattice_block
    from hetflow.scenes.rigid import plate
    from hetflow.world import World
    s = 0.02
    # tall enough for Churn's spawn sites (0.3-0.6 m above the plate): its faces hold bodies
    world = World(WorldParams(FluidMaterial.water(s, 0.1),
                              BoxContainer((0, 0, 0), (0.4, 0.8, 0.4))))
    world.add_fluid_block(lattice_block((0.15, 0.0, 0.15), (3, 2, 3), s))
    world.add_static(plate((0.02, 0.02), (0.38, 0.38), 0.02, 0.005), 0.01)
    shape = box_shape((2, 2, 2), 0.01)
    first = world.add_bodies(shape, [(0.1, 0.2, 0.1), (0.3, 0.2, 0.3), (0.1, 0.2, 0.3)])
    churn = bench_soak.Churn(world, every=2, k=1, fluid_every=1, fluid_n=8)
    r = bench_soak.soak(world, 5, sample_every=5, on_frame=churn)
    assert r["errors"] == [] and r["frames_done"] == 5
    ids = world.body_poses()[0].tolist()
    assert len(ids) == 3 and ids[:1] == first[2:] and min(ids[1:]) > max(first)  # 2 rounds
    rep = churn.report()["churn"]
    assert rep == {"spawned_bodies": 2, "despawned_bodies": 2, "spawned_fluid": 2,
                   "despawned_fluid": 1}
    fluid_entities = sorted({int(e) for e in world.fluid.host("entity")})
    assert len(fluid_entities) == 2 and churn.fluid_block == fluid_entities[-1]
    assert len(world.fluid) == 18 + 8


def test_bench_broadphase_refuses_unknown_scenes():
    from hetflow.cli import build_parser
    args = build_parser().parse_args(["bench", "broadphase", "--scenes", "S1,zz"])
    with pytest.raises(ParameterError, match=r"--scenes: unknown \['zz'\]"):
        args.func(args)  # before the first form compiles or a scene is built
