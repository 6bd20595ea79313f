"""`hetflow bench fuzz`: the hypothesis fuzz suite over the public API, the scene options, the
voxelizer and the asset loader, with many more examples than CI runs (tests/test_fuzz_*.py
run the same targets with a few hundred each).

A target fails on (1) any exception that is not a HetflowError (engine/errors.py), (2) a hang
(an example running past its deadline, or past HANG_S, when a watchdog interrupts it), or
(3) silent garbage: a call that succeeds but does not honour what was asked (counts, option
values reaching the world, non-finite or beyond-float32 state).

    hetflow bench fuzz [--examples 2000] [--targets scenes,voxelize_obj] [--seed 1] [--json]
"""
import contextlib
import datetime
import json
import os
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from hetflow.errors import HetflowError, ParameterError

HANG_S = 20.0             # watchdog: one example past this is a hang
FUZZ_MEMORY_BYTES = 24 << 20  # scenes fuzzed under this memory limit: refused or small


class FuzzHang(AssertionError):
    """An example ran past HANG_S."""


def typed(fn, *args, **kwargs):
    """fn's result, or None where it raised a HetflowError; anything else propagates (and
    fails the example)."""
    try:
        return fn(*args, **kwargs)
    except HetflowError:
        return None


@contextlib.contextmanager
def watchdog(seconds=None):
    """Interrupt the example (FuzzHang) once it has run `seconds` (default HANG_S; main
    thread, POSIX)."""
    seconds = HANG_S if seconds is None else seconds

    def bite(signum, frame):
        raise FuzzHang(f"example still running after {seconds} s: a hang")
    if not hasattr(signal, "setitimer") or os.name != "posix":
        yield
        return
    old = signal.signal(signal.SIGALRM, bite)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


@contextlib.contextmanager
def memory_limit(nbytes):
    old = os.environ.get("HETFLOW_MAX_MEMORY_BYTES")
    os.environ["HETFLOW_MAX_MEMORY_BYTES"] = str(int(nbytes))
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("HETFLOW_MAX_MEMORY_BYTES", None)
        else:
            os.environ["HETFLOW_MAX_MEMORY_BYTES"] = old


def assert_state_sane(world):
    """Every float column of every table finite, derived ones (recomputed each step before
    they are read: grids, AABBs, forces) aside."""
    for tname, table in world.tables.items():
        for key, col in table.columns.items():
            arr = col.host
            if col.spec.derived or arr.dtype.kind != "f" or not arr.size:
                continue
            if not np.isfinite(arr).all():
                raise AssertionError(f"silent garbage: {tname}.{key} holds non-finite values")


# --- targets: parameters ---------------------------------------------------------------------
def _param_classes():
    from hetflow.params import BoxContainer, FluidMaterial, SolverParams
    from hetflow.rigid import ContactParams, DemParams
    return {"FluidMaterial": FluidMaterial, "BoxContainer": BoxContainer,
            "SolverParams": SolverParams, "ContactParams": ContactParams,
            "DemParams": DemParams}


# string fields that take one of a declared set of words (any other value: ParameterError)
CHOICE_FIELDS = {("BoxContainer", "on_leave_world"): ("event", "error")}


def check_params(kind, kwargs):
    """Construct a parameter set from fuzzed field values: typed error, or every number
    stored is a finite Python int/float within float32's range."""
    from dataclasses import fields, is_dataclass
    obj = typed(_param_classes()[kind], **kwargs)
    if obj is None:
        return
    for f in fields(obj):
        value = getattr(obj, f.name)
        for v in value if isinstance(value, tuple) else (value,):
            if v is None or isinstance(v, bool) or is_dataclass(v):
                continue
            if type(v) is str and v in CHOICE_FIELDS.get((kind, f.name), ()):
                continue
            if type(v) not in (int, float) or not (np.isfinite(v) and abs(v) <= 3.4028235e38):
                raise AssertionError(f"silent garbage: {kind}.{f.name} stored {v!r} "
                                     f"({type(v).__name__})")


