"""The ground truth of the photometric tests: a camera and monitors from stated physics.

Camera: exposure ``X`` (1.0 = saturation) gains shot noise (a full well of
``full_well`` electrons at saturation), passes Hable's filmic curve (a toe
and a shoulder, normalised to reach 1 at ``X = 1`` and hard-clipped above),
is offset by a black level, gains read noise and is quantised to 16 bits.
(``response`` may be another curve: :func:`srgb`; ``full = 255`` stores 8
bits.) Its channels see an ideal RGB through a cross-talk matrix.

Monitors: each primary emits ``brightness * (black + (1 - black) * d**gamma)``
for a drive ``d`` in [0, 1]; each monitor's primaries are its own mix of the
ideal RGB; the camera sees them through a radial vignetting ``1 - 0.35 r**2``,
over the whole frame or (``framed``) over a centred square with the dark room
around it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from calibration.photometry import apply_table
from calibration.plan import calibration_plan

#: Hable's filmic curve (Uncharted 2) and the white point it is normalised at.
A, B, C, D, E, F, WHITE_POINT = 0.15, 0.50, 0.10, 0.20, 0.02, 0.30, 11.2


def _hable(x):
    return (x * (A * x + C * B) + D * E) / (x * (A * x + B) + D * F) - E / F


def curve(x: np.ndarray) -> np.ndarray:
    """Normalised filmic response: 0 at 0, 1 at ``x = 1``, held at 1 above."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return _hable(x * WHITE_POINT) / _hable(WHITE_POINT)


def srgb(x: np.ndarray) -> np.ndarray:
    """The sRGB encoding (IEC 61966-2-1), held at 1 above ``x = 1``."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


@dataclass(frozen=True)
class Camera:
    black: float = 2048.0
    full: float = 65535.0
    full_well: float = 30000.0
    read_noise: float = 6.0  # codes
    response: Callable[[np.ndarray], np.ndarray] = curve
    crosstalk: np.ndarray = field(
        default_factory=lambda: np.array([[0.86, 0.11, 0.03], [0.07, 0.84, 0.09], [0.02, 0.12, 0.86]])
    )

    def store(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Exposure ``(..., 3)`` -> stored uint16 values, with noise."""
        x = x + np.sqrt(np.clip(x, 0, None) / self.full_well) * rng.standard_normal(x.shape)
        z = self.black + (self.full - self.black) * self.response(x) + self.read_noise * rng.standard_normal(x.shape)
        return np.clip(np.rint(z), 0, self.full).astype(np.uint8 if self.full == 255 else np.uint16)

    def true_inverse(self, z: np.ndarray) -> np.ndarray:
        """Stored value -> exposure, the exact inverse of the noiseless response."""
        grid = np.linspace(0.0, 1.0, 200001)
        level = (np.asarray(z, np.float64) - self.black) / (self.full - self.black)
        return np.interp(level, self.response(grid), grid)


@dataclass(frozen=True)
class Monitor:
    gamma: float
    black: float
    brightness: float
    primaries: np.ndarray  # (3, 3): column p is primary p in the ideal RGB

    def light(self, drive) -> np.ndarray:
        """Linear light of each primary for a drive ``(..., 3)``."""
        d = np.clip(np.asarray(drive, dtype=np.float64), 0.0, 1.0)
        return self.brightness * (self.black + (1.0 - self.black) * d**self.gamma)


def mix(a: float) -> np.ndarray:
    """Primaries that leak ``a`` of each into its neighbours (a monitor's own gamut)."""
    return np.array([[1 - a, a / 2, 0.0], [a, 1 - a, a], [0.0, a / 2, 1 - a]])


MONITORS = {
    "back": Monitor(gamma=2.2, black=0.004, brightness=1.0, primaries=mix(0.02)),
    "left": Monitor(gamma=2.4, black=0.010, brightness=0.8, primaries=mix(0.06)),
    "right": Monitor(gamma=1.9, black=0.002, brightness=1.1, primaries=mix(0.0)),
}


