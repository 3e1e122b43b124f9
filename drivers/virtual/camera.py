"""The virtual camera: linear radiance in, quantised noisy pixel values out."""

from __future__ import annotations

import numpy as np

from envmatte.errors import SimulationError

#: The virtual sensor's encoding gamma where a rig sets none: the one default of this camera, the
#: virtual camera device, the PTP emulator's scene and `rigctl simulate`.
DEFAULT_GAMMA = 1.0


class VirtualCamera:
    """A camera with read noise, a gamma response and an integer sensor.

    A capture stores ::

        value = round(clip(exposure * radiance + noise, 0, 1) ** (1 / gamma) * white)

    with ``noise`` Gaussian of standard deviation ``noise`` (in linear units,
    drawn afresh per capture) and ``white = 2**bit_depth - 1``. Its inverse,
    ``linear = (value / white) ** gamma``, is published as :attr:`response`.

    Parameters
    ----------
    noise : float
        Standard deviation of the additive read noise, non-negative.
    gamma : float
        Encoding gamma, positive (1 is linear).
    bit_depth : int
        Bits per stored value, 1 to 16.
    exposure : float
        Linear gain before clipping, positive.
    seed : int
        Seeds the noise: a new camera with the same seed repeats its captures.
    """

    def __init__(
        self,
        noise: float = 0.002,
        gamma: float = DEFAULT_GAMMA,
        bit_depth: int = 16,
        exposure: float = 1.0,
        seed: int = 0,
    ) -> None:
        if noise < 0.0 or gamma <= 0.0 or exposure <= 0.0 or not 1 <= bit_depth <= 16:
            raise SimulationError(
                "a virtual camera needs noise >= 0, gamma > 0, exposure > 0 and 1 <= bit_depth <= 16; "
                f"got noise={noise}, gamma={gamma}, exposure={exposure}, bit_depth={bit_depth}"
            )
        self.noise = float(noise)
        self.gamma = float(gamma)
        self.bit_depth = int(bit_depth)
        self.exposure = float(exposure)
        self._rng = np.random.default_rng(seed)

    @property
    def white(self) -> int:
        """The stored value of full scale, ``2**bit_depth - 1``."""
        return 2**self.bit_depth - 1

    @property
    def response(self) -> dict:
        """How to linearise a stored value: ``linear = (value / white) ** gamma``."""
        return {"kind": "gamma", "gamma": self.gamma, "white": self.white}

    def capture(self, radiance: np.ndarray, *, rng: np.random.Generator | None = None) -> np.ndarray:
        """Expose the sensor to a linear radiance image.

        Parameters
        ----------
        radiance : (H, W, 3) float
            Linear scene radiance at each pixel.
        rng : numpy.random.Generator, optional
            Draws this exposure's noise; the camera's own sequence if omitted.

        Returns
        -------
        (H, W, 3) uint16
        """
        signal = self.exposure * np.asarray(radiance, dtype=np.float64)
        if self.noise > 0.0:
            signal = signal + (rng or self._rng).normal(0.0, self.noise, signal.shape)
        encoded = np.clip(signal, 0.0, 1.0) ** (1.0 / self.gamma)
        return np.rint(encoded * self.white).astype(np.uint16)