def check_water(kwargs):
    from hetflow.params import FluidMaterial
    mat = typed(FluidMaterial.water, **kwargs)
    if mat is not None:
        assert np.isfinite(mat.particle_mass_kg) and mat.particle_mass_kg > 0, mat


def params_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile
    from dataclasses import fields
    classes = _param_classes()

    value = st.one_of(hostile, st.floats(0.001, 10.0), st.integers(1, 100))

    def kwargs_for(kind):
        names = [f.name for f in fields(classes[kind])]
        required = {"stiffness_n_m": value} if kind == "ContactParams" else {}
        return st.fixed_dictionaries(required, optional={n: value for n in names
                                                         if n not in required}).map(
            lambda kw: (kind, kw))
    return st.sampled_from(sorted(classes)).flatmap(kwargs_for)


def water_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile
    good = {"spacing_m": st.floats(1e-3, 0.1), "height_scale_m": st.floats(0.01, 10),
            "viscosity_pa_s": st.floats(0, 10), "mach": st.floats(0.01, 1),
            "h_over_spacing": st.floats(1.01, 8)}
    value = {k: st.one_of(v, v, hostile) for k, v in good.items()}
    return st.fixed_dictionaries({k: value[k] for k in ("spacing_m", "height_scale_m")},
                                 optional={k: value[k] for k in ("viscosity_pa_s", "mach",
                                                                 "h_over_spacing")}) \
        .map(lambda kw: (kw,))


# --- targets: world entry points and shapes -------------------------------------------------
def small_world():
    from hetflow.params import BoxContainer, FluidMaterial, WorldParams
    from hetflow.world import World
    return World(WorldParams(FluidMaterial.water(0.01, 0.1),
                             BoxContainer((-1, -1, -1), (1, 1, 1))), systems=[])


def check_world_ops(ops):
    """Apply fuzzed add_fluid_block / add_static / add_body calls to a small world: each is
    refused with a typed error and changes nothing, or adds exactly what was asked."""
    from hetflow.rigid import box_shape
    world = small_world()
    shape = box_shape((2, 2, 2), 0.005)
    for op, args in ops:
        before = {k: len(t) for k, t in world.tables.items()}
        if op == "fluid":
            got = typed(world.add_fluid_block, *args)
            grow = {"fluid": len(np.asarray(args[0], dtype=object)) if got is not None else 0}
        elif op == "static":
            got = typed(world.add_static, *args)
            grow = {"static_particle": len(np.asarray(args[0], dtype=object))
                    if got is not None else 0}
        elif op == "read":
            check_read(world, *args)
            grow = {}
        else:
            got = typed(world.add_body, shape, *args)
            grow = {"body": 1, "rigid_particle": shape.count} if got is not None else {}
        for k, t in world.tables.items():
            if k in ("fluid", "static_particle", "body", "rigid_particle"):
                want = before[k] + grow.get(k, 0)
                assert len(t) == want, f"silent garbage: {op} left {k} with {len(t)} rows, " \
                                       f"expected {want}"
        assert_state_sane(world)


def check_read(world, entity, which):
    """body_state / fluid_state of a fuzzed entity id: typed error, or the entity's rows."""
    if which == "body":
        got = typed(world.body_state, entity)
        assert got is None or (len(got) == 4 and got[1].shape == (4,))
    else:
        got = typed(world.fluid_state, entity)
        if got is not None and entity is not None:
            assert len(got[0]) == world.entities[int(entity)].count


