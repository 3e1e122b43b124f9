"""Compositing a depth-corrected matte with the background at any depth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from compositing.composite import composite
from compositing.depth import composite_at_depth, matte_at_depth
from envmatte.errors import UsageError
from extraction.depth import join_mattes
from extraction.matte import EnvironmentMatte


def _matte(A, R, faces=("back", "left"), F=0.05) -> EnvironmentMatte:
    h, w = A.shape[1:3]
    return EnvironmentMatte(
        F=np.full((h, w, 3), F, np.float32), alpha=np.full((h, w), 0.5, np.float32),
        R=np.asarray(R, np.float32), A=np.asarray(A, np.float32),
        residual=np.zeros(A.shape[:3], np.float32), faces=faces,
    )  # fmt: skip


@pytest.fixture
def joined():
    rng = np.random.default_rng(0)
    h, w = 6, 7
    lo = rng.uniform(0.1, 0.5, (2, h, w, 2))
    near_A = np.stack([lo[..., 0], lo[..., 0] + 0.2, lo[..., 1], lo[..., 1] + 0.1], axis=-1)
    far_A = near_A[:1] + 0.1
    R = rng.uniform(0.3, 0.9, (2, h, w, 3))
    near = _matte(near_A, R)
    far = _matte(far_A, R[:1] * 0.95, faces=("back",), F=0.07)
    return near, far, join_mattes(near, far, depths_mm=(10.0, 60.0), positions_mm=[10.0, 60.0], texels=32, connection="straight")


def _textures(n=32):
    rng = np.random.default_rng(1)
    return {"back": rng.uniform(0, 1, (n, n, 3)).astype(np.float32), "left": rng.uniform(0, 1, (n, n, 3)).astype(np.float32)}


def test_at_the_captured_depths_the_single_depth_composites_come_back(joined):
    near, far, matte = joined
    textures = _textures()
    np.testing.assert_array_equal(composite_at_depth(matte, textures, {"back": 10.0}), composite(near, textures))
    np.testing.assert_array_equal(composite_at_depth(matte, textures, {}), composite(near, textures))
    at_far = matte_at_depth(matte, {"back": 60.0})
    np.testing.assert_allclose(at_far.A[0], far.A[0], atol=1e-6)
    np.testing.assert_allclose(at_far.R[0], far.R[0], rtol=1e-6)
    np.testing.assert_allclose(at_far.F, far.F, rtol=1e-6)


def test_between_the_depths_the_rectangles_move_linearly_and_F_and_R_are_interpolated(joined):
    near, far, matte = joined
    half = matte_at_depth(matte, {"back": 35.0})
    np.testing.assert_allclose(half.A[0], (near.A[0] + far.A[0]) / 2, atol=1e-6)
    np.testing.assert_allclose(half.R[0], (near.R[0] + far.R[0]) / 2, rtol=1e-6)
    np.testing.assert_allclose(half.F, 0.06, rtol=1e-6)
    np.testing.assert_array_equal(half.A[1], near.A[1])  # the sidedrop did not move


def test_alpha_is_interpolated_with_R_where_extraction_split_the_light_otherwise_at_the_far_depth(joined):
    near, far, _ = joined
    far.alpha[:] = 0.375  # an eighth of the light through the object in (1 - alpha) B at the far depth
    far.R[0] -= 0.125
    matte = join_mattes(near, far, depths_mm=(10.0, 60.0), positions_mm=[10.0, 60.0], texels=32, connection="straight")
    assert matte.beam[0].all()
    for depth, alpha in ((10.0, 0.5), (35.0, 0.4375), (60.0, 0.375), (200.0, 0.375)):
        np.testing.assert_allclose(matte_at_depth(matte, {"back": depth}).alpha, alpha, rtol=1e-6)
    np.testing.assert_allclose(matte_at_depth(matte, {"back": 60.0}).R[0], far.R[0], rtol=1e-6)
    # A flagged pixel keeps the nearest captured depth's alpha with its R.
    matte.beam[0, 0, 0] = 0
    assert matte_at_depth(matte, {"back": 45.0}).alpha[0, 0] == 0.375
    assert matte_at_depth(matte, {"back": 20.0}).alpha[0, 0] == 0.5
    # A matte joined before alpha_far keeps the near alpha at every depth.
    np.testing.assert_array_equal(matte_at_depth(dataclasses.replace(matte, alpha_far=None), {"back": 45.0}).alpha, 0.5)


def test_a_cross_section_past_the_texture_loses_the_light_that_misses_it(joined):
    _, _, matte = joined
    far = matte_at_depth(matte, {"back": 60.0 + 50.0 * 8})  # every rectangle moved 0.8 right
    on = (far.A[0, ..., 1] - far.A[0, ..., 0]) / 0.2
    np.testing.assert_allclose(far.R[0], matte.R_far[0] * on[..., None], rtol=1e-5)
    assert (on < 1).any() and (far.A[0] <= 1).all()


def test_a_single_depth_matte_with_second_regions_composites_at_its_depth_unchanged(joined):
    near, _, _ = joined
    two = dataclasses.replace(near, A2=near.A[:, ::-1].copy(), R2=near.R * 0.5)
    textures = _textures()
    np.testing.assert_array_equal(composite_at_depth(two, textures, {"back": 0.0}), composite(two, textures))
    assert np.abs(composite(two, textures) - composite(near, textures)).max() > 0.05


def test_a_face_captured_at_one_depth_cannot_be_moved(joined):
    near, _, matte = joined
    with pytest.raises(UsageError, match="'left'.*only at 10 mm"):
        matte_at_depth(matte, {"left": 30.0})
    with pytest.raises(UsageError, match="one depth only"):
        matte_at_depth(near, {"back": 30.0})
    with pytest.raises(UsageError, match="no face 'top'"):
        matte_at_depth(matte, {"top": 10.0})


def test_a_third_depth_is_interpolated_through_and_past_the_far_depth_the_median_split_holds(joined):
    near, far, _ = joined
    middle = _matte(near.A[:1] + 0.04, near.R[:1] * 0.8, faces=("back",), F=0.09)  # on the beam, at 30 mm
    far.alpha[:] = 0.375  # an eighth of the light in (1 - alpha) B at the far depth only
    far.R[0] -= 0.125
    matte = join_mattes(
        near, far, depths_mm=(10.0, 60.0), positions_mm=[10.0, 60.0, 30.0], texels=32, connection="straight",
        middle=middle, middle_mm=30.0,
    )  # fmt: skip
    assert matte.beam[0].all()
    between = matte_at_depth(matte, {"back": 20.0})
    np.testing.assert_allclose(between.R[0], (near.R[0] + middle.R[0]) / 2, rtol=1e-6)
    np.testing.assert_allclose(between.F, 0.07, rtol=1e-6)
    np.testing.assert_allclose(between.A[0], near.A[0] + 0.02, atol=1e-6)
    beyond = matte_at_depth(matte, {"back": 45.0})
    np.testing.assert_allclose(beyond.R[0], (middle.R[0] + far.R[0]) / 2, rtol=1e-6)
    np.testing.assert_allclose(beyond.alpha, 0.4375, rtol=1e-6)
    np.testing.assert_allclose(beyond.F, 0.08, rtol=1e-6)
    # Past the far depth two depths of three split the light alike: theirs holds, the far R with its eighth back.
    past = matte_at_depth(matte, {"back": 70.0})
    np.testing.assert_allclose(past.alpha, 0.5, rtol=1e-6)
    np.testing.assert_allclose(past.R[0], far.R[0] + 0.125, rtol=1e-6)
    # A flagged pixel keeps the nearest of the three depths.
    matte.beam[0, 0, 0] = 0
    flagged = matte_at_depth(matte, {"back": 35.0})
    np.testing.assert_allclose(flagged.A[0, 0, 0], middle.A[0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(flagged.R[0, 0, 0], middle.R[0, 0, 0], rtol=1e-6)


def test_between_the_depths_R_is_the_mean_of_the_beams_part_on_the_face_and_the_light_seen_there(joined):
    _, _, matte = joined
    # A pixel whose far rectangle reaches half past the texture's edge: the far depth saw half its light.
    matte.A[0, 0, 0] = [0.5, 0.7, 0.4, 0.5]
    matte.A_far[0, 0, 0] = [0.9, 1.1, 0.4, 0.5]
    half = matte_at_depth(matte, {"back": 35.0})
    np.testing.assert_allclose(half.A[0, 0, 0], [0.7, 0.9, 0.4, 0.5], atol=1e-6)  # all on the face
    on_face = (matte.R[0, 0, 0] + matte.R_far[0, 0, 0]) / 2
    seen = (matte.R[0, 0, 0] + matte.R_far[0, 0, 0] / 2) / 2
    np.testing.assert_allclose(half.R[0, 0, 0], (on_face + seen) / 2, rtol=1e-6)
    # At the far depth, and past it, the cross-section's part on the face alone.
    np.testing.assert_allclose(matte_at_depth(matte, {"back": 60.0}).R[0, 0, 0], matte.R_far[0, 0, 0] / 2, rtol=1e-6)
