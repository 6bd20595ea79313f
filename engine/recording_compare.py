"""Two runs of one scene in one recording (issue 18): CPU against CUDA, or any two worlds
stepped in lockstep. Each run is logged under its own entity root (`a/world/...`,
`b/world/...`, with their own timing/stats/events), and `diff/<key>` holds per frame:

    fluid_max_position_m   max over fluid particles (matched by id) of |x_a - x_b|
    body_max_position_m    max over bodies (matched by entity) of |x_a - x_b|
    body_max_angle_rad     max over bodies of the rotation angle between q_a and q_b

    cmp = CompareRecorder(world_a, world_b, path="ab.rrd", names=("cpu", "cuda"))
    for _ in range(100):
        world_a.step()            # world_b is stepped by the comparer, then both are logged
    cmp.close()

The default blueprint puts the two 3D views side by side above the diff plots.
"""
import numpy as np

from . import recording_layout as L
from .errors import ParameterError

ROOTS = ("a", "b")


def fluid_max_position_m(world_a, world_b):
    xa, xb = world_a.fluid_state()[0], world_b.fluid_state()[0]
    if len(xa) != len(xb):
        raise ParameterError(f"the two runs have {len(xa)} and {len(xb)} fluid particles: "
                             "compare runs of the same scene")
    return float(np.sqrt(((xa - xb) ** 2).sum(axis=1)).max()) if len(xa) else 0.0


def _bodies(world):
    b = world.tables.get("body")
    if b is None or not len(b):
        return np.zeros((0, 3)), np.zeros((0, 4))
    order = np.argsort(b.host("entity"), kind="stable")
    return b.host("x")[order].astype(np.float64), b.host("q")[order].astype(np.float64)


def body_differences(world_a, world_b):
    """(max |x_a - x_b| in m, max rotation angle between q_a and q_b in rad) over bodies."""
    (xa, qa), (xb, qb) = _bodies(world_a), _bodies(world_b)
    if len(xa) != len(xb):
        raise ParameterError(f"the two runs have {len(xa)} and {len(xb)} bodies: compare runs "
                             "of the same scene")
    if not len(xa):
        return 0.0, 0.0
    dx = float(np.sqrt(((xa - xb) ** 2).sum(axis=1)).max())
    dot = np.clip(np.abs((qa * qb).sum(axis=1)), 0.0, 1.0)
    return dx, float((2.0 * np.arccos(dot)).max())


def differences(world_a, world_b):
    dx, angle = body_differences(world_a, world_b)
    return {"fluid_max_position_m": fluid_max_position_m(world_a, world_b),
            "body_max_position_m": dx, "body_max_angle_rad": angle}


def compare_blueprint(names, layouts):
    """The two runs' main 3D views side by side, under them the diff plots and event logs."""
    import rerun.blueprint as rrb
    from .recording_blueprint import world_views
    views = [world_views(lay)[0] for lay in layouts]
    for view, name in zip(views, names):
        view.name = f"{name} ({view.name})"
    diffs = [rrb.TimeSeriesView(origin=f"/{L.DIFF}/{k}", name=k) for k in
             ("fluid_max_position_m", "body_max_position_m", "body_max_angle_rad")]
    logs = [rrb.TextLogView(origin=f"/{r}/events", name=f"{n} events")
            for r, n in zip(ROOTS, names)]
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*views), rrb.Horizontal(*diffs, *logs),
                                      row_shares=[3, 1]), collapse_panels=True)


class CompareRecorder:
    """Records world_a and world_b under roots a/ and b/ of one recording; an observer of
    world_a steps world_b after each of world_a's frames, then logs the diff series."""

    def __init__(self, world_a, world_b, path=None, *, names=("a", "b"), detail="light",
                 **kw):
        from .recording import Recorder
        if world_a.frame != world_b.frame:
            raise ParameterError(f"compare runs from the same frame: {world_a.frame} vs "
                                 f"{world_b.frame}")
        self.world_a, self.world_b, self.names = world_a, world_b, tuple(names)
        self.rec_a = Recorder(world_a, path, root=ROOTS[0], detail=detail, blueprint=False,
                              recording_name=f"{names[0]} vs {names[1]}", **kw)
        kw = {k: v for k, v in kw.items() if k not in ("spawn", "connect")}
        self.rec_b = Recorder(world_b, root=ROOTS[1], detail=detail, stream=self.rec_a.rec,
                              **kw)
        self.rec_a.rec.send_blueprint(compare_blueprint(
            self.names, [self.rec_a._layout, self.rec_b._layout]), make_active=True)
        self.max_diff = {}
        self._closed = False
        self._log_diff()
        world_a.loop.observers.append(self)

    def __call__(self, world, report):
        if self._closed:
            return
        self.world_b.step()
        if world.frame % self.rec_a.every == 0:
            self._log_diff()

    def _log_diff(self):
        rec = self.rec_a  # its frame and time are set: it logged this frame just before
        for key, value in differences(self.world_a, self.world_b).items():
            self.max_diff[key] = max(self.max_diff.get(key, 0.0), value)
            rec._buffer_abs(f"{L.DIFF}/{key}", value)

    def close(self, error=None):
        if self._closed:
            return
        self._closed = True
        if self in self.world_a.loop.observers:
            self.world_a.loop.observers.remove(self)
        self.rec_b.close(error=error if error is not None and self.world_b.frame
                         < self.world_a.frame else None)
        self.rec_a.close(error=error if error is not None and self.world_b.frame
                         >= self.world_a.frame else None)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(error=exc if isinstance(exc, Exception) else None)
        return False


def compare_hook(world, args, backend, **kw):
    """`hetflow run SCENE --record out.rrd --record-compare BACKEND`: a second world of the
    same scene and options on BACKEND, stepped in lockstep."""
    from . import scenes
    from .commands import parse_options
    other = scenes.make(args.scene, backend=backend, **parse_options(args.option))
    names = (args.backend or "default", backend)
    return CompareRecorder(world, other, kw.pop("path"), names=names, **kw)
