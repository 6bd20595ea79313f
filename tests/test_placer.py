"""The adaptive placement (engine/placer.py): candidates, measurement, hysteresis, re-tests,
and the scheduler switching devices mid-run without losing or changing state."""
import time
from types import SimpleNamespace

import numpy as np
import pytest

from hetflow import scheduler as scheduler_module
from hetflow.errors import ParameterError
from hetflow.pipeline import fluid_pipeline, rigid_pipeline
from hetflow.placer import AutoParams, AutoPlacer, candidates, choose, placement_groups
from hetflow.scenes.fluid import fluid_block
from hetflow.scheduler import Scheduler
from hetflow.table import CPU, CUDA
from test_cuda_rigid import POSE_ATOL_M, tiny_world

RIGID_GROUPS = placement_groups(rigid_pipeline())
ALL_CUDA = "broad_phase@cuda, fluid_box..integrate_bodies@cuda"
PAPER_MIX = "broad_phase@cpu, fluid_box..integrate_bodies@cuda"
ALL_CPU = "broad_phase@cpu, fluid_box..integrate_bodies@cpu"


def test_groups_put_the_broad_phase_alone():
    names = [s.name for s in rigid_pipeline()]
    assert names[:2] == ["fluid_box", "broad_phase"]
    assert RIGID_GROUPS[0] == ["broad_phase"]
    # substeps repeat: fluid_box (first) reads what the last group wrote, so it joins it
    assert RIGID_GROUPS[1] == names[:1] + names[2:]
    assert placement_groups(fluid_pipeline()) == [[s.name for s in fluid_pipeline()]]


def test_candidates_keep_pins_and_drop_what_the_scheduler_refuses():
    groups = [["a"], ["b", "c"]]
    assert candidates(groups, {}, False) == [{"a": CPU, "b": CPU, "c": CPU}]
    both = candidates(groups, {"c": CPU}, True)
    assert both[0] == {"a": CUDA, "b": CUDA, "c": CPU} and len(both) == 4
    assert all(c["c"] == CPU for c in both)
    placer = rigid_placer(None)
    assert placer.keys == [ALL_CUDA, PAPER_MIX, ALL_CPU]  # CUDA broad phase + CPU rest: refused
    assert "transform_bodies" in placer.rejected[0][1]


def test_choose_switches_only_past_the_margin():
    assert choose(None, {"a": 2.0, "b": 1.0}, 0.15) == "b"
    assert choose("a", {"a": 1.0, "b": 0.9}, 0.15) == "a"     # 10% faster: stay
    assert choose("a", {"a": 1.0, "b": 0.8}, 0.15) == "b"     # 20% faster: switch
    assert choose("b", {"a": 1.0, "b": 1.1}, 0.15) == "b"


def fake_world(frame=0, fluid=100, bodies=4):
    tables = {"fluid": [0] * fluid, "body": [0] * bodies, "static_particle": []}
    return SimpleNamespace(frame=frame, tables=tables)


def drive(placer, cost_ms, frames, world=None, substeps=2):
    """Run `frames` frames, each costing cost_ms[key of the running placement] per substep;
    returns the keys run, frame by frame."""
    running, seen = getattr(placer, "running", None) or placer.first(), []
    world = world or fake_world()
    for _ in range(frames):
        key = placer.keys[placer.options.index(running)]
        seen.append(key)
        new, _ = placer.frame_done(world, 1e-3 * cost_ms[key] * substeps, substeps)
        running = placer.running = new or running
        world.frame += 1
    return seen


def rigid_placer(params):
    check = Scheduler(rigid_pipeline(), placement="cpu")._check_placement
    return AutoPlacer(RIGID_GROUPS, {}, True, params, validate=check)


def test_placer_measures_each_candidate_then_runs_the_fastest():
    p = AutoParams(warmup_frames=1, probe_frames=3)
    placer = rigid_placer(p)
    cost = {ALL_CUDA: 1.0, PAPER_MIX: 0.7, ALL_CPU: 2.0}
    seen = drive(placer, cost, 12)
    # 1 warm-up + 3 timed frames each (the CPU one is within far_ratio of the best)
    assert seen[:4] == [ALL_CUDA] * 4 and seen[4:8] == [PAPER_MIX] * 4
    assert seen[8:12] == [ALL_CPU] * 4
    assert placer.current == PAPER_MIX
    assert placer.measured_s[ALL_CPU] == pytest.approx(2.0e-3)
    assert drive(placer, cost, 1) == [PAPER_MIX]


def test_a_hopeless_candidate_gets_one_timed_frame():
    placer = rigid_placer(AutoParams(warmup_frames=1, probe_frames=3))
    seen = drive(placer, {ALL_CUDA: 1.0, PAPER_MIX: 1.2, ALL_CPU: 50.0}, 12)
    assert seen.count(ALL_CPU) == 2  # warm-up + one timed frame at 50x the best
    assert placer.current == ALL_CUDA and seen[-1] == ALL_CUDA


