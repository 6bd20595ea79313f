"""Scene files in TOML (issue 15): `load_scene(path) -> World`, `hetflow run scene.toml`.

    name = "tank"                  # optional, shown in world.scene_info
    backend = "cpu"                # optional: cpu, cuda, auto (an argument overrides it)

    [fluid]                        # FluidMaterial.water(spacing_m, height_m, ...), or
    spacing_m = 0.02               # every FluidMaterial field given by name instead
    height_m = 0.1
    viscosity_pa_s = 0.05          # optional (and mach, h_over_spacing)

    [container]                    # BoxContainer fields; wall_stiffness_1_s2 = "auto" (the
    min_m = [0.0, 0.0, 0.0]        # default here): stiff enough for the fluid's sound
    max_m = [0.3, 0.4, 0.3]        # speed, as the built-in scenes choose

    [solver]                       # SolverParams fields (optional)
    frame_dt_s = 0.016666666666666666

    [dem]                          # optional; left out: derived from the particle scale
    steps_per_contact = 20.0       # (DemParams.for_scale); else DemParams fields, each
    rigid_static = { stiffness_n_m = 1e4, damping_n_s_m = 2.0 }   # a ContactParams table

    [[fluid_block]]                # a lattice block at the fluid's spacing
    min_m = [0.02, 0.0, 0.02]      # lower corner
    counts = [6, 4, 6]
    velocity_m_s = [0.0, 0.0, 0.0] # optional

    [[static]]                     # kind = "tank" (open box: min_m, max_m) or "plate"
    kind = "tank"                  # (min_m, max_m: x and z corners; y_m), particles at
    min_m = [0.0, 0.0, 0.0]        # pitch_m (default 2 radius_m) of radius_m
    max_m = [0.3, 0.2, 0.3]
    radius_m = 0.01

    [[body]]                       # shape = "teapot" (the packaged 76-particle asset),
    shape = "teapot"               # "box" (counts = [nx, ny, nz]) or "asset" (asset = a
    radius_m = 0.006               # .npz path, relative to the scene file); radius_m
    position_m = [0.1, 0.3, 0.1]   # rescales; orientation, velocity_m_s,
    density_kg_m3 = 700.0          # angular_velocity_rad_s, kinematic optional

Every error is a SceneError naming the file, the key (`body[2].position_m`) and the problem.
"""
import math
import tomllib
from pathlib import Path

import numpy as np

from .errors import HetflowError, SceneError

TOP_KEYS = {"name", "backend", "fluid", "container", "solver", "dem", "fluid_block",
            "static", "body"}
WATER_KEYS = {"spacing_m", "height_m", "viscosity_pa_s", "mach", "h_over_spacing"}
BLOCK_KEYS = {"min_m", "counts", "velocity_m_s"}
STATIC_KEYS = {"kind", "min_m", "max_m", "y_m", "radius_m", "pitch_m"}
BODY_KEYS = {"shape", "counts", "asset", "radius_m", "position_m", "orientation",
             "velocity_m_s", "angular_velocity_rad_s", "density_kg_m3", "kinematic"}


class _Ctx:
    def __init__(self, path):
        self.path = path

    def fail(self, key, problem):
        return SceneError(f"{self.path}: {key}: {problem}")

    def table(self, doc, key, allowed=None, required=False):
        value = doc.get(key, None)
        if value is None:
            if required:
                raise self.fail(key, "missing (a table is required)")
            return {}
        if not isinstance(value, dict):
            raise self.fail(key, f"must be a table, got {type(value).__name__}")
        if allowed is not None:
            self.known(key, value, allowed)
        return value

    def known(self, where, d, allowed):
        unknown = sorted(set(d) - set(allowed))
        if unknown:
            raise self.fail(f"{where}.{unknown[0]}" if where else unknown[0],
                            f"unknown key; known keys: {', '.join(sorted(allowed))}")

    def items(self, doc, key, allowed):
        value = doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, f"must be an array of tables ([[{key}]])")
        for k, item in enumerate(value):
            self.known(f"{key}[{k}]", item, allowed)
        return value

    def build(self, key, make, *args, **kw):
        """make(*args, **kw), its ParameterError/TypeError re-raised naming `key`."""
        try:
            return make(*args, **kw)
        except SceneError:
            raise
        except HetflowError as exc:
            raise self.fail(key, str(exc)) from None
        except TypeError as exc:
            raise self.fail(key, f"bad or missing key ({exc})") from None


