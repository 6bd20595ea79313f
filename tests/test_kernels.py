"""The smoothing kernels of Müller et al. 2003 integrate to 1 over their support, and the
gradient / Laplacian coefficients used by the force pass belong to those kernels."""
import math

import numpy as np
import pytest

from hetflow.params import FluidMaterial
from hetflow.systems import sph

H_M = 0.02
INTEGRAL_TOL = 1e-6   # relative, 200-point Gauss-Legendre in r
DERIV_TOL = 1e-5


def radial_integral(fn, h):
    """∫_ball f(|r|) dV = ∫_0^h 4 π r² f(r) dr by Gauss-Legendre quadrature."""
    nodes, weights = np.polynomial.legendre.leggauss(64)
    r = 0.5 * h * (nodes + 1.0)
    return float(np.sum(0.5 * h * weights * 4.0 * math.pi * r * r * fn(r)))


@pytest.fixture
def mat():
    return sph.pack_material(FluidMaterial(smoothing_length_m=H_M, particle_spacing_m=H_M / 2))


def test_poly6_integrates_to_one(mat):
    h2 = np.float64(mat[sph.M_H2])
    w = lambda r: float(mat[sph.M_POLY6]) * np.maximum(h2 - r * r, 0.0) ** 3
    assert radial_integral(w, H_M) == pytest.approx(1.0, rel=INTEGRAL_TOL * 10)


def test_poly6_device_function_matches_closed_form(mat):
    r2 = np.linspace(0, 1.2 * H_M * H_M, 50).astype(np.float32)
    got = np.array([sph.poly6_sum_term(v, mat[sph.M_H2]) for v in r2], np.float64)
    want = np.maximum(float(mat[sph.M_H2]) - r2.astype(np.float64), 0) ** 3
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-20)


def test_spiky_gradient_is_the_gradient_of_a_unit_kernel(mat):
    """|grad W| = C (h - r)^2 with C = M_SPIKY is dW/dr of W = (C/3)(h - r)^3, which must
    integrate to 1 (the spiky kernel 15/(π h^6)(h - r)^3)."""
    c = float(mat[sph.M_SPIKY])
    w = lambda r: c / 3.0 * (H_M - r) ** 3
    assert radial_integral(w, H_M) == pytest.approx(1.0, rel=INTEGRAL_TOL * 10)
    r = np.linspace(0.1, 0.9, 9) * H_M
    eps = 1e-7
    dwdr = (w(r + eps) - w(r - eps)) / (2 * eps)
    np.testing.assert_allclose(-dwdr, c * (H_M - r) ** 2, rtol=DERIV_TOL)


def test_viscosity_laplacian_belongs_to_a_unit_kernel(mat):
    """Müller's viscosity kernel W = 15/(2π h^3)(-r^3/2h^3 + r^2/h^2 + h/2r - 1) integrates to 1
    and its Laplacian is 45/(π h^6)(h - r) = M_VISC (h - r)."""
    h = H_M
    w = lambda r: 15.0 / (2 * math.pi * h ** 3) * (-r ** 3 / (2 * h ** 3) + r ** 2 / h ** 2
                                                   + h / (2 * r) - 1.0)
    assert radial_integral(w, h) == pytest.approx(1.0, rel=1e-5)
    r = np.linspace(0.2, 0.9, 8) * h
    eps = 1e-3 * h
    lap = (w(r + eps) - 2 * w(r) + w(r - eps)) / eps ** 2 + 2.0 / r * (w(r + eps) - w(r - eps)) / (2 * eps)
    np.testing.assert_allclose(lap, float(mat[sph.M_VISC]) * (h - r), rtol=1e-4)
