"""Rerun recordings of a world: every frame (or every N-th), viewable and testable.

    with Recorder(world, path="out.rrd", every=1, color_by="density") as rec:
        for _ in range(300):
            world.step()          # the recorder is a world.loop observer: logs after each frame

Sinks: `path=` (an .rrd file), `spawn=True` (start a viewer), `connect=ADDR` (a running viewer;
'' for the local default); any combination. Timelines `frame` (sequence) and `sim_time`
(duration). Entity paths are listed in engine/recording_layout.py and docs/recording.md.

rerun-sdk is imported only when a Recorder is made: `import hetflow`, `import
hetflow.recording` and stepping a world never import it (GPU servers may lack it).

Cost: the SDK spends ~40-140 us per log call whatever its size, so small per-entity data
(each body's Transform3D at `world/bodies/<entity>`, every scalar of `timing/`, `devices/`,
`stats/`) is buffered and sent as one column batch per entity every `batch` recorded frames
(and at close); with a live sink (spawn/connect) also every `flush_s` seconds (default 0.5),
so they trail the 3D points by at most that (batch=1: no lag). The
big per-frame data (fluid points, AABB boxes, instanced shape meshes, scheduler text) is
logged at once, one call each.

Detail (`detail=` / `--record-detail`): "light" (default, cheap) is the above plus static body
labels and the events log; "full" adds per-particle values (density, pressure, speed,
neighbour count, id: hover a point), one fluid colour set per channel (a 3D tab each), force
arrows per body (fluid / contact), contact points and normals, per-frame body labels with
the broad-phase flag, and velocity arrows (hidden by default). engine/recording_detail.py
computes them.

Errors: an exception raised while the world steps reaches the recording through
`close(error=exc)` (the `with` block and `hetflow run` do it): it is logged at the frame that
broke with a marker on the failing particle (engine/recording_events.py).
"""
import atexit
import time

import numpy as np

from . import recording_detail as D
from . import recording_events as E
from . import recording_layout as L
from .errors import ParameterError, RecordingError
from .recording_blueprint import Layout
from .recording_blueprint import blueprint as make_blueprint