def _vec(ctx, key, value, n=3):
    if not (isinstance(value, list) and len(value) == n and
            all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ctx.fail(key, f"must be a list of {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _need(ctx, key, d, name):
    if name not in d:
        raise ctx.fail(f"{key}.{name}", "missing")
    return d[name]


def load_scene(path, backend=None):
    """A World built from the TOML scene file at `path`; `backend` overrides its backend."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneError(f"{path}: cannot read the scene file ({exc.strerror or exc})") \
            from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    return build_scene(doc, path, backend)


def build_scene(doc, path="<scene>", backend=None):
    from .params import WorldParams
    from .world import World
    ctx = _Ctx(path)
    ctx.known("", doc, TOP_KEYS)
    mat = _fluid(ctx, ctx.table(doc, "fluid", required=True))
    box = _container(ctx, ctx.table(doc, "container", required=True), mat)
    solver = _solver(ctx, ctx.table(doc, "solver"))
    dem = _dem(ctx, doc.get("dem"))
    chosen = backend if backend is not None else doc.get("backend")
    if chosen is not None and chosen not in ("cpu", "cuda", "auto"):
        raise ctx.fail("backend", f"must be cpu, cuda or auto, got {chosen!r}")
    params = ctx.build("fluid/container/solver", WorldParams, mat, box, solver)
    world = ctx.build("backend", World, params, backend=chosen, dem=dem)
    _fluid_blocks(ctx, world, ctx.items(doc, "fluid_block", BLOCK_KEYS), mat)
    _statics(ctx, world, ctx.items(doc, "static", STATIC_KEYS))
    _bodies(ctx, world, ctx.items(doc, "body", BODY_KEYS), path)
    name = doc.get("name", Path(str(path)).stem)
    if not isinstance(name, str):
        raise ctx.fail("name", f"must be a string, got {name!r}")
    world.scene_info = {"name": name, "file": str(path)}
    return world


def _fluid(ctx, d):
    from .params import FluidMaterial
    if "spacing_m" in d or "height_m" in d:
        ctx.known("fluid", d, WATER_KEYS)
        kw = {k: d[k] for k in ("viscosity_pa_s", "mach", "h_over_spacing") if k in d}
        return ctx.build("fluid", FluidMaterial.water, _need(ctx, "fluid", d, "spacing_m"),
                         _need(ctx, "fluid", d, "height_m"), **kw)
    return ctx.build("fluid", FluidMaterial, **d)


def _container(ctx, d, mat):
    from .params import BoxContainer
    from .scenes.fluid import _wall_params
    d = dict(d)
    for key in ("min_m", "max_m"):
        if key in d:
            d[key] = _vec(ctx, f"container.{key}", d[key])
    if d.get("wall_stiffness_1_s2", "auto") == "auto":
        walls = _wall_params(mat.particle_spacing_m, mat.sound_speed_m_s)
        d["wall_stiffness_1_s2"] = walls["wall_stiffness_1_s2"]
        d.setdefault("wall_damping_1_s", walls["wall_damping_1_s"])
    return ctx.build("container", BoxContainer, **d)


def _solver(ctx, d):
    from .params import SolverParams
    d = dict(d)
    if "gravity_m_s2" in d:
        d["gravity_m_s2"] = _vec(ctx, "solver.gravity_m_s2", d["gravity_m_s2"])
    return ctx.build("solver", SolverParams, **d)


def _dem(ctx, d):
    from .rigid import ContactParams, DemParams
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ctx.fail("dem", "must be a table")
    kinds = ("rigid_rigid", "rigid_static", "fluid_rigid", "fluid_static")
    ctx.known("dem", d, set(kinds) | {"steps_per_contact"})
    kw = {}
    for kind in kinds:
        if kind in d:
            if not isinstance(d[kind], dict):
                raise ctx.fail(f"dem.{kind}", "must be a table of ContactParams fields")
            kw[kind] = ctx.build(f"dem.{kind}", ContactParams, **d[kind])
    if "steps_per_contact" in d:
        kw["steps_per_contact"] = d["steps_per_contact"]
    return ctx.build("dem", DemParams, **kw)


def _fluid_blocks(ctx, world, blocks, mat):
    from .scenes.fluid import lattice_block
    for k, b in enumerate(blocks):
        key = f"fluid_block[{k}]"
        lo = _vec(ctx, f"{key}.min_m", _need(ctx, key, b, "min_m"))
        counts = _need(ctx, key, b, "counts")
        if not (isinstance(counts, list) and len(counts) == 3 and
                all(isinstance(c, int) and not isinstance(c, bool) and c >= 1 for c in counts)):
            raise ctx.fail(f"{key}.counts", f"must be three integers >= 1, got {counts!r}")
        if math.prod(counts) > 50_000_000:
            raise ctx.fail(f"{key}.counts", f"{math.prod(counts)} particles is too many")
        x = lattice_block(lo, counts, mat.particle_spacing_m)
        v = None
        if "velocity_m_s" in b:
            v = np.tile(_vec(ctx, f"{key}.velocity_m_s", b["velocity_m_s"]), (len(x), 1))
        ctx.build(key, world.add_fluid_block, x, v)


def _statics(ctx, world, statics):
    from .scenes.rigid import plate, tank
    for k, s in enumerate(statics):
        key = f"static[{k}]"
        kind = _need(ctx, key, s, "kind")
        radius = _need(ctx, key, s, "radius_m")
        if not isinstance(radius, (int, float)) or isinstance(radius, bool) or radius <= 0:
            raise ctx.fail(f"{key}.radius_m", f"must be a number > 0, got {radius!r}")
        pitch = s.get("pitch_m", 2.0 * radius)
        if not isinstance(pitch, (int, float)) or isinstance(pitch, bool) or pitch <= 0:
            raise ctx.fail(f"{key}.pitch_m", f"must be a number > 0, got {pitch!r}")
        if kind == "tank":
            lo = _vec(ctx, f"{key}.min_m", _need(ctx, key, s, "min_m"))
            hi = _vec(ctx, f"{key}.max_m", _need(ctx, key, s, "max_m"))
            n = math.prod((h - l) / pitch + 1 for l, h in zip(lo, hi))
            if not all(h > l for l, h in zip(lo, hi)) or n > 1e8:
                raise ctx.fail(key, "min_m must be below max_m on every axis (and the tank "
                               "not too fine for its pitch_m)")
            pts = tank(lo, hi, pitch)
        elif kind == "plate":
            lo = _vec(ctx, f"{key}.min_m", _need(ctx, key, s, "min_m"), 2)
            hi = _vec(ctx, f"{key}.max_m", _need(ctx, key, s, "max_m"), 2)
            y = _need(ctx, key, s, "y_m")
            if not isinstance(y, (int, float)) or isinstance(y, bool):
                raise ctx.fail(f"{key}.y_m", f"must be a number, got {y!r}")
            n = math.prod((h - l) / pitch + 1 for l, h in zip(lo, hi))
            if not all(h > l for l, h in zip(lo, hi)) or n > 1e8:
                raise ctx.fail(key, "min_m must be below max_m (x and z) (and the plate not "
                               "too fine for its pitch_m)")
            pts = plate(lo, hi, pitch, y)
        else:
            raise ctx.fail(f"{key}.kind", f"must be 'tank' or 'plate', got {kind!r}")
        ctx.build(key, world.add_static, pts, radius)


def _shape(ctx, key, b, path, cache):
    from .asset import load_asset
    from .rigid import box_shape, shape_from_asset, teapot_shape
    kind = _need(ctx, key, b, "shape")
    if kind not in ("teapot", "box", "asset"):
        raise ctx.fail(f"{key}.shape", f"must be 'teapot', 'box' or 'asset', got {kind!r}")
    radius = b.get("radius_m")
    if radius is not None and (not isinstance(radius, (int, float)) or isinstance(radius, bool)
                               or not 0 < radius < 1e3):
        raise ctx.fail(f"{key}.radius_m", f"must be a number > 0 (metres), got {radius!r}")
    sig = (kind, repr(b.get("counts")), repr(b.get("asset")), radius)
    if sig in cache:
        return cache[sig]
    if kind == "teapot":
        shape = ctx.build(f"{key}.radius_m", teapot_shape, 0.006 if radius is None else radius)
    elif kind == "box":
        counts = _need(ctx, key, b, "counts")
        if radius is None:
            raise ctx.fail(f"{key}.radius_m", "missing (a box needs its particle radius)")
        shape = ctx.build(f"{key}.counts", box_shape, tuple(counts) if isinstance(
            counts, list) else counts, radius)
    elif kind == "asset":
        name = _need(ctx, key, b, "asset")
        if not isinstance(name, str):
            raise ctx.fail(f"{key}.asset", f"must be a file name, got {name!r}")
        file = Path(name) if Path(name).is_absolute() else Path(str(path)).parent / name
        asset = ctx.build(f"{key}.asset", load_asset, file)
        shape = ctx.build(f"{key}.radius_m", shape_from_asset, asset, radius, Path(name).stem)
    else:
        raise ctx.fail(f"{key}.shape", f"must be 'teapot', 'box' or 'asset', got {kind!r}")
    cache[sig] = shape
    return shape


def _bodies(ctx, world, bodies, path):
    cache = {}
    for k, b in enumerate(bodies):
        key = f"body[{k}]"
        shape = _shape(ctx, key, b, path, cache)
        kw = {"position_m": _vec(ctx, f"{key}.position_m", _need(ctx, key, b, "position_m"))}
        if "orientation" in b:
            kw["orientation"] = _vec(ctx, f"{key}.orientation", b["orientation"], 4)
        for name in ("velocity_m_s", "angular_velocity_rad_s"):
            if name in b:
                kw[name] = _vec(ctx, f"{key}.{name}", b[name])
        if "density_kg_m3" in b:
            kw["density_kg_m3"] = b["density_kg_m3"]
        eid = ctx.build(key, world.add_body, shape, **kw)
        kinematic = b.get("kinematic", False)
        if not isinstance(kinematic, bool):
            raise ctx.fail(f"{key}.kinematic", f"must be true or false, got {kinematic!r}")
        if kinematic:
            world.set_kinematic(eid)


def builtin_scene_files() -> list:
    """Names of the scene files shipped in hetflow.scenes (package data)."""
    from importlib import resources
    return sorted(e.name for e in resources.files("hetflow.scenes").iterdir()
                  if e.name.endswith(".toml"))


def resolve(name) -> Path:
    """A scene file path: `name` as given if it exists, else a packaged scene file."""
    from importlib import resources
    path = Path(name)
    if path.exists():
        return path
    entry = resources.files("hetflow.scenes") / path.name
    if path.parent == Path(".") and entry.is_file():
        return Path(str(entry))
    raise SceneError(f"{name}: no such scene file (packaged scene files: "
                     f"{', '.join(builtin_scene_files()) or 'none'})")
