"""Named scenes: `make(name, **options) -> World`. Each module registers its factories."""
from ..errors import SceneError

SCENES = {}


def scene(name):
    def register(factory):
        SCENES[name] = factory
        return factory
    return register


def make(name, **options):
    _load_all()
    if name not in SCENES:
        raise SceneError(f"unknown scene {name!r}; known scenes: {', '.join(sorted(SCENES))}")
    try:
        return SCENES[name](**options)
    except TypeError as e:  # an option neither the scene nor SolverParams takes
        unknown = [k for k in options if f"keyword argument '{k}'" in str(e)]
        if not unknown:
            raise
        raise SceneError(f"scene {name!r} has no option {unknown[0]!r} (options are the "
                         f"scene's parameters and SolverParams fields)") from e


def names():
    _load_all()
    return sorted(SCENES)


def _load_all():
    from . import fluid  # noqa: F401  (registers dam-break, column, fluid-block)
    from . import rigid  # noqa: F401  (box-drop, box-stack, floating-box, paper-s1..s4)
