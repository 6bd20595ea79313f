"""The heterogeneous scheduler finished (issue 16): only what a system reads crosses, CUDA
work with no hazard runs beside the CPU systems, per-frame CPU/GPU/wall/overlap figures,
the cost model's per-system placement (injected timings), the render load and auto."""
import numpy as np
import pytest

from hetflow.costmodel import CostModel, Link, explain, search
from hetflow.overlap import independent, substep_plan
from hetflow.pipeline import rigid_pipeline, rigid_system_names
from hetflow.placer import AutoParams
from hetflow.render_load import RenderLoad
from hetflow.table import CPU, CUDA, TRANSFERS
from test_cuda_rigid import POSE_ATOL_M, tiny_world

NAMES = rigid_system_names()
PAPER = {n: CPU if n == "broad_phase" else CUDA for n in NAMES}
ALL_CUDA = {n: CUDA for n in NAMES}
ALL_CPU = {n: CPU for n in NAMES}


def test_plan_hoists_the_fluid_sort_beside_the_cpu_broad_phase():
    systems = rigid_pipeline()
    plan = substep_plan(systems, PAPER)
    hoisted = [st for st in plan if st.overlaps]
    assert len(hoisted) == 1
    assert [s.name for s in hoisted[0].systems] == ["sort_fluid", "sph_density"]
    assert [s.name for s in hoisted[0].overlaps] == ["broad_phase"]
    order = [s.name for st in plan for s in st.systems]
    assert sorted(order) == sorted(NAMES)
    # every reordering is between systems with no hazard
    pos = {n: k for k, n in enumerate(order)}
    by = {s.name: s for s in systems}
    for a in NAMES:
        for b in NAMES:
            if NAMES.index(a) < NAMES.index(b) and pos[a] > pos[b]:
                assert independent(by[a], by[b], PAPER[a], PAPER[b]), (a, b)
    assert not any(st.overlaps for st in substep_plan(systems, PAPER, hoist=False))
    assert not any(st.overlaps for st in substep_plan(systems, ALL_CUDA))


def test_paper_layout_moves_only_what_is_read_and_matches_the_cpu():
    """Steady state of the paper's layout (from the second substep on: the first moves every
    column once): the CPU broad phase gets body.x and the fluid's 24-byte box, not fluid.x;
    nothing of active_body/active_particle goes up (no kernel reads them); the bodies and
    fluid end where an all-CPU run puts them."""
    w, c = tiny_world(PAPER), tiny_world("cpu")
    assert any(line.startswith("overlap: ") for line in w.scheduler.log)
    dt = w.loop.stable_dt(0.2) * 0.5
    w.substep(dt)
    c.substep(dt)
    TRANSFERS.reset()
    w.substep(dt)
    c.substep(dt)
    moved = set(TRANSFERS.by_column)
    assert moved == {("body.x", CPU), ("fluid_box.box", CPU), ("body.flags", CUDA),
                     ("body.overlap_box", CUDA), ("narrow.box", CUDA)}
    nb = len(w.tables["body"])
    assert TRANSFERS.bytes_to_host == 12 * nb + 24
    np.testing.assert_allclose(w.tables["body"].host("x"), c.tables["body"].host("x"),
                               rtol=0, atol=POSE_ATOL_M)
    np.testing.assert_allclose(np.sort(w.fluid.host("x"), 0), np.sort(c.fluid.host("x"), 0),
                               rtol=0, atol=POSE_ATOL_M)
    stats = w.scheduler.frames.history[-1]
    assert stats.cpu_s > 0 and stats.wall_s > 0 and stats.bytes_to_host == 12 * nb + 24
    assert stats.overlap_s == pytest.approx(stats.cpu_s + stats.gpu_s - stats.wall_s)
    assert "broad_phase@cpu" in stats.placement


def test_fluid_box_is_the_min_max_on_both_devices():
    w = tiny_world(ALL_CUDA)
    w.substep(w.loop.stable_dt(0.2) * 0.5)
    box = w.tables["fluid_box"]["box"].on(CPU)[0]
    x = w.fluid.host("x")
    # the box was taken at the substep's start: compare with a fresh CPU reduction
    from hetflow.systems.fluid_box import fluid_box_cpu
    from hetflow.systems.fluid_box_cuda import fluid_box_cuda
    fluid_box_cuda(w, 0.0)
    w.tables["fluid_box"]["box"].written(CUDA)
    np.testing.assert_array_equal(w.tables["fluid_box"]["box"].on(CPU)[0],
                                  np.concatenate([x.min(0), x.max(0)]))
    fluid_box_cpu(w, 0.0)
    np.testing.assert_array_equal(w.tables["fluid_box"]["box"].host[0],
                                  np.concatenate([x.min(0), x.max(0)]))
    assert box.shape == (6,)


