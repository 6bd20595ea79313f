"""Backend choice: by argument, else the HETFLOW_BACKEND environment variable, else CPU.
"auto" hands the choice to the adaptive placement (engine/placer.py), which measures.
Asking for CUDA where there is none is an error, never a silent fallback."""
import os

from .errors import CudaUnavailableError, ParameterError
from .table import BACKENDS, CPU, CUDA

ENV_VAR = "HETFLOW_BACKEND"
AUTO = "auto"
CHOICES = BACKENDS + (AUTO,)


def cuda_available() -> bool:
    try:
        from numba import cuda
        return bool(cuda.is_available())
    except Exception:  # numba-cuda missing or the driver failed to load
        return False


def resolve_backend(requested=None) -> str:
    choice = requested if requested is not None else os.environ.get(ENV_VAR, CPU)
    choice = str(choice).strip().lower()
    if choice not in CHOICES:
        raise ParameterError(f"unknown backend {choice!r} (from "
                             f"{'argument' if requested is not None else ENV_VAR}); "
                             f"expected one of {', '.join(CHOICES)}")
    if choice == CUDA and not cuda_available():
        raise CudaUnavailableError(
            "CUDA backend requested but no CUDA device is available (numba.cuda.is_available() "
            "is False); use backend='cpu' or run on a machine with an NVIDIA GPU and driver")
    return choice