@dataclass(frozen=True)
class Rig:
    camera: Camera = Camera()
    monitors: dict = field(default_factory=lambda: dict(MONITORS))
    size: int = 64
    #: Exposure of the back monitor's white at the centre for 1 s.
    gain: float = 30.0
    #: Side in pixels of the centred square that sees the monitor (None: the whole frame) ...
    framed: int | None = None
    #: ... and the exposure for 1 s of the room around it.
    room: float = 0.3

    @property
    def face(self) -> np.ndarray:
        """(H, W) bool: the pixels that see the monitor."""
        inside = np.ones((self.size, self.size), bool)
        if self.framed is not None:
            lo = (self.size - self.framed) // 2
            inside[:] = False
            inside[lo:lo + self.framed, lo:lo + self.framed] = True
        return inside

    @property
    def vignetting(self) -> np.ndarray:
        r = np.linspace(-1, 1, self.size)
        return 1.0 - 0.35 * (r[None, :] ** 2 + r[:, None] ** 2) / 2

    def channels(self, face: str) -> np.ndarray:
        """(3, 3): camera channel exposure per unit of each of the face's primaries."""
        return self.camera.crosstalk @ self.monitors[face].primaries

    def exposure(self, face: str, drive, exposure_s: float) -> np.ndarray:
        """(H, W, 3) true camera exposure of a face showing ``drive`` (an RGB or an (H, W, 3) image)."""
        light = np.broadcast_to(self.monitors[face].light(drive), (self.size, self.size, 3))
        x = self.gain * exposure_s * self.vignetting[..., None] * (light @ self.channels(face).T)
        return np.where(self.face[..., None], x, self.room * exposure_s * self.vignetting[..., None])

    def photograph(self, face, drive, exposure_s, rng) -> np.ndarray:
        return self.camera.store(self.exposure(face, drive, exposure_s), rng)

    def unit(self, base_s: float) -> float:
        """Light of the back face's white minus black per primary, averaged over the face, at ``base_s``."""
        back = self.monitors["back"]
        return self.gain * base_s * self.vignetting[self.face].mean() * back.brightness * (1 - back.black)

    def true_crosstalk(self) -> np.ndarray:
        """Back primaries -> camera channels, each row scaled to sum to 1 (white balanced)."""
        m = self.channels("back")
        return m / m.sum(axis=1, keepdims=True)

    def true_unmixed(self, face: str, drive, exposure_s: float, base_s: float) -> np.ndarray:
        """What a calibration at ``base_s`` should turn a photograph into: light in the back
        monitor's primaries, 1 = the back face's white-minus-black averaged over the face."""
        x = self.exposure(face, drive, exposure_s)
        return x @ np.linalg.inv(self.channels("back")).T / self.unit(base_s)

    def calibration_photos(self, base_s: float, seed: int) -> dict:
        """Every shot of the calibration plan of this rig's faces, photographed."""
        rng = np.random.default_rng(seed)
        plan = calibration_plan(list(self.monitors), exposure_s=base_s)
        return {shot: self.photograph(shot.face, shot.level, shot.exposure_s, rng) for shot in plan}

    def response_error(self, table, channel: int, base_s: float) -> dict[str, float]:
        """A table against the truth over its valid range, in fractions of saturation:
        ``relative`` the largest relative error above 1% of saturation, ``toe`` the largest
        absolute error below, ``psnr_db`` over a uniform ramp of stored values."""
        z = np.linspace(*table.valid, 5000)
        exposure = self.camera.true_inverse(z)
        # the calibration's units: the back face's white minus black at base_s is 1 in every channel
        got = apply_table(z, table) * self.unit(base_s) * self.channels("back").sum(axis=1)[channel]
        bright = exposure > 0.01
        return {
            "relative": float(np.abs(got[bright] / exposure[bright] - 1).max()),
            "toe": float(np.abs(got - exposure)[~bright].max(initial=0.0)),
            "psnr_db": float(10 * np.log10(1.0 / np.mean((got - exposure) ** 2))),
        }