class Recorder:
    """Logs `world` to Rerun after every `every`-th frame (and its state at attach time)."""

    def __init__(self, world, path=None, *, spawn=False, connect=None, every=1,
                 color_by="density", batch=16, flush_s="auto", density_range=None,
                 speed_range_m_s=None, application_id="hetflow", recording_name=None,
                 blueprint=True, detail="light", root="", stream=None,
                 force_scale_m_per_n=None):
        L.check_options(every, color_by, detail)
        if path is None and not spawn and connect is None and stream is None:
            raise ParameterError("Recorder needs a sink: path='out.rrd', spawn=True or "
                                 "connect='host:port' ('' for the local viewer)")
        if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
            raise ParameterError(f"batch must be an integer >= 1 (frames), got {batch!r}")
        if path is not None:
            L.check_writable(path)
        try:
            import rerun as rr
        except ImportError as exc:
            raise RecordingError("recording needs rerun-sdk, which is not installed here "
                                 "(pip install rerun-sdk)") from exc
        self.rr, self.world = rr, world
        self.path, self.every, self.color_by = path, every, color_by
        self.detail, self.root = detail, root
        self.batch = batch
        # Live sinks also flush on wall time, so a slow simulation's plots do not lag `batch`
        # frames; a file alone needs no latency bound.
        live = spawn or connect is not None
        self.flush_s = (0.5 if live else None) if flush_s == "auto" else flush_s
        self._last_flush = time.perf_counter()
        self.frames_recorded = 0
        self.record_s = 0.0  # wall time spent in this recorder (logging), for the benchmark
        self._init_ranges(density_range, speed_range_m_s)
        self._owns_stream = stream is None
        self.rec = rr.RecordingStream(application_id) if stream is None else stream
        if not self.rec.is_enabled():
            raise RecordingError("Rerun logging is disabled in this process (RERUN=off?); "
                                 "unset RERUN or set RERUN=on to record")
        self._layout = Layout(root=root, detail=detail, color_by=color_by,
                              hidden=list(L.VELOCITY_PATHS) if detail == "full" else [])
        self._want_blueprint = blueprint is True and self._owns_stream  # re-sent on new bodies
        self._note_hidden_bodies()
        if self._owns_stream:
            self._open_sinks(path, spawn, connect, blueprint)
            if recording_name or world.scene_info:
                self.rec.send_recording_name(recording_name
                                             or world.scene_info.get("name", "world"))
        self._force_scale = force_scale_m_per_n
        self._init_state(world)
        t0 = time.perf_counter()
        self._log_static()
        if world.frame % every == 0:
            self._log_frame(None)
        self.record_s += time.perf_counter() - t0
        world.loop.observers.append(self)
        atexit.register(self.close)

    def _init_ranges(self, density_range, speed_range_m_s):
        """Fixed colour ranges (colours compare across frames) and the arrow scale."""
        p = self.world.params.fluid
        rho0 = p.rest_density_kg_m3
        self.density_range = tuple(density_range or (0.97 * rho0, 1.03 * rho0))
        # Scenes put the flow speed near Mach 0.1 of the sound speed (FluidMaterial.water).
        self.speed_range = tuple(speed_range_m_s or (0.0, 0.1 * p.sound_speed_m_s))
        self._ranges = D.channel_ranges(self.world.params, self.density_range,
                                        self.speed_range)
        self._velocity_scale = D.velocity_scale_s(self.world)
        self._main_colors = None

    def _init_state(self, world):
        self._log_count = 0          # scheduler log lines already sent
        self._prev_cum = {}          # system -> cumulative seconds at the last recorded frame
        self._prev_frame = world.frame
        self._columns = {}           # path -> (kind, frames, sim times, values): see flush
        self._buffered = 0           # recorded frames since the last flush
        self._bodies_static = set()  # body entities whose static particles are logged
        self._shapes_static = set()  # shapes whose mesh (if any) was looked at
        self._shapes_meshed = set()  # shapes with a static mesh to instance
        self._static_count = 0       # static_particle rows already logged
        self._scheduler = None       # the scheduler whose log lines are being sent
        self._dropped_s = world.loop.dropped_s  # tick's dropped time already reported
        self._last_fluid = None      # (x, id) copies of the last recorded fluid (error marker)
        self.error_frame = None      # frame an error was logged at (close(error=...))
        self._closed = False

    # --- sinks ---------------------------------------------------------------------------
    def _open_sinks(self, path, spawn, connect, blueprint):
        rr = self.rr
        sinks = []
        try:
            if path is not None:
                sinks.append(rr.FileSink(str(path)))
            if spawn:
                rr.spawn(port=9876, connect=False, recording=self.rec)
                sinks.append(rr.GrpcSink(L.grpc_url("")))
            if connect is not None:
                url = L.grpc_url(connect)
                if not spawn or url != L.grpc_url(""):
                    L.check_listening(url)
                    sinks.append(rr.GrpcSink(url))
            bp = blueprint if not isinstance(blueprint, bool) else (
                self.blueprint() if blueprint else None)
            self.rec.set_sinks(*sinks, default_blueprint=bp)
        except (RuntimeError, OSError, ValueError) as exc:
            raise RecordingError(f"cannot open the Rerun sink ({exc}); check the path, that the "
                                 "`rerun` viewer is installed (for --spawn) or the address (for "
                                 "--connect)") from exc

    def blueprint(self):
        """3D view of the world beside the timing plots, stats, scheduler and events logs
        (engine/recording_blueprint.py)."""
        return make_blueprint(self._layout)

    def _note_hidden_bodies(self):
        """Bodies whose shape has a mesh are drawn as it; their particle layer is hidden by
        default. Returns True when that added bodies (the blueprint must be sent again)."""
        w, hidden = self.world, self._layout.hidden
        if "body" not in w.tables or len(w.tables["body"]) == getattr(self, "_hidden_n", 0):
            return False
        b, shapes = w.tables["body"], getattr(w, "shapes", ())
        self._hidden_n = len(b)  # looked at again only when bodies are added
        meshed = {k for k, s in enumerate(shapes) if L.shape_mesh(s) is not None}
        known = set(hidden)
        new = [f"{L.BODIES}/{e}/{L.BODY_PARTICLES}" for e, k in
               zip(b.host("entity").tolist(), b.host("shape").tolist()) if k in meshed]
        new = [p for p in new if p not in known]
        hidden.extend(new)
        return bool(new)

    def p(self, path):
        """An entity path under this recorder's root."""
        return L.under(self.root, path)

    # --- static data ---------------------------------------------------------------------
    def _log_static(self):
        rr, rec, w = self.rr, self.rec, self.world
        rec.log(self.p(L.WORLD), rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)  # gravity -y
        c = w.params.container
        lo, hi = np.asarray(c.min_m, np.float32), np.asarray(c.max_m, np.float32)
        rec.log(self.p(L.CONTAINER), rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[[200, 200, 200]]),
                static=True)
        self._radius = np.float32(0.5 * w.params.fluid.particle_spacing_m)

    def _log_body_statics(self, entities, shapes):
        """Static body-space particles (and instanced meshes) of bodies not yet logged."""
        rr, rec = self.rr, self.rec
        all_shapes = getattr(self.world, "shapes", ())
        for e, k in zip(entities.tolist(), shapes.tolist()):
            if e in self._bodies_static:
                continue
            self._bodies_static.add(e)
            if not 0 <= k < len(all_shapes):
                continue
            offsets, radius = L.shape_offsets(all_shapes[k])
            if offsets is not None:
                rec.log(self.p(f"{L.BODIES}/{e}/{L.BODY_PARTICLES}"),
                        rr.Points3D(offsets, radii=np.float32(radius or self._radius),
                                    colors=L.body_color(e)), static=True)
            if self.detail == "light":  # full detail labels every frame, with the flags
                name = getattr(all_shapes[k], "name", "body")
                rec.log(self.p(f"{L.BODIES}/{e}/{L.BODY_LABELS}"),
                        rr.Points3D([[0.0, 0.0, 0.0]], radii=np.float32(0.0),
                                    labels=[f"{name} #{e}"], show_labels=True), static=True)
            if k not in self._shapes_static:
                self._shapes_static.add(k)
                mesh = L.shape_mesh(all_shapes[k])
                if mesh is not None:
                    self._shapes_meshed.add(k)
                    rec.log(self.p(f"{L.SHAPES}/{k}/mesh"),
                            rr.Mesh3D(vertex_positions=mesh[0], triangle_indices=mesh[1],
                                      albedo_factor=[0.8, 0.8, 0.85, 0.6]), static=True)

    # --- per frame -----------------------------------------------------------------------
    def __call__(self, world, report):
        """world.loop observer: log this frame if its number is a multiple of `every`."""
        if self._closed or world.frame % self.every:
            return
        t0 = time.perf_counter()
        self._log_frame(report)
        self.record_s += time.perf_counter() - t0

    def _log_frame(self, report):
        w = self.world
        self._frame, self._time_s = int(w.frame), float(w.time_s)
        self.rec.set_time("frame", sequence=self._frame)
        self.rec.set_time("sim_time", duration=self._time_s)
        self._log_fluid()
        if "body" in w.tables and len(w.tables["body"]):
            self._log_bodies()
        self._log_timings()
        self._log_stats(report)
        if "static_particle" in w.tables and len(w.tables["static_particle"]) != \
                self._static_count:
            self._log_static_particles()
        self._log_scheduler()
        self._log_dropped_time()
        self.frames_recorded += 1
        self._buffered += 1
        if self._buffered >= self.batch or (self.flush_s is not None and time.perf_counter()
                                            - self._last_flush >= self.flush_s):
            self.flush()

    def _log(self, path, *components, **kw):
        self.rec.log(self.p(path), *components, **kw)

    def _log_scheduler(self):
        rr, w = self.rr, self.world
        if w.scheduler is not self._scheduler:  # a new pipeline (first body): a new log
            self._scheduler, self._log_count = w.scheduler, 0
        log = w.scheduler.log
        for line in log[self._log_count:]:
            switch = E.is_switch(line)
            self._log(L.SCHEDULER_LOG, rr.TextLog(line, level="WARN" if switch else "INFO"))
            if switch:
                E.log_warning(rr, self.rec, self.p, f"placement switch: {line}")
        self._log_count = len(log)

    def _log_dropped_time(self):
        dropped = self.world.loop.dropped_s
        if dropped > self._dropped_s:
            E.log_warning(self.rr, self.rec, self.p,
                          f"tick fell behind: dropped {dropped - self._dropped_s:.4f} s of "
                          f"simulation time (total {dropped:.4f} s)")
            self._dropped_s = dropped

    def _log_static_particles(self):
        """Static bodies (floor, walls): their particles never move, logged once as static
        (again only if static bodies are added later)."""
        st = self.world.tables["static_particle"]
        self._static_count = len(st)
        if not len(st):
            return
        self._log(L.STATIC, self.rr.Points3D(st.host("x"), radii=st.host("radius_m"),
                                             colors=[[120, 110, 100]]), static=True)

    def _log_fluid(self):
        rr, f = self.rr, self.world.fluid
        if len(f) == 0:
            return
        x = f.host("x")
        if self.detail == "full":
            extra = self._fluid_detail(x)
            colors = self._main_colors
        else:
            extra, colors = (), self._light_colors()
        self._log(L.FLUID, rr.Points3D(x, radii=self._radius, colors=colors), *extra)
        self._last_fluid = (x.copy(), f.host("id").copy())
        lo, hi = x.min(axis=0), x.max(axis=0)
        self._log(L.FLUID_AABB, rr.Boxes3D(mins=[lo], sizes=[hi - lo], colors=[[60, 160, 255]]))

    def _light_colors(self):
        f = self.world.fluid
        if self.color_by == "density":
            return L.colormap(f.host("rho"), *self.density_range)
        if self.color_by == "pressure":
            return L.colormap(f.host("p"), *self._ranges["pressure"])
        if self.color_by == "speed":
            v = f.host("v")
            return L.colormap(np.sqrt(np.einsum("ij,ij->i", v, v)), *self.speed_range)
        return None

    def _fluid_detail(self, x):
        """Full detail: the values of every particle (hover) and a colour set per channel;
        sets self._main_colors to the --color-by channel's (None for "none")."""
        rr = self.rr
        values = D.fluid_values(self.world)
        colors = D.channel_colors(values, self._ranges)
        self._main_colors = colors.get(self.color_by)
        batches = {c: rr.components.ColorBatch(rgb) for c, rgb in colors.items()}
        self._log_velocity_arrows(x, self.world.fluid.host("v"), "fluid")
        return (rr.DynamicArchetype(L.FLUID_VALUES, components=values),
                rr.DynamicArchetype(L.FLUID_COLORS, components=batches))

    def _log_velocity_arrows(self, origins, v, what):
        self._log(f"{L.VELOCITY}/{what}", self.rr.Arrows3D(
            origins=origins, vectors=np.asarray(v, np.float32) * np.float32(self._velocity_scale),
            colors=[[90, 200, 255]] if what == "fluid" else [[255, 255, 255]]))

    def _log_bodies(self):
        rr, b = self.rr, self.world.tables["body"]
        cols = b.columns
        n = len(b)
        entities = (b.host("entity") if "entity" in cols else np.arange(n)).astype(np.int64)
        order = np.argsort(entities, kind="stable")
        entities = entities[order]
        shapes = b.host("shape")[order] if "shape" in cols else np.full(n, -1)
        if self._note_hidden_bodies() and self._want_blueprint:
            self.rec.send_blueprint(self.blueprint(), make_active=False, make_default=True)
        self._log_body_statics(entities, shapes)
        x = np.asarray(b.host("x")[order], np.float32)
        q = np.asarray(b.host("q")[order], np.float32)[:, [1, 2, 3, 0]]  # wxyz -> xyzw
        for i, e in enumerate(entities.tolist()):
            self._buffer(f"{L.BODIES}/{e}", "pose", (x[i], q[i]))
        flags = (b.host("flags")[order] if "flags" in cols else np.zeros(n, np.int32)) & 7
        if "aabb_min" in cols and "aabb_max" in cols:
            lo, hi = b.host("aabb_min")[order], b.host("aabb_max")[order]
            self._log(L.BODY_AABB, rr.Boxes3D(mins=lo, sizes=hi - lo,
                                              colors=L.FLAG_COLORS[flags]))
        for k in sorted(self._shapes_meshed):
            sel = shapes == k
            if sel.any():
                self._log(f"{L.SHAPES}/{k}/mesh",
                          rr.InstancePoses3D(translations=x[sel], quaternions=q[sel]))
        if self.detail == "full" and {"force", "v"} <= set(cols):
            self._log_body_detail(order, entities, shapes, flags, x)

    def _log_body_detail(self, order, entities, shapes, flags, x):
        """Full detail: labels with the flags, force arrows (fluid / contact, or the total
        when the split is not on the host), contact points and normals, velocity arrows."""
        rr, w = self.rr, self.world
        self._log(L.BODY_LABEL_POINTS, rr.Points3D(
            x, radii=np.float32(0.0), labels=D.body_labels(w, entities, shapes, flags),
            show_labels=True))
        if self._force_scale is None:
            self._force_scale = D.force_scale_m_per_n(w)
        scale = np.float32(self._force_scale)
        total, fluid, contact = D.body_forces(w, order)
        arrows = {"total": total} if fluid is None else {"fluid": fluid, "contact": contact}
        for name, force in arrows.items():
            self._log(f"{L.FORCES}/{name}", rr.Arrows3D(
                origins=x, vectors=force * scale, colors=[L.FORCE_COLORS[name]]))
        points, normals, _ = D.contact_points(w)
        radius = np.float32(self._radius)
        self._log(L.CONTACTS, rr.Points3D(points, radii=radius, colors=[[255, 60, 60]]))
        self._log(L.CONTACT_NORMALS, rr.Arrows3D(origins=points, vectors=normals * 4 * radius,
                                                 colors=[[255, 220, 60]]))
        self._log_velocity_arrows(x, w.tables["body"].host("v")[order], "bodies")

    def _buffer(self, path, kind, value):
        self._buffer_abs(self.p(path), value, kind)

    def _buffer_abs(self, path, value, kind="scalar"):
        """Buffer a value of this frame at `path` as given (not under the root)."""
        entry = self._columns.get(path)
        if entry is None:
            entry = self._columns[path] = (kind, [], [], [])
        entry[1].append(self._frame)
        entry[2].append(self._time_s)
        entry[3].append(value)

    def flush(self):
        """Send the buffered columns: per entity, one batch of all its buffered frames."""
        rr, columns = self.rr, self._columns
        self._columns, self._buffered = {}, 0
        self._last_flush = time.perf_counter()
        for path, (kind, frames, times, values) in columns.items():
            index = [rr.TimeColumn("frame", sequence=np.asarray(frames, np.int64)),
                     rr.TimeColumn("sim_time", duration=np.asarray(times, np.float64))]
            if kind == "pose":
                cols = rr.Transform3D.columns(translation=np.stack([v[0] for v in values]),
                                              quaternion=np.stack([v[1] for v in values]))
            else:
                cols = rr.Scalars.columns(scalars=np.asarray(values, np.float64))
            self.rec.send_columns(path, indexes=index, columns=cols)

    def _log_timings(self):
        s = self.world.scheduler
        frames = max(self.world.frame - self._prev_frame, 1)
        self._prev_frame = self.world.frame
        for name, t in s.timings.items():
            cum = t.total_s + (t.first_s or 0.0)
            prev = self._prev_cum.get(name, 0.0)
            delta = cum - prev if cum >= prev else cum  # timings were reset in between
            self._prev_cum[name] = cum
            part = L.path_part(name)
            self._buffer(f"{L.TIMING}/{part}", "scalar", 1e3 * delta / frames)
            self._buffer(f"{L.DEVICES}/{part}", "scalar", L.DEVICE_CODE.get(t.device, -1.0))

    def _log_stats(self, report):
        from .stats import world_stats
        for key, value in world_stats(self.world).items():
            if key in ("frame", "time_s", "substeps_total") or isinstance(value, bool):
                continue
            if isinstance(value, (int, float, np.integer, np.floating)):
                self._buffer(f"{L.STATS}/{L.path_part(key)}", "scalar", float(value))

    # --- errors --------------------------------------------------------------------------
    def record_error(self, exc):
        """Log `exc` (raised while the world stepped) at the frame that broke, with the broken
        state's fluid and a marker on the failing particle or body. Returns that frame."""
        t0 = time.perf_counter()
        frame = E.log_error(self.rr, self.rec, self.world, exc, self.p, self._radius,
                            self._last_fluid)
        self._frame, self._time_s = frame, float(self.world.time_s)
        try:
            self._log_fluid()
        except Exception as inner:  # the state may be too broken to draw; say so, go on
            E.log_warning(self.rr, self.rec, self.p,
                          f"the broken fluid state could not be drawn: {inner!r}")
        self.error_frame = frame
        self.record_s += time.perf_counter() - t0
        return frame

    # --- end -----------------------------------------------------------------------------
    def close(self, error=None):
        """Send buffered data, flush and close the sinks (the .rrd is complete after this).
        `error`: an exception the run stopped with, logged first at the frame that broke."""
        if self._closed:
            return
        if error is not None:
            self.record_error(error)
        self._closed = True
        atexit.unregister(self.close)
        if self in self.world.loop.observers:
            self.world.loop.observers.remove(self)
        t0 = time.perf_counter()
        try:
            self._log_dropped_time()
            self.flush()
            if self._owns_stream:
                self.rec.flush()
                self.rec.disconnect()
        except (RuntimeError, OSError) as exc:
            raise RecordingError(f"could not finish the recording {self.path!r}: {exc}") from exc
        self.record_s += time.perf_counter() - t0

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(error=exc if isinstance(exc, Exception) else None)
        return False


