"""Pieces of a recording that need no Rerun import: entity paths, colour lookup, sink checks.

Kept apart from engine/recording.py so they are plain numpy and can be tested (and used by the
benchmark) without rerun-sdk installed.
"""
import os
import re
from pathlib import Path

import numpy as np

from .errors import ParameterError, RecordingError

# --- entity paths (docs/recording.md lists them) -----------------------------------------
WORLD = "world"                       # static ViewCoordinates (y up), the 3D view's origin
CONTAINER = "world/container"         # static Boxes3D: the tank walls
FLUID = "world/fluid"                 # Points3D per recorded frame
BODIES = "world/bodies"               # world/bodies/<entity>: Transform3D per recorded frame
BODY_PARTICLES = "particles"          # world/bodies/<entity>/particles: static body-space points
STATIC = "world/static"               # static Points3D: static bodies' particles (floor, walls)
SHAPES = "world/shapes"               # world/shapes/<k>/mesh: static Mesh3D + InstancePoses3D
BODY_AABB = "world/broadphase/bodies"  # Boxes3D per recorded frame, coloured by flag
FLUID_AABB = "world/broadphase/fluid"  # Boxes3D per recorded frame: the fluid's AABB
TIMING = "timing"                     # timing/<system>: ms of that system per frame
DEVICES = "devices"                   # devices/<system>: 0 = cpu, 1 = cuda
STATS = "stats"                       # stats/<key>: world_stats() numbers
SCHEDULER_LOG = "scheduler/log"       # TextLog: scheduler decisions and switches
EVENTS_LOG = "events/log"             # TextLog: errors and warnings at the frame they happen
ERROR_MARK = "world/errors"           # world/errors/<kind>: the failing particle or body
# full detail (--record-detail full) only:
BODY_LABELS = "label"                 # world/bodies/<entity>/label: Points3D at the com, label
BODY_LABEL_POINTS = "world/labels"    # full: Points3D at every com, 'name #entity FLAGS'
FORCES = "world/forces"               # world/forces/{fluid,contact,total}: Arrows3D per body
CONTACTS = "world/contacts"           # Points3D: rigid particles in contact
CONTACT_NORMALS = "world/contacts/normals"  # Arrows3D: their contact normals
VELOCITY = "world/velocity"           # world/velocity/{fluid,bodies}: Arrows3D, hidden
VELOCITY_PATHS = (f"{VELOCITY}/fluid", f"{VELOCITY}/bodies")
FORCE_COLORS = {"fluid": [40, 140, 255], "contact": [255, 80, 40], "total": [240, 240, 240]}
FLUID_COLORS = "FluidColors"          # DynamicArchetype on world/fluid: one colour set per
FLUID_VALUES = "FluidValues"          #   channel; values (hover) on world/fluid
DIFF = "diff"                         # diff/<key>: comparison of two runs (recording_compare)

DEVICE_CODE = {"cpu": 0.0, "cuda": 1.0}
COLOR_BY = ("density", "pressure", "speed", "neighbours", "none")
DETAIL = ("light", "full")
# Colour channels of the fluid in full detail (each a FluidColors component, one 3D tab each).
CHANNELS = ("density", "pressure", "speed", "neighbours")

# Broad-phase flags (paper Fig. 7; engine/schema.py): 1 = touches fluid (F), 2 = touches a
# body (R), 4 = touches a static body (S). Indexed by flags & 7.
FLAG_COLORS = np.array([[150, 150, 150],   # 0: culled, only integrates
                        [40, 120, 255],    # F
                        [255, 150, 30],    # R
                        [230, 40, 40],     # F + R
                        [60, 190, 80],     # S
                        [30, 200, 200],    # F + S
                        [200, 190, 40],    # R + S
                        [200, 40, 200]],   # F + R + S
                       np.uint8)

# A perceptually ordered colormap (viridis control points), expanded once to 256 entries.
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98],
                     [253, 231, 37]], np.float64)
LUT = np.stack([np.interp(np.linspace(0, 1, 256), np.linspace(0, 1, len(_VIRIDIS)),
                          _VIRIDIS[:, c]) for c in range(3)], -1).round().astype(np.uint8)


def path_part(name):
    """A name as one entity-path part: runs of anything but letters, digits, '_', '.', '-'
    become '_' (scheduler entries such as "cuda: sort_fluid..integrate_fluid")."""
    return re.sub(r"[^\w.\-]+", "_", str(name)).strip("_") or "_"


def colormap(values, lo, hi):
    """uint8 RGB (N,3) of `values` mapped linearly from [lo, hi] onto LUT (clipped at the ends)."""
    scale = np.float32(255.0 / max(hi - lo, 1e-30))
    idx = (np.asarray(values, np.float32) - np.float32(lo)) * scale
    np.clip(idx, 0, 255, out=idx)
    return LUT[idx.astype(np.uint8)]