def world_ops_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile, mostly, point_arrays
    vec = mostly(st.tuples(*[st.floats(-0.5, 0.5)] * 3), st.one_of(hostile, point_arrays(2)),
                 k=8)
    fluid = st.tuples(st.just("fluid"), st.tuples(point_arrays()))
    fluid_v = st.tuples(st.just("fluid"), st.integers(1, 6).flatmap(
        lambda n: st.tuples(st.just(np.zeros((n, 3))), point_arrays(n))))
    static = st.tuples(st.just("static"), st.tuples(point_arrays(), mostly(
        st.floats(1e-3, 0.05), hostile)))
    quat = mostly(st.sampled_from([(1.0, 0.0, 0.0, 0.0), (0.5, 0.5, 0.5, 0.5),
                                   np.array([0.0, 0.0, 1.0, 0.0], np.float32)]),
                  st.one_of(hostile, st.tuples(*[st.floats(-1, 1)] * 4)), k=8)
    body = st.tuples(st.just("body"), st.tuples(vec, quat, vec, vec, mostly(
        st.floats(1.0, 1e4), hostile, k=8)))
    read = st.tuples(st.just("read"), st.tuples(mostly(st.integers(-1, 5), hostile),
                                                st.sampled_from(["body", "fluid"])))
    return st.lists(st.one_of(fluid, fluid_v, static, body, read), min_size=1, max_size=5) \
        .map(lambda ops: (ops,))


def check_shape(kind, args):
    """box_shape / cluster_shape / make_shape: typed error, or exactly the particles asked
    for, finite offsets centred on the centre of mass."""
    from hetflow import rigid
    fn = {"box": rigid.box_shape, "cluster": rigid.cluster_shape,
          "make": rigid.make_shape}[kind]
    with memory_limit(FUZZ_MEMORY_BYTES):
        shape = typed(fn, *args)
    if shape is None:
        return
    want = {"box": lambda: int(np.prod(args[0])), "cluster": lambda: int(args[0]),
            "make": lambda: len(args[0])}[kind]()
    assert shape.count == want, f"silent garbage: {kind} shape of {shape.count}, asked {want}"
    assert np.isfinite(shape.offsets_m).all() and np.isfinite(shape.inertia_m5).all()


def shape_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile, mostly, point_arrays
    radius = mostly(st.floats(1e-3, 0.1), hostile)
    count = mostly(st.integers(1, 40), st.one_of(hostile, st.integers(10 ** 6, 10 ** 13)))
    box = st.tuples(st.just("box"), st.tuples(mostly(st.tuples(count, count, count),
                                                     hostile), radius))
    cluster = st.tuples(st.just("cluster"), st.tuples(count, radius))
    cluster3 = st.tuples(st.just("cluster"), st.tuples(count, radius, st.one_of(
        st.tuples(*[st.floats(0.2, 5)] * 3), hostile)))
    make = st.tuples(st.just("make"), st.tuples(point_arrays(), radius))
    return st.one_of(box, cluster, cluster3, make)


# --- targets: scenes ------------------------------------------------------------------------
def expected_rows(name, o):
    """Rows a scene built from full options `o` must hold (what was asked for)."""
    if name == "dam-break":
        depth = o.get("depth_cells")
        if depth is None:  # the depth in metres, round(depth_m / spacing) particles
            depth = round(o["depth_m"] / (o["L_m"] / o["resolution"]))
        return {"fluid": 2 * o["resolution"] ** 2 * depth}
    if name == "column":
        return {"fluid": o["width_cells"] ** 2 * o["resolution"]}
    if name == "fluid-block":
        return {"fluid": o["particles"]}
    if name in ("box-drop", "box-stack"):
        return {"body": 1 if name == "box-drop" else 3}
    if name == "floating-box":
        return {"body": 1, "rigid_particle": o["box_cells"] ** 3}
    if name == "floating-plank":
        return {"body": 1, "rigid_particle": int(np.prod(o["plank_cells"]))}
    if name.startswith("paper-s"):
        from hetflow.scenes.rigid import PAPER_SCENES
        fluid, bodies = PAPER_SCENES[name[-2:].upper()]
        return {"fluid": fluid, "body": bodies}
    return {}


