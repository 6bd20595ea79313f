"""Particle assets: a rigid body as equal-radius particles in body space (paper section 3.2).

An asset is made offline from a mesh by the voxelizer (`hetflow voxelize`, hetflow.tools.voxelize)
and stored as a .npz of plain arrays (no pickles). Keys, all required:

    centres_body_m   (N,3) float32  particle centres relative to the centre of mass
    radius_m         ()    float64  particle radius R (pitch = 2R)
    pitch_m          ()    float64  lattice pitch
    volume_m3        ()    float64  mass per unit density: N * pitch^3
    com_mesh_m       (3,)  float64  centre of mass in mesh coordinates (mesh = body + com)
    inertia_com_m5   (3,3) float64  inertia tensor about the com per unit density
    mesh_sha256, mode, axes, pairing, combine, particle_model, tool_version   () str
    format_version   ()    int64

Optional (assets written before them load without; both or neither):

    mesh_vertices_m  (V,3) float64  the source mesh's vertices, mesh coordinates (as voxelized)
    mesh_faces       (T,3) int32    its triangles (vertex indices)

Recordings draw a body as this mesh (body space = mesh - com_mesh_m); the physics never reads it.

Mass model: each particle is a cube of side pitch and unit density (`particle_model="cube"`),
so the particles tile the body and count * pitch^3 approximates the mesh volume.
"""
import hashlib
import json
import os
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .errors import AssetError, ParameterError  # noqa: F401 (ParameterError: re-exported)

FORMAT_VERSION = 1
PARTICLE_MODEL = "cube"
OPTIONAL_FIELDS = ("mesh_vertices_m", "mesh_faces")
STRING_FIELDS = ("mesh_sha256", "mode", "axes", "pairing", "combine", "particle_model",
                 "tool_version")
SCALAR_FIELDS = ("radius_m", "pitch_m", "volume_m3")
# Relative tolerances of the consistency checks of a loaded asset.
PITCH_RTOL = 1e-9
COM_RTOL = 1e-4  # |mean(centres)| <= COM_RTOL * pitch (float32 rounding of the centres)
INERTIA_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class ParticleAsset:
    centres_body_m: np.ndarray  # (N,3) float32, read-only
    radius_m: float
    pitch_m: float
    volume_m3: float
    com_mesh_m: np.ndarray      # (3,) float64, read-only
    inertia_com_m5: np.ndarray  # (3,3) float64, read-only
    mesh_sha256: str
    mode: str
    axes: str
    pairing: str
    combine: str
    particle_model: str = PARTICLE_MODEL
    tool_version: str = "0"
    format_version: int = FORMAT_VERSION
    mesh_vertices_m: np.ndarray = None  # (V,3) float64 or None: the source mesh (recordings)
    mesh_faces: np.ndarray = None       # (T,3) int32 or None

    @property
    def count(self) -> int:
        return int(self.centres_body_m.shape[0])

    def mass_properties(self, density_kg_m3: float) -> tuple:
        """(mass_kg, inertia about the com in kg m^2) of the body at a uniform density."""
        from .params import check_number
        check_number("density_kg_m3", density_kg_m3, 0.0, lo_open=True)
        return self.volume_m3 * density_kg_m3, self.inertia_com_m5 * density_kg_m3

    def __eq__(self, other) -> bool:
        """Bit-for-bit equality of every field (arrays compared by dtype, shape and bytes)."""
        if not isinstance(other, ParticleAsset):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if (a is None) != (b is None):
                return False
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
                    return False
            elif type(a) is not type(b) or a != b:
                return False
        return True


def cube_mass_properties(centres_m: np.ndarray, pitch_m: float) -> tuple:
    """(volume_m3, com_m (3,), inertia about com (3,3)) of unit-density cubes of side pitch
    centred at `centres_m`: parallel-axis sum plus each cube's own inertia m * pitch^2 / 6."""
    centres = np.asarray(centres_m, dtype=np.float64)
    cell_m3 = float(pitch_m) ** 3
    volume_m3 = cell_m3 * len(centres)
    com_m = centres.mean(axis=0)
    r = centres - com_m
    second = cell_m3 * (r.T @ r)
    inertia = np.trace(second) * np.eye(3) - second
    inertia += np.eye(3) * volume_m3 * pitch_m ** 2 / 6.0
    return volume_m3, com_m, inertia


