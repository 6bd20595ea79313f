"""hetflow: SPH fluid with two-way coupled rigid bodies on CUDA and CPU cores.

The import package `hetflow` is the `engine/` folder; `hetflow.systems`, `hetflow.tools` and
`hetflow.assets` are the sibling folders (see pyproject.toml). Run from a plain source tree
(PYTHONPATH pointing at a folder with a `hetflow` link to engine/), the siblings are found
through the repository root added below.
"""
from pathlib import Path as _Path

_here = _Path(__file__).resolve().parent
if not (_here / "systems").is_dir() and (_here.parent / "systems").is_dir():
    __path__.append(str(_here.parent))  # source tree: hetflow.systems -> ../systems

__version__ = "0.1.0"
