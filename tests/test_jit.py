"""jit.item_kernels (issue 13): one per-item function gives the prange, serial and CUDA
kernels (simulator in CI), which compute the same thing over the rows of the named
argument; a name the factory does not make is a clear error."""
import numpy as np
import pytest

from hetflow.systems.jit import item_kernels

ROUND_ATOL = 1e-6  # float32 rounding of a sum of three O(1) terms (FMA contraction allowed)


def build(jit):
    @jit
    def axpy_at(i, a, x, y,
                # outputs
                out):
        out[i] = a[0] * x[i, 0] + y[i]
        if i + 1 < x.shape[0]:  # reads a neighbour row: the index really is the item's
            out[i] += x[i + 1, 1]

    return (axpy_at,)


def test_generated_kernels_agree_on_both_targets():
    from numba import cuda
    from hetflow.cuda_graph import CudaContext
    k = item_kernels(build, "axpy_at", ("a", "x", "y", "out"), over="x", kernel="axpy")
    rng = np.random.default_rng(0)
    n = 300  # more than one CUDA block
    a = np.float32([1.5])
    x = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    y = rng.uniform(-1, 1, n).astype(np.float32)
    want = a[0] * x[:, 0] + y
    want[:-1] += x[1:, 1]
    for kernel in (k.cpu, k.serial):
        out = np.zeros(n, np.float32)
        kernel(a, x, y, out)
        np.testing.assert_allclose(out, want, rtol=0, atol=ROUND_ATOL)
    out_d = cuda.to_device(np.zeros(n, np.float32))
    k.launch_cuda(CudaContext(), cuda.to_device(a), cuda.to_device(x), cuda.to_device(y),
                  out_d)
    np.testing.assert_allclose(out_d.copy_to_host(), want, rtol=0, atol=ROUND_ATOL)
    assert k.cpu.py_func.__name__ == "axpy_cpu" and k.cuda().py_func.__name__ == "axpy_cuda"


def test_unknown_function_or_item_argument_is_a_clear_error():
    with pytest.raises(ValueError, match="no function named 'missing_at'"):
        item_kernels(build, "missing_at", ("a",))
    with pytest.raises(ValueError, match="'z' is not among"):
        item_kernels(build, "axpy_at", ("a", "x", "y", "out"), over="z")
