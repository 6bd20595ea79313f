"""Events polled per frame (issue 15): `world.events()` returns what happened since the
last call, oldest first.

What each event means, judged at the end of every frame (after its last substep) from the
bodies' poses, the same state the next frame's contacts start from:
- "contact_began" / "contact_ended" (a = body entity, b = the other body's entity or the
  static entity): some particle of a and some particle of b are closer than the sum of
  their radii, i.e. their DEM spring (eq. 12) acts, where at the end of the last frame none
  was (began), or none is any more (ended). point_m is the midpoint of the closest pair.
- "entered_fluid" / "left_fluid" (a = body entity, b = the fluid entity of the closest
  fluid particle, or None on leaving): some body particle is within its radius plus the
  fluid particle radius (the fluid-rigid DEM reach) of a fluid particle.
- impulse_n_s of a contact event: the impulse on a from b (N s, a 3-vector) over the frame
  the event closes, summed per substep from the DEM pair law (engine/contact_impulse.py);
  the impulse on b is its negative. It may be (0, 0, 0) on a "began": the pair touches at
  the frame's end pose, whose first force acts in the next frame's first substep. Every
  frame's impulses (touching or not, e.g. a bounce within one frame that fires no event):
  world.contact_impulses(). Fluid and container-face forces are not in it.
- "left_world" (a = body or fluid entity, b = None or the fluid particle's id): it got
  outside the world's bounds (engine/bounds.py, BoxContainer.world_min_m/max_m).
Each fires once per crossing: a state that holds for many frames fires nothing more. A
despawned entity's contacts end (an ended event with the gone entity). Tracking starts at
the first world.events() call (that call returns []), or with world.track_events().
The test runs on the host (a bounding-sphere cull, then particle pairs): its cost is that of
the bodies near something, not of the fluid.
"""
from dataclasses import dataclass

import numpy as np

from .contact_impulse import ImpulseMeter
from .errors import ParameterError


@dataclass(frozen=True)
class Event:
    kind: str      # contact_began, contact_ended, entered_fluid, left_fluid, left_world
    frame: int     # the frame at whose end it was seen (world.frame then)
    time_s: float
    a: int         # body entity
    b: object      # other body / static / fluid entity (None: left_fluid)
    point_m: tuple = None
    impulse_n_s: tuple = None  # contact events: on a from b over the frame (N s)


def quat_rotate_rows(q, v):
    """R(q_i) v_i for rows of unit quaternions (w, x, y, z) and vectors (float64)."""
    w, qv = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(qv, v)
    return v + w * t + np.cross(qv, t)


def particle_world_positions(world):
    """World positions of every rigid particle from the bodies' current poses."""
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    rows = rp.host("body")
    q = b.host("q").astype(np.float64)[rows]
    return b.host("x").astype(np.float64)[rows] + quat_rotate_rows(
        q, rp.host("offset").astype(np.float64))


def _closest(pa, ra, pb, rb):
    """(touching, midpoint of the closest pair) of particle sets a and b."""
    d = np.sqrt(((pa[:, None, :] - pb[None, :, :]) ** 2).sum(-1))
    gap = d - (ra[:, None] + rb[None, :])
    k = int(np.argmin(gap))
    i, j = divmod(k, gap.shape[1])
    return gap.flat[k] < 0, tuple(0.5 * (pa[i] + pb[j])), j


def _near_finder(pts):
    """near(centre, reach): the rows of pts within reach of centre, ascending. pts are
    sorted by x once, so each query reads only the slab |x - centre_x| < reach (a floor of
    many static particles costs the bodies' slabs, not every particle per body)."""
    order = np.argsort(pts[:, 0], kind="stable")
    xs = pts[order, 0]

    def near(centre, reach):
        a, b = np.searchsorted(xs, (centre[0] - reach, centre[0] + reach))
        rows = order[a:b]
        return np.sort(rows[((pts[rows] - centre) ** 2).sum(1) < reach * reach])
    return near


def frame_state(world):
    """{(a, b): point} of touching pairs and {a: (fluid entity, point)} of wet bodies."""
    b = world.tables["body"]
    touching, wet = {}, {}
    if len(b) == 0:
        return touching, wet
    px = particle_world_positions(world)
    rad = b.host("radius_m").astype(np.float64)
    ent, first, count = b.host("entity"), b.host("first_particle"), b.host("particle_count")
    x, bound = b.host("x").astype(np.float64), b.host("bound_m").astype(np.float64)
    parts = [slice(int(f), int(f) + int(c)) for f, c in zip(first, count)]
    d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    for i, j in zip(*np.nonzero(np.triu(d < bound[:, None] + bound[None, :], 1))):
        pi, pj = px[parts[i]], px[parts[j]]
        hit, point, _ = _closest(pi, np.full(len(pi), rad[i]), pj, np.full(len(pj), rad[j]))
        if hit:
            touching[(int(ent[i]), int(ent[j]))] = point
    st = world.tables["static_particle"]
    if len(st):
        sx, sr, se = (st.host("x").astype(np.float64), st.host("radius_m").astype(np.float64),
                      st.host("entity"))
        near_static = _near_finder(sx)
        for i in range(len(b)):
            near = near_static(x[i], bound[i] + sr.max())
            for s_ent in np.unique(se[near]):
                rows = near[se[near] == s_ent]
                pi = px[parts[i]]
                hit, point, _ = _closest(pi, np.full(len(pi), rad[i]), sx[rows], sr[rows])
                if hit:
                    touching[(int(ent[i]), int(s_ent))] = point
    f = world.fluid
    if len(f):
        fx, fe = f.host("x").astype(np.float64), f.host("entity")
        r_f = world.rigid.fluid_radius_m
        near_fluid = _near_finder(fx)
        for i in range(len(b)):
            near = near_fluid(x[i], bound[i] + r_f)
            if len(near) == 0:
                continue
            pi = px[parts[i]]
            hit, point, j = _closest(pi, np.full(len(pi), rad[i]), fx[near],
                                     np.full(len(near), r_f))
            if hit:
                wet[int(ent[i])] = (int(fe[near[j]]), point)
    return touching, wet


