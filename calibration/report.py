"""A photometric calibration as a technician reads it: a text summary and a PNG of the curves.

A calibration refused (its photographs cannot determine a response) gets a
text report too (:func:`refusal_text`): why, and the clipped shots.

The PNG is drawn with OpenCV (no plotting library): on top the three
channels' recovered responses (stored value -> linear exposure) with their
valid ranges, below the fraction of clipped pixels of every shot, one bar each
(red where more than 1% clipped: a shot to look at if it was meant to be
unclipped). With the calibration's registration of the backdrop, a
``registration.png`` beside it (:mod:`calibration.registration_report`: the
camera's view with the decoded grid, the error map), and the ChArUco board's
cross-check and focus figure (:class:`calibration.charuco.BoardCheck`) in the text.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from calibration.charuco import BoardCheck
from calibration.photometry import apply_table
from calibration.registration import Registration
from calibration.registration_report import registration_image
from calibration.stored import PhotometricCalibration
from envmatte.atomic import atomic_write_text
from envmatte.images import write_png

CHANNEL_COLORS = ((220, 40, 40), (30, 160, 30), (40, 70, 220))  # RGB
FONT = cv2.FONT_HERSHEY_SIMPLEX


def report_text(calibration: PhotometricCalibration, *, board: BoardCheck | None = None) -> str:
    """A plain-text summary: the response, the cross-talk, each face, the clipped shots, the board's check."""
    c = calibration
    lines = [
        f"photometric calibration {c.id}",
        f"made {c.created.isoformat()} for rig profile {c.profile_hash}, base exposure {c.exposure_s:g} s",
        "camera response (stored values):",
    ]
    for name, t in zip("RGB", c.channels):
        lines.append(f"  {name}: black {t.black:.1f}, valid {t.valid[0]:.0f}..{t.valid[1]:.0f}, clip {t.clip:.0f}")
    lines.append("cross-talk (camera channels x monitor primaries R G B):")
    lines += ["  " + name + ": " + " ".join(f"{v:7.4f}" for v in row) for name, row in zip("RGB", c.crosstalk)]
    lines.append("faces (linear light, 1 = the reference face's white):")
    for m in c.monitors:
        fmt = lambda rgb: "(" + ", ".join(f"{v:.3f}" for v in rgb) + ")"  # noqa: E731
        lines.append(
            f"  {m.face}: gamma {m.gamma:.3f}, black {100 * m.black:.2f}% of white, white {fmt(m.white)}, "
            f"stripes {fmt(m.stripes[0])} / {fmt(m.stripes[1])}"
        )
    lines += _clipped_lines(c.clipped)
    if board is not None:
        lines += board.lines()
    return "\n".join(lines) + "\n"


def refusal_text(reason: str, clipped: Mapping[str, float]) -> str:
    """A plain-text report of a calibration that was refused: why, and each shot's clipped fraction.

    Parameters
    ----------
    reason : str
        The refusal (a :class:`~envmatte.errors.CalibrationError`'s message).
    clipped : mapping of shot key to float
        Fraction of clipped pixels per shot, in plan order.

    Examples
    --------
    >>> print(refusal_text("too dark", {"back/grey-0.000@1": 0.0, "back/grey-1.000@1": 0.25}), end="")
    photometric calibration refused: too dark
    clipped pixels: 1 of 2 shots have some
      back/grey-1.000@1: 25.0%
    """
    return f"photometric calibration refused: {reason}\n" + "\n".join(_clipped_lines(clipped)) + "\n"


def _clipped_lines(clipped: Mapping[str, float]) -> list[str]:
    some = {k: v for k, v in clipped.items() if v > 0}
    lines = [f"clipped pixels: {len(some)} of {len(clipped)} shots have some"]
    return lines + [f"  {k}: {100 * v:.1f}%" for k, v in some.items()]


def _frame(image: np.ndarray, box: tuple[int, int, int, int], title: str) -> None:
    x0, y0, x1, y1 = box
    cv2.rectangle(image, (x0, y0), (x1, y1), (0, 0, 0), 1)
    cv2.putText(image, title, (x0 + 4, y0 - 6), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)


def report_image(calibration: PhotometricCalibration, *, width: int = 640, height: int = 480) -> np.ndarray:
    """The response curves and clipped fractions as an image.

    Returns
    -------
    ndarray of shape (height, width, 3), uint8
        RGB, white background.
    """
    image = np.full((height, width, 3), 255, np.uint8)
    split = int(height * 0.68)
    top = (40, 24, width - 12, split - 16)
    x0, y0, x1, y1 = top
    clip = max(t.clip for t in calibration.channels)
    top_linear = max(t.linear[-1] for t in calibration.channels)
    for t, color in zip(calibration.channels, CHANNEL_COLORS):
        z = np.linspace(t.black, t.values[-1], 400)
        px = x0 + z / clip * (x1 - x0)
        py = y1 - apply_table(z, t) / top_linear * (y1 - y0)
        cv2.polylines(image, [np.stack([px, py], 1).round().astype(np.int32)], False, color, 2, cv2.LINE_AA)
        for edge in t.valid:  # ticks at the valid range's ends
            x = int(round(x0 + edge / clip * (x1 - x0)))
            cv2.line(image, (x, y1), (x, y1 - 8), color, 2)
    _frame(image, top, "response: stored value (0..clip) -> linear; ticks: valid range")
    bars = (40, split + 18, width - 12, height - 10)
    bx0, by0, bx1, by1 = bars
    shots = list(calibration.clipped.items())
    step = (bx1 - bx0) / max(len(shots), 1)
    for i, (_, fraction) in enumerate(shots):
        color = (200, 30, 30) if fraction > 0.01 else (90, 90, 90)
        left = int(bx0 + i * step)
        right = max(left, int(bx0 + (i + 1) * step) - 1)
        cv2.rectangle(image, (left, int(by1 - fraction * (by1 - by0))), (right, by1), color, -1)
    _frame(image, bars, "clipped fraction per shot (plan order), 0..100%")
    return image


def write_report(
    calibration: PhotometricCalibration,
    path: str | os.PathLike,
    *,
    board: BoardCheck | None = None,
    registered: tuple[np.ndarray, Registration] | None = None,
) -> tuple[Path, Path]:
    """Write ``path`` (a PNG of :func:`report_image`) and beside it a ``.txt`` of :func:`report_text`.

    Parameters
    ----------
    calibration : PhotometricCalibration
    path : path
    board : BoardCheck, optional
        Its lines go into the text.
    registered : (white, Registration), optional
        The backdrop's linear white photograph and its registration: drawn
        as ``registration.png`` beside ``path``.

    Returns
    -------
    (png, txt) : paths written, atomically
    """
    png = Path(path)
    write_png(png, report_image(calibration))
    txt = atomic_write_text(png.with_suffix(".txt"), report_text(calibration, board=board))
    if registered is not None:
        write_png(png.with_name("registration.png"), registration_image(*registered))
    return png, txt
