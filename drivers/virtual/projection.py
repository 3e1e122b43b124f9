"""A posed pinhole camera with lens distortion, in OpenCV's conventions.

The texture-aligned camera of :mod:`drivers.virtual.geometry` frames the
backdrop exactly; a :class:`PinholeCamera` is what a real rig has instead:
any image size, standing off-axis at a distance, with radial and tangential
distortion, so the backdrop is a quadrilateral in the photograph with the
room around it.

Conventions (those of OpenCV, so calibration code can fit them with cv2):

* Camera frame ``(right, down, forward)``: :attr:`PinholeCamera.rotation` has
  those world directions as rows, and a world point ``X`` is at
  ``rotation @ (X - position)`` in it. The world of the rig is left-handed
  as seen from the camera (``y`` up), so ``rotation`` has determinant -1:
  hand cv2 camera-frame points with a zero ``rvec`` and ``tvec``.
* Image coordinates ``(x, y)``: ``x`` along columns, ``y`` along rows, the
  centre of pixel (row ``i``, column ``j``) at ``(j, i)``; the pixel covers
  ``[j - 0.5, j + 0.5) x [i - 0.5, i + 0.5)``. A jitter ``(a, b)`` in
  ``[0, 1)^2`` is the image point ``(j + a - 0.5, i + b - 0.5)``.
* Intrinsics :attr:`PinholeCamera.matrix` ``K`` with square pixels,
  ``fx = fy = (W / 2) / tan(hfov / 2)`` and the principal point at the image
  centre ``((W - 1) / 2, (H - 1) / 2)``; distortion
  :attr:`PinholeCamera.dist_coeffs` ``(k1, k2, p1, p2, k3)`` applied to
  normalised coordinates exactly as ``cv2.projectPoints`` does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.virtual.geometry import BOX_HALF
from drivers.virtual.optics import normalize
from envmatte.errors import SimulationError

#: Fixed-point steps that undo the distortion (OpenCV's scheme); each gains digits for |k1 r^2| << 1.
UNDISTORT_STEPS = 50
#: ... stopping once no coordinate moves by more than this (normalised units, ~1e-10 pixel).
UNDISTORT_TOLERANCE = 1e-13


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera at ``position`` looking at ``look_at``.

    Parameters
    ----------
    shape : (H, W)
        Image size in pixels.
    position, look_at, up : 3 floats
        Pose in the rig's world (see :mod:`drivers.virtual.geometry`); ``up``
        need only not be along the view.
    hfov_deg : float
        Horizontal field of view, edge to edge of the image, undistorted.
    dist_coeffs : 5 floats
        ``(k1, k2, p1, p2, k3)``, OpenCV's order; zeros for none.
    """

    shape: tuple[int, int]
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    hfov_deg: float
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        forward = np.subtract(self.look_at, self.position)
        if not 0.0 < self.hfov_deg < 170.0 or min(self.shape) < 1:
            raise SimulationError(
                f"a camera needs 0 < hfov_deg < 170 and a positive image size, got {self.hfov_deg}, {self.shape}"
            )
        if self.position[2] >= -BOX_HALF or np.linalg.norm(np.cross(forward, self.up)) < 1e-9:
            raise SimulationError(
                f"the camera must stand in front of the monitor box (z < {-BOX_HALF}) with 'up' not along its view; "
                f"got position {self.position}, look_at {self.look_at}, up {self.up}"
            )

    @property
    def rotation(self) -> np.ndarray:
        """World-to-camera matrix: rows are the right, down and forward directions; ``(3, 3) float64``."""
        forward = normalize(np.subtract(self.look_at, self.position, dtype=np.float64)[None])[0]
        right = normalize(np.cross(np.asarray(self.up, dtype=np.float64), forward)[None])[0]
        return np.stack([right, np.cross(right, forward), forward])

    @property
    def focal(self) -> float:
        """``fx = fy`` in pixels."""
        return (self.shape[1] / 2.0) / np.tan(np.radians(self.hfov_deg) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """OpenCV camera matrix ``K``, ``(3, 3) float64``."""
        h, w = self.shape
        f = self.focal
        return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points ``(N, 3)`` in the camera frame ``(N, 3)`` (for ``cv2.projectPoints`` with zero pose)."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.position)) @ self.rotation.T

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Normalised undistorted coordinates ``(N, 2)`` to distorted ones ``(N, 2)``."""
        k1, k2, p1, p2, k3 = self.dist_coeffs
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        return np.stack(
            [
                x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
            ],
            axis=-1,
        )

    def undistort(self, xy: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`distort` by fixed-point iteration; ``(N, 2)`` to ``(N, 2)``."""
        if not any(self.dist_coeffs):
            return xy
        k1, k2, p1, p2, k3 = self.dist_coeffs
        xd, yd = xy[:, 0], xy[:, 1]
        x, y = xd.copy(), yd.copy()
        for _ in range(UNDISTORT_STEPS):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            x_new = (xd - 2.0 * p1 * x * y - p2 * (r2 + 2.0 * x * x)) / radial
            y_new = (yd - p1 * (r2 + 2.0 * y * y) - 2.0 * p2 * x * y) / radial
            step = max(np.abs(x_new - x).max(initial=0.0), np.abs(y_new - y).max(initial=0.0))
            x, y = x_new, y_new
            if step < UNDISTORT_TOLERANCE:
                break
        return np.stack([x, y], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Image coordinates ``(N, 2)`` (see the module notes) of world points ``(N, 3)`` in front of the camera."""
        cam = self.to_camera(points)
        xy = self.distort(cam[:, :2] / cam[:, 2:3])
        k = self.matrix
        return xy * k[0, 0] + k[:2, 2]

    def normalised(self, image_xy: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates ``(N, 2)`` of image points ``(N, 2)``."""
        k = self.matrix
        return self.undistort((np.asarray(image_xy, dtype=np.float64) - k[:2, 2]) / k[0, 0])

    def rays_through(self, image_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays ``(origins, unit directions)``, each ``(N, 3) float64``, through image points ``(N, 2)``."""
        xy = self.normalised(image_xy)
        direction = normalize(np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ self.rotation)
        return np.broadcast_to(np.asarray(self.position, dtype=np.float64), direction.shape).copy(), direction

    def rays(self, pixels: np.ndarray, jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays through jittered points of pixels, as :func:`~drivers.virtual.geometry.camera_rays` gives.

        Parameters
        ----------
        pixels : (P,) int64
            Flat pixel indices ``i * W + j``.
        jitter : (P, S, 2) float64
            Offsets ``(a, b)`` in ``[0, 1)^2``.

        Returns
        -------
        origins, directions : (P * S, 3) float64
            Pixel-major.
        """
        i, j = np.divmod(pixels, self.shape[1])
        x = j[:, None] + jitter[..., 0] - 0.5
        y = i[:, None] + jitter[..., 1] - 0.5
        return self.rays_through(np.stack([x, y], axis=-1).reshape(-1, 2))

    def pixel_grid(self, *, corners: bool = False) -> np.ndarray:
        """Image coordinates of every pixel centre, ``(H, W, 2)``, or of every pixel corner, ``(H + 1, W + 1, 2)``."""
        h, w = self.shape
        shift = 0.5 if corners else 0.0
        ys, xs = np.mgrid[0 : h + corners, 0 : w + corners].astype(np.float64) - shift
        return np.stack([xs, ys], axis=-1)

    def vignetting(self, strength: float) -> np.ndarray:
        """A ``cos^4`` falloff scaled so the image's outer corners lose ``strength``; ``(H, W) float64``.

        ``V = 1 - strength * (1 - cos^4 t) / (1 - cos^4 t_c)``, ``t`` the angle
        of a pixel centre's ray from the optical axis and ``t_c`` that of the
        farthest image corner; 1 everywhere for ``strength = 0``.
        """
        if strength == 0.0:
            return np.ones(self.shape)

        def fall(image_xy: np.ndarray) -> np.ndarray:
            xy = self.normalised(image_xy.reshape(-1, 2))
            return 1.0 - 1.0 / (1.0 + (xy**2).sum(axis=1)) ** 2

        h, w = self.shape
        corner = fall(np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])).max()
        return 1.0 - strength * fall(self.pixel_grid()).reshape(self.shape) / corner
