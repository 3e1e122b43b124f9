"""Checks that a photograph shows the frame it is filed under, where it should be.

Two checks, both pure functions of linear photographs:

* **identity**, by the frame code in the backdrop monitor's margin
  (:func:`read_code`);
* **alignment** of the backdrop's object photographs, against the reference
  photograph of the same pattern over the pixels the object leaves alone
  (:func:`background_mask`, :func:`disagreement`), beyond the noise
  measured on the backdrop (:func:`backdrop_noise`): a camera or monitor
  knocked by a texel changes every stripe edge there.

Reading the code
----------------
The code's layout is :mod:`extraction.frame_code`: below the pattern region,
on the same screen. Reading needs where each camera pixel's centre lies on
the monitor's plane in the pattern's texels (``u`` columns, ``v`` rows),
beyond the pattern region too: :func:`locate_backdrop` finds it from a
photograph of the white backdrop (the quadrilateral's corners, a
homography; within half a texel of the truth on the realistic virtual
camera, its cells 4 texels or more). A
camera that frames the pattern region exactly (the texture frame) sees no
margin and no code. A cell is read as the mean of the pixels well inside it,
between the two guards; a torn, blurred or badly shifted code reads as
unsure.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from envmatte.errors import FrameMismatch
from envmatte.frame_code import CELLS, cell_size, code_box, decode
from extraction.coverage import noise_level

#: Of each code cell only the middle is read: this fraction of its side is left off at each edge.
INSET = 0.25

#: Standard deviations of the difference of two photographs beyond which a pixel disagrees.
SIGMAS = 5.0

#: Fewer lit row triples than this and the backdrop's noise is not measured on its own.
MIN_MEASURED = 50


def locate_backdrop(white: np.ndarray, resolution: int, *, camera: str = "camera") -> tuple[np.ndarray, np.ndarray]:
    """Texel coordinates of every pixel centre on the backdrop's plane, from a photograph of its white solid.

    The backdrop is the largest bright region; its four corners (the
    texture's ``(0, 0), (N, 0), (N, N), (0, N)``) give a homography, which
    extends past the pattern region onto the monitor's margin. Lens
    distortion bends it by a fraction of a pixel near the corners, well
    inside a code cell's margin of :data:`INSET`.

    Parameters
    ----------
    white : (H, W, 3) float
        A linear photograph of the backdrop showing white (``solid-0``).
    resolution : int
        Texels per side of the patterns.
    camera : str
        For messages.

    Returns
    -------
    u, v : (H, W) float32

    Raises
    ------
    FrameMismatch
        Where no four-cornered bright region is found (the photograph is not
        of the white backdrop).
    """
    grey = np.asarray(white, np.float32).mean(axis=-1)
    lo, hi = np.percentile(grey, (5, 99.5))
    bright = (grey > lo + 0.5 * (hi - lo)).astype(np.uint8)
    contours, _ = cv2.findContours(bright, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    corners = None
    if contours and hi - lo > 0.05:
        hull = cv2.convexHull(max(contours, key=cv2.contourArea))
        quad = cv2.approxPolyDP(hull, 0.02 * cv2.arcLength(hull, True), True).reshape(-1, 2)
        if len(quad) == 4:
            corners = _texture_order(quad.astype(np.float64))
    if corners is None:
        raise FrameMismatch(camera, "the photograph of the white backdrop shows no four-cornered monitor; check the camera sees the whole backdrop")
    n = float(resolution)
    # contour points are pixel centres on the region's edge: its corners lie half a pixel further out
    centre = corners.mean(axis=0)
    out = corners + 0.5 * np.sign(corners - centre)
    h_matrix = cv2.getPerspectiveTransform(out.astype(np.float32), np.float32([[0, 0], [n, 0], [n, n], [0, n]]))
    rows, cols = grey.shape
    ys, xs = np.mgrid[:rows, :cols].astype(np.float32)
    uv = cv2.perspectiveTransform(np.stack([xs, ys], axis=-1).reshape(-1, 1, 2), h_matrix).reshape(rows, cols, 2)
    return uv[..., 0], uv[..., 1]


def _texture_order(quad: np.ndarray) -> np.ndarray:
    """Four image points as top left, top right, bottom right, bottom left."""
    s, d = quad.sum(axis=1), quad[:, 0] - quad[:, 1]
    return quad[[np.argmin(s), np.argmax(d), np.argmax(s), np.argmin(d)]]


@dataclass(frozen=True)
class CodeReading:
    """What a photograph's code says.

    Attributes
    ----------
    value : int or None
        The frame's value, or None where the code cannot be read surely.
    contrast : float
        White guard minus black guard, linear units.
    why : str
        Empty for a sure read; else what made it unsure.
    """

    value: int | None
    contrast: float
    why: str = ""


def read_code(photo: np.ndarray, u: np.ndarray, v: np.ndarray, resolution: int, *, min_contrast: float = 0.05) -> CodeReading:
    """Read the code of a linear photograph.

    Parameters
    ----------
    photo : (H, W, 3) float
        Linear camera values.
    u, v : (H, W) float
        Texel coordinates of each pixel's centre on the backdrop monitor's
        plane, beyond the pattern region too (NaN where unknown).
    resolution : int
        Texels per side of the backdrop's patterns.
    min_contrast : float
        Guards closer than this mean the code is not on screen.

    Returns
    -------
    CodeReading
    """
    c = cell_size(resolution)
    r0, r1, _, _ = code_box(resolution)
    inset = INSET * c
    grey = np.asarray(photo, np.float32).mean(axis=-1)
    inside_rows = (v >= r0 + inset) & (v < r1 - inset)
    means = np.empty(CELLS, np.float64)
    for k in range(CELLS):
        cell = inside_rows & (u >= k * c + inset) & (u < (k + 1) * c - inset)
        if not cell.any():
            return CodeReading(None, 0.0, f"the camera sees no pixel inside code cell {k}")
        means[k] = grey[cell].mean()
    contrast = float(means[0] - means[1])
    if contrast < min_contrast:
        return CodeReading(None, contrast, f"no frame code on screen (guard contrast {contrast:.3f})")
    value, why = decode(means)
    return CodeReading(value, contrast, why)


def backdrop_noise(white: np.ndarray, black: np.ndarray) -> float:
    """The camera noise on the lit backdrop, from its reference photographs of the two solids.

    The noise of the photographs the alignment check compares: measured, as
    :func:`~extraction.coverage.noise_level` does, by second differences
    along rows, but only where three neighbours all see the lit monitor, on
    the white solid (shot noise makes it the noisiest level), and in the
    noisiest channel. Over a whole camera-frame photograph the median is
    the dark room's, which is quieter: on a 64 x 48 camera the backdrop's
    noise is half as large again.

    Parameters
    ----------
    white, black : (H, W, 3) float
        Linear reference photographs of ``solid-0`` and ``solid-1``.

    Returns
    -------
    float
        Standard deviation of one photograph's noise; that of the whole
        photograph where too little of the backdrop is lit to measure it.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> black = np.zeros((60, 80, 3)); white = black.copy(); white[10:50, 20:60] = 0.9
    >>> noisy = white + rng.normal(0, 0.001, white.shape); noisy[10:50, 20:60] += rng.normal(0, 0.01, (40, 40, 3))
    >>> round(backdrop_noise(noisy, black), 3), round(noise_level(noisy), 3)
    (0.01, 0.002)
    """
    white = np.asarray(white, np.float64)
    lit = _lit(white, black)
    triples = lit[:, :-2] & lit[:, 1:-1] & lit[:, 2:]
    if triples.sum() < MIN_MEASURED:
        return noise_level(white)
    d = np.diff(white, n=2, axis=1)[triples]
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return float(np.max(mad) * 1.4826 / np.sqrt(6.0))


def _lit(white: np.ndarray, black: np.ndarray) -> np.ndarray:
    """Pixels that see the lit monitor: brighter in white than in black by half the backdrop's usual contrast."""
    contrast = (np.asarray(white, np.float64) - np.asarray(black, np.float64)).max(axis=-1)
    return contrast > 0.5 * np.percentile(contrast, 99)


def background_mask(
    objects: tuple[np.ndarray, np.ndarray], references: tuple[np.ndarray, np.ndarray], *, threshold: float, margin: int = 2
) -> np.ndarray:
    """Backdrop pixels that the object leaves alone, from the two solids.

    Only pixels that see the lit monitor count: the room around it shows
    the same in every pattern and so says nothing about alignment.

    Parameters
    ----------
    objects, references : pairs of (H, W, 3) float
        The object and reference photographs of ``solid-0`` and ``solid-1``.
    threshold : float
        Differences up to this are noise (the coverage threshold).
    margin : int
        Pixels this close to a difference are left out too (blurred edges).

    Returns
    -------
    (H, W) bool
    """
    differs = np.zeros(objects[0].shape[:2], bool)
    for obj, ref in zip(objects, references):
        differs |= np.any(np.abs(np.asarray(obj) - np.asarray(ref)) > threshold, axis=-1)
    size = 2 * margin + 1
    grown = cv2.dilate(differs.astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    return ~grown & _lit(*references)


@dataclass(frozen=True)
class Alignment:
    """How an object photograph of the backdrop compares with its reference.

    Attributes
    ----------
    disagreeing : int
        Pixels of the mask where the two differ beyond the noise.
    pixels : int
        Pixels in the mask.
    """

    disagreeing: int
    pixels: int

    @property
    def fraction(self) -> float:
        """Disagreeing pixels as a fraction of the mask (0 for an empty mask)."""
        return self.disagreeing / self.pixels if self.pixels else 0.0


def disagreement(photo: np.ndarray, reference: np.ndarray, mask: np.ndarray, *, noise: float, floor: float = 0.0) -> Alignment:
    """Where ``photo`` and ``reference`` differ by more than their noise allows, over ``mask``.

    A pixel disagrees where any channel of the difference exceeds
    :data:`SIGMAS` times its standard deviation (``sqrt(2) * noise``: both
    photographs are noisy), and ``floor``. For Gaussian noise that is about
    two pixels in a million (three channels), so an aligned photograph of a
    few hundred backdrop pixels shows none; a photograph shifted by a
    texel disagrees along every stripe edge.

    Parameters
    ----------
    photo, reference : (H, W, 3) float
        An object photograph of the backdrop and the reference photograph of
        the same pattern.
    mask : (H, W) bool
        From :func:`background_mask`.
    noise : float
        One photograph's noise on the backdrop (:func:`backdrop_noise`).
    floor : float
        Differences up to this always agree (the coverage threshold's floor).

    Returns
    -------
    Alignment
    """
    threshold = max(floor, SIGMAS * np.sqrt(2.0) * noise)
    differs = np.any(np.abs(np.asarray(photo)[mask] - np.asarray(reference)[mask]) > threshold, axis=-1)
    return Alignment(int(differs.sum()), int(mask.sum()))
