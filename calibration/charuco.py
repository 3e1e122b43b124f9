"""A ChArUco board as one extra calibration pattern of the backdrop.

Shown on the backdrop and photographed, a ChArUco board (a chessboard whose
white squares hold ArUco markers, ``cv2.aruco``) gives an initial pose of the
monitor without any Gray-code decoding: a homography from camera pixels to
texels, to seed or cross-check :func:`calibration.registration.register`, and
a focus figure from the sharpness of the chessboard's edges at its corners.

The board has ``squares x squares`` squares of ``resolution // (squares + 1)``
texels, centred on the texture with a white margin (the markers' quiet zone).
Its inner corners lie on texel boundaries, so their texel coordinates are
exact integers.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration.registration import Registration
from envmatte.errors import RegistrationError

#: OpenCV's 4x4-bit marker dictionary, 50 markers (up to 10 x 10 squares): big bits, found in small views.
DICTIONARY = cv2.aruco.DICT_4X4_50


def board_fits(resolution: int, squares: int) -> bool:
    """Whether a board of ``squares`` fits ``resolution`` texels: squares of 16 texels at least, so a marker bit has 2.

    With fewer the bits are drawn one and two texels wide by turns, and the
    detector misses the markers however fine the camera (64 texels, 4 squares).

    Examples
    --------
    >>> board_fits(64, 4), board_fits(80, 4)
    (False, True)
    """
    return squares >= 3 and resolution // (squares + 1) >= 16


def _board(resolution: int, squares: int) -> tuple[cv2.aruco.CharucoBoard, int, int]:
    """The board, its square in texels and its margin in texels."""
    square = resolution // (squares + 1)
    if not board_fits(resolution, squares):
        raise RegistrationError(
            f"a ChArUco board of {squares} squares needs at least {16 * (squares + 1)} texels, got {resolution}; "
            "use fewer squares or a higher resolution"
        )
    board = cv2.aruco.CharucoBoard(
        (squares, squares), float(square), 0.75 * square, cv2.aruco.getPredefinedDictionary(DICTIONARY)
    )
    return board, square, (resolution - squares * square) // 2


def render_charuco(resolution: int, *, squares: int = 5) -> np.ndarray:
    """The board as a texture to show on the backdrop.

    Parameters
    ----------
    resolution : int
        Texels per side of the texture.
    squares : int, keyword-only
        Squares per side of the board.

    Returns
    -------
    ndarray of shape (resolution, resolution, 3), float32
        Black and white, values 0 and 1, row 0 at the top.

    Examples
    --------
    >>> image = render_charuco(128)
    >>> image.shape, sorted(np.unique(image).tolist())
    ((128, 128, 3), [0.0, 1.0])
    """
    board, square, margin = _board(resolution, squares)
    side = squares * square
    image = np.full((resolution, resolution), 255, np.uint8)
    image[margin : margin + side, margin : margin + side] = board.generateImage((side, side), marginSize=0, borderBits=1)
    return np.repeat((image / np.float32(255))[..., None], 3, axis=2).astype(np.float32)


@dataclass(frozen=True)
class CharucoDetection:
    """The board found in a camera photograph.

    Attributes
    ----------
    ids : ndarray of shape (n,), int
        The board's inner corners found.
    camera : ndarray of shape (n, 2), float64
        Their camera points ``(x, y)`` (pixel centres at integers).
    texels : ndarray of shape (n, 2), float64
        Their texel coordinates ``(u, v)``.
    homography : ndarray of shape (3, 3), float64
        Camera points to texel coordinates, fitted with RANSAC (a pinhole
        view of a flat monitor; lens distortion is left to the registration).
    sharpness : ndarray of shape (n,), float64
        Per corner the steepest brightness gradient nearby over the local
        contrast, per camera pixel (central differences): 0.5 for an edge
        as sharp as the pixels, falling as the lens blurs (towards ``0.4 / s``
        for a Gaussian blur of ``s`` pixels, ``s`` well above one).
    """

    ids: np.ndarray
    camera: np.ndarray
    texels: np.ndarray
    homography: np.ndarray
    sharpness: np.ndarray

    @property
    def focus(self) -> float:
        """The median corner sharpness: the focus figure to maximise."""
        return float(np.median(self.sharpness))


def detect_charuco(photo: np.ndarray, resolution: int, *, squares: int = 5) -> CharucoDetection:
    """Find the board of :func:`render_charuco` in a camera photograph.

    Parameters
    ----------
    photo : ndarray of shape (H, W, 3) or (H, W), float
        Linear camera photograph of the backdrop showing the board.
    resolution : int
        The texture resolution the board was rendered at.
    squares : int, keyword-only
        As rendered.

    Returns
    -------
    CharucoDetection

    Raises
    ------
    RegistrationError
        If fewer than six corners are found.
    """
    board, square, margin = _board(resolution, squares)
    grey = np.asarray(photo, np.float32)
    grey = grey.mean(axis=2) if grey.ndim == 3 else grey
    lo, hi = np.percentile(grey, [1, 99])
    # stretched linearly: a gamma would shift blurred edges and lose markers
    stretched = np.clip((grey - lo) / max(hi - lo, 1e-12), 0, 1).astype(np.float32)
    image = np.rint(stretched * 255).astype(np.uint8)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(image)
    if ids is None or len(ids) < 6:
        found = 0 if ids is None else len(ids)
        raise RegistrationError(
            f"found {found} ChArUco corners (at least 6 needed); check that the board fills much of "
            "the backdrop, is in focus and is exposed well"
        )
    ids = ids.ravel()
    camera = corners.reshape(-1, 2).astype(np.float64)
    texels = board.getChessboardCorners()[ids, :2].astype(np.float64) + margin
    homography, _ = cv2.findHomography(camera, texels, cv2.RANSAC, max(1.0, 0.05 * square))
    if homography is None:
        raise RegistrationError("the ChArUco corners fit no homography; the photograph may be of something else")
    return CharucoDetection(ids, camera, texels, homography, _sharpness(stretched, camera))


def _sharpness(grey: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Steepest gradient over contrast in a window around each point (see CharucoDetection)."""
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8
    gradient = np.hypot(gx, gy)
    # a window a quarter of the corners' spacing: the corner's own edges, no others
    spacing = np.sort(np.linalg.norm(points[:, None] - points[None], axis=2), axis=1)[:, 1]
    half = max(2, int(np.median(spacing) / 4))
    h, w = grey.shape
    out = []
    for x, y in np.rint(points).astype(int):
        window = (slice(max(y - half, 0), min(y + half + 1, h)), slice(max(x - half, 0), min(x + half + 1, w)))
        lo, hi = np.percentile(grey[window], [5, 95])
        out.append(gradient[window].max() / max(hi - lo, 1e-6))
    return np.array(out)


