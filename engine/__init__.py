"""hetflow: SPH fluid with two-way coupled rigid bodies on CUDA and CPU cores.

The import package `hetflow` is the `engine/` folder; `hetflow.systems`, `hetflow.tools` and
`hetflow.assets` are the sibling folders (see pyproject.toml). Run from a plain source tree
(PYTHONPATH pointing at a folder with a `hetflow` link to engine/), the siblings are found
through the repository root added below.
"""
import os as _os
from pathlib import Path as _Path

# numba's OpenMP threading layer spins idle workers by default; on a small or shared machine
# the spinning threads starve the serial parts of the frame (measured 3-10x slower steps on
# the 2-core dev VM). Passive waiting must be set before libgomp loads (first prange launch).
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_here = _Path(__file__).resolve().parent
if not (_here / "systems").is_dir() and (_here.parent / "systems").is_dir():
    __path__.append(str(_here.parent))  # source tree: hetflow.systems -> ../systems

__version__ = "0.1.0"