def check_scene(name, options):
    """Build (never step) scene `name` with fuzzed options under a small memory limit:
    typed error, or a world with the rows asked for, each solver option as given, CPU
    placement where asked, and sane state."""
    from hetflow import scenes
    from hetflow.params import SOLVER_FIELDS
    with memory_limit(FUZZ_MEMORY_BYTES):
        world = typed(scenes.make, name, **options)
    if world is None:
        return
    full = {o["name"]: o["default"] for o in scenes.options(name)}
    full.update(options)
    for table, rows in expected_rows(name, full).items():
        got = len(world.tables[table])
        assert got == rows, f"silent garbage: {name} {options}: {table} has {got} rows, " \
                            f"asked for {rows}"
    for key in set(options) & set(SOLVER_FIELDS):
        got, want = getattr(world.params.solver, key), options[key]
        want = tuple(float(c) for c in want) if isinstance(got, tuple) else want
        assert got == want, f"silent garbage: {name}: solver {key} = {got!r}, given {want!r}"
    if options.get("backend") == "cpu":
        assert set(world.scheduler.device_of.values()) == {"cpu"}
    assert_state_sane(world)


def scene_strategy(names=None, int_cap=40):
    from hypothesis import strategies as st
    from hetflow import scenes
    from hetflow.tools.fuzz_strategies import scene_options
    names = names or [n for n in scenes.names() if not n.startswith("paper-")]
    per_scene = {n: scene_options(scenes.options(n), int_cap) for n in names}
    return st.sampled_from(names).flatmap(lambda n: per_scene[n].map(lambda o: (n, o)))


# --- targets: voxelizer ---------------------------------------------------------------------
_MESHES = {}


def fuzz_mesh(name):
    import trimesh
    if name not in _MESHES:
        make = {"box": lambda: trimesh.creation.box((1.0, 0.5, 0.25)),
                "sphere": lambda: trimesh.creation.icosphere(1),
                "open box": lambda: _open_box(),
                "flipped": lambda: _flipped_box()}[name]
        _MESHES[name] = make()
    return _MESHES[name].copy()


def _open_box():
    import trimesh
    m = trimesh.creation.box((1.0, 1.0, 1.0))
    return trimesh.Trimesh(m.vertices, m.faces[:-1], process=False)


def _flipped_box():
    import trimesh
    m = trimesh.creation.box((1.0, 1.0, 1.0))
    faces = np.array(m.faces)
    faces[0] = faces[0][::-1]
    return trimesh.Trimesh(m.vertices, faces, process=False)


def check_voxelize_mesh(mesh_name, radius, kwargs, repair):
    """voxelize a known mesh with fuzzed radius and options: typed error, or finite centres
    on a lattice of pitch 2R inside the mesh's bounds (padded by a pitch)."""
    from hetflow.tools import voxelize
    prepared = typed(voxelize.prepare_mesh, fuzz_mesh(mesh_name), repair=repair,
                     pairing=kwargs.get("pairing", "winding"))
    if prepared is None:
        return
    mesh, _ = prepared
    kwargs = {"max_memory_bytes": 1 << 24, **kwargs}
    out = typed(voxelize.voxelize_mesh, mesh, radius, **kwargs)
    if out is None:
        return
    centres, stats = out
    assert centres.ndim == 2 and centres.shape[1] == 3 and np.isfinite(centres).all()
    pitch = 2.0 * float(radius)
    lo, hi = mesh.bounds[0] - pitch, mesh.bounds[1] + pitch
    assert ((centres >= lo) & (centres <= hi)).all(), "silent garbage: centres off the mesh"
    assert stats["particles"] == len(centres)