def cross_check(detection: CharucoDetection, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """How far a registration's map lies from the board's corners, in texels.

    Parameters
    ----------
    detection : CharucoDetection
    u, v : ndarray of shape (H, W), float32
        A registration's texel coordinates (:class:`~calibration.registration.Registration`).

    Returns
    -------
    ndarray of shape (n,), float64
        Per detected corner ``|map(corner) - corner's texel|``, the map read
        bilinearly at the corner's camera point (NaN off the map).
    """
    x, y = detection.camera[:, 0], detection.camera[:, 1]
    j, i = np.floor(x).astype(int), np.floor(y).astype(int)
    h, w = u.shape
    ok = (i >= 0) & (j >= 0) & (i < h - 1) & (j < w - 1)
    i, j = np.clip(i, 0, h - 2), np.clip(j, 0, w - 2)
    fx, fy = x - j, y - i

    def sample(a: np.ndarray) -> np.ndarray:
        top = a[i, j] * (1 - fx) + a[i, j + 1] * fx
        bottom = a[i + 1, j] * (1 - fx) + a[i + 1, j + 1] * fx
        return top * (1 - fy) + bottom * fy

    out = np.hypot(sample(u) - detection.texels[:, 0], sample(v) - detection.texels[:, 1])
    return np.where(ok, out, np.nan)


#: Squares per side of the calibration job's board: the largest squares that leave 3 x 3 inner corners
#: (a 4 x 4 marker bit is then 1/32 of the board's side; the detector needs about 3.5 pixels a bit).
BOARD_SQUARES = 4
#: Marker bits across a square: 4 x 4 data bits, a border bit each side, in three quarters of the square.
_BITS_A_SQUARE = 6 / 0.75


def board_name(squares: int = BOARD_SQUARES) -> str:
    """The pattern name of a board in a calibration plan, ``charuco-<squares>``."""
    return f"charuco-{squares}"


def board_squares(name: str) -> int | None:
    """The squares of a board's pattern name, None for any other pattern.

    Examples
    --------
    >>> board_squares("charuco-4"), board_squares("stripe-x-3")
    (4, None)
    """
    prefix, _, count = name.partition("-")
    return int(count) if prefix == "charuco" and count.isdigit() else None


@dataclass(frozen=True)
class BoardCheck:
    """What the calibration job's board says about the camera's view of the backdrop.

    Attributes
    ----------
    squares : int
    pixels_a_bit : float
        Camera pixels across one marker bit (from the backdrop's extent in
        the photographs); NaN where no board was shown.
    detection : CharucoDetection or None
        None where the board was not found (``note`` says why).
    registration_error : ndarray of shape (n,), float64, or None
        Per corner, ``|registration(corner) - corner's exact texel|`` (:func:`cross_check`).
    pose_error : ndarray of shape (m,), float64, or None
        Over the registered backdrop, how far the board's homography (the
        initial pose, no lens distortion) puts each pixel from the
        registration, in texels.
    note : str
        Empty, or what a technician should know (not found, not registered).
    """

    squares: int
    pixels_a_bit: float
    detection: CharucoDetection | None = None
    registration_error: np.ndarray | None = None
    pose_error: np.ndarray | None = None
    note: str = ""

    def lines(self) -> list[str]:
        """The check in words, for the calibration report."""
        seen = f", {self.pixels_a_bit:.1f} camera pixels a marker bit" if np.isfinite(self.pixels_a_bit) else ""
        head = f"ChArUco board ({self.squares} x {self.squares} squares{seen})"
        out = [head + ":"]
        d = self.detection
        if d is not None:
            out.append(f"  {len(d.ids)} of {(self.squares - 1) ** 2} inner corners found; focus {d.focus:.3f} "
                       "(median edge sharpness at the corners: 0.5 as sharp as the pixels, 0.4 / sigma for a blur of sigma pixels)")
        for label, errors in (("the registration at the board's corners", self.registration_error),
                              ("the board's homography against the registration", self.pose_error)):
            if errors is not None and np.isfinite(errors).any():
                e = errors[np.isfinite(errors)]
                out.append(f"  {label}: median {np.median(e):.3f}, p95 {np.percentile(e, 95):.3f}, max {e.max():.3f} texel")
        if self.note:
            out.append(f"  {self.note}")
        return out


def check_board(photo: np.ndarray, backdrop: np.ndarray, resolution: int, *, squares: int = BOARD_SQUARES,
                registration: Registration | None = None) -> BoardCheck:
    """Detect the board in ``photo`` and cross-check it with a registration of the same camera.

    Parameters
    ----------
    photo : (H, W, 3) float
        Linear photograph of the backdrop showing :func:`render_charuco` ``(resolution, squares=squares)``.
    backdrop : (H, W) bool
        The camera pixels that see the backdrop (its size in the photograph
        says how many pixels a marker bit has).
    resolution : int
    squares : int, keyword-only
    registration : Registration, optional
        From the same camera's Gray-code photographs; None skips the cross-checks.

    Returns
    -------
    BoardCheck
        Never raises for a board not found: ``note`` says why, and what to do.
    """
    side = np.sqrt(max(int(np.count_nonzero(backdrop)), 1))
    pixels_a_bit = side / (squares + 1) / _BITS_A_SQUARE
    try:
        detection = detect_charuco(photo, resolution, squares=squares)
    except RegistrationError as exc:
        note = (f"not detected ({exc}); the camera sees a marker bit over {pixels_a_bit:.1f} pixels and the detector "
                "needs about 3.5: a finer camera (or one closer to the backdrop) for the board's initial pose and focus figure")
        return BoardCheck(squares, pixels_a_bit, note=note)
    if registration is None:
        return BoardCheck(squares, pixels_a_bit, detection, note="no registration to cross-check the board with")
    on = registration.valid
    rows, cols = np.nonzero(on)
    points = np.stack([cols, rows], axis=-1).astype(np.float64)[:, None]
    mapped = cv2.perspectiveTransform(points, detection.homography)[:, 0]
    pose = np.hypot(mapped[:, 0] - registration.u[on], mapped[:, 1] - registration.v[on])
    return BoardCheck(squares, pixels_a_bit, detection, cross_check(detection, registration.u, registration.v), pose)
