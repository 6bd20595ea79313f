"""Snapshots keep the event tracker (issue 15): saved mid-contact with events not yet
drained, loaded and continued, the event stream (kinds, pairs, points, impulses) equals the
uninterrupted run's, and no "began" fires again for a contact in progress. Hooks that are
code are named in a SnapshotWarning, never dropped silently."""
import pickle

import pytest

from hetflow.errors import SnapshotWarning
from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
from hetflow.rigid import box_shape
from hetflow.scenes.rigid import plate
from hetflow.world import World

R_M = 0.01
SAVE_FRAME = 20   # the box rests on the floor by then (lands at frame 6, bounces 10-13)
SWEEP_IN, SWEEP_OUT, SWEEP_END = 22, 26, 30  # the paddle's frames: in (+x), out, still


def resting_box_and_paddle():
    """A box dropped onto a static floor (lands and stays: a contact in progress) and a
    kinematic paddle that sweeps into it and out again (began and ended after the save)."""
    params = WorldParams(FluidMaterial(smoothing_length_m=0.05, particle_spacing_m=0.025),
                         BoxContainer((0, 0, 0), (0.4, 0.4, 0.4)),
                         SolverParams(frame_dt_s=1 / 120))
    w = World(params)
    floor = w.add_static(plate((0.05, 0.05), (0.35, 0.35), 2 * R_M, 0.05), R_M)
    box = w.add_body(box_shape((2, 2, 2), R_M), (0.2, 0.05 + 4 * R_M, 0.2))
    paddle = w.add_body(box_shape((1, 2, 2), R_M), (0.2 - 5 * R_M, 0.05 + 3.5 * R_M, 0.2))
    w.set_kinematic(paddle)
    return w, floor, box, paddle


def step(w):
    """One frame; the paddle sweeps in (+x) from SWEEP_IN, back out from SWEEP_OUT."""
    f, paddle = w.frame, max(w.entities)  # the paddle is the last entity added
    vx = 0.8 if SWEEP_IN <= f < SWEEP_OUT else (-0.8 if SWEEP_OUT <= f < SWEEP_END else 0.0)
    x = w.body_state(paddle)[0]
    w.move_kinematic(paddle, (x[0] + vx / 120, x[1], x[2]))
    w.step()


def test_events_continue_after_a_snapshot_taken_mid_contact(tmp_path):
    ref, floor, box, paddle = resting_box_and_paddle()
    ref.track_events()
    before = []
    while ref.frame < SAVE_FRAME:
        step(ref)
        before += ref.events()
    while not any(e.b == paddle for e in ref._event_tracker.queue):  # queued, not drained
        assert ref.frame < SWEEP_OUT, "the paddle never touched the box"
        step(ref)
    touching, _ = ref.contact_state()
    assert (box, floor) in touching and (box, paddle) in touching  # saved mid-contact
    assert [(e.kind, e.a, e.b) for e in before] == [("contact_began", box, floor),
                                                    ("contact_ended", box, floor),
                                                    ("contact_began", box, floor)]
    path = ref.save(tmp_path / "mid.npz")
    impulses_at_save = ref.contact_impulses()
    assert impulses_at_save[(box, floor)][1] > 0  # the floor holds the box up
    loaded = World.load(path)
    assert loaded.contact_impulses() == impulses_at_save
    after_ref, after_loaded = [], []
    for w, log in ((ref, after_ref), (loaded, after_loaded)):
        log += w.events()  # the queue kept by the snapshot first
        while w.frame < SWEEP_END + 4:
            step(w)
            log += w.events()
    assert after_loaded == after_ref  # kinds, frames, pairs, points and impulses
    kinds = [(e.kind, e.a, e.b) for e in after_ref]
    assert kinds[0] == ("contact_began", box, paddle)  # the queued one survived the load
    assert ("contact_ended", box, paddle) in kinds
    assert ("contact_began", box, floor) not in kinds  # not again after the load


def test_unsaved_hooks_are_named_and_the_tracker_mode_is_kept(tmp_path):
    w, floor, box, paddle = resting_box_and_paddle()
    w.track_events(impulses=False)
    seen = []
    w.loop.observers.append(lambda world, report: seen.append(world.frame))
    w.loop.pre_frame.append(lambda world: None)
    with pytest.warns(SnapshotWarning, match=r"frame observer .*<lambda>.*pre-frame hook"):
        path = w.save(tmp_path / "hooks.npz")
    with pytest.warns(SnapshotWarning):
        pickle.dumps(w)
    loaded = World.load(path)
    own = loaded.own_hooks()  # the world's own hooks are attached by the world itself
    assert [h for h in loaded.loop.observers if h not in own] == [loaded._event_tracker]
    assert loaded.loop.pre_frame == []  # only the tracker came back
    assert [h for h in loaded.loop.post_substep if h not in own] == []
    assert loaded._event_tracker.meter is None  # impulses=False as saved
    loaded.step()
    assert seen == []  # the lambda observer was not carried over