def voxelize_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile, mostly
    from hetflow.tools import voxelize as vx
    radius = mostly(st.floats(0.03, 1.0), st.one_of(hostile, st.floats(1e-300, 1e-3)))
    choice = lambda good: mostly(st.sampled_from(good), hostile, k=6)  # noqa: E731
    kwargs = st.fixed_dictionaries({}, optional={
        "mode": choice(vx.MODES), "pairing": choice(vx.PAIRINGS),
        "combine": choice(vx.COMBINES),
        "axes": mostly(st.sampled_from(["x,y,z", "z", "xy", "y, x"]),
                       st.one_of(st.sampled_from(["x,x", "w", ""]), hostile), k=6),
        "max_memory_bytes": mostly(st.floats(1e4, 1e8), hostile, k=6)})
    return st.tuples(st.sampled_from(["box", "sphere", "open box", "flipped"]), radius,
                     kwargs, st.booleans())


def check_voxelize_obj(text, radius, count):
    """voxelize_file on a fuzzed OBJ file: typed error, or a valid asset."""
    from hetflow.tools import voxelize
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.obj"
        path.write_text(text)
        out = typed(voxelize.voxelize_file, path, radius_m=radius, count=count,
                    max_memory_bytes=1 << 22)
    if out is not None:
        asset, _ = out
        assert asset.count >= 1 and np.isfinite(asset.centres_body_m).all()
        if count is not None and out[1].get("count_exact"):
            assert asset.count == count, "silent garbage: count_exact but not the count"


def voxelize_obj_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile, mostly, obj_text
    size = mostly(st.one_of(st.tuples(mostly(st.floats(0.05, 1.0), hostile), st.none()),
                            st.tuples(st.none(), mostly(st.integers(1, 30), hostile))),
                  st.tuples(st.floats(0.05, 1.0), st.integers(1, 5)))
    return st.tuples(obj_text(), size).map(lambda t: (t[0], *t[1]))


# --- targets: asset loader ------------------------------------------------------------------
_BASE_ASSET = {}


def base_asset_arrays():
    """name -> array of a valid saved asset (read back from a real save_asset file)."""
    if not _BASE_ASSET:
        from hetflow.asset import make_asset, save_asset
        asset = make_asset(np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0.02]], float), 0.01,
                           mesh_sha256="0" * 64, mode="solid", axes="x,y,z",
                           pairing="winding", combine="all")
        with tempfile.TemporaryDirectory() as tmp:
            path = save_asset(asset, Path(tmp) / "base.npz")
            with np.load(path, allow_pickle=False) as data:
                _BASE_ASSET.update({k: data[k] for k in data.files})
    return dict(_BASE_ASSET)


def check_asset(arrays, raw, truncate):
    """load_asset on a mutated asset file (or raw bytes, or a truncated file): AssetError
    (typed), or an asset that passes validation with the saved particle count."""
    from hetflow.asset import load_asset, validate_asset
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.npz"
        if raw is not None:
            path.write_bytes(raw)
        else:
            with open(path, "wb") as fh:
                np.savez(fh, **arrays)
            if truncate:
                data = path.read_bytes()
                path.write_bytes(data[:max(1, int(len(data) * truncate))])
        asset = typed(load_asset, path)
    if asset is not None:
        validate_asset(asset)
        assert asset.count == len(arrays["centres_body_m"])


def asset_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import asset_arrays
    mutated = asset_arrays(base_asset_arrays())
    return st.one_of(
        st.tuples(mutated, st.none(), st.none()),
        st.tuples(st.just(base_asset_arrays()), st.binary(max_size=200), st.none()),
        st.tuples(mutated, st.none(), st.floats(0.05, 0.95)))


