"""Slanted footprints (compositing.slant) against the exact light of a sheared pixel grid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from compositing.composite import Compositor
from compositing.footprints import render
from compositing.slant import slanted
from extraction.matte import EnvironmentMatte

N = 48  # texels of the face
SIDE = 12  # pixels of the matte


def sheared(J: np.ndarray) -> tuple[EnvironmentMatte, np.ndarray]:
    """A matte whose pixel ``(i, j)`` sees the parallelogram ``c + J [j, j+1] x [i, i+1]`` (texels) of the face,
    as its rectangle the parallelogram's bounding box, ``R = 1``; and the points that sample each footprint
    evenly, ``(SIDE, SIDE, S, 2)`` in texels ``(u, v)``."""
    s = (np.arange(16) + 0.5) / 16
    a, b = (x.ravel() for x in np.meshgrid(s, s))
    j, i = np.meshgrid(np.arange(SIDE), np.arange(SIDE))
    start = np.array([N / 2, N / 2]) - J @ np.array([SIDE / 2, SIDE / 2])
    points = start + np.einsum("ck,...k->...c", J, np.stack([j[..., None] + a, i[..., None] + b], axis=-1))
    corners = np.stack([[0, 0], [1, 0], [0, 1], [1, 1]]).T  # the parallelogram's extent, exactly
    reach = np.abs(J) @ np.ones(2)
    low = start + np.einsum("ck,...k->...c", J, np.stack([j, i], axis=-1)) + np.minimum(J @ corners, 0).min(axis=1)
    high = low + reach
    A = np.stack([low[..., 0], high[..., 0], low[..., 1], high[..., 1]], axis=-1) / N
    matte = EnvironmentMatte(
        F=np.zeros((SIDE, SIDE, 3), np.float32),
        alpha=np.ones((SIDE, SIDE), np.float32),
        R=np.ones((1, SIDE, SIDE, 3), np.float32),
        A=A[None].astype(np.float32),
        residual=np.zeros((1, SIDE, SIDE), np.float32),
        faces=("back",),
    )
    return matte, points


def exact(texture: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Each pixel's light: the texture's mean over its parallelogram, ``(SIDE, SIDE, 3)``."""
    u, v = (np.clip(points[..., k].astype(int), 0, N - 1) for k in (0, 1))
    return texture[v, u].mean(axis=2)


def checker() -> np.ndarray:
    """Squares of two texels, as the scoring's checker at 64 texels."""
    k = np.add.outer(np.arange(N) // 2, np.arange(N) // 2) % 2
    return np.repeat(k[..., None], 3, axis=-1).astype(np.float32)


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["down-right", "up-right"])
def test_a_streak_along_a_diagonal_composites_nearer_its_light_than_its_box(sign) -> None:
    J = np.array([[1.6, 1.2 * sign], [1.2 * sign, 1.6]])  # correlation 0.96 either way
    matte, points = sheared(J)
    texture = checker()
    truth = exact(texture, points)
    inner = (slice(1, -1), slice(1, -1))  # the border's pixels lack a neighbour on one side
    box = Compositor(matte, {"back": (N, N)}, slant=False)({"back": texture})
    split = Compositor(matte, {"back": (N, N)})({"back": texture})
    box_error = np.mean((box - truth)[inner] ** 2)
    split_error = np.mean((split - truth)[inner] ** 2)
    assert split_error < 0.7 * box_error
    assert slanted(matte).A2 is not None and np.all(slanted(matte).A2[0][inner][..., 1] > 0)


def test_the_halves_explain_the_photographs_as_the_box_does() -> None:
    """Over textures that change along one axis alone (the stripes), the two halves give the box's light."""
    matte, _ = sheared(np.array([[2.0, 1.2], [1.2, 2.0]]))
    ramp = np.linspace(0.0, 1.0, N, dtype=np.float32)
    for texture in (np.broadcast_to(ramp[None, :, None], (N, N, 3)), np.broadcast_to(ramp[:, None, None], (N, N, 3))):
        box = Compositor(matte, {"back": (N, N)}, slant=False)({"back": texture})
        split = Compositor(matte, {"back": (N, N)})({"back": texture})
        np.testing.assert_allclose(split, box, atol=1e-5)


def test_an_unsheared_grid_whole_texel_sides_and_scattered_rectangles_keep_their_boxes() -> None:
    matte, _ = sheared(np.array([[2.0, 0.0], [0.0, 2.0]]))
    assert slanted(matte) is matte
    slant, _ = sheared(np.array([[1.6, 1.2], [1.2, 1.6]]))
    whole = dataclasses.replace(slant, meta={"settings": {"subtexel": 0}})  # rectangles snapped to texels
    assert slanted(slant) is not slant and slanted(whole) is whole
    rng = np.random.default_rng(3)
    A = np.sort(rng.random((1, SIDE, SIDE, 2, 2)), axis=-1).reshape(1, SIDE, SIDE, 4).astype(np.float32)
    scattered = EnvironmentMatte(**{**matte.arrays(), "A": A}, faces=matte.faces)
    assert slanted(scattered) is scattered


@pytest.mark.parametrize("renderer", ["nested", "shrunken"])
def test_a_streaks_gaussian_is_split_as_its_box_would_be(renderer) -> None:
    """A footprint stored as a Gaussian (its rectangle 3 sigma about the centre) tells the map and is split
    too, each of the renderer's boxes along the diagonal its own rectangle says."""
    matte, points = sheared(np.array([[1.6, 1.2], [1.2, 1.6]]))
    centre = (matte.A[..., 0::2] + matte.A[..., 1::2]) / 2
    half = (matte.A[..., 1::2] - matte.A[..., 0::2]) * np.float32(np.sqrt(3.0) / 2)  # 3 sigma of a uniform side
    A = np.stack([centre - half, centre + half], axis=-1)[..., [0, 0, 1, 1], [0, 1, 0, 1]]
    gauss = dataclasses.replace(matte, A=A.astype(np.float32), footprint=np.ones((1, SIDE, SIDE), np.uint8))
    texture = checker()
    truth = exact(texture, points)
    inner = (slice(1, -1), slice(1, -1))
    whole, split = (render(gauss, {"back": texture}, renderer=renderer, slant=s) for s in (False, True))
    assert np.mean((split - truth)[inner] ** 2) < 0.8 * np.mean((whole - truth)[inner] ** 2)