def test_retest_on_the_timer_workload_change_and_drift_with_hysteresis():
    p = AutoParams(warmup_frames=0, probe_frames=1, retest_frames=5)
    placer = rigid_placer(p)
    world = fake_world()
    cost = {ALL_CUDA: 1.0, PAPER_MIX: 1.1, ALL_CPU: 10.0}
    drive(placer, cost, 3, world)
    assert placer.current == ALL_CUDA
    # on the timer: the paper mix is re-measured (10% slower: within reach), the CPU is not
    seen = drive(placer, cost, 12, world)
    assert ALL_CPU not in seen and seen.count(PAPER_MIX) == 2
    # the mix becomes 10% faster: within the 15% margin, the placement stays
    cost[PAPER_MIX] = 0.9
    drive(placer, cost, 6, world)
    assert placer.current == ALL_CUDA
    # 25% faster: the next re-test switches
    cost[PAPER_MIX] = 0.75
    drive(placer, cost, 6, world)
    assert placer.current == PAPER_MIX
    # more fluid: re-test at once, CPU included
    world.tables["fluid"] = [0] * 1000
    seen = drive(placer, cost, 3, world)
    assert seen[1:] == [ALL_CUDA, ALL_CPU]
    reasons = [r for _, _, r in placer.decisions]
    assert "fastest" in reasons[0] and any("faster than" in r for r in reasons)
    # the running time drifts (the mix gets slow): re-test without waiting for the timer
    placer.since_test, cost[PAPER_MIX] = 0, 3.0
    seen = drive(placer, cost, 8, world)
    assert ALL_CUDA in seen[:5] and placer.current == ALL_CUDA


def test_unsettled_frames_do_not_count_and_faster_is_no_drift():
    """A placement's first frames (a plain first run, the graph capture, a compile) are not
    its steady time: frames_done with settled=False are skipped (settle_frames at most), so
    the capture's 5x does not make the fastest look slow. Once it runs, getting faster is no
    reason to re-test (the measurement follows it down); getting slower past `drift` is, and
    then the far slower candidates are left out."""
    p = AutoParams(warmup_frames=1, probe_frames=2, settle_frames=2, retest_frames=10 ** 6)
    placer = rigid_placer(p)
    cost = {ALL_CUDA: 1.0, PAPER_MIX: 1.6, ALL_CPU: 5.0}  # the CPU: over 3x the slowed 1.5
    running, seen, world, fresh = placer.first(), [], fake_world(), 0
    for _ in range(40):
        key = placer.keys[placer.options.index(running)]
        seen.append(key)
        fresh = fresh + 1 if seen[-2:-1] == [key] else 1
        settled = fresh > 3  # the warm-up frame, then two unsettled (plain run, capture)
        wall = 1e-3 * cost[key] * (1 if settled else 5)
        new, _ = placer.frame_done(world, wall, 1, settled=settled)
        running = new or running
    assert placer.current == ALL_CUDA
    assert placer.measured_s[ALL_CUDA] == pytest.approx(1.0e-3)
    assert placer.measured_s[PAPER_MIX] == pytest.approx(1.6e-3)
    assert seen[:5] == [ALL_CUDA] * 5  # warm-up, 2 unsettled, 2 timed
    tested = len(placer.decisions)
    cost[ALL_CUDA] = 0.4
    drive(placer, cost, 60, world, substeps=1)
    assert len(placer.decisions) == tested and placer.current == ALL_CUDA
    assert placer.measured_s[ALL_CUDA] < 0.5e-3 * (1 + p.drift)
    cost[ALL_CUDA] = 1.5  # slower than measured past drift: a re-test, the CPU left out
    seen = drive(placer, cost, 40, world, substeps=1)
    assert PAPER_MIX in seen and ALL_CPU not in seen
    assert len(placer.decisions) > tested


def test_one_slow_frame_is_no_drift_but_slow_frames_are():
    """The running time is the median of the last drift_frames frames: one frame 20x slow
    (a GC pause, the OS: an H200 run of S1 re-tested on one) starts no re-test; a run of
    them does."""
    p = AutoParams(warmup_frames=0, probe_frames=1, retest_frames=10 ** 6, drift_frames=8)
    placer = rigid_placer(p)
    world = fake_world()
    drive(placer, {ALL_CUDA: 1.0, PAPER_MIX: 1.6, ALL_CPU: 4.0}, 5, world, substeps=1)
    assert placer.current == ALL_CUDA
    tested = len(placer.decisions)
    for _ in range(3):
        drive(placer, {ALL_CUDA: 1.0}, 6, world, substeps=1)
        assert placer.frame_done(world, 20e-3, 1) == (None, [])  # one spike
    assert len(placer.decisions) == tested and placer.queue == []
    new = [placer.frame_done(world, 2e-3, 1)[0] for _ in range(8)]  # slow frames
    assert any(n is not None for n in new) and len(placer.decisions) > tested  # re-tested