# --- the cost model, with injected timings ---------------------------------------------
FLUID_N = 262144


def sizes(fluid=FLUID_N, bodies=400, rigid=30400):
    """Column bytes of a paper-sized scene (12 B per xyz row, 4 per scalar)."""
    out = {}
    for s in rigid_pipeline():
        for name in s.reads + s.writes:
            table, col = name.split(".")
            rows = {"fluid": fluid, "fluid_grid": fluid, "body": bodies, "active_body": bodies,
                    "rigid_particle": rigid, "rigid_sorted": rigid, "active_particle": rigid,
                    "rigid_grid": rigid, "static_particle": 1000, "static_grid": 1000,
                    "narrow": 1, "fluid_box": 1, "body_pair": 100,
                    "body_bin": rigid, "body_bin_grid": fluid // 8}[table]
            width = 12 if col in ("x", "v", "a", "aabb_min", "aabb_max", "force", "torque",
                                  "f_rigid", "force_fluid", "offset", "w") else 4
            out[name] = rows * (24 if col in ("box", "overlap_box") else 16 if col == "q"
                                else width)
    return out


def times(cpu_ms, cuda_ms):
    """Every system at cuda_ms on CUDA and cpu_ms on the CPU, unless a dict names it."""
    out = {}
    for n in NAMES:
        out[(n, CPU)] = 1e-3 * (cpu_ms.get(n, cpu_ms["*"]))
        out[(n, CUDA)] = 1e-3 * (cuda_ms.get(n, cuda_ms["*"]))
    return out


LINK = Link(10e-6, 1 / 10e9, 10e-6, 1 / 10e9, launch_s=10e-6)


def test_model_counts_the_crossings_of_each_layout():
    m = CostModel(rigid_pipeline(), times({"*": 1.0}, {"*": 0.1}), sizes(), LINK)
    paper = m.predict(PAPER)
    crossed = {(c[0], c[1]) for c in paper.crossings}
    assert crossed == {("body.x", "to cpu"), ("fluid_box.box", "to cpu"),
                       ("body.flags", "to cuda"), ("body.overlap_box", "to cuda"),
                       ("narrow.box", "to cuda")}
    assert paper.bytes == 12 * 400 + 24 + 4 * 400 + 24 * 400 + 24
    assert m.predict(ALL_CUDA).crossings == [] and m.predict(ALL_CPU).crossings == []
    assert m.predict(ALL_CPU).wall_s == pytest.approx(1e-3 * len(NAMES))


def test_model_overlaps_the_broad_phase_with_the_fluid_sort():
    """Broad phase 0.5 ms on the CPU, the fluid sort and density 0.5 ms on the GPU: the
    substep is shorter than CPU time + GPU time by about what runs at once."""
    m = CostModel(rigid_pipeline(), times({"*": 5.0, "broad_phase": 0.5},
                                          {"*": 0.05, "sort_fluid": 0.3, "sph_density": 0.2,
                                           "broad_phase": 2.0}), sizes(), LINK)
    p = m.predict(PAPER)
    assert p.wall_s < p.cpu_s + p.gpu_s - 0.4e-3
    serial = CostModel(m.systems, m.system_s, m.column_bytes, LINK, hoist=False).predict(PAPER)
    assert serial.wall_s > p.wall_s + 0.4e-3


def test_search_places_each_system_on_its_own_when_that_pays():
    """The broad phase is faster on the CPU and hands on little: it leaves its
    neighbours; sph_forces is a bit faster on the CPU too but would take fluid.x, v, rho, p
    across (16 MB): it stays with its group, and the log line says why."""
    t = times({"*": 5.0, "broad_phase": 0.2, "sph_forces": 0.9},
              {"*": 0.1, "broad_phase": 1.0, "sph_forces": 1.0})
    m = CostModel(rigid_pipeline(), t, sizes(), LINK)
    best, pred = search(m, [ALL_CUDA, ALL_CPU])
    assert best == PAPER
    assert pred.wall_s < m.predict(ALL_CUDA).wall_s
    line = next(x for x in explain(m, best) if x.startswith("sph_forces@cuda"))
    assert "compute -0.100 ms" in line and "crossings +" in line
    # the same 0.1 ms gain over a tiny fluid (little to carry): now it moves alone
    small = CostModel(rigid_pipeline(), t, sizes(fluid=64, bodies=4, rigid=32),
                      Link(1e-6, 1 / 10e9, 1e-6, 1 / 10e9, launch_s=1e-6))
    best_small, _ = search(small, [ALL_CUDA, ALL_CPU])
    assert best_small["sph_forces"] == CPU and best_small["broad_phase"] == CPU


def test_search_honours_pins_and_the_schedulers_refusals():
    from hetflow.errors import PlacementError
    t = times({"*": 0.01}, {"*": 1.0})  # the CPU wins everything
    m = CostModel(rigid_pipeline(), t, sizes(), LINK)
    pins = {"integrate_fluid"}
    start = dict(ALL_CUDA)
    best, _ = search(m, [start], pins=pins)
    assert best["integrate_fluid"] == CUDA and best["sph_forces"] == CPU

    def refuse_mixed_dem(c):
        if c["dem_fluid"] != c["dem_rigid"]:
            raise PlacementError("no")
    best, _ = search(m, [start], pins=pins, valid=refuse_mixed_dem)
    assert best["dem_fluid"] == best["dem_rigid"]


def test_render_load_moves_work_to_the_cpu_when_that_shortens_the_frame():
    """GPU physics 1.5 ms, CPU physics 8 ms: with a free GPU all-CUDA wins; when the
    host game's renderer holds the GPU for 10 ms, the CPU cores finish first."""
    t = times({"*": 0.5}, {"*": 0.1})
    free = CostModel(rigid_pipeline(), t, sizes(), LINK)
    busy = CostModel(rigid_pipeline(), t, sizes(), LINK, render_s=10e-3)
    best_free, p_free = search(free, [ALL_CUDA, ALL_CPU, PAPER])
    best_busy, p_busy = search(busy, [ALL_CUDA, ALL_CPU, PAPER])
    assert CPU not in best_free.values() or p_free.wall_s < free.predict(ALL_CPU).wall_s
    assert p_free.wall_s <= free.predict(ALL_CUDA).wall_s
    assert busy.predict(ALL_CUDA).wall_s == pytest.approx(10e-3 + free.predict(ALL_CUDA).gpu_s,
                                                        rel=0.05)
    assert p_busy.wall_s < busy.predict(ALL_CUDA).wall_s
    assert sum(d == CPU for d in best_busy.values()) > sum(d == CPU for d in best_free.values())


# --- at run time (the CUDA simulator) ----------------------------------------------------
def test_render_load_launches_each_frame_and_the_frame_waits_for_it():
    w = tiny_world(PAPER)
    w.scheduler.render_load = RenderLoad(1.0)
    dt = w.loop.stable_dt(0.2) * 0.5
    for _ in range(2):
        w.substep(dt)
    assert w.scheduler.render_load.launches == 2
    with pytest.raises(Exception, match="render load"):
        RenderLoad(-1.0)


def test_auto_times_systems_one_by_one_and_measures_the_models_proposal():
    """Under the simulator: auto times every CUDA system once (a profiled frame, not
    counted), builds the model after the fixed candidates and logs it with its reasons;
    every decision is among measured candidates."""
    w = tiny_world("auto")
    w.scheduler.auto.params = AutoParams(warmup_frames=1, probe_frames=1)
    dt = w.loop.stable_dt(0.2) * 0.5
    for _ in range(12):
        w.substep(dt)
        if w.scheduler.auto.decisions:
            break
    log = w.scheduler.log
    assert w.scheduler.auto.profiled
    assert all((n, CUDA) in w.scheduler.system_s for n in NAMES)
    assert any(line.startswith("auto: model best") for line in log)
    assert any(line.startswith("auto:   broad_phase@") for line in log)
    _, key, _ = w.scheduler.auto.decisions[0]
    assert key in w.scheduler.auto.measured_s


def test_bench_placements_reports_autos_placement_beside_the_best_fixed():
    """`bench paper --placements cpu,auto` (tools/bench_sched.py) end to end on a tiny
    scene: auto's row says the placement it ran (every system named with its device) and
    its ratio to the best fixed placement; a placement that fails is reported, not raised."""
    from hetflow.tools import bench_sched
    rows = bench_sched.bench_placements(["8x1"], ["cpu", "auto"], frames=1, warmup=0,
                                        auto_cap=1)
    (row,) = rows
    assert "error" not in row["runs"]["cpu"] and "error" not in row["runs"]["auto"]
    assert row["best_fixed"] == "cpu"
    auto = row["auto_vs_best"]
    assert auto["ratio"] > 0 and isinstance(auto["within_5pct"], bool)
    assert "broad_phase@" in auto["auto_decision"]
    assert auto["auto_decision"] == row["runs"]["auto"]["placement_now"]