def body_color(entity):
    """A stable colour per body entity (golden-ratio hue walk), uint8 RGB."""
    h = (0.13 + 0.618034 * int(entity)) % 1.0
    k = (np.array([5.0, 3.0, 1.0]) + h * 6.0) % 6.0
    rgb = 0.85 - 0.6 * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return (255 * rgb).astype(np.uint8)


def grpc_url(addr):
    """'' or None -> the default local viewer; 'host:port' -> rerun+http://host:port/proxy."""
    if not addr:
        return "rerun+http://127.0.0.1:9876/proxy"
    if "://" in addr:
        return addr
    if ":" not in addr:
        addr = f"{addr}:9876"
    return f"rerun+http://{addr}/proxy"


def check_listening(url, timeout_s=2.0):
    """Raise RecordingError now if nothing accepts TCP connections at the viewer's address."""
    import socket
    from urllib.parse import urlparse
    u = urlparse(url)
    host, port = u.hostname or "127.0.0.1", u.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RecordingError(f"no Rerun viewer is listening at {url} ({exc}); start one with "
                             "`rerun` (or use --spawn), or check the address") from exc


def check_writable(path):
    """Raise RecordingError now if an .rrd cannot be created at `path` (not after the run):
    a name not ending in .rrd, a directory, a device node or other non-regular file, a
    missing folder, no permission."""
    p = Path(path)
    if p.suffix.lower() != ".rrd" and not p.is_dir():
        raise RecordingError(f"recording path {str(p)!r} must end in .rrd")
    if p.exists() and not p.is_dir() and not p.is_file():
        raise RecordingError(f"recording path {str(p)!r} is not a regular file (a device or "
                             "pipe); give a file name such as out.rrd")
    if p.is_dir():
        raise RecordingError(f"recording path {str(p)!r} is a directory; give a file name such "
                             "as out.rrd")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise RecordingError(f"cannot record to {str(p)!r}: folder {str(parent)!r} does not "
                             "exist; create it first or choose another path")
    existed = p.exists()
    try:
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise RecordingError(f"cannot record to {str(p)!r}: {exc.strerror or exc}; check the "
                             "folder's permissions or choose another path") from exc
    if not existed:
        os.unlink(p)  # leave nothing behind if the recorder then fails for another reason
    return p


def check_options(every, color_by, detail="light"):
    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise ParameterError(f"record every must be an integer >= 1 (frames), got {every!r}")
    if color_by not in COLOR_BY:
        raise ParameterError(f"color_by must be one of {COLOR_BY}, got {color_by!r}")
    if detail not in DETAIL:
        raise ParameterError(f"record detail must be one of {DETAIL}, got {detail!r}")
    if color_by == "neighbours" and detail != "full":
        raise ParameterError("color_by 'neighbours' is counted only in full detail: add "
                             "--record-detail full (detail='full')")


def flag_text(flags):
    """Broad-phase flags as letters: 'F', 'FR', 'FRS', ... or '-' (culled)."""
    f = int(flags)
    return "".join(c for bit, c in ((1, "F"), (2, "R"), (4, "S")) if f & bit) or "-"


def under(root, path):
    """`path` under an entity root ('' = the recording's root): two runs in one recording."""
    return f"{root}/{path}" if root else path


def shape_offsets(shape):
    """(offsets (N,3) float32 in body space, radius_m) of a body shape, whatever it is called."""
    for name in ("centres_body_m", "offsets_body_m", "offsets_m", "offsets", "particles"):
        value = getattr(shape, name, None)
        if value is None and isinstance(shape, dict):
            value = shape.get(name)
        if value is not None:
            break
    else:
        return None, None
    radius = None
    for name in ("radius_m", "radius"):
        radius = getattr(shape, name, None)
        if radius is None and isinstance(shape, dict):
            radius = shape.get(name)
        if radius is not None:
            break
    return np.asarray(value, np.float32).reshape(-1, 3), (None if radius is None
                                                           else float(radius))


def shape_mesh(shape):
    """(vertices in body space (V,3) float32, triangles (T,3) uint32) or None.
    hetflow.rigid.Shape keeps them as mesh_vertices_m / mesh_faces (from the asset)."""
    verts = getattr(shape, "mesh_vertices_m", None)
    if verts is not None:
        return (np.asarray(verts, np.float32),
                np.asarray(shape.mesh_faces, np.uint32).reshape(-1, 3))
    mesh = getattr(shape, "mesh", None)
    verts = getattr(mesh, "vertices", None) if mesh is not None else getattr(shape, "vertices",
                                                                                None)
    faces = getattr(mesh, "faces", None) if mesh is not None else getattr(shape, "faces", None)
    if verts is None or faces is None:
        return None
    verts = np.asarray(verts, np.float64)
    com = getattr(shape, "com_mesh_m", None)
    if com is not None:  # asset convention: mesh coordinates = body coordinates + com
        verts = verts - np.asarray(com, np.float64)
    return verts.astype(np.float32), np.asarray(faces, np.uint32).reshape(-1, 3)
