"""Equations (2) and (3), the sidedrop ratio, the guard, and the alpha-only baseline."""

import numpy as np
import pytest

from extraction.alpha import alpha_only
from extraction.coefficients import backdrop_reflectance, color_ratio, foreground


def test_equations_2_and_3_recover_F_and_R_and_F_does_not_depend_on_alpha():
    rng = np.random.default_rng(0)
    F, R = rng.uniform(0, 0.5, (5, 5, 3)), rng.uniform(0, 0.5, (5, 5, 3))
    alpha = rng.choice([0.25, 0.5, 1.0], (5, 5))
    B, B2 = np.full((5, 5, 3), 0.9), np.full((5, 5, 3), 0.1)
    C = F + (1 - alpha[..., None]) * B + R * B
    C2 = F + (1 - alpha[..., None]) * B2 + R * B2
    q, solved = color_ratio(C, C2, B, B2, guard=0.05)
    assert solved.all()
    R1 = backdrop_reflectance(q, solved, alpha)
    np.testing.assert_allclose(R1, R, atol=1e-12)
    np.testing.assert_allclose(foreground(C, B, alpha, R1), F, atol=1e-6)
    other = np.full((5, 5), 0.125)
    np.testing.assert_allclose(foreground(C, B, other, backdrop_reflectance(q, solved, other)), F, atol=1e-6)


def test_guard_leaves_unsolved_channels_at_zero_without_nan():
    B = np.array([[[1.0, 0.5, 0.2]]])
    B2 = np.array([[[0.0, 0.49, 0.2]]])  # green 0.01 apart, blue equal
    C = np.array([[[0.7, 0.3, 0.4]]])
    C2 = np.array([[[0.2, 0.6, 0.1]]])
    q, solved = color_ratio(C, C2, B, B2, guard=0.05)
    assert solved.tolist() == [[[True, False, False]]]
    assert np.all(np.isfinite(q)) and q[0, 0, 0] == pytest.approx(0.5) and np.all(q[0, 0, 1:] == 0)
    R = backdrop_reflectance(q, solved, np.array([[1.0]]))
    np.testing.assert_allclose(R[0, 0], [0.5, 0.0, 0.0])


def test_alpha_only_recovers_an_opaque_object_with_fractional_coverage():
    rng = np.random.default_rng(1)
    alpha = rng.choice(np.linspace(0, 1, 9), (6, 6))
    colour = rng.uniform(0, 1, (6, 6, 3))
    F = alpha[..., None] * colour  # premultiplied
    B = rng.uniform(0.6, 1.0, (6, 6, 3))
    B2 = rng.uniform(0.0, 0.3, (6, 6, 3))
    C = F + (1 - alpha[..., None]) * B
    C2 = F + (1 - alpha[..., None]) * B2
    F_found, alpha_found = alpha_only(C, C2, B, B2, guard=0.05)
    assert F_found.dtype == np.float32 and alpha_found.shape == (6, 6)
    np.testing.assert_allclose(alpha_found, alpha, atol=1e-6)
    np.testing.assert_allclose(F_found, F, atol=1e-6)


def test_alpha_only_clips_and_guards():
    B = np.array([[[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]]])
    B2 = np.array([[[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]])  # second pixel: backdrops identical
    C = np.array([[[1.5, 1.5, 1.5], [0.3, 0.2, 0.1]]])
    C2 = np.array([[[0.0, 0.0, 0.0], [0.3, 0.2, 0.1]]])  # first pixel brighter than the backdrop change
    F, alpha = alpha_only(C, C2, B, B2, guard=0.05)
    assert alpha.tolist() == [[0.0, 1.0]]
    np.testing.assert_allclose(F[0, 1], C[0, 1])
    assert np.all(np.isfinite(F))
