"""The CUDA lane plan (engine/cuda_segment.py `lane_plan`): systems with a hazard between them
(System.must_follow) are ordered, through a lane's stream order or an event wait, and the
rigid pipeline's independent halves overlap."""
from hypothesis import given, settings, strategies as st

from hetflow.pipeline import fluid_pipeline, rigid_pipeline
from hetflow.cuda_segment import lane_plan
from hetflow.scheduler import System

COLUMNS = [f"t.c{k}" for k in range(6)]


def happens_before(plan):
    """hb[j][k]: system j finishes before system k starts, from lane order and waits."""
    n = len(plan)
    hb = [[False] * n for _ in range(n)]
    for k, (lane, waits) in enumerate(plan):
        prev = [j for j in range(k) if plan[j][0] == lane]
        preds = ([prev[-1]] if prev else []) + list(waits)
        for j in preds:
            hb[j][k] = True
            for i in range(j):
                if hb[i][j]:
                    hb[i][k] = True
    return hb


def assert_hazards_ordered(group, plan):
    hb = happens_before(plan)
    for k, s in enumerate(group):
        for j in range(k):
            if s.must_follow(group[j]):
                assert hb[j][k], f"{s.name} may overlap {group[j].name}"


def fake(name, reads, writes, renames=()):
    return System(name, tuple(reads), tuple(writes), cpu=lambda w, dt: None, renames=renames)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sets(st.sampled_from(COLUMNS), max_size=3),
                          st.sets(st.sampled_from(COLUMNS), max_size=2)),
                min_size=1, max_size=12),
       st.integers(1, 4))
def test_every_hazard_is_ordered(specs, max_lanes):
    group = [fake(f"s{k}", r, w) for k, (r, w) in enumerate(specs)]
    plan = lane_plan(group, max_lanes)
    assert all(0 <= lane < max_lanes for lane, _ in plan)
    assert_hazards_ordered(group, plan)


def test_hazard_kinds():
    a = fake("a", ["t.x"], ["t.y"])
    assert fake("raw", ["t.y"], []).must_follow(a)
    assert fake("waw", [], ["t.y"]).must_follow(a)
    assert fake("war", [], ["t.x"]).must_follow(a)
    assert not fake("renamed", [], ["t.x"], renames=("t.x",)).must_follow(a)
    assert not fake("free", ["t.x"], ["t.z"]).must_follow(a)


def test_rigid_pipeline_overlaps_fluid_sort_with_broad_phase():
    group = rigid_pipeline()
    plan = lane_plan(group)
    assert_hazards_ordered(group, plan)
    lane = {s.name: p[0] for s, p in zip(group, plan)}
    assert lane["sort_fluid"] != lane["broad_phase"]
    assert lane["sort_fluid"] != lane["sort_rigid"]
    assert lane["integrate_fluid"] != lane["integrate_bodies"]
    assert lane["dem_rigid"] != lane["dem_fluid"]
    assert lane["boundary_pressure_rigid"] != lane["boundary_pressure_fluid"]
    waits = sum(len(w) for _, w in plan)
    assert waits <= 4  # implied orders add no event edges


def test_fluid_pipeline_is_one_lane():
    assert {lane for lane, _ in lane_plan(fluid_pipeline())} == {0}