def make_asset(centres_mesh_m: np.ndarray, radius_m: float, **meta) -> ParticleAsset:
    """Build an asset from particle centres in mesh coordinates (float64 preferred)."""
    from .params import check_number, check_points
    centres_mesh_m = check_points("asset particle centres", centres_mesh_m, allow_empty=True)
    if len(centres_mesh_m) == 0:
        raise AssetError("no particles: an asset needs at least one")
    radius_m = check_number("asset radius_m", radius_m, 0.0, lo_open=True)
    pitch_m = 2.0 * float(radius_m)
    volume_m3, com_m, inertia = cube_mass_properties(centres_mesh_m, pitch_m)
    body = (np.asarray(centres_mesh_m, np.float64) - com_m).astype(np.float32)
    for name, dtype in (("mesh_vertices_m", np.float64), ("mesh_faces", np.int32)):
        if meta.get(name) is not None:
            meta[name] = np.array(meta[name], dtype).reshape(-1, 3)
    asset = ParticleAsset(centres_body_m=body, radius_m=float(radius_m), pitch_m=pitch_m,
                          volume_m3=float(volume_m3), com_mesh_m=com_m, inertia_com_m5=inertia,
                          **meta)
    validate_asset(asset, source="new asset")
    return _frozen_arrays(asset)


def _frozen_arrays(asset: ParticleAsset) -> ParticleAsset:
    for f in ("centres_body_m", "com_mesh_m", "inertia_com_m5") + OPTIONAL_FIELDS:
        if getattr(asset, f) is not None:
            getattr(asset, f).setflags(write=False)
    return asset


def save_asset(asset: ParticleAsset, path) -> Path:
    """Write `asset` to `path` (.npz) atomically (engine/atomic.py: a temporary file then a
    rename, only over a regular file; OutputError if it cannot be written)."""
    if not isinstance(asset, ParticleAsset):
        raise AssetError(f"save_asset needs a ParticleAsset, got {type(asset).__name__}")
    validate_asset(asset, source=str(path))
    arrays = {f.name: getattr(asset, f.name) for f in fields(asset)
              if getattr(asset, f.name) is not None}
    for name in STRING_FIELDS:
        arrays[name] = np.array(arrays[name], dtype=np.str_)
    for name in SCALAR_FIELDS:
        arrays[name] = np.array(arrays[name], dtype=np.float64)
    arrays["format_version"] = np.array(asset.format_version, dtype=np.int64)
    atomic_write(path, lambda fh: np.savez(fh, **arrays), what="asset", make_dirs=True)
    return Path(path)


def load_asset(path) -> ParticleAsset:
    """Read and validate an asset file; any problem raises AssetError naming the file."""
    if not isinstance(path, (str, os.PathLike)):
        raise AssetError(f"load_asset needs a file path, got {type(path).__name__} {path!r}")
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError as exc:
        raise AssetError(f"{path}: no such asset file") from exc
    except Exception as exc:  # zip, header or pickle errors: the file is not a valid .npz
        raise AssetError(f"{path}: not a readable .npz asset ({type(exc).__name__}: {exc}); "
                         f"re-create it with `hetflow voxelize`") from exc
    return _frozen_arrays(_asset_from_arrays(arrays, str(path)))


def _asset_from_arrays(arrays: dict, source: str) -> ParticleAsset:
    names = [f.name for f in fields(ParticleAsset)
             if f.name not in OPTIONAL_FIELDS or f.name in arrays]
    missing = [n for n in names if n not in arrays]
    if missing:
        raise AssetError(f"{source}: missing keys {missing}")
    values = {}
    for name in names:
        a = arrays[name]
        if name in STRING_FIELDS:
            if a.shape != () or a.dtype.kind != "U":
                raise AssetError(f"{source}: {name} must be a string, got {a.dtype} {a.shape}")
            values[name] = str(a)
        elif name == "format_version":
            if a.shape != () or a.dtype.kind not in "iu":
                raise AssetError(f"{source}: {name} must be an integer, got {a.dtype} {a.shape}")
            values[name] = int(a)
        elif name in SCALAR_FIELDS:
            if a.shape != () or a.dtype.kind not in "fiu":
                raise AssetError(f"{source}: {name} must be a number, got {a.dtype} {a.shape}")
            values[name] = float(a)
        else:
            values[name] = a
    asset = ParticleAsset(**values)
    validate_asset(asset, source)
    return asset


