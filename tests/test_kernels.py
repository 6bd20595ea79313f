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


def plane_integral(fn, z, h):
    """∫ over the plane at distance z of f(|r|) dA = 2π ∫_z^h f(r) r dr (r^2 = rho^2 + z^2)."""
    nodes, weights = np.polynomial.legendre.leggauss(64)
    r = z + 0.5 * (h - z) * (nodes + 1.0)
    return float(np.sum(0.5 * (h - z) * weights * 2.0 * math.pi * r * fn(r)))


def half_space_integral(fn, d, h):
    """∫ over the half-space beyond a plane at distance d (0 <= d < h) of f(|r|) dV."""
    nodes, weights = np.polynomial.legendre.leggauss(64)
    z = d + 0.5 * (h - d) * (nodes + 1.0)
    return float(np.sum(0.5 * (h - d) * weights * [plane_integral(fn, zz, h) for zz in z]))


@pytest.mark.parametrize("u", [0.0, 0.15, 0.5, 0.9])
def test_wall_face_integrals(mat, u):
    """The container-face terms are the kernels integrated over the half-space beyond the
    face: poly6 share V, spiky flux G through the face, viscosity-Laplacian integral L."""
    h = H_M
    d = u * h
    vol, flux, lap = sph.wall_face(np.float32(d), np.float32(h))
    poly6 = lambda r: float(mat[sph.M_POLY6]) * np.maximum(h * h - r * r, 0.0) ** 3
    spiky = lambda r: float(mat[sph.M_SPIKY]) / 3.0 * np.maximum(h - r, 0.0) ** 3
    visc_lap = lambda r: float(mat[sph.M_VISC]) * np.maximum(h - r, 0.0)
    assert vol == pytest.approx(half_space_integral(poly6, d, h), rel=1e-4, abs=1e-7)
    assert flux == pytest.approx(plane_integral(spiky, d, h), rel=1e-4, abs=1e-3)
    assert lap == pytest.approx(half_space_integral(visc_lap, d, h), rel=1e-4, abs=1e-2)


def test_wall_face_limits():
    h = np.float32(H_M)
    assert sph.wall_face(np.float32(0.0), h)[0] == pytest.approx(0.5, abs=1e-6)
    assert sph.wall_face(-h, h)[0] == pytest.approx(1.0, abs=1e-6)
    assert sph.wall_face(h, h) == (0.0, 0.0, 0.0)


def test_wall_shift_matches_the_mirror_lattice():
    """A particle seeded spacing/2 from a face gets the density share of its missing mirror
    lattice (so a seeded block starts at rest density next to the walls)."""
    s, h = 0.01, 0.02
    shift = sph.wall_shift_m(s, h)
    assert 0 < shift < 0.5 * s
    assert sph._wall_volume((0.5 * s + shift) / h) == pytest.approx(0.190909, rel=1e-4)
