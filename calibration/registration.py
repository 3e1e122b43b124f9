"""Registration: which point of the backdrop's texture each camera pixel sees.

A camera sees the backdrop monitor in perspective, through a distorting lens,
with the room around it. :func:`register` turns the reference (object absent)
Gray-code photographs of the backdrop into a dense map from camera pixels to
texel coordinates:

1. :mod:`calibration.decode` decodes every pixel to a sub-texel position,
   using only the stripe levels the camera resolves;
2. a geometric model, a pinhole camera with OpenCV's lens distortion
   (``k1, k2, p1, p2[, k3]``) looking at a plane, is fitted robustly with
   ``cv2.findHomography`` (USAC MAGSAC) then ``cv2.calibrateCamera`` on the
   decoded correspondences;
3. since a real monitor is a little curved and its pixels are not the model,
   the dense map is the model plus a smoothed residual (a normalised Gaussian
   convolution of ``decoded - model`` weighted by each decode's confidence).
   Decodes far from that local map are outliers: flagged, counted, named,
   and replaced by the map.

The result, a :class:`Registration`, also holds each pixel's footprint: the
axis-aligned box of the pixel's square mapped into the texture (from the
map's Jacobian), in texture fractions ``(l, r, t, b)`` as the matte's
rectangles are, so the compositor can use it for the directly seen backdrop.
:func:`identity` is the registration of photographs already in the texture
frame (session format version 1), so downstream code has one path.

File format: a zip of ``.npy`` arrays (``u``, ``v``, ``valid``, ``error``,
``footprint``, ``outliers``) and ``meta.json`` (``{"format":
"envmatte-registration", "version": 1, "shape": [H, W], "resolution": N,
"levels": {"x": [...], "y": [...]}, "model": {...}}``), no pickle, written
atomically; :meth:`Registration.load` refuses damaged or oversized files
before it decompresses anything (:mod:`envmatte.npyzip`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.decode import (
    backdrop_mask,
    decode_axis,
    estimate_noise,
    resolved_bits,
    stripe_colours,
    stripe_fractions,
)
from envmatte.errors import RegistrationError, RegistrationFormatError
from envmatte.npyzip import NpyZipFormat, read_npy_zip, write_npy_zip
from extraction.patterns import FIRST_SOLID, SECOND_SOLID, PatternSequence

FORMAT = "envmatte-registration"
VERSION = 1
#: Default cap on a registration's arrays in memory: 30 bytes a pixel, so about 70 megapixels.
MAX_BYTES = 2 << 30
MAX_SIDE = 1 << 16
_ARRAYS = {"u": np.float32, "v": np.float32, "valid": np.bool_, "error": np.float32,
           "footprint": np.float32, "outliers": np.bool_}  # fmt: skip
_UNDISTORT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)


@dataclass(frozen=True)
class Registration:
    """A dense map from camera pixels to one face's texture.

    Attributes
    ----------
    u, v : ndarray of shape (H, W), float32
        Texel column and row of each camera pixel's centre (texel ``c``
        covers ``[c, c + 1)``); NaN where not ``valid``.
    valid : ndarray of shape (H, W), bool
        Pixels whose centre lies on the backdrop.
    error : ndarray of shape (H, W), float32
        ``|decoded - model|`` in texels: how far each pixel's own decode lies
        from the geometric model (NaN where nothing was decoded).
    footprint : ndarray of shape (H, W, 4), float32
        ``(l, r, t, b)`` in texture fractions: the axis-aligned box of the
        pixel's square mapped into the texture; zeros where not ``valid``.
    outliers : ndarray of shape (H, W), bool
        Decodes rejected as wrong; the map there comes from their neighbours.
    resolution : int
        Texels per side of the face's texture.
    levels : dict
        ``{"x": bits, "y": bits}``: the Gray bits decoded per axis.
    model : dict
        The geometric model's parameters (JSON-able), see :class:`PlanarModel`.
    """

    u: np.ndarray
    v: np.ndarray
    valid: np.ndarray
    error: np.ndarray
    footprint: np.ndarray
    outliers: np.ndarray
    resolution: int
    levels: dict = field(default_factory=dict)
    model: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        problems = _check_arrays({k: getattr(self, k) for k in _ARRAYS})
        if problems:
            raise RegistrationError("inconsistent registration: " + "; ".join(problems))

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` of the camera image."""
        return self.valid.shape

    @property
    def outlier_count(self) -> int:
        return int(self.outliers.sum())

    def outlier_summary(self, *, limit: int = 5) -> str:
        """The outliers in words: how many, and the first few ``(row, column)``."""
        rows, cols = np.nonzero(self.outliers)
        if rows.size == 0:
            return "no outliers"
        where = ", ".join(f"({r}, {c})" for r, c in zip(rows[:limit], cols[:limit]))
        more = f" and {rows.size - limit} more" if rows.size > limit else ""
        return f"{rows.size} outlier pixel(s) at (row, column) {where}{more}"

    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically to ``path`` (conventionally ``*.zip``)."""
        header = {"format": FORMAT, "version": VERSION, "shape": list(self.shape),
                  "resolution": self.resolution, "levels": self.levels, "model": self.model}  # fmt: skip
        return write_npy_zip(path, header, {name: getattr(self, name) for name in _ARRAYS})

    @classmethod
    def load(cls, path: str | os.PathLike, *, max_bytes: int = MAX_BYTES) -> "Registration":
        """Read a file written by :meth:`save`, refusing anything damaged.

        Parameters
        ----------
        path : path
            The registration file (a regular file).
        max_bytes : int, keyword-only
            Largest total size of the arrays to load (default 2 GiB).

        Raises
        ------
        RegistrationFormatError
            If the file is missing, not a regular file, truncated, fails a
            CRC, is of another format or version, declares more than
            ``max_bytes`` or members that disagree with its ``meta.json``, or
            holds arrays of the wrong shape, dtype or range.
        """
        header, arrays = read_npy_zip(path, _FILE, max_bytes=max_bytes)
        problems = _check_arrays(arrays)
        if problems:
            raise RegistrationFormatError(f"registration {Path(path)} is inconsistent: " + "; ".join(problems))
        levels = {axis: tuple(bits) for axis, bits in header["levels"].items()}
        return cls(**arrays, resolution=header["resolution"], levels=levels, model=header["model"])


def _check_header(header: dict, where: str) -> None:
    """Refuse a malformed shape, resolution, levels or model."""
    shape = header.get("shape")
    if not (isinstance(shape, list) and len(shape) == 2 and all(type(n) is int and 1 <= n <= MAX_SIDE for n in shape)):
        raise RegistrationFormatError(f"{where}: meta.json 'shape' must be [H, W], each 1 to {MAX_SIDE}")
    if type(header.get("resolution")) is not int or not 2 <= header["resolution"] <= MAX_SIDE:
        raise RegistrationFormatError(f"{where}: meta.json 'resolution' must be an integer from 2 to {MAX_SIDE}")
    levels = header.get("levels")
    if not isinstance(levels, dict) or not all(
        axis in ("x", "y") and isinstance(bits, list) and all(type(b) is int for b in bits) for axis, bits in levels.items()
    ):
        raise RegistrationFormatError(f"{where}: meta.json 'levels' must map x and y to lists of Gray bits")
    if not isinstance(header.get("model"), dict):
        raise RegistrationFormatError(f"{where}: meta.json 'model' must be an object")


def _declare(header: dict) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    h, w = header["shape"]
    return {name: ((h, w, 4) if name == "footprint" else (h, w), np.dtype(dtype)) for name, dtype in _ARRAYS.items()}


_FILE = NpyZipFormat(
    kind="registration", format=FORMAT, versions=(VERSION,), required=tuple(_ARRAYS), optional=(),
    error=RegistrationFormatError, redo="register the face again from its reference photographs",
    limit="Registration.load(max_bytes=...)", check=_check_header, declare=_declare,
)  # fmt: skip


def _check_arrays(arrays: dict[str, np.ndarray]) -> list[str]:
    """Problems with shapes, dtypes and values, as messages (empty if none)."""
    valid = arrays["valid"]
    if valid.ndim != 2:
        return [f"valid must be (H, W), got shape {valid.shape}"]
    problems = []
    for name, dtype in _ARRAYS.items():
        a = arrays[name]
        want = valid.shape + ((4,) if name == "footprint" else ())
        if a.shape != want:
            problems.append(f"{name} has shape {a.shape}, expected {want}")
        elif a.dtype != dtype:
            problems.append(f"{name} has dtype {a.dtype}, expected {np.dtype(dtype)}")
    if problems:
        return problems
    on = np.isfinite(arrays["u"]) & np.isfinite(arrays["v"])
    if np.any(on != valid):
        problems.append("u and v must be finite exactly where valid")
    box = arrays["footprint"]
    if not np.all(np.isfinite(box)) or box.min(initial=0) < 0 or box.max(initial=0) > 1:
        problems.append("footprints lie outside the unit square")
    elif np.any(box[..., 1] < box[..., 0]) or np.any(box[..., 3] < box[..., 2]):
        problems.append("some footprints have r < l or b < t")
    return problems


@dataclass(frozen=True)
class PlanarModel:
    """A pinhole camera with OpenCV lens distortion looking at the texture plane.

    The plane holds texel coordinates ``(u, v, 0)``; ``rvec, tvec`` put it in
    the camera's frame; ``camera_matrix`` and ``distortion``
    (``k1, k2, p1, p2, k3``) are OpenCV's. Principal point fixed at the
    image's centre and square pixels: one view of a plane fixes no more.
    """

    camera_matrix: np.ndarray
    distortion: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    rms_px: float

    def to_texture(self, points: np.ndarray) -> np.ndarray:
        """Texel coordinates ``(u, v)`` seen by camera points ``(x, y)``, shape (n, 2)."""
        ideal = cv2.undistortPoints(
            np.ascontiguousarray(points, np.float64).reshape(-1, 1, 2), self.camera_matrix, self.distortion,
            criteria=_UNDISTORT,
        ).reshape(-1, 2)
        rot = cv2.Rodrigues(self.rvec)[0]
        plane = np.column_stack([rot[:, 0], rot[:, 1], self.tvec.ravel()])
        uvw = np.column_stack([ideal, np.ones(len(ideal))]) @ np.linalg.inv(plane).T
        return uvw[:, :2] / uvw[:, 2:]

    def to_camera(self, texels: np.ndarray) -> np.ndarray:
        """Camera points ``(x, y)`` that see texel coordinates ``(u, v)``, shape (n, 2)."""
        obj = np.column_stack([np.asarray(texels, np.float64).reshape(-1, 2), np.zeros(len(texels))])
        return cv2.projectPoints(obj, self.rvec, self.tvec, self.camera_matrix, self.distortion)[0].reshape(-1, 2)

    def dense(self, shape: tuple[int, int], *, step: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """``u, v`` of every pixel centre of an ``(H, W)`` image, float32.

        Evaluated every ``step`` pixels and interpolated bicubically: the map is
        smooth at that scale, so this loses nothing measurable.
        """
        h, w = shape
        # nodes one step before the image to two past it: every pixel has four cubic taps
        ys = np.arange(-step, h + 3 * step, step, dtype=np.float64)
        xs = np.arange(-step, w + 3 * step, step, dtype=np.float64)
        gx, gy = np.meshgrid(xs, ys)
        uv = self.to_texture(np.column_stack([gx.ravel(), gy.ravel()])).reshape(len(ys), len(xs), 2)
        uv = _cubic(_cubic(uv.astype(np.float32), w, step, axis=1), h, step, axis=0)
        return uv[..., 0], uv[..., 1]

    def to_dict(self) -> dict:
        return {"kind": "pinhole-plane", "camera_matrix": self.camera_matrix.tolist(),
                "distortion": self.distortion.ravel().tolist(), "rvec": self.rvec.ravel().tolist(),
                "tvec": self.tvec.ravel().tolist(), "rms_px": self.rms_px}  # fmt: skip

    @classmethod
    def from_dict(cls, data: Mapping) -> "PlanarModel":
        try:
            return cls(
                camera_matrix=np.array(data["camera_matrix"], np.float64).reshape(3, 3),
                distortion=np.array(data["distortion"], np.float64).ravel(),
                rvec=np.array(data["rvec"], np.float64).reshape(3, 1),
                tvec=np.array(data["tvec"], np.float64).reshape(3, 1),
                rms_px=float(data["rms_px"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise RegistrationError(f"not a planar camera model: {exc!r}") from exc


def fit_model(
    camera: np.ndarray,
    texels: np.ndarray,
    image_size: tuple[int, int],
    *,
    k3: bool = False,
    gross_texels: float = 4.0,
    resolution: int,
) -> tuple[PlanarModel, np.ndarray]:
    """Fit a :class:`PlanarModel` robustly to point correspondences.

    Parameters
    ----------
    camera : ndarray of shape (n, 2)
        Camera points ``(x, y)``.
    texels : ndarray of shape (n, 2)
        The texel coordinates ``(u, v)`` they decoded to.
    image_size : (W, H)
    k3 : bool, keyword-only
        Fit the third radial coefficient too (wide-angle lenses).
    gross_texels : float, keyword-only
        Residuals beyond this many texels (or beyond six times the median
        residual) are outliers of the fit.
    resolution : int, keyword-only
        Texels per side; the initial homography's threshold is a sixteenth.

    Returns
    -------
    model : PlanarModel
    inliers : ndarray of shape (n,), bool
    """
    if len(camera) < 12:
        raise RegistrationError(
            f"only {len(camera)} camera pixels decoded to the backdrop; check that the camera sees the "
            "backdrop monitor and that the solid photographs differ"
        )
    camera = np.asarray(camera, np.float32)
    texels = np.asarray(texels, np.float32)
    threshold = max(gross_texels, resolution / 16)
    _, inliers = cv2.findHomography(camera, texels, cv2.USAC_MAGSAC, threshold, maxIters=2000, confidence=0.999)
    if inliers is None or inliers.sum() < 12:
        raise RegistrationError("no homography fits the decoded backdrop; check the stripe photographs")
    inliers = inliers.ravel().astype(bool)
    w, h = image_size
    f = float(max(w, h))
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
    flags |= 0 if k3 else cv2.CALIB_FIX_K3
    obj = np.column_stack([texels, np.zeros(len(texels), np.float32)])
    for _ in range(3):
        guess = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
        try:
            rms, matrix, dist, rvecs, tvecs = cv2.calibrateCamera(
                [obj[inliers].reshape(-1, 1, 3)], [camera[inliers].reshape(-1, 1, 2)], (w, h), guess, np.zeros(5),
                flags=flags, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12),
            )
        except cv2.error as exc:
            raise RegistrationError(f"the camera model does not fit the decoded backdrop ({exc.err})") from exc
        model = PlanarModel(matrix, dist.ravel(), rvecs[0], tvecs[0], float(rms))
        residual = np.linalg.norm(model.to_texture(camera) - texels, axis=1)
        keep = residual < max(gross_texels, 6.0 * float(np.median(residual[inliers])))
        if np.array_equal(keep, inliers):
            break
        inliers = keep
    return model, inliers


def _cubic(nodes: np.ndarray, size: int, step: int, *, axis: int) -> np.ndarray:
    """Catmull-Rom interpolation along ``axis`` from nodes at ``-step, 0, step, ...`` to ``0 .. size - 1``."""
    p = (np.arange(size) + step) / step
    i = np.floor(p).astype(np.intp)
    t = (p - i).astype(np.float32).reshape((-1,) + (1,) * (nodes.ndim - 1 - axis))
    weights = ((-t**3 + 2 * t**2 - t) / 2, (3 * t**3 - 5 * t**2 + 2) / 2, (-3 * t**3 + 4 * t**2 + t) / 2, (t**3 - t**2) / 2)
    return sum(wk * np.take(nodes, i + k - 1, axis=axis) for k, wk in enumerate(weights))


def register(
    photos: Mapping[str, np.ndarray],
    sequence: PatternSequence,
    *,
    smoothing: float = 3.0,
    outlier_texels: float = 1.0,
    min_stripe_px: float = 2.0,
    k3: bool = False,
    max_points: int = 8_000,
    blur: float = 0.0,
) -> Registration:
    """Register camera photographs of the backdrop to its texture.

    Parameters
    ----------
    photos : mapping of pattern name to ndarray of shape (H, W, 3), float32
        Linear reference photographs (object absent) of every pattern of
        ``sequence``, as :func:`calibration.photometry.linearize` returns them.
    sequence : PatternSequence
        What the backdrop showed.
    smoothing : float, keyword-only
        Standard deviation, in camera pixels, of the Gaussian that smooths
        the residual between the decodes and the model.
    outlier_texels : float, keyword-only
        A decode farther than this (or than four of its own standard errors)
        from the locally corrected map is an outlier.
    min_stripe_px : float, keyword-only
        Narrowest stripe, in camera pixels, that is decoded.
    k3 : bool, keyword-only
        Fit the third radial distortion coefficient too.
    max_points : int, keyword-only
        Correspondences, spread evenly over the backdrop, for the model fit.
    blur : float, keyword-only
        The lens's blur, a Gaussian's sigma in camera pixels: it widens the
        footprint that locates stripe edges inside pixels (the ChArUco focus
        figure of :func:`calibration.charuco.detect_charuco` falls as it
        grows).

    Returns
    -------
    Registration

    Raises
    ------
    RegistrationError
        If a photograph is missing or misshapen, or too little of the
        backdrop is seen to fit a model.
    """
    white = np.asarray(photos.get(FIRST_SOLID, np.empty(0)), np.float32)
    black = np.asarray(photos.get(SECOND_SOLID, np.empty(0)), np.float32)
    if white.ndim != 3 or white.shape != black.shape:
        raise RegistrationError("the reference photographs solid-0 and solid-1 are missing or of different shapes")
    shape = white.shape[:2]
    noise = estimate_noise(black)
    mask = backdrop_mask(white, black, noise=noise)
    # pixels at the monitor's border mix it with the room: decoded but not fitted
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    colours = stripe_colours(photos, sequence, mask)
    fraction_noise = noise / np.maximum(colours.contrast, 1e-6)
    n = sequence.resolution

    # a first model, from the coarse levels of a few pixels, gives each pixel's footprint
    picks = _spread(inner, max_points // 4)
    extent = n / np.sqrt(max(int(mask.sum()), 1))
    guess = (np.full(len(picks[0]), extent / 2), np.full(len(picks[0]), extent / 2))
    bits = {axis: resolved_bits(sequence, extent, min_stripe_px=2 * min_stripe_px) for axis in ("x", "y")}
    coarse = _decode(photos, sequence, colours, bits, {"x": guess, "y": guess}, fraction_noise[picks], index=picks)
    texels = np.column_stack([d.position for d in coarse])
    model, _ = fit_model(_camera_points(picks), texels, shape[::-1], k3=k3, resolution=n)
    planar = model.dense(shape)
    levels = {
        axis: resolved_bits(sequence, float(np.percentile(sum(spread)[inner], 95)), min_stripe_px=min_stripe_px)
        for axis, spread in _spreads(*planar).items()
    }
    spread = _spreads(*planar, blur=blur)

    # every pixel to sub-texel, the model fitted to them, then corrected locally
    x, y = _decode(photos, sequence, colours, levels, spread, fraction_noise)
    picks = _spread(inner, max_points)
    texels = np.column_stack([x.position[picks], y.position[picks]])
    model, _ = fit_model(_camera_points(picks), texels, shape[::-1], k3=k3, resolution=n)
    observed = np.stack([x.position, y.position])
    variance = np.stack([x.variance, y.variance])
    planar = np.stack(model.dense(shape))
    residual = observed - planar
    local, outliers = _local_correction(residual, variance, inner, smoothing=smoothing, outlier_texels=outlier_texels)
    u, v = planar + local
    valid = mask & (u >= 0) & (u < n) & (v >= 0) & (v < n)
    return Registration(
        u=np.where(valid, u, np.nan).astype(np.float32),
        v=np.where(valid, v, np.nan).astype(np.float32),
        valid=valid,
        error=np.where(mask, np.hypot(*residual), np.nan).astype(np.float32),
        footprint=_footprint(u, v, valid, n),
        outliers=outliers,
        resolution=n,
        levels={axis: tuple(int(b) for b in bits) for axis, bits in levels.items()},
        model=model.to_dict(),
    )


def _local_correction(
    residual: np.ndarray, variance: np.ndarray, inner: np.ndarray, *, smoothing: float, outlier_texels: float
) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed residual field (2, H, W) and the outliers (H, W) among the ``inner`` decodes.

    Gross misfits to the model are left out first; then a decode farther from
    the model plus the smoothed residual than ``outlier_texels`` (or four
    times its standard error combined with the decodes' typical scatter) is
    an outlier, and the field is smoothed again without the outliers.
    """
    error = np.hypot(*residual)
    gross = ~inner | ~(error < max(4.0 * outlier_texels, 6.0 * float(np.median(error[inner]))))
    off = np.hypot(*(residual - _smooth(residual, variance, gross, smoothing)))
    # the decodes' own scatter about the field (lens blur widens it beyond the noise)
    scatter = 1.4826 * float(np.median(off[~gross])) if np.any(~gross) else 0.0
    limit = np.maximum(outlier_texels, 4.0 * np.sqrt(variance.sum(axis=0) + scatter**2))
    outliers = inner & (gross | ~(off <= limit))
    return _smooth(residual, variance, ~inner | outliers, smoothing), outliers