def validate_asset(asset: ParticleAsset, source: str = "asset") -> None:
    """Shapes, dtypes, finiteness, positivity and internal consistency; raises AssetError."""
    def fail(msg):
        raise AssetError(f"{source}: {msg}")

    c = asset.centres_body_m
    if not isinstance(c, np.ndarray) or c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 1:
        fail(f"centres_body_m must have shape (N,3) with N >= 1, got {getattr(c, 'shape', c)}")
    if c.dtype != np.float32:
        fail(f"centres_body_m must be float32, got {c.dtype}")
    for name, shape in (("com_mesh_m", (3,)), ("inertia_com_m5", (3, 3))):
        a = getattr(asset, name)
        if not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != np.float64:
            fail(f"{name} must be float64 {shape}, got {getattr(a, 'dtype', a)} "
                 f"{getattr(a, 'shape', '')}")
    for name in ("centres_body_m", "com_mesh_m", "inertia_com_m5") + SCALAR_FIELDS:
        if not np.all(np.isfinite(getattr(asset, name))):
            fail(f"{name} has non-finite values")
    for name in SCALAR_FIELDS:
        if not getattr(asset, name) > 0:
            fail(f"{name} must be positive, got {getattr(asset, name)}")
    if abs(asset.pitch_m - 2 * asset.radius_m) > PITCH_RTOL * asset.pitch_m:
        fail(f"pitch_m {asset.pitch_m} is not 2 * radius_m {asset.radius_m}")
    expected_m3 = len(c) * asset.pitch_m ** 3
    if abs(asset.volume_m3 - expected_m3) > 1e-9 * expected_m3:
        fail(f"volume_m3 {asset.volume_m3} is not count * pitch^3 = {expected_m3}")
    com_off = np.abs(c.astype(np.float64).mean(axis=0)).max()
    extent = max(float(np.abs(c).max()), asset.pitch_m)
    if com_off > COM_RTOL * extent:
        fail(f"centres are not relative to the centre of mass (mean offset {com_off:.3g} m)")
    inertia = asset.inertia_com_m5
    if np.abs(inertia - inertia.T).max() > INERTIA_RTOL * np.abs(inertia).max():
        fail("inertia_com_m5 is not symmetric")
    if np.linalg.eigvalsh(inertia).min() <= 0:
        fail("inertia_com_m5 is not positive definite")
    if asset.mode not in ("solid", "shell"):
        fail(f"mode must be 'solid' or 'shell', got {asset.mode!r}")
    if asset.format_version != FORMAT_VERSION:
        fail(f"format_version {asset.format_version} is not {FORMAT_VERSION}; re-voxelize")
    _validate_mesh(asset, fail)


def _validate_mesh(asset: ParticleAsset, fail) -> None:
    """The optional source mesh: both arrays or neither, (V,3) float64 finite, (T,3) int32
    indices into the vertices."""
    verts, faces = asset.mesh_vertices_m, asset.mesh_faces
    if verts is None and faces is None:
        return
    if verts is None or faces is None:
        fail("mesh_vertices_m and mesh_faces come together: one is missing")
    if not isinstance(verts, np.ndarray) or verts.ndim != 2 or verts.shape[1] != 3 \
            or verts.dtype != np.float64 or len(verts) < 3:
        fail(f"mesh_vertices_m must be float64 (V>=3,3), got {getattr(verts, 'dtype', verts)} "
             f"{getattr(verts, 'shape', '')}")
    if not np.isfinite(verts).all():
        fail("mesh_vertices_m has non-finite values")
    if not isinstance(faces, np.ndarray) or faces.ndim != 2 or faces.shape[1] != 3 \
            or faces.dtype != np.int32 or len(faces) < 1:
        fail(f"mesh_faces must be int32 (T>=1,3), got {getattr(faces, 'dtype', faces)} "
             f"{getattr(faces, 'shape', '')}")
    if faces.min() < 0 or faces.max() >= len(verts):
        fail(f"mesh_faces index vertices outside 0..{len(verts) - 1}")


def default_cache_dir() -> Path:
    """$HETFLOW_CACHE_DIR, else ~/.cache/hetflow/assets."""
    env = os.environ.get("HETFLOW_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "hetflow" / "assets"


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def asset_from_mesh(mesh_path, radius=None, count=None, *, mode="solid", axes="x,y,z",
                    pairing="winding", combine="all", repair=False, cache_dir=None,
                    max_memory_bytes=None) -> ParticleAsset:
    """Voxelize a mesh (any format trimesh reads) into an asset, cached by (mesh sha256,
    parameters) under `cache_dir` (default `default_cache_dir()`). Give `radius` (m) or
    `count` (particles wanted)."""
    from hetflow.tools import voxelize  # lazy: trimesh is heavy

    if not isinstance(mesh_path, (str, os.PathLike)):
        from .errors import MeshError
        raise MeshError(f"the mesh must be a file path, got {type(mesh_path).__name__} "
                        f"{mesh_path!r}")
    mesh_path = Path(mesh_path)
    if not mesh_path.is_file():
        from .errors import MeshError
        raise MeshError(f"{mesh_path}: no such mesh file")
    params = dict(radius=radius, count=count, mode=mode, axes=axes, pairing=pairing,
                  combine=combine, repair=bool(repair), tool=voxelize.TOOL_VERSION,
                  format=FORMAT_VERSION)
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
    sha = file_sha256(mesh_path)
    cache_path = Path(cache_dir or default_cache_dir()) / f"{mesh_path.stem}-{sha[:16]}-{key}.npz"
    if cache_path.is_file():
        try:
            return load_asset(cache_path)
        except AssetError:
            pass  # a corrupt cache entry is rebuilt below and overwritten
    kwargs = {} if max_memory_bytes is None else {"max_memory_bytes": max_memory_bytes}
    asset, _ = voxelize.voxelize_file(mesh_path, radius_m=radius, count=count, mode=mode,
                                      axes=axes, pairing=pairing, combine=combine,
                                      repair=repair, **kwargs)
    save_asset(asset, cache_path)
    return asset
