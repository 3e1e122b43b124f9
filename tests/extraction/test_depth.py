"""Beams through rectangles at two depths (the seed paper's section 6), against known straight-ray geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from envmatte.errors import ExtractionError, MatteFormatError
from extraction.depth import choose_connection, join_mattes, on_texture, orientation_flips, rectangles_at, unclip
from extraction.matte import EnvironmentMatte, load_matte, save_matte

P = 1750.0  # the virtual rig's pinhole to its backdrop, mm


def _fractions(x: np.ndarray, z: float, z0: float = 0.0) -> np.ndarray:
    """Texture fractions at depth ``z`` of view positions ``x`` (widths of the view at ``z0``)."""
    return x / (1.0 + (z - z0) / P) + 0.5


def _rays(rng: np.random.Generator, n: int, flipped: bool):
    """Two straight edge rays per pixel and axis: position ``x0 + slope z`` in view widths, ``(n, 2)`` each."""
    x0 = rng.uniform(-0.3, 0.3, (n, 2))
    width = rng.uniform(0.01, 0.05, (n, 2))
    # Flipped beams have a focal point at 40..160 mm, between the captured depths 0 and 200.
    focus = rng.uniform(40.0, 160.0, (n, 2)) if flipped else rng.uniform(-900.0, -300.0, (n, 2))
    slope = rng.uniform(-1e-4, 1e-4, (n, 2))
    # Edge rays cross at `focus`: a = x0 + s z and b = x0 + width + (s - width / focus) z.
    return (x0, slope), (x0 + width, slope - width / focus)


def _rect(edges, z: float) -> np.ndarray:
    (a0, sa), (b0, sb) = edges
    a, b = a0 + sa * z, b0 + sb * z
    lo, hi = _fractions(np.minimum(a, b), z), _fractions(np.maximum(a, b), z)
    return np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]], axis=-1)


@pytest.mark.parametrize("flipped", [False, True])
def test_cross_sections_follow_straight_rays_at_any_depth(flipped):
    edges = _rays(np.random.default_rng(3), 200, flipped)
    near, far = _rect(edges, 0.0), _rect(edges, 200.0)
    flip = np.full((200, 2), flipped)
    for z in (0.0, 37.0, 100.0, 200.0, 320.0):
        got = rectangles_at(near, far, flip, (0.0, 200.0), z, perspective_mm=P)
        np.testing.assert_allclose(got, np.clip(_rect(edges, z), 0, 1), atol=1e-12)
    # The wrong connection is wrong between the depths.
    wrong = rectangles_at(near, far, ~flip, (0.0, 200.0), 100.0, perspective_mm=P)
    assert np.abs(wrong - _rect(edges, 100.0)).max() > 0.005


def test_a_third_depth_picks_each_pixels_connection():
    rng = np.random.default_rng(4)
    straight, flipped = _rays(rng, 300, False), _rays(rng, 300, True)
    truth = np.concatenate([np.zeros(300, bool), np.ones(300, bool)])
    near, far, middle = (np.concatenate([_rect(straight, z), _rect(flipped, z)]) for z in (0.0, 200.0, 90.0))
    flip, error = choose_connection(near, far, middle, (0.0, 200.0, 90.0), perspective_mm=P)
    assert (flip == truth[:, None]).all()
    assert error.max() < 1e-9


def test_unclip_restores_the_part_of_a_rectangle_past_the_edge():
    A = np.array([[0.8, 1.0, 0.0, 0.1], [0.2, 0.3, 0.4, 0.5]])
    R = np.array([[0.2] * 3, [0.2] * 3])
    ref = np.array([[0.8] * 3, [0.8] * 3])
    out, R_out = unclip(A, R, ref)
    # A quarter inside, both axes at an edge: each axis keeps half.
    np.testing.assert_allclose(out[0], [0.8, 1.2, -0.1, 0.1])
    np.testing.assert_allclose(R_out[0], 0.8)
    # Away from the edges a fallen R is not light leaving the face: unchanged.
    np.testing.assert_allclose(out[1], A[1])
    np.testing.assert_allclose(R_out[1], 0.2)
    # Within a margin of the edge (a texel partly lit there left out of the rectangle) it is extended too.
    near_edge, _ = unclip(np.array([0.02, 0.1, 0.4, 0.5]), np.full(3, 0.4), np.full(3, 0.8), margin=0.05)
    np.testing.assert_allclose(near_edge, [-0.06, 0.1, 0.4, 0.5])


def _matte(A: np.ndarray, R: float = 0.9, faces=("back",)) -> EnvironmentMatte:
    h, w = A.shape[:2]
    m = len(faces)
    return EnvironmentMatte(
        F=np.full((h, w, 3), 0.05, np.float32),
        alpha=np.ones((h, w), np.float32),
        R=np.full((m, h, w, 3), R, np.float32),
        A=np.broadcast_to(A.astype(np.float32), (m, h, w, 4)).copy(),
        residual=np.zeros((m, h, w), np.float32),
        faces=faces,
    )


def _pair():
    rng = np.random.default_rng(5)
    edges = _rays(rng, 12, True)
    near, far, middle = (_rect(edges, z).reshape(3, 4, 4) for z in (0.0, 200.0, 90.0))
    return near, far, middle


@pytest.mark.parametrize("compact", [False, True])
def test_joined_matte_records_depths_and_round_trips(tmp_path, compact):
    near, far, middle = _pair()
    middle_matte = _matte(middle)
    middle_matte.alpha[0, 1] = 0.875
    joined = join_mattes(
        _matte(near, faces=("back", "left")), _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.02, 199.97, 90.01],
        texels=64, connection="third-depth", middle=middle_matte, middle_mm=90.0, perspective_mm=P,
    )  # fmt: skip
    assert joined.depth["depths_mm"] == [0.0, 200.0] and joined.depth["positions_mm"] == [0.02, 199.97, 90.01]
    assert joined.beam[0].all() and joined.flip[0].all()
    assert not joined.beam[1].any(), "the sidedrop was captured at one depth"
    # The third depth is kept for compositing: its rectangles, R, alpha and F.
    np.testing.assert_allclose(joined.A_mid[0], middle, atol=1e-6)
    np.testing.assert_array_equal(joined.A_mid[1], joined.A[1])
    np.testing.assert_array_equal(joined.alpha_mid, middle_matte.alpha)
    again = load_matte(save_matte(joined, tmp_path / "d.npz", compact=compact))
    assert again.depth == joined.depth
    for name in ("A_far", "R_far", "F_far", "alpha_far", "A_mid", "R_mid", "F_mid", "alpha_mid", "flip", "beam"):
        np.testing.assert_array_equal(getattr(again, name), getattr(joined, name))


def test_depths_that_disagree_are_flagged():
    near, far, middle = _pair()
    far[0, 0] = 0.0  # nothing of the face at the far depth (and the middle sees it: not light leaving)
    far_matte, middle_matte = _matte(far), _matte(middle)
    far_matte.R[0, 0, 0] = 0.0
    far_matte.R[0, 1, 1] = 0.3  # R changed between the near and far depths, the middle agreeing with the near
    far_matte.R[0, 1, 2] = middle_matte.R[0, 1, 2] = 0.3  # R changed by the middle depth too
    joined = join_mattes(
        _matte(near), far_matte, depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64,
        connection="flipped", middle=middle_matte, middle_mm=90.0, perspective_mm=P,
    )  # fmt: skip
    flagged = joined.beam[0] == 0
    assert flagged[1, 2] and flagged.sum() == 1
    # Pixels (0, 0) (light gone from the face by the far depth) and (1, 1) (the far depth disagreeing)
    # get the beam through the near and middle depths, with the near R cut to what the far depth saw
    # of the beam's light on the face: none at (0, 0), a third at (1, 1).
    for i, j in ((0, 0), (1, 1)):
        beyond = rectangles_at(
            near[i, j], middle[i, j], np.ones(2, bool), (0.0, 90.0), 200.0, perspective_mm=P, clip=False
        )
        np.testing.assert_allclose(joined.A_far[0, i, j], beyond, atol=1e-6)
        assert on_texture(beyond) == 1.0
    np.testing.assert_allclose(joined.R_far[0, 0, 0], 0.0)
    np.testing.assert_allclose(joined.R_far[0, 1, 1], 0.3, rtol=1e-6)
    # The near depth the odd one: its light took another path, and the third and far depths agree.
    jumped_middle, jumped_far = middle.copy(), far.copy()
    jumped_middle[2, 1] = jumped_far[2, 1] = [0.8, 0.85, 0.1, 0.15]
    joined = join_mattes(
        _matte(near), _matte(jumped_far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64,
        connection="flipped", middle=_matte(jumped_middle), middle_mm=90.0, perspective_mm=P,
    )  # fmt: skip
    assert joined.beam[0, 2, 1] == 0 and joined.beam[0].sum() == joined.beam[0].size - 1
    middle[2, 2] += [0.1, 0.1, 0.0, 0.0]  # the third depth far from the beam: the beam runs through it
    joined = join_mattes(
        _matte(near), _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64,
        connection="third-depth", middle=_matte(middle), middle_mm=90.0, perspective_mm=P,
    )  # fmt: skip
    assert joined.beam[0].all()
    flip = joined.flip[0, 2, 2] > 0
    through = rectangles_at(near[2, 2], joined.A_far[0, 2, 2], flip, (0.0, 200.0), 90.0, perspective_mm=P)
    np.testing.assert_allclose(through, middle[2, 2], atol=1e-6)


def test_a_third_depth_connection_needs_a_third_depth():
    near, far, _ = _pair()
    with pytest.raises(ExtractionError, match="third depth"):
        join_mattes(
            _matte(near), _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64,
            connection="third-depth",
        )  # fmt: skip
    with pytest.raises(ExtractionError, match="unknown connection 'auto'"):
        join_mattes(_matte(near), _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64, connection="auto")
    two = _matte(near)
    two = dataclasses.replace(two, A2=two.A.copy(), R2=two.R.copy())
    with pytest.raises(ExtractionError, match="second regions"):
        join_mattes(two, _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64)


def test_a_depth_matte_missing_a_member_or_with_a_bad_record_is_refused():
    near, far, _ = _pair()
    joined = join_mattes(
        _matte(near), _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64, connection="straight"
    )
    arrays = joined.arrays()
    with pytest.raises(MatteFormatError, match="needs all of"):
        EnvironmentMatte(**{k: v for k, v in arrays.items() if k != "flip"}, faces=joined.faces, depth=joined.depth)
    with pytest.raises(MatteFormatError, match="depths_mm"):
        EnvironmentMatte(**arrays, faces=joined.faces, depth={**joined.depth, "depths_mm": [5.0, 5.0]})
    with pytest.raises(MatteFormatError, match="alpha_far lies outside"):
        EnvironmentMatte(**{**arrays, "alpha_far": arrays["alpha_far"] + 1}, faces=joined.faces, depth=joined.depth)
    with pytest.raises(MatteFormatError, match="alpha_far belongs to a depth-corrected matte"):
        alone = ("F", "alpha", "R", "A", "residual", "alpha_far")
        EnvironmentMatte(**{k: arrays[k] for k in alone}, faces=joined.faces)
    # The third depth's members come together, and only with the third depth recorded.
    third = {f"{k}_mid": arrays[f"{k}_far"] for k in ("A", "R", "F", "alpha")}
    with pytest.raises(MatteFormatError, match="belong together to a matte joined with a third depth"):
        EnvironmentMatte(**arrays, **third, faces=joined.faces, depth=joined.depth)
    with pytest.raises(MatteFormatError, match="belong together"):
        part = {k: third[k] for k in ("A_mid", "R_mid", "F_mid")}
        EnvironmentMatte(**arrays, **part, faces=joined.faces, depth={**joined.depth, "middle_mm": 90.0})


@pytest.mark.parametrize("compact", [False, True])
def test_a_depth_matte_joined_before_alpha_far_still_loads(tmp_path, compact):
    near, far, _ = _pair()
    joined = join_mattes(
        _matte(near), _matte(far), depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64, connection="straight"
    )
    older = dataclasses.replace(joined, alpha_far=None)
    again = load_matte(save_matte(older, tmp_path / "old.npz", compact=compact))
    assert again.alpha_far is None and again.A_mid is None and again.depth == joined.depth
    np.testing.assert_array_equal(again.R_far, joined.R_far)


def test_the_orientation_of_the_image_around_each_pixel_gives_its_connection():
    # An image that magnifies upright at the near depth and turns over (about a focal point) at the far one.
    j = np.arange(9.0)
    cells = np.stack(np.broadcast_arrays(j[None, :], j[:, None]), axis=-1)  # column, row of each pixel
    near = np.concatenate([0.4 + 0.01 * cells, 0.4 + 0.01 * cells + 0.01], axis=-1)[..., [0, 2, 1, 3]]
    far = near.copy()
    far[..., :2] = 0.9 - near[..., 1::-1]  # columns reversed, rows kept
    flips = orientation_flips(near, far)
    assert flips[..., 0].all() and not flips[..., 1].any()


def test_light_put_in_the_direct_view_at_one_depth_keeps_that_depths_split():
    near, far, middle = _pair()
    far[0, 0] = 0.0  # nothing of the face at the far depth: its far R comes from the near depth
    far_matte = _matte(far)
    # At the far depth extraction put an eighth of the light through the object in (1 - alpha) B.
    far_matte.alpha[1, 2] = far_matte.alpha[0, 0] = 0.875
    far_matte.R[0, 1, 2] -= 0.125
    joined = join_mattes(
        _matte(near), far_matte, depths_mm=(0.0, 200.0), positions_mm=[0.0, 200.0], texels=64,
        connection="flipped", middle=_matte(middle), middle_mm=90.0, perspective_mm=P,
    )  # fmt: skip
    assert joined.beam[0].all(), "the depths agree once split alike"
    np.testing.assert_array_equal(joined.alpha_far, far_matte.alpha)
    np.testing.assert_array_equal(joined.alpha, 1.0)
    # Each depth's R goes with its own alpha (they fall together), the R taken from the near depth too.
    np.testing.assert_allclose(joined.R_far[0] - joined.alpha_far[..., None], 0.9 - 1.0, atol=1e-6)
    assert joined.R_far[0, 0, 0, 0] < 0.8 and joined.R_far[0, 1, 1, 0] > 0.85