def _spread(mask: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of at most about ``count`` pixels of ``mask`` on a regular grid."""
    stride = max(1, int(np.ceil(np.sqrt(mask.sum() / max(count, 1)))))
    sub = np.zeros_like(mask)
    sub[::stride, ::stride] = True
    return np.nonzero(mask & sub)


def _camera_points(picks: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Camera points ``(x, y)`` of pixels ``(rows, columns)``, shape (n, 2)."""
    return np.column_stack([picks[1], picks[0]]).astype(np.float64)


def _decode(photos, sequence, colours, levels, spread, fraction_noise, *, index=None) -> list:
    """Per axis of ``levels`` its :class:`~calibration.decode.AxisDecoding` (of the pixels ``index`` only if given)."""
    out = []
    for axis, bits in levels.items():
        fraction = stripe_fractions(photos, sequence, colours, bits, axis, index=index)
        mask = colours.contrast > 0 if index is None else colours.contrast[index] > 0
        out.append(decode_axis(fraction, bits, mask, spread[axis], resolution=sequence.resolution,
                               fraction_noise=fraction_noise))  # fmt: skip
    return out


def _spreads(u: np.ndarray, v: np.ndarray, *, blur: float = 0.0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per axis ``(|d/dx|, |d/dy|)`` of a map: texels a pixel spans per camera column and row.

    A lens blur of ``blur`` pixels (a Gaussian's sigma) widens the larger of
    the two by a uniform spread of the same variance, ``sqrt(12) blur`` pixels.
    """
    uy, ux = np.gradient(u)
    vy, vx = np.gradient(v)
    out = {}
    for axis, (dx, dy) in (("x", (ux, uy)), ("y", (vx, vy))):
        dx, dy = np.abs(dx), np.abs(dy)
        if blur:
            widened = np.hypot(np.maximum(dx, dy), np.sqrt(12) * blur * np.hypot(dx, dy))
            dx, dy = widened, np.minimum(dx, dy)
        out[axis] = (dx, dy)
    return out


def _smooth(residual: np.ndarray, variance: np.ndarray, skip: np.ndarray, sigma: float) -> np.ndarray:
    """Normalised Gaussian convolution of each residual component, weighted by 1 / variance."""
    out = np.empty_like(residual)
    for k in range(2):
        weight = np.where(skip | ~np.isfinite(residual[k]), 0.0, 1.0 / variance[k]).astype(np.float32)
        value = np.where(weight > 0, residual[k], 0.0).astype(np.float32)
        num = cv2.GaussianBlur(weight * value, (0, 0), sigma)
        den = cv2.GaussianBlur(weight, (0, 0), sigma)
        # far from any decode the correction fades to zero: the model alone
        floor = 1e-3 * float(np.max(den, initial=0.0))
        out[k] = num / (den + floor)
    return out


def _footprint(u: np.ndarray, v: np.ndarray, valid: np.ndarray, resolution: int) -> np.ndarray:
    """``(l, r, t, b)`` of each pixel's square mapped by the map's Jacobian, texture fractions."""
    spread = _spreads(u, v)
    half_u = 0.5 * (spread["x"][0] + spread["x"][1])
    half_v = 0.5 * (spread["y"][0] + spread["y"][1])
    box = np.stack([u - half_u, u + half_u, v - half_v, v + half_v], axis=-1) / resolution
    box = np.clip(box, 0.0, 1.0)
    return np.where(valid[..., None], box, 0.0).astype(np.float32)


def identity(shape: tuple[int, int], resolution: int) -> Registration:
    """The registration of photographs already in the texture frame.

    Pixel ``(i, j)`` of an ``(H, W)`` photograph shows the backdrop cell
    ``[j/W, (j+1)/W) x [i/H, (i+1)/H)`` (session format version 1).

    Examples
    --------
    >>> reg = identity((2, 4), 8)
    >>> reg.u[0].tolist(), reg.footprint[1, 0].tolist()
    ([1.0, 3.0, 5.0, 7.0], [0.0, 0.25, 0.5, 1.0])
    """
    h, w = shape
    if h < 1 or w < 1 or resolution < 2:
        raise RegistrationError(f"identity registration needs a positive shape and resolution >= 2, got {shape}, {resolution}")
    cols = np.arange(w, dtype=np.float64)[None, :].repeat(h, 0)
    rows = np.arange(h, dtype=np.float64)[:, None].repeat(w, 1)
    footprint = np.stack([cols / w, (cols + 1) / w, rows / h, (rows + 1) / h], axis=-1).astype(np.float32)
    return Registration(
        u=((cols + 0.5) * resolution / w).astype(np.float32),
        v=((rows + 0.5) * resolution / h).astype(np.float32),
        valid=np.ones(shape, bool),
        error=np.zeros(shape, np.float32),
        footprint=footprint,
        outliers=np.zeros(shape, bool),
        resolution=int(resolution),
        levels={},
        model={"kind": "identity"},
    )
