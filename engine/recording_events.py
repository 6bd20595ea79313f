"""Errors and warnings into a recording, at the frame they happen (issue 18).

- An exception raised while a world steps (NonFiniteStateError, CFLError, any HetflowError or
  other) is logged at frame `world.frame + 1`, the frame that did not complete: an ERROR line
  in `events/log`, the broken state's fluid points, and a marker on the failing particle or
  body at `world/errors/<table>` labelled with the system that produced it.
- Time dropped by `world.tick` (it fell behind) and placement switches of the scheduler are
  WARN lines at the frame they are noticed (the next recorded frame).
Plain numpy; the Recorder passes the rerun module in.
"""
import numpy as np

from . import recording_layout as L

MARK_COLOR = [255, 0, 40]
MARK_RADIUS_SCALE = 4.0  # the marker is this many particle radii


def is_switch(line):
    """Scheduler log lines that record a placement change."""
    return "switch" in line or (line.startswith("auto:") and ": now " in line)


def error_text(exc):
    """One line naming the error type, the system, the table row / particle and the message."""
    parts = [type(exc).__name__]
    system = getattr(exc, "system", None)
    if system:
        parts.append(f"in system {system!r}")
    where = locate(exc)
    if where is not None:
        table, row = where
        parts.append(f"at {table} row {row}")
    particle = getattr(exc, "particle", None)
    if particle is not None:
        parts.append(f"particle {particle}")
    entity = getattr(exc, "entity", None)
    if entity is not None:
        parts.append(f"entity {entity}")
    return " ".join(parts) + f": {exc}"


def locate(exc, world=None):
    """(table, row) of the state an error names, or None: the error's `table` (when it
    carries one) or the table of its entity, and its `index`."""
    row = getattr(exc, "index", None)
    if row is None:
        return None
    table = getattr(exc, "table", None)
    entity = getattr(exc, "entity", None)
    if table is None and world is not None and entity is not None and entity in world.entities:
        table = world.entities[entity].table
    return None if table is None else (table, int(row))


def marker_position(world, table, row, last_fluid):
    """Where to draw the marker: the row's position now, or, when that is not finite (the
    particle blew up), its position at the last recorded frame (fluid, found by id)."""
    t = world.tables.get(table)
    if t is None or "x" not in t.columns or not 0 <= row < len(t):
        return None
    x = np.asarray(t.host("x")[row], np.float32)
    if np.isfinite(x).all():
        return x
    if table == "fluid" and last_fluid is not None and "id" in t.columns:
        last_x, last_id = last_fluid
        hit = np.flatnonzero(last_id == t.host("id")[row])
        if len(hit):
            return last_x[hit[0]]
    return None


def log_error(rr, rec, world, exc, paths, radius_m, last_fluid):
    """The error at the frame that broke: text, and a marker where it happened. Returns the
    frame number it was logged at."""
    frame = int(world.frame) + 1
    rec.set_time("frame", sequence=frame)
    rec.set_time("sim_time", duration=float(world.time_s))
    rec.log(paths(L.EVENTS_LOG), rr.TextLog(error_text(exc), level="ERROR"))
    where = locate(exc, world)
    if where is not None:
        pos = marker_position(world, *where, last_fluid)
        if pos is not None:
            label = f"{getattr(exc, 'system', None) or 'error'}: {where[0]} row {where[1]}"
            rec.log(paths(f"{L.ERROR_MARK}/{where[0]}"),
                    rr.Points3D([pos], radii=np.float32(MARK_RADIUS_SCALE * radius_m),
                                colors=[MARK_COLOR], labels=[label], show_labels=True))
    return frame


def log_warning(rr, rec, paths, text):
    rec.log(paths(L.EVENTS_LOG), rr.TextLog(text, level="WARN"))
