"""Shared helpers of the CUDA tests: sizes and the real-GPU switch (see conftest.py)."""
import os

import pytest

REAL_GPU = os.environ.get("HETFLOW_REAL_GPU") == "1"
gpu_only = pytest.mark.skipif(not REAL_GPU, reason="needs a real CUDA device "
                              "(HETFLOW_REAL_GPU=1, see docs/gpu.md)")
# the simulator runs every thread in Python: keep it tiny there
FLUID_PARTICLES = 4096 if REAL_GPU else 120
SUBSTEPS = 20 if REAL_GPU else 2
