import cv2
import numpy as np
import pytest

from calibration.charuco import check_board, cross_check, detect_charuco, render_charuco
from calibration.registration import identity
from envmatte.errors import RegistrationError

N = 256
# texel coordinates -> camera points of a tilted view
TRUE = cv2.getPerspectiveTransform(
    np.float32([[0, 0], [N, 0], [N, N], [0, N]]), np.float32([[40, 22], [285, 35], [270, 225], [52, 210]])
).astype(np.float64)


def photograph(texture: np.ndarray, homography: np.ndarray, shape=(240, 320), *, blur=0.0, seed=0) -> np.ndarray:
    """The texture seen through ``homography``, each pixel the mean of 4 x 4 samples, plus noise."""
    s = 4
    big = cv2.resize(texture, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
    # sample-grid pixels to texel coordinates, and camera points to the camera's sample grid
    to_texels = np.array([[1 / s, 0, 0.5 / s], [0, 1 / s, 0.5 / s], [0, 0, 1]])
    to_samples = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1]])
    h, w = shape
    warped = cv2.warpPerspective(big, to_samples @ homography @ to_texels, (w * s, h * s), borderValue=(0.1, 0.1, 0.1))
    photo = 0.02 + 0.7 * cv2.resize(warped, (w, h), interpolation=cv2.INTER_AREA)
    if blur:
        photo = cv2.GaussianBlur(photo, (0, 0), blur)
    return photo + np.random.default_rng(seed).normal(0, 0.003, photo.shape).astype(np.float32)


def test_detection_recovers_the_boards_homography_within_a_pixel():
    found = detect_charuco(photograph(render_charuco(N), TRUE), N)
    assert len(found.ids) >= 12
    texels = np.float64([[20, 20], [236, 20], [236, 236], [20, 236], [128, 128]])
    want = cv2.perspectiveTransform(texels[None], TRUE)[0]
    got = cv2.perspectiveTransform(texels[None], np.linalg.inv(found.homography))[0]
    assert np.linalg.norm(got - want, axis=1).max() < 1.0
    corners = cv2.perspectiveTransform(found.texels[None], TRUE)[0]
    assert np.median(np.linalg.norm(corners - found.camera, axis=1)) < 0.25


def test_focus_figure_falls_with_blur():
    board = render_charuco(N)
    focus = [detect_charuco(photograph(board, TRUE, blur=b), N).focus for b in (0.0, 0.8, 1.0)]
    assert focus[0] > focus[1] > focus[2]
    assert 0.4 < focus[0] <= 0.55  # central differences over a pixel-sharp edge give one half


def test_board_in_the_texture_frame_cross_checks_with_the_identity_registration():
    board = render_charuco(N)
    found = detect_charuco(board, N)
    assert len(found.ids) == 16  # every inner corner of 5 x 5 squares
    # pixel centres sit half a texel inside their texels
    np.testing.assert_allclose(found.camera, found.texels - 0.5, atol=0.05)
    reg = identity((N, N), N)
    assert cross_check(found, reg.u, reg.v).max() < 0.05


def test_no_board_is_explained():
    with pytest.raises(RegistrationError, match="ChArUco corners"):
        detect_charuco(np.full((120, 160, 3), 0.5, np.float32), N)
    with pytest.raises(RegistrationError, match="texels"):
        render_charuco(40)


def test_a_camera_too_coarse_for_the_markers_gets_a_note_not_an_error():
    board = render_charuco(N, squares=4)
    small = np.diag([0.4, 0.4, 1.0]) @ TRUE  # the backdrop about 100 pixels across
    photo = photograph(board, small, shape=(96, 128))
    seen = cv2.warpPerspective(np.ones((N, N), np.float32), small, (128, 96)) > 0.5
    check = check_board(photo, seen, N, squares=4)
    assert check.detection is None and 2.0 < check.pixels_a_bit < 3.5
    assert "not detected" in check.note and "needs about 3.5" in check.note
    assert any("not detected" in line for line in check.lines())