def _floats(v):
    return [float(c) for c in v]


def _event_state(e):
    d = {k: getattr(e, k) for k in Event.__dataclass_fields__}
    return {k: _floats(v) if isinstance(v, (tuple, list)) else
            (v.item() if isinstance(v, np.generic) else v) for k, v in d.items()}


class EventTracker:
    """A frame observer (world.loop.observers) that turns state changes into events; with
    impulses, its ImpulseMeter (world.loop.post_substep) sums the contact impulses."""

    def __init__(self, world, impulses=True):
        self.touching, self.wet = frame_state(world)
        self.queue = []
        self.meter = ImpulseMeter() if impulses else None
        self.impulses = {}  # the last frame's {(a, b): impulse on a (N s)}

    def __call__(self, world, report):
        touching, wet = frame_state(world)
        if self.meter is not None:
            self.impulses = {k: tuple(float(c) for c in v)
                             for k, v in sorted(self.meter.close_frame().items())}
        out = []
        for pair in sorted(set(touching) - set(self.touching)):
            out.append(("contact_began", pair[0], pair[1], touching[pair], self._j(pair)))
        for pair in sorted(set(self.touching) - set(touching)):
            out.append(("contact_ended", pair[0], pair[1], self.touching[pair], self._j(pair)))
        for a in sorted(set(wet) - set(self.wet)):
            out.append(("entered_fluid", a, wet[a][0], wet[a][1], None))
        for a in sorted(set(self.wet) - set(wet)):
            out.append(("left_fluid", a, None, self.wet[a][1], None))
        self.queue.extend(Event(kind, world.frame, world.time_s, a, b, p, j)
                          for kind, a, b, p, j in out)
        self.touching, self.wet = touching, wet

    def state(self):
        """What a snapshot keeps (engine/snapshot.py): plain lists, JSON-ready."""
        def pairs(d):
            return [[a, b, _floats(v)] for (a, b), v in sorted(d.items())]
        return {"impulses": self.meter is not None, "touching": pairs(self.touching),
                "wet": [[a, b, _floats(p)] for a, (b, p) in sorted(self.wet.items())],
                "queue": [_event_state(e) for e in self.queue],
                "last_impulses": pairs(self.impulses),
                "frame_impulses": pairs(self.meter.frame) if self.meter else []}

    @classmethod
    def from_state(cls, d):
        t = cls.__new__(cls)
        t.touching = {(int(a), int(b)): tuple(p) for a, b, p in d["touching"]}
        t.wet = {int(a): (int(b), tuple(p)) for a, b, p in d["wet"]}
        t.queue = [Event(**{k: tuple(v) if isinstance(v, list) else v for k, v in e.items()})
                   for e in d["queue"]]
        t.impulses = {(int(a), int(b)): tuple(j) for a, b, j in d["last_impulses"]}
        t.meter = ImpulseMeter() if d["impulses"] else None
        if t.meter is not None:
            t.meter.frame = {(int(a), int(b)): np.array(j, np.float64)
                             for a, b, j in d["frame_impulses"]}
        return t

    def _j(self, pair):
        if self.meter is None:
            return None
        return self.impulses.get(pair, (0.0, 0.0, 0.0))

    def drain(self):
        out, self.queue = self.queue, []
        return out


class EventsMixin:
    def track_events(self, impulses=True):
        """Start tracking contact and fluid events (idempotent); returns the tracker.
        impulses=False: contact events carry no impulse (None) and no substep pays for it
        (on CUDA the meter copies rigid_sorted to the host each substep with a body near
        another or near static matter). Asking again with another `impulses` is a
        ParameterError (the frames already run cannot be measured afterwards)."""
        if not isinstance(impulses, bool):
            raise ParameterError(f"impulses must be True or False, got {impulses!r}")
        tracker = getattr(self, "_event_tracker", None)
        if tracker is None:
            tracker = self._attach_tracker(EventTracker(self, impulses))
        elif (tracker.meter is not None) != impulses:
            raise ParameterError(f"events are tracked already with impulses="
                                 f"{tracker.meter is not None}")
        return tracker

    def _attach_tracker(self, tracker):
        """Make `tracker` this world's event tracker (a new one, or one a snapshot kept)."""
        self._event_tracker = tracker
        self.loop.observers.append(tracker)
        if tracker.meter is not None:
            self.loop.post_substep.append(tracker.meter)
        return tracker

    def contact_impulses(self):
        """{(a, b): impulse on a from b (N s, 3-tuple)} of the last frame, every body-body
        and body-static pair whose DEM force acted in it (key order as in the events; the
        impulse on b is the negative). Starts tracking if needed (then it is {})."""
        t = self.track_events()
        if t.meter is None:
            raise ParameterError("events are tracked with impulses=False: no impulses")
        return dict(t.impulses)

    def contact_state(self):
        """What the event tracker saw at the end of the last frame: ({(a, b): point_m} of
        touching pairs, {body: (fluid entity, point_m)} of bodies in the fluid). Starts
        tracking if needed (then it is the state now)."""
        t = self.track_events()
        return dict(t.touching), dict(t.wet)

    def events(self):
        """Events since the last call, oldest first (see engine/events.py for what each
        means). The first call starts tracking and returns []."""
        return self.track_events().drain()
