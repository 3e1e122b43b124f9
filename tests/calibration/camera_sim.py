"""A physical test camera photographing the backdrop monitor's patterns.

Independent of the code under test: a pinhole camera (OpenCV's pixel and
distortion conventions, inverted here by fixed-point iteration in numpy) at
the origin looks along +z at a square monitor, tilted and optionally curved
(a sag ``curvature * s²`` along its width). Each camera pixel averages
``supersample²`` rays over its square (a box filter), sees the monitor's
texels where rays hit it and a dark room elsewhere; the camera adds
vignetting, a per-pixel colour gain, crosstalk between its channels and the
monitor's, and noise. The ground truth is the texel coordinate where the ray
through each pixel's centre meets the monitor.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from extraction.patterns import PatternSequence


@dataclass(frozen=True)
class PhysicalCamera:
    width: int = 160
    height: int = 120
    focal: float = 230.0  # pixels
    distortion: tuple[float, float, float, float, float] = (-0.15, 0.05, 0.001, -0.0008, 0.0)
    monitor: float = 1.0  # side, metres
    centre: tuple[float, float, float] = (0.03, -0.02, 2.2)
    tilt: tuple[float, float, float] = (0.10, -0.14, 0.03)  # rotation vector, radians
    curvature: float = 0.0  # sag per metre² along the monitor's width
    supersample: int = 4
    vignetting: float = 0.35  # light lost at the image's corners
    gain_jitter: float = 0.04
    crosstalk: float = 0.05
    black_level: float = 0.004
    room: float = 0.03
    noise: float = 0.002
    blur: float = 0.0  # lens blur, a Gaussian's sigma in pixels
    seed: int = 0

    def _hits(self, x: np.ndarray, y: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
        """Texel coordinates (u, v) where rays through camera points (x, y) meet the monitor."""
        cx, cy = (self.width - 1) / 2, (self.height - 1) / 2
        xd, yd = (x - cx) / self.focal, (y - cy) / self.focal
        k1, k2, p1, p2, k3 = self.distortion
        xu, yu = xd.copy(), yd.copy()
        for _ in range(60):
            r2 = xu * xu + yu * yu
            radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
            dx = 2 * p1 * xu * yu + p2 * (r2 + 2 * xu * xu)
            dy = p1 * (r2 + 2 * yu * yu) + 2 * p2 * xu * yu
            nx, ny = (xd - dx) / radial, (yd - dy) / radial
            moved = max(np.abs(nx - xu).max(), np.abs(ny - yu).max())
            xu, yu = nx, ny
            if moved < 1e-13:
                break
        r2 = xu * xu + yu * yu
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3
        back = xu * radial + 2 * p1 * xu * yu + p2 * (r2 + 2 * xu * xu) - xd
        assert np.abs(back).max() < 1e-10, "the distortion does not invert; use a milder lens"
        rot = cv2.Rodrigues(np.array(self.tilt, np.float64))[0]
        e1, e2, n = rot[:, 0], rot[:, 1], rot[:, 2]
        c = np.array(self.centre)
        d = np.stack([xu, yu, np.ones_like(xu)], axis=-1)
        dn = d @ n
        lam = (c @ n) / dn
        for _ in range(8):
            s = lam * (d @ e1) - c @ e1
            lam = (c @ n + self.curvature * s * s) / dn
        s = lam * (d @ e1) - c @ e1
        t = lam * (d @ e2) - c @ e2
        return (s / self.monitor + 0.5) * resolution, (t / self.monitor + 0.5) * resolution

    def truth(self, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ``u, v`` (H, W) of each pixel centre, and where it lies on the monitor."""
        y, x = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        u, v = self._hits(x, y, resolution)
        inside = (u >= 0) & (u < resolution) & (v >= 0) & (v < resolution)
        return u, v, inside

    def photograph(self, sequence: PatternSequence) -> dict[str, np.ndarray]:
        """Linear float32 (H, W, 3) photographs of every pattern, by name."""
        n, ss = sequence.resolution, self.supersample
        offsets = (np.arange(ss) + 0.5) / ss - 0.5
        ys = (np.arange(self.height)[:, None] + offsets[None, :]).ravel()
        xs = (np.arange(self.width)[:, None] + offsets[None, :]).ravel()
        x, y = np.meshgrid(xs, ys)
        u, v = self._hits(x, y, n)
        inside = (u >= 0) & (u < n) & (v >= 0) & (v < n)
        # per camera pixel its ss² samples' texel index, n where the sample misses the monitor
        def samples(t: np.ndarray) -> np.ndarray:
            t = np.where(inside, np.clip(np.floor(t), 0, n - 1), n).astype(np.intp)
            return t.reshape(self.height, ss, self.width, ss).transpose(0, 2, 1, 3).reshape(self.height, self.width, -1)

        index = {"x": samples(u), "y": samples(v)}
        coverage = (index["x"] < n).mean(axis=2)[..., None]
        rng = np.random.default_rng(self.seed)
        py, px = np.mgrid[0 : self.height, 0 : self.width]
        r2 = ((px - self.width / 2) ** 2 + (py - self.height / 2) ** 2) / ((self.width / 2) ** 2 + (self.height / 2) ** 2)
        vignette = (1 - self.vignetting * r2)[..., None]
        gain = vignette * (1 + self.gain_jitter * rng.standard_normal((self.height, self.width, 3)))
        mix = np.full((3, 3), self.crosstalk) + np.eye(3) * (1 - 3 * self.crosstalk)
        room = vignette * self.room * (1 + 0.5 * np.sin(px / 7.0) * np.cos(py / 11.0))[..., None] * (1 - coverage)
        gain, room = gain.astype(np.float32), room.astype(np.float32)
        photos = {}
        for pattern in sequence:
            table = np.zeros((n + 1, 3), np.float32)
            table[:n] = (sequence.profile(pattern) + self.black_level) @ mix.T
            shown = table[index[pattern.axis or "x"]].mean(axis=2)
            light = room + gain * shown
            if self.blur:
                light = cv2.GaussianBlur(light, (0, 0), self.blur)
            sigma = np.sqrt(self.noise**2 + 2e-5 * light)
            photos[pattern.name] = light + sigma * rng.standard_normal(light.shape, dtype=np.float32)
        return photos
