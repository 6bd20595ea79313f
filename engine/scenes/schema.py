"""The declared options of every scene: name, type, range, unit and doc (the default is the
scene factory's own, read from its signature, so the two cannot drift). `scenes.make`
validates options against this before it builds anything, and estimates the scene's memory
from them (SIZES) against `params.memory_limit_bytes()`; `scenes.options(name)` returns the
schema as data (what `hetflow info SCENE` prints).

Every scene also takes the SolverParams fields (SOLVER, from params.SOLVER_FIELDS) and
`backend`; a scene option of the same name (column's gravity_ramp_s) takes precedence.
"""
import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError, SceneError
from ..params import (MAX_H_OVER_SPACING, SOLVER_FIELDS, check_bool, check_int, check_number,
                      check_vec3)

BACKENDS = ("cpu", "cuda", "auto")
# Planned bytes per row while a scene runs (columns, sorted copies, scratch, device copies).
FLUID_BYTES = 256
RIGID_BYTES = 256
STATIC_BYTES = 96
BODY_BYTES = 1024


@dataclass(frozen=True)
class Option:
    """One scene option. kind: "float", "int", "bool", "str" or "vec3"; lo/hi: the range
    (inclusive unless lo_open); choices: the allowed strings; none_ok: None allowed."""
    name: str
    kind: str
    lo: float = None
    hi: float = None
    unit: str = ""
    doc: str = ""
    lo_open: bool = False
    choices: tuple = None
    none_ok: bool = False

    def check(self, scene, value):
        """The validated value (ints stay int, floats become float), or SceneError."""
        if value is None and self.none_ok:
            return None
        label = f"scene {scene!r} option {self.name}"
        try:
            if self.kind == "float":
                return check_number(label, value, self.lo, self.hi, lo_open=self.lo_open)
            if self.kind == "int":
                return check_int(label, value, self.lo, self.hi)
            if self.kind == "bool":
                return check_bool(label, value)
            if self.kind == "vec3":
                return check_vec3(label, value, self.lo, self.hi)
        except ParameterError as exc:
            raise SceneError(f"{exc}{self._hint()}") from None
        if not isinstance(value, str) or (self.choices and value not in self.choices):
            raise SceneError(f"{label} must be one of {', '.join(self.choices)}"
                             f"{' or None' if self.none_ok else ''}, got {value!r}")
        return value

    def _hint(self):
        bits = [b for b in (self.unit and f"unit {self.unit}", self.doc) if b]
        return f" ({'; '.join(bits)})" if bits else ""

    def as_dict(self, default):
        return {"name": self.name, "type": self.kind, "default": _plain(default),
                "min": self.lo, "max": self.hi, "min_exclusive": self.lo_open,
                "choices": list(self.choices) if self.choices else None,
                "none_ok": self.none_ok, "unit": self.unit, "doc": self.doc}


def _plain(value):
    if isinstance(value, tuple):
        return list(value)
    return value.item() if isinstance(value, np.generic) else value


def _solver_options():
    out = {}
    for name, (kind, lo, hi, lo_open, unit, doc) in SOLVER_FIELDS.items():
        out[name] = Option(name, kind, lo, hi, unit, doc, lo_open=lo_open)
    out["backend"] = Option("backend", "str", choices=BACKENDS, none_ok=True,
                            doc="cpu, cuda or auto (default: $HETFLOW_BACKEND or cpu)")
    return out


SOLVER = _solver_options()


def _opts(*options):
    return {o.name: o for o in options}


VISCOSITY = Option("viscosity_pa_s", "float", 0.0, 1.0e3, "Pa s", "fluid viscosity")
WALL_VISCOSITY = Option("wall_viscosity_pa_s", "float", 0.0, 1.0e4, "Pa s",
                        "no-slip friction of the tank faces")
# Another realization of a scene's seeded lattice (scenes.fluid.jittered), for ensembles.
JITTER = (Option("jitter_spacings", "float", 0.0, 0.25, "spacings",
                 "random offset of each seeded particle, per axis (ensembles)"),
          Option("seed", "int", 0, 2 ** 32 - 1, "", "the offsets' random seed"))