# --- targets: stepping (bench only: the first example compiles the kernels) -----------------
def check_step(points, velocities, plant):
    """A small fluid world from fuzzed particles, then two frames, the second after a value
    is planted in its state: every failure typed (a CFLError, a NonFiniteStateError naming
    where), else finite state."""
    from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
    from hetflow.world import World
    world = World(WorldParams(FluidMaterial.water(0.01, 0.1),
                              BoxContainer((0, 0, 0), (0.2, 0.2, 0.2)),
                              SolverParams(max_substeps=200)))
    if typed(world.add_fluid_block, points, velocities) is None:
        return
    if typed(world.step) is None:
        return
    column, row, value = plant
    if column is not None:
        arr = world.fluid[column].host
        arr.reshape(len(arr), -1)[row % len(arr), 0] = value
    if typed(world.step) is not None:
        assert_state_sane(world)


def step_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import mostly
    n = st.integers(1, 40)
    inside = st.floats(0.01, 0.19)
    slow, fast = st.floats(-2, 2), st.floats(-1e4, 1e4)
    plant = mostly(st.tuples(st.none(), st.just(0), st.just(0.0)), st.tuples(
        st.sampled_from(["x", "v", "rho", "a"]), st.integers(0, 100),
        st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -5.0, 0.0])), k=2)
    return n.flatmap(lambda k: st.tuples(
        st.lists(st.tuples(inside, inside, inside), min_size=k, max_size=k),
        mostly(*[st.lists(st.tuples(v, v, v), min_size=k, max_size=k) for v in (slow, fast)]),
        plant))


RIGID_PLANTS = (("body", "x"), ("body", "q"), ("body", "v"), ("body", "w"), ("body", "mass_kg"),
                ("body", "inv_inertia_body"), ("rigid_particle", "offset"),
                ("static_particle", "x"), ("static_particle", "radius_m"))


def check_step_rigid(table, column, row, value, spin):
    """Fluid, two bodies and a floor plate; a value planted in a body, rigid-particle or
    static column between two frames: a typed error naming where, or finite state."""
    from hetflow.params import BoxContainer, FluidMaterial, SolverParams, WorldParams
    from hetflow.rigid import box_shape
    from hetflow.world import World
    world = World(WorldParams(FluidMaterial.water(0.01, 0.1),
                              BoxContainer((0, 0, 0), (0.3, 0.3, 0.3)),
                              SolverParams(max_substeps=400, frame_dt_s=0.004)))
    grid = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    world.add_fluid_block(0.05 + 0.01 * grid)
    shape = box_shape((2, 2, 2), 0.005)
    world.add_body(shape, (0.15, 0.06, 0.15), angular_velocity_rad_s=(0.0, spin, 0.0))
    world.add_body(shape, (0.15, 0.08, 0.15))
    world.add_static(0.01 * grid + [0.145, 0.03, 0.145], 0.005)
    if typed(world.step) is None:
        return
    arr = world.tables[table][column].host
    arr.reshape(len(arr), -1)[row % len(arr), 0] = value
    must_report = not np.isfinite(value) or (
        column in ("mass_kg", "radius_m") and value <= 0) or (
        column == "v" and abs(value) > world.params.solver.speed_limit_m_s)
    if typed(world.step) is not None:
        assert not must_report, f"silent garbage: {value} planted in {table}.{column} " \
                                "was not reported"
        assert_state_sane(world)


def step_rigid_strategy():
    from hypothesis import strategies as st
    return st.tuples(st.sampled_from(RIGID_PLANTS), st.integers(0, 20), st.sampled_from(
        [np.nan, np.inf, -np.inf, 0.0, -1.0, 1e30, 1e-30, 2.0]), st.floats(-10, 10)).map(
        lambda t: (*t[0], *t[1:]))


# --- targets: scene files and snapshots (issue 15's loaders) --------------------------------
_DOCS = {}


def base_scene_docs():
    """The packaged TOML scene files, parsed (name -> dict)."""
    if not _DOCS:
        import tomllib
        from hetflow.scenefile import builtin_scene_files, resolve
        for name in builtin_scene_files():
            _DOCS[name] = tomllib.loads(resolve(name).read_text())
    return _DOCS