def test_a_frame_that_never_settles_still_counts_after_settle_frames():
    p = AutoParams(warmup_frames=0, probe_frames=1, settle_frames=3)
    placer = rigid_placer(p)
    for _ in range(3):
        assert placer.frame_done(fake_world(), 1e-3, 1, settled=False) == (None, [])
    new, lines = placer.frame_done(fake_world(), 1e-3, 1, settled=False)
    assert new is not None and "measured" in lines[0]


def test_auto_params_are_checked():
    with pytest.raises(ParameterError, match="margin"):
        AutoParams(margin=0.0)
    with pytest.raises(ParameterError, match="probe_frames"):
        AutoParams(probe_frames=0)
    with pytest.raises(ParameterError, match="far_ratio"):
        AutoParams(far_ratio=1.0)


def tiny_fluid(backend, substeps, params=None):
    """fluid_block's tiny container, `substeps` substeps (each one a frame to the placer)."""
    w = fluid_block(particles=120, backend=backend)
    if params is not None:
        w.scheduler.auto.params = params
    dt = w.loop.stable_dt(0.5) * 0.5
    for _ in range(substeps):
        w.substep(dt)
    return w


def test_auto_without_cuda_is_the_cpu_run_bit_for_bit(monkeypatch):
    monkeypatch.setattr(scheduler_module, "cuda_available", lambda: False)
    auto, cpu = tiny_fluid("auto", 3), tiny_fluid("cpu", 3)
    assert set(auto.scheduler.device_of.values()) == {CPU}
    assert any("(no CUDA)" in line for line in auto.scheduler.log)
    np.testing.assert_array_equal(auto.fluid.host("x"), cpu.fluid.host("x"))


def test_auto_from_the_environment(monkeypatch):
    monkeypatch.setenv("HETFLOW_BACKEND", "auto")
    assert Scheduler(fluid_pipeline()).auto is not None
    monkeypatch.setenv("HETFLOW_BACKEND", "gpu")
    with pytest.raises(ParameterError, match="auto"):
        Scheduler(fluid_pipeline())


def test_auto_measures_the_simulator_and_keeps_the_cpu():
    """Under the CUDA simulator every thread runs in Python: auto measures the CUDA
    placement once and settles on the CPU."""
    w = tiny_fluid("auto", 1, AutoParams(warmup_frames=0, probe_frames=1, per_system=False))
    measured = [line for line in w.scheduler.log if line.startswith("auto: measured")]
    assert len(measured) == 1 and "@cuda" in measured[0]  # the first frame ran on CUDA
    assert w.scheduler.auto.current is None               # the CPU is measured next
    w.substep(w.loop.stable_dt(0.5) * 0.5)
    assert set(w.scheduler.device_of.values()) == {CPU}
    assert w.scheduler.auto.current.endswith("@cpu")
    cuda_s, cpu_s = (w.scheduler.auto.measured_s[k] for k in w.scheduler.auto.keys)
    assert cuda_s > cpu_s


class CudaLooksFast:
    """A clock under which frames with CUDA systems take 1e-6 of their wall time."""

    def __init__(self, sched):
        self.sched, self.t, self.last = sched, 0.0, time.perf_counter()

    def __call__(self):
        now = time.perf_counter()
        dt, self.last = now - self.last, now
        self.t += dt * 1e-6 if CUDA in self.sched.device_of.values() else dt
        return self.t


def test_switching_devices_mid_run_keeps_the_state():
    """Auto measures all three rigid candidates (CPU, then CUDA and back, columns moving
    each way), picks a CUDA one; the bodies end where an all-CPU run puts them."""
    substeps = 4
    w = tiny_world("auto")
    # the groups' mechanics (per-system proposals: tests/test_sched.py)
    w.scheduler.auto.params = AutoParams(warmup_frames=0, probe_frames=1, per_system=False)
    w.scheduler.clock = CudaLooksFast(w.scheduler)
    cpu = tiny_world("cpu")
    dt = w.loop.stable_dt(0.2) * 0.5
    for _ in range(substeps):
        w.substep(dt)
        cpu.substep(dt)
    assert [k for _, k, _ in w.scheduler.auto.decisions] in ([ALL_CUDA], [PAPER_MIX])
    assert CUDA in w.scheduler.device_of.values()
    assert any(line.startswith("auto: frame") and "now" in line for line in w.scheduler.log)
    segments = {name for _, _, name in w.scheduler.segments if name}
    assert {n for n in w.scheduler.timings if n.startswith("cuda: ")} == segments
    np.testing.assert_allclose(w.tables["body"].host("x"), cpu.tables["body"].host("x"),
                               rtol=0, atol=POSE_ATOL_M)
    np.testing.assert_allclose(w.fluid.host("x"), cpu.fluid.host("x"), rtol=0, atol=POSE_ATOL_M)
