"""Named scenes: `make(name, **options) -> World`. Each module registers its factories.

Options are validated against the scene's declared schema (engine/scenes/schema.py: type,
range, unit; the default is the factory's) before anything is built, and the scene's memory
is planned from them; `options(name)` returns that schema as data."""
from ..errors import SceneError
from . import schema

SCENES = {}


def scene(name):
    def register(factory):
        SCENES[name] = factory
        return factory
    return register


def make(name, **options):
    """Build scene `name`; a bad option (unknown, wrong type, out of range, too large) is a
    SceneError naming it, raised before any allocation."""
    factory = _factory(name)
    return factory(**schema.validate(name, factory, options))


def make_with_backend(name, backend, options):
    """`make` for a caller holding a backend of its own (the CLI's --backend) and an options
    dict that may name one too (-o backend=...): both set and different is a SceneError."""
    options = dict(options)
    if backend is not None and options.get("backend", backend) != backend:
        raise SceneError(f"backend given twice: {backend!r} and option backend="
                         f"{options['backend']!r}; give one")
    if backend is not None:
        options["backend"] = backend
    return make(name, **options)


def options(name):
    """The declared options of scene `name` as a list of dicts (name, type, default, min,
    max, min_exclusive, choices, none_ok, unit, doc)."""
    return schema.describe(name, _factory(name))


def names():
    _load_all()
    return sorted(SCENES)


def _factory(name):
    _load_all()
    if not isinstance(name, str) or name not in SCENES:
        raise SceneError(f"unknown scene {name!r}; known scenes: {', '.join(sorted(SCENES))}")
    return SCENES[name]


def _load_all():
    from . import fluid  # noqa: F401  (registers dam-break, column, fluid-block)
    from . import rigid  # noqa: F401  (box-drop, box-stack, floating-*, paper-s1..s4)