def check_scenefile(doc):
    """build_scene on a mutated scene document: typed error, or a world with finite state."""
    from hetflow.scenefile import build_scene
    with memory_limit(FUZZ_MEMORY_BYTES):
        world = typed(build_scene, doc, "<fuzz>", "cpu")
    if world is not None:
        assert_state_sane(world)


def scenefile_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import hostile, mostly

    def mutate(doc, path, value, drop):
        doc = _copy_doc(doc)
        node = doc
        for key in path[:-1]:
            node = node[key]
        if drop:
            node.pop(path[-1], None) if isinstance(node, dict) else None
        else:
            node[path[-1]] = value
        return doc

    def paths_of(doc):
        return st.sampled_from(_leaf_paths(doc) or [("name",)])
    docs = st.sampled_from(sorted(base_scene_docs())).map(lambda n: base_scene_docs()[n])
    value = mostly(st.one_of(st.floats(-10, 10), st.integers(-5, 100)), st.one_of(
        hostile.filter(lambda v: isinstance(v, (int, float, str, bool, list))),
        st.text(max_size=6), st.lists(st.floats(allow_nan=True), max_size=4)), k=2)
    return docs.flatmap(lambda d: st.lists(st.tuples(paths_of(d), value, st.booleans()),
                                           max_size=3).map(lambda ms: (_apply(d, ms, mutate),)))


def _apply(doc, mutations, mutate):
    for path, value, drop in mutations:
        doc = mutate(doc, path, value, drop)
    return doc


def _copy_doc(doc):
    import copy
    return copy.deepcopy(doc)


def _leaf_paths(node, prefix=()):
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) \
        if isinstance(node, list) else ()
    for key, value in items:
        if isinstance(value, (dict, list)) and value and not all(
                isinstance(v, (int, float)) for v in value):
            out += _leaf_paths(value, prefix + (key,))
        else:
            out.append(prefix + (key,))
    return out


_SNAPSHOT = {}


def base_snapshot_bytes():
    if not _SNAPSHOT:
        from hetflow import scenes
        from hetflow.snapshot import to_bytes
        _SNAPSHOT["box-drop"] = to_bytes(scenes.make("box-drop"))
    return _SNAPSHOT["box-drop"]


def check_snapshot(data):
    """snapshot.from_bytes on mutated, truncated or random bytes: typed error, or a world
    with finite state."""
    from hetflow.snapshot import from_bytes
    world = typed(from_bytes, data, "cpu", "<fuzz>")
    if world is not None:
        assert_state_sane(world)


def snapshot_strategy():
    from hypothesis import strategies as st
    from hetflow.tools.fuzz_strategies import asset_arrays

    def arrays_of(data):
        import io
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def pack(arrays):
        import io
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()
    base = base_snapshot_bytes()
    mutated = asset_arrays(arrays_of(base)).map(pack)
    cut = st.floats(0.01, 0.99).map(lambda f: base[:max(1, int(len(base) * f))])
    flipped = st.tuples(st.integers(0, len(base) - 1), st.integers(1, 255)).map(
        lambda t: base[:t[0]] + bytes([base[t[0]] ^ t[1]]) + base[t[0] + 1:])
    return st.one_of(mutated, cut, flipped, st.binary(max_size=300)).map(lambda b: (b,))


# --- the registry and runners ---------------------------------------------------------------
# name -> (strategy factory, check, deadline ms)
TARGETS = {
    "params": (params_strategy, check_params, 2000),
    "water": (water_strategy, check_water, 2000),
    "world": (world_ops_strategy, check_world_ops, 3000),
    "shapes": (shape_strategy, check_shape, 3000),
    "scenes": (scene_strategy, check_scene, 5000),
    "paper_scenes": (lambda: scene_strategy([f"paper-s{k}" for k in range(1, 5)]),
                     check_scene, 8000),
    "voxelize": (voxelize_strategy, check_voxelize_mesh, 5000),
    "voxelize_obj": (voxelize_obj_strategy, check_voxelize_obj, 8000),
    "asset": (asset_strategy, check_asset, 3000),
    "step": (step_strategy, check_step, None),  # the first example compiles: no deadline
    "step_rigid": (step_rigid_strategy, check_step_rigid, None),
    "scenefile": (scenefile_strategy, check_scenefile, 5000),
    "snapshot": (snapshot_strategy, check_snapshot, 5000),
}


