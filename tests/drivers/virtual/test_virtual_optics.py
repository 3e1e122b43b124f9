"""Surface optics of the virtual rig obey the textbook laws."""

import numpy as np
import pytest

from drivers.virtual import optics


def _rays(count, seed=0):
    """Random unit directions and normals facing them."""
    rng = np.random.default_rng(seed)
    d = optics.normalize(rng.standard_normal((count, 3)))
    n = optics.normalize(rng.standard_normal((count, 3)))
    n *= -np.sign(optics.dot(d, n))[:, None]
    return d, n


def _incidence(degrees):
    """Rays arriving at the given angles onto the plane z = 0 (normal +z)."""
    theta = np.radians(np.atleast_1d(degrees).astype(float))
    d = np.stack([np.sin(theta), np.zeros_like(theta), -np.cos(theta)], axis=1)
    return d, np.tile([0.0, 0.0, 1.0], (len(theta), 1))


def test_reflection_keeps_the_angle_and_the_plane():
    d, n = _rays(1000)
    r = optics.reflect(d, n)
    np.testing.assert_allclose(optics.dot(r, n), -optics.dot(d, n), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(np.stack([d, n, r], axis=1)), 0.0, atol=1e-12)


@pytest.mark.parametrize("eta", [1 / 1.5, 1 / 1.33, 1.5])
def test_snell_law(eta):
    d, n = _rays(2000, seed=1)
    t, tir = optics.refract(d, n, eta)
    ok = ~tir
    sin_i = np.linalg.norm(np.cross(d[ok], n[ok]), axis=1)
    sin_t = np.linalg.norm(np.cross(t[ok], n[ok]), axis=1)
    np.testing.assert_allclose(sin_t, eta * sin_i, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(t[ok], axis=1), 1.0, atol=1e-12)
    assert np.all(optics.dot(t[ok], n[ok]) < 0.0), "the transmitted ray must cross the surface"
    np.testing.assert_allclose(np.linalg.det(np.stack([d[ok], n[ok], t[ok]], axis=1)), 0.0, atol=1e-12)
    # Going into a denser medium there is always a transmitted ray.
    assert tir.any() == (eta > 1.0)


def test_fresnel_at_normal_incidence_is_four_percent_for_glass():
    np.testing.assert_allclose(optics.fresnel_dielectric(np.array([1.0]), 1 / 1.5), [0.04], atol=1e-12)
    np.testing.assert_allclose(optics.fresnel_dielectric(np.array([1.0]), 1.5), [0.04], atol=1e-12)


def test_fresnel_matches_the_angle_form_of_the_equations():
    """Against Fresnel's own sine and tangent forms, for both polarisations."""
    theta_i = np.radians(np.linspace(1.0, 85.0, 40))
    theta_t = np.arcsin(np.sin(theta_i) / 1.5)
    r_s = np.sin(theta_i - theta_t) ** 2 / np.sin(theta_i + theta_t) ** 2
    r_p = np.tan(theta_i - theta_t) ** 2 / np.tan(theta_i + theta_t) ** 2
    r = optics.fresnel_dielectric(np.cos(theta_i), 1 / 1.5)
    np.testing.assert_allclose(r, 0.5 * (r_s + r_p), rtol=1e-9)
    # At Brewster's angle p-polarised light is not reflected at all.
    brewster = np.arctan(1.5)
    half_s = optics.fresnel_dielectric(np.cos([brewster]), 1 / 1.5)[0]
    assert half_s == pytest.approx(0.5 * np.sin(brewster - np.arcsin(np.sin(brewster) / 1.5)) ** 2, rel=1e-9)


def test_fresnel_rises_to_one_at_grazing_incidence():
    angles = np.linspace(0.0, 89.999, 500)
    r = optics.fresnel_dielectric(np.cos(np.radians(angles)), 1 / 1.5)
    assert r[-1] > 0.999
    # Unpolarised reflectance grows monotonically from the air side.
    assert np.all(np.diff(r) > 0.0)


def test_fresnel_transmission_is_reciprocal():
    """Stokes: light crossing the interface either way is transmitted alike."""
    d, n = _incidence(np.linspace(0.0, 80.0, 50))
    eta = 1 / 1.5
    t, tir = optics.refract(d, n, eta)
    assert not tir.any()
    there = 1.0 - optics.fresnel_dielectric(-optics.dot(d, n), eta)
    back = 1.0 - optics.fresnel_dielectric(-optics.dot(t, n), 1 / eta)
    np.testing.assert_allclose(there, back, atol=1e-12)


def test_total_internal_reflection_beyond_the_critical_angle():
    critical = np.degrees(np.arcsin(1 / 1.5))  # 41.8 degrees
    d, n = _incidence([critical - 0.5, critical + 0.5, 60.0, 89.0])
    t, tir = optics.refract(d, n, 1.5)
    assert tir.tolist() == [False, True, True, True]
    np.testing.assert_array_equal(t[tir], 0.0)
    r = optics.fresnel_dielectric(-optics.dot(d, n), 1.5)
    np.testing.assert_array_equal(r[1:], 1.0)
    assert 0.04 < r[0] < 1.0
    # Reflectance is continuous at the critical angle.
    just_below = optics.fresnel_dielectric(np.cos(np.radians([critical - 1e-6])), 1.5)
    assert just_below[0] > 0.99


def test_schlick_goes_from_f0_to_white():
    f0 = np.array([0.95, 0.64, 0.54])
    f = optics.fresnel_schlick(np.array([1.0, 0.5, 0.0]), f0)
    np.testing.assert_allclose(f[0], f0)
    assert np.all(f[1] > f0) and np.all(f[1] < 1.0)
    np.testing.assert_allclose(f[2], 1.0)


def test_beer_lambert_multiplies_over_segments():
    sigma = np.array([0.1, 2.0, 8.0])
    whole = optics.beer_lambert(sigma, np.array([0.3]))
    parts = optics.beer_lambert(sigma, np.array([0.1, 0.2])).prod(axis=0)
    np.testing.assert_allclose(whole[0], parts)
    np.testing.assert_allclose(whole[0], np.exp(-0.3 * sigma))
    np.testing.assert_array_equal(optics.beer_lambert(sigma, np.zeros(1)), 1.0)


def test_normal_perturbation_has_the_asked_spread():
    rng = np.random.default_rng(3)
    n = np.tile([0.0, 0.0, 1.0], (20000, 1))
    assert optics.perturb_normals(n, 0.0, rng) is n
    m = optics.perturb_normals(n, 0.05, rng)
    np.testing.assert_allclose(np.linalg.norm(m, axis=1), 1.0, atol=1e-12)
    tilt = np.arccos(np.clip(m[:, 2], -1, 1))
    # Two tangential Gaussian components: RMS tilt ~ sqrt(2) * roughness.
    assert np.sqrt(np.mean(tilt**2)) == pytest.approx(0.05 * np.sqrt(2), rel=0.05)
    wild = optics.perturb_normals(n, 3.0, rng)
    assert np.all(wild[:, 2] >= 0.0), "a facet never faces away from the surface"
