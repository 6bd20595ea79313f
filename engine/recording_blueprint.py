"""The default Rerun blueprint of a recording (imports rerun: only a Recorder calls it).

Layout: the 3D view of the world on the left (in full detail a tab per fluid colour channel
beside it), on the right the timing plot, tabs of stats plots (and the device plot), the
scheduler log and the events log (errors and warnings). Hidden by default (the eye icon in
the viewer's blueprint panel shows them): the particle layer of bodies drawn as meshes and
the velocity arrows.
"""
from dataclasses import dataclass, field

from . import recording_layout as L

STATS_PLOTS = ("density_error_max", "density_error_mean", "kinetic_energy_J", "max_speed_m_s",
               "substeps", "dt_s")
BODY_STATS = ("bodies", "culled_bodies", "broad_phase_bodies", "narrow_phase_bodies",
              "broad_phase_pairs")


@dataclass
class Layout:
    """What the blueprint must know about a recording."""
    root: str = ""                  # entity root ('' or a compare run's 'a' / 'b')
    detail: str = "light"
    color_by: str = "density"
    hidden: list = field(default_factory=list)   # entity paths (under root) hidden by default


def fluid_visualizer(channel):
    """The Points3D visualizer of world/fluid reading its colours from FluidColors:<channel>."""
    import rerun as rr
    from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping
    return rr.Points3D.from_fields().visualizer(mappings=[VisualizerComponentMapping(
        target="Points3D:colors", source_kind=ComponentSourceKind.SourceComponent,
        source_component=f"{L.FLUID_COLORS}:{channel}")])


def world_views(lay):
    """The main 3D view, plus in full detail one fluid-only view per other colour channel."""
    import rerun.blueprint as rrb
    root = lambda p: "/" + L.under(lay.root, p)  # noqa: E731 (overrides need full paths)
    overrides = {root(p): rrb.EntityBehavior(visible=False) for p in lay.hidden}
    if lay.detail != "full":
        return [rrb.Spatial3DView(origin=root(L.WORLD), name="world", overrides=overrides)]
    main = lay.color_by if lay.color_by in L.CHANNELS else "density"
    overrides[root(L.FLUID)] = fluid_visualizer(main)
    views = [rrb.Spatial3DView(origin=root(L.WORLD), name=f"world (fluid by {main})",
                               overrides=overrides)]
    for channel in L.CHANNELS:
        if channel != main:
            views.append(rrb.Spatial3DView(
                origin=root(L.WORLD), name=f"fluid by {channel}",
                contents=[f"+ {root(L.FLUID)}", f"+ {root(L.CONTAINER)}"],
                overrides={root(L.FLUID): fluid_visualizer(channel)}))
    return views


def side_panel(root=""):
    import rerun.blueprint as rrb
    stats_root = "/" + L.under(root, L.STATS)
    stats = [rrb.TimeSeriesView(origin=f"{stats_root}/{k}", name=k) for k in STATS_PLOTS]
    stats.append(rrb.TimeSeriesView(origin=stats_root, name="bodies (broad phase)",
                                    contents=[f"{stats_root}/{k}" for k in BODY_STATS]))
    stats.append(rrb.TimeSeriesView(origin="/" + L.under(root, L.DEVICES),
                                    name="device (0 cpu, 1 cuda)"))
    return rrb.Vertical(
        rrb.TimeSeriesView(origin="/" + L.under(root, L.TIMING),
                           name="system time (ms per frame)"),
        rrb.Tabs(*stats),
        rrb.Tabs(rrb.TextLogView(origin="/" + L.under(root, "events"), name="events"),
                 rrb.TextLogView(origin="/" + L.under(root, "scheduler"), name="scheduler")),
        row_shares=[2, 2, 1])


def blueprint(lay):
    import rerun.blueprint as rrb
    views = world_views(lay)
    left = views[0] if len(views) == 1 else rrb.Tabs(*views)
    return rrb.Blueprint(rrb.Horizontal(left, side_panel(lay.root), column_shares=[3, 2]),
                         collapse_panels=True)
