"""Gaussian footprints composited as sums of boxes (compositing.footprints), against the Gaussian-weighted mean."""

from __future__ import annotations

import numpy as np

from compositing.composite import composite
from compositing.footprints import render
from extraction.matte import EnvironmentMatte


def _matte(A: np.ndarray, footprint: np.ndarray | None) -> EnvironmentMatte:
    h, w = A.shape[:2]
    return EnvironmentMatte(
        F=np.full((h, w, 3), 0.1, np.float32), alpha=np.ones((h, w), np.float32),
        R=np.full((1, h, w, 3), 0.8, np.float32), A=A[None].astype(np.float32),
        residual=np.zeros((1, h, w), np.float32), faces=("back",), footprint=footprint,
    )


def test_nested_boxes_come_closer_to_the_gaussian_than_the_shrunken_box():
    n = 512
    rng = np.random.default_rng(0)
    # A smooth texture with detail at the footprints' scale.
    x = (np.arange(n) + 0.5) / n
    texture = np.zeros((n, n, 3))
    for _ in range(6):
        f, p = rng.uniform(2, 12, 2), rng.uniform(0, 2 * np.pi, 2)
        texture += (np.sin(2 * np.pi * f[0] * x + p[0])[None, :] * np.sin(2 * np.pi * f[1] * x + p[1])[:, None])[..., None]
    texture = (0.5 + 0.08 * texture).astype(np.float32)
    centre = rng.uniform(0.3, 0.7, (4, 4, 2))
    sigma = rng.uniform(0.01, 0.03, (4, 4, 2))
    A = np.concatenate([centre - 3 * sigma, centre + 3 * sigma], axis=-1)[..., [0, 2, 1, 3]]
    matte = _matte(A, np.ones((1, 4, 4), np.uint8))
    # The truth: the Gaussian-weighted mean of the texture over texel centres.
    wx = np.exp(-0.5 * ((x[None, None] - centre[..., :1]) / sigma[..., :1]) ** 2)
    wy = np.exp(-0.5 * ((x[None, None] - centre[..., 1:]) / sigma[..., 1:]) ** 2)
    mean = np.einsum("hwy,hwx,yxc->hwc", wy, wx, texture) / (wy.sum(-1) * wx.sum(-1))[..., None]
    truth = 0.1 + 0.8 * mean
    nested = np.abs(render(matte, {"back": texture}) - truth).max()
    shrunken = np.abs(render(matte, {"back": texture}, renderer="shrunken") - truth).max()
    whole = np.abs(composite(matte, {"back": texture}) - truth).max()  # the 6-sigma box
    assert nested < 0.5 * shrunken < 0.5 * whole, (nested, shrunken, whole)


def test_a_matte_of_boxes_renders_as_the_box_compositor_does():
    A = np.tile(np.float32([0.2, 0.5, 0.1, 0.3]), (3, 3, 1))
    texture = np.random.default_rng(1).random((16, 16, 3)).astype(np.float32)
    for footprint in (None, np.zeros((1, 3, 3), np.uint8)):
        matte = _matte(A, footprint)
        np.testing.assert_array_equal(render(matte, {"back": texture}), composite(matte, {"back": texture}))