def fuzz_test(target, examples, derandomize=True, seed=None):
    """A hypothesis test function running `target` for `examples` examples (CI: derandomized,
    so every run tries the same cases; the bench: seeded)."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as seed_deco
    strategy, check, deadline_ms = TARGETS[target]

    @settings(max_examples=examples, deadline=deadline_ms, database=None,
              derandomize=derandomize and seed is None, print_blob=True,
              suppress_health_check=list(HealthCheck))
    @given(strategy())
    def fuzz(case):
        with watchdog():
            check(*case)
    return seed_deco(seed)(fuzz) if seed is not None else fuzz


def describe_failure(exc, frames=4):
    """The exception, where it was raised (last frames) and hypothesis' falsifying example."""
    import traceback
    if isinstance(exc, BaseExceptionGroup):  # hypothesis found several distinct failures
        return "\n".join([f"{len(exc.exceptions)} distinct failures:"] + [
            f"[{k}] " + describe_failure(e, frames) for k, e in enumerate(exc.exceptions)])
    tb = traceback.extract_tb(exc.__traceback__)[-frames:]
    where = "".join(traceback.format_list(tb))
    notes = "\n".join(getattr(exc, "__notes__", ()))
    return f"{type(exc).__name__}: {exc}\n{where}{notes}"


def run_target(target, examples, seed):
    t0 = time.perf_counter()
    try:
        fuzz_test(target, examples, derandomize=False, seed=seed)()
        failure = None
    except Exception as exc:  # the minimal failing example, reported, then the next target
        failure = describe_failure(exc)
    return {"target": target, "examples": examples, "seconds": time.perf_counter() - t0,
            "ok": failure is None, "failure": failure}


def run(args):
    try:
        import hypothesis  # noqa: F401
    except ImportError:
        raise ParameterError("hetflow bench fuzz needs hypothesis: pip install "
                             "'hetflow[test]'") from None
    targets = [t.strip() for t in str(args.targets).split(",") if t.strip()]
    bad = [t for t in targets if t not in TARGETS]
    if not targets or bad or args.examples < 1:
        raise ParameterError(f"--targets must list some of {', '.join(TARGETS)} (unknown: "
                             f"{bad}); --examples >= 1")
    results = []
    for target in targets:
        r = run_target(target, args.examples, args.seed)
        results.append(r)
        if not args.json:
            status = "ok" if r["ok"] else f"FAILED\n{r['failure']}"
            print(f"fuzz {target:<14} {r['examples']:>6} examples {r['seconds']:8.1f} s  "
                  f"{status}", flush=True)
    out = {"bench": "fuzz", "examples_per_target": args.examples, "seed": args.seed,
           "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "results": results, "failed": [r["target"] for r in results if not r["ok"]]}
    if args.out:
        from hetflow.atomic import atomic_write_json
        atomic_write_json(args.out, out, what="bench fuzz --out")
    if args.json:
        print(json.dumps(out))
    return 1 if out["failed"] else 0


def add_bench_cli(bench_sub):
    p = bench_sub.add_parser("fuzz", help="hypothesis fuzz suite with many examples")
    p.add_argument("--examples", type=int, default=2000, help="examples per target")
    p.add_argument("--targets", default=",".join(TARGETS), help="comma-separated targets")
    p.add_argument("--seed", type=int, default=0, help="hypothesis seed (reproducible)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="also write the JSON object here")
    p.set_defaults(func=run)