ZETA = Option("zeta", "float", 0.0, 10.0, "", "damping ratio of the boxes' contacts")
PAPER = _opts(
    Option("spacing_m", "float", 0.004, 0.04, "m", "fluid particle spacing"),
    Option("seed", "int", 0, 2 ** 32 - 1, "", "random layout of the bodies"),
    Option("into_fluid", "float", 0.0, 1.0, "", "fraction of the bodies dropped into the fluid"))

SCENE_OPTIONS = {
    "dam-break": _opts(
        Option("L_m", "float", 0.01, 10.0, "m", "column width (height 2 L)"),
        Option("resolution", "int", 4, 256, "particles", "particles across L"),
        Option("depth_m", "float", 1.0e-3, 10.0, "m", "tank depth"),
        Option("tank_length_m", "float", 0.02, 100.0, "m", "tank length (>= 2 L)"),
        Option("depth_cells", "int", 2, 256, "particles",
               "particles across the tank depth (instead of depth_m)", none_ok=True),
        VISCOSITY, dataclasses.replace(WALL_VISCOSITY, none_ok=True),
        *JITTER),
    "column": _opts(
        Option("height_m", "float", 0.01, 10.0, "m", "height of the column"),
        Option("resolution", "int", 2, 512, "particles", "particles over the height"),
        Option("width_cells", "int", 2, 512, "particles", "particles across the tank"),
        VISCOSITY, SOLVER["gravity_ramp_s"], *JITTER),
    "fluid-block": _opts(
        Option("particles", "int", 8, 100_000_000, "particles", "exact particle count"),
        Option("spacing_m", "float", 1.0e-4, 1.0, "m", "particle spacing"),
        Option("h_over_spacing", "float", 1.0, MAX_H_OVER_SPACING, "",
               "smoothing length / spacing (2: ~33 neighbours)", lo_open=True),
        Option("tank_height_m", "float", 1.0e-4, 1.0e3, "m",
               "tank height (None: twice the block's)", none_ok=True)),
    "box-drop": _opts(
        Option("height_m", "float", 0.06, 0.45, "m", "centre height above the floor"),
        ZETA),
    "box-stack": _opts(ZETA, Option("gap_m", "float", 0.0, 0.05, "m", "gap between boxes")),
    "floating-box": _opts(
        Option("density_kg_m3", "float", 1.0, 1.0e5, "kg/m^3", "box density"),
        Option("spacing_m", "float", 1.0e-3, 0.1, "m", "fluid spacing (box pitch)"),
        Option("width_cells", "int", 4, 256, "particles", "tank width"),
        Option("depth_cells", "int", 2, 256, "particles", "fluid depth"),
        Option("box_cells", "int", 1, 64, "particles", "box side (< width_cells - 1)"),
        VISCOSITY, dataclasses.replace(WALL_VISCOSITY, none_ok=True), *JITTER),
    "floating-plank": _opts(
        Option("density_kg_m3", "float", 1.0, 1.0e5, "kg/m^3", "plank density"),
        Option("spacing_m", "float", 1.0e-3, 0.1, "m", "fluid spacing (plank pitch)"),
        Option("width_cells", "int", 4, 256, "particles", "tank width"),
        Option("depth_cells", "int", 2, 256, "particles", "fluid depth"),
        Option("plank_cells", "vec3", 1, 64, "particles",
               "plank width, length, thickness (whole numbers)"),
        Option("tilt_deg", "float", 0.0, 90.0, "deg", "long axis off the vertical at release"),
        VISCOSITY, dataclasses.replace(WALL_VISCOSITY, none_ok=True), SOLVER["gravity_ramp_s"],
        *JITTER),
    **{f"paper-s{k}": PAPER for k in range(1, 5)},
}


def _paper_sizes(fluid, bodies):
    return lambda o: {"fluid": fluid, "rigid": 76 * bodies, "bodies": bodies,
                      "static": 60_000}


# Rows each scene will hold, from its (validated, defaulted) options: planned before building.
SIZES = {
    "dam-break": lambda o: {"fluid": 2 * o["resolution"] ** 2 * (
        o["depth_cells"] or max(2, round(o["depth_m"] * o["resolution"] / o["L_m"])))},
    "column": lambda o: {"fluid": o["width_cells"] ** 2 * o["resolution"]},
    "fluid-block": lambda o: {"fluid": o["particles"]},
    "box-drop": lambda o: {"rigid": 64, "bodies": 1, "static": 256},
    "box-stack": lambda o: {"rigid": 192, "bodies": 3, "static": 256},
    "floating-box": lambda o: {"fluid": o["width_cells"] ** 2 * o["depth_cells"],
                               "rigid": o["box_cells"] ** 3, "bodies": 1},
    "floating-plank": lambda o: {"fluid": o["width_cells"] ** 2 * o["depth_cells"],
                                 "rigid": int(np.prod(o["plank_cells"])), "bodies": 1},
    "paper-s1": _paper_sizes(4096, 200), "paper-s2": _paper_sizes(4096, 400),
    "paper-s3": _paper_sizes(8192, 200), "paper-s4": _paper_sizes(8192, 400),
}


