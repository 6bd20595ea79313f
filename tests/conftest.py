"""Test session setup.

CUDA paths run under numba's CUDA simulator (NUMBA_ENABLE_CUDASIM=1, tiny sizes) unless
HETFLOW_REAL_GPU=1 asks for the real device (docs/gpu.md). The variable must be set before
numba is first imported, hence here. The CPU paths are unaffected: the simulator replaces
only numba.cuda, and every CPU test still compiles and runs the `prange` kernels.
"""
import os

REAL_GPU = os.environ.get("HETFLOW_REAL_GPU") == "1"
if not REAL_GPU:
    os.environ.setdefault("NUMBA_ENABLE_CUDASIM", "1")