class RecordHook:
    """`hetflow run` extension (engine/commands.py RUN_HOOKS): --record/--spawn/--connect."""

    def add_arguments(self, parser):
        g = parser.add_argument_group("recording (Rerun)")
        g.add_argument("--record", metavar="OUT.rrd", default=None,
                       help="save every recorded frame to an .rrd file")
        g.add_argument("--spawn", action="store_true", help="start a Rerun viewer and stream to it")
        g.add_argument("--connect", nargs="?", const="", default=None, metavar="ADDR",
                       help="stream to a running viewer (host:port or URL; default local)")
        g.add_argument("--record-every", type=int, default=1, metavar="N",
                       help="record every N-th frame (default 1: every frame)")
        g.add_argument("--color-by", choices=L.COLOR_BY, default="density",
                       help="fluid point colour (default density)")
        g.add_argument("--record-detail", choices=L.DETAIL, default="light",
                       help="light (default, cheap) or full: per-particle values, colour "
                            "channels, forces, contacts, labels, velocity arrows")
        g.add_argument("--record-compare", metavar="BACKEND", default=None,
                       help="also run the scene on BACKEND (cpu, cuda) in lockstep: both runs "
                            "in one recording (roots a/ and b/) with a diff series")

    def attach(self, world, args):
        wanted = args.record is not None or args.spawn or args.connect is not None
        if not wanted:
            if args.record_every != 1 or args.record_detail != "light" \
                    or args.record_compare is not None:
                raise ParameterError("--record-every, --record-detail and --record-compare "
                                     "need --record, --spawn or --connect")
            return None
        kw = dict(path=args.record, spawn=args.spawn, connect=args.connect,
                  every=args.record_every, color_by=args.color_by, detail=args.record_detail)
        if args.record_compare is not None:
            from .recording_compare import compare_hook
            return compare_hook(world, args, args.record_compare, **kw).close
        return Recorder(world, **kw).close


RECORD_HOOK = RecordHook()
