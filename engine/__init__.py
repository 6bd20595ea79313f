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

# The public API, imported on first use (PEP 562), so that `import hetflow` and
# `hetflow --help` stay fast; `from hetflow import World` loads only what World needs.
_EXPORTS = {
    "World": "world", "Entity": "world",
    "WorldParams": "params", "FluidMaterial": "params", "BoxContainer": "params",
    "SolverParams": "params",
    "DemParams": "rigid", "ContactParams": "rigid", "Shape": "rigid", "make_shape": "rigid",
    "box_shape": "rigid", "cluster_shape": "rigid", "teapot_shape": "rigid",
    "shape_from_asset": "rigid", "quat_about": "rigid",
    "ParticleAsset": "asset", "load_asset": "asset", "save_asset": "asset",
    "asset_from_mesh": "asset",
    "Recorder": "recording",
    "HetflowError": "errors", "ParameterError": "errors", "SizeLimitError": "errors",
    "CFLError": "errors", "NonFiniteStateError": "errors", "BackendError": "errors",
    "PlacementError": "errors", "CudaUnavailableError": "errors", "MeshError": "errors",
    "AssetError": "errors", "OutputError": "errors", "RecordingError": "errors",
    "SceneError": "errors", "SnapshotError": "errors", "SnapshotWarning": "errors",
    "load_scene": "scenefile", "Event": "events", "Emitter": "emitter", "TickReport": "loop",
    "cuda_available": "backend",
}
_SUBMODULES = ("scenes",)
__all__ = sorted(_EXPORTS) + list(_SUBMODULES) + ["__version__"]


def __getattr__(name):
    import importlib
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'hetflow' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
