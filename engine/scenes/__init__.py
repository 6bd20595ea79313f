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
    return SCENES[name](**options)


def names():
    _load_all()
    return sorted(SCENES)


def _load_all():
    from . import fluid  # noqa: F401  (registers dam-break, column, fluid-block)
    from . import rigid  # noqa: F401  (box-drop, box-stack, floating-box, paper-s1..s4)