def _floating_box_fits(o):
    if o["box_cells"] > o["width_cells"] - 2:
        return (f"box_cells ({o['box_cells']}) must be at most width_cells - 2 "
                f"({o['width_cells'] - 2}): the box must fit in the tank with fluid around it")
    return None


def _plank_fits(o):
    cells = o["plank_cells"]
    if any(c != int(c) for c in cells):
        return f"plank_cells must be whole numbers of particles, got {tuple(cells)}"
    diagonal = float(np.sqrt(np.sum(np.square(cells))))
    if diagonal > o["width_cells"] or diagonal > 3 * o["depth_cells"]:
        return (f"plank_cells {tuple(int(c) for c in cells)} (diagonal {diagonal:.1f} "
                f"particles) must fit in the tank in any pose: diagonal at most width_cells "
                f"({o['width_cells']}) and 3 depth_cells ({3 * o['depth_cells']}, the tank is "
                "4 depths high)")
    return None


# Checks across options: a function of the options returning an error message or None.
CONSTRAINTS = {"floating-box": (_floating_box_fits,), "floating-plank": (_plank_fits,)}


def planned_bytes(sizes) -> float:
    return (sizes.get("fluid", 0) * FLUID_BYTES + sizes.get("rigid", 0) * RIGID_BYTES
            + sizes.get("static", 0) * STATIC_BYTES + sizes.get("bodies", 0) * BODY_BYTES)


def declared(name):
    """{option name: Option} of scene `name`, solver options included."""
    return {**SOLVER, **SCENE_OPTIONS.get(name, {})}


def factory_defaults(factory):
    """{parameter: default} of a scene factory's keyword parameters (not **solver)."""
    import inspect
    out = {}
    for p in inspect.signature(factory).parameters.values():
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD):
            out[p.name] = p.default if p.default is not p.empty else None
    return out


def solver_defaults():
    from ..params import SolverParams
    d = SolverParams()
    return {name: getattr(d, name) for name in SOLVER_FIELDS}


def validate(name, factory, options):
    """The options with their values checked (SceneError on the first bad one, unknown
    options included), cross-option constraints met and the planned memory under the limit;
    defaults are not added (the factory keeps its own)."""
    from ..params import check_bytes, memory_limit_bytes
    schema = declared(name)
    undeclared = set(factory_defaults(factory)) - set(schema)
    if undeclared:
        raise SceneError(f"scene {name!r} takes options {sorted(undeclared)} that its schema "
                         "does not declare (engine/scenes/schema.py): declare them there")
    unknown = sorted(set(options) - set(schema))
    if unknown:
        raise SceneError(f"scene {name!r} has no option {unknown[0]!r}; its options are "
                         f"{', '.join(sorted(schema))} (hetflow info {name})")
    checked = {k: schema[k].check(name, v) for k, v in options.items()}
    full = {**solver_defaults(), **factory_defaults(factory), **checked}
    for rule in CONSTRAINTS.get(name, ()):
        message = rule(full)
        if message:
            raise SceneError(f"scene {name!r}: {message}")
    sizes = SIZES[name](full) if name in SIZES else {}
    rows = ", ".join(f"{v} {k}" for k, v in sizes.items())
    check_bytes(f"scene {name!r} ({rows} rows)", planned_bytes(sizes), memory_limit_bytes())
    return checked


def describe(name, factory):
    """The schema of scene `name` as data: a list of option dicts (name, type, default, min,
    max, unit, doc...), scene options first, then the solver options and backend."""
    defaults = {**solver_defaults(), "backend": None, **factory_defaults(factory)}
    schema = declared(name)
    own = list(SCENE_OPTIONS.get(name, {}))
    order = own + [k for k in schema if k not in own]
    return [schema[k].as_dict(defaults.get(k)) for k in order]
