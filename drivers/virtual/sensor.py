"""A sensor like a real camera's: vignetting, cross-talk, noise and a filmic response.

:class:`~drivers.virtual.camera.VirtualCamera` is the ideal sensor (a power
law and read noise). :class:`RealisticSensor` is the same interface with
every imperfection of a real one, each published exactly so calibration
tests can compare what they fit with the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.virtual.camera import VirtualCamera
from envmatte.errors import SimulationError


@dataclass(frozen=True)
class ToneCurve:
    """A smooth monotone camera response with a toe, a shoulder, a black level and clipping.

    For linear exposure ``x`` (1 is full scale) the stored fraction is ::

        c = clip(x, 0, 1)
        f = (1 + toe) c**2 / (c + toe)                  # toe: slope 0 at black
        g = (1 + shoulder) f / (1 + shoulder f)         # shoulder: rolls off the highlights
        E = black + (1 - black) g ** (1 / gamma)

    Each stage maps [0, 1] onto itself and is strictly increasing; ``toe = 0``,
    ``shoulder = 0``, ``gamma = 1`` and ``black = 0`` are each the identity,
    so all four off is linear. :meth:`inverse` is exact (closed form).

    Examples
    --------
    >>> curve = ToneCurve(toe=0.05, shoulder=1.5, gamma=2.2, black=0.02)
    >>> x = np.array([0.0, 0.01, 0.2, 1.0])
    >>> bool(np.allclose(curve.inverse(curve.forward(x)), x))
    True
    """

    toe: float = 0.0
    shoulder: float = 0.0
    gamma: float = 1.0
    black: float = 0.0

    def __post_init__(self) -> None:
        if self.toe < 0.0 or self.shoulder < 0.0 or self.gamma <= 0.0 or not 0.0 <= self.black < 1.0:
            raise SimulationError(
                "a tone curve needs toe >= 0, shoulder >= 0, gamma > 0 and 0 <= black < 1; "
                f"got {self.toe}, {self.shoulder}, {self.gamma}, {self.black}"
            )

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Stored fraction ``E`` in ``[black, 1]`` of linear exposure ``x`` (any shape, float64 out)."""
        c = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        if self.toe > 0.0:
            c = (1.0 + self.toe) * c * c / (c + self.toe)
        g = (1.0 + self.shoulder) * c / (1.0 + self.shoulder * c)
        return self.black + (1.0 - self.black) * g ** (1.0 / self.gamma)

    def inverse(self, e: np.ndarray) -> np.ndarray:
        """Linear exposure in ``[0, 1]`` of stored fractions (below ``black``: 0; above 1: 1)."""
        z = np.clip((np.asarray(e, dtype=np.float64) - self.black) / (1.0 - self.black), 0.0, 1.0) ** self.gamma
        f = z / (1.0 + self.shoulder - self.shoulder * z)
        if self.toe == 0.0:
            return f
        # (1 + toe) c^2 - f c - f toe = 0, the positive root.
        return (f + np.sqrt(f * f + 4.0 * (1.0 + self.toe) * self.toe * f)) / (2.0 * (1.0 + self.toe))


@dataclass(frozen=True, eq=False)
class SensorModel:
    """Everything between radiance at the lens and a stored value, each with an off value.

    Attributes
    ----------
    vignetting : (H, W) float64 or None
        Relative illumination of each pixel (None: 1 everywhere).
    crosstalk : (3, 3) float
        Camera channels ``= crosstalk @ radiance RGB`` (identity: off).
    shot_noise : float
        Signal-dependent noise: variance ``shot_noise * signal`` in full-scale
        units (``1 / full well`` in electrons; Gaussian approximation of
        Poisson). 0 is off.
    read_noise : float
        Standard deviation of signal-independent noise, full-scale units
        (the sensor's ``noise``). 0 is off.
    curve : ToneCurve
        The response.
    """

    vignetting: np.ndarray | None = None
    crosstalk: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    shot_noise: float = 0.0
    read_noise: float = 0.0
    curve: ToneCurve = ToneCurve()


class RealisticSensor(VirtualCamera):
    """A sensor with the imperfections of :class:`SensorModel`; a ``VirtualCamera`` in every other way.

    A capture stores ::

        s = exposure * crosstalk @ (vignetting * radiance)
        x = s + sqrt(shot_noise * max(s, 0)) n1 + read_noise n2      (n1, n2 standard normal)
        value = round(curve.forward(x) * white)

    with ``white = 2**bit_depth - 1``. Its :attr:`response` is the nominal
    one a camera driver publishes, ``{"kind": "gamma", "gamma":
    curve.gamma, "white": white}``: the truth only with the toe, shoulder
    and black level off. The truth is :attr:`curve` (``value / white =
    curve.forward(x)``), which photometric calibration has to find.

    Parameters
    ----------
    model : SensorModel
    bit_depth : int
        Bits per stored value, 1 to 16.
    exposure : float
        Linear gain before the noise, positive.
    seed : int
        Seeds the noise.
    """

    def __init__(self, model: SensorModel, *, bit_depth: int = 16, exposure: float = 1.0, seed: int = 0) -> None:
        if model.shot_noise < 0.0:
            raise SimulationError(f"a realistic sensor needs shot_noise >= 0, got {model.shot_noise}")
        super().__init__(
            noise=model.read_noise, gamma=model.curve.gamma, bit_depth=bit_depth, exposure=exposure, seed=seed
        )
        self.model = model

    @property
    def curve(self) -> ToneCurve:
        """The true response."""
        return self.model.curve

    @property
    def crosstalk(self) -> np.ndarray:
        """The true cross-talk, radiance RGB to camera channels, ``(3, 3) float64``."""
        return np.asarray(self.model.crosstalk, dtype=np.float64)

    def linear(self, radiance: np.ndarray) -> np.ndarray:
        """The noiseless exposure ``s`` of a radiance image, ``(H, W, 3) float64``."""
        signal = np.asarray(radiance, dtype=np.float64)
        if self.model.vignetting is not None:
            signal = signal * self.model.vignetting[..., None]
        return self.exposure * signal @ self.crosstalk.T

    def capture(self, radiance: np.ndarray, *, rng: np.random.Generator | None = None) -> np.ndarray:
        """Expose the sensor to a linear radiance image.

        Parameters
        ----------
        radiance : (H, W, 3) float
        rng : numpy.random.Generator, optional
            Draws this exposure's noise; the sensor's own sequence if omitted.

        Returns
        -------
        (H, W, 3) uint16
        """
        signal = self.linear(radiance)
        gen = rng or self._rng
        if self.model.shot_noise > 0.0:
            spread = np.sqrt(self.model.shot_noise * np.maximum(signal, 0.0))
            signal = signal + spread * gen.standard_normal(signal.shape)
        if self.noise > 0.0:
            signal = signal + gen.normal(0.0, self.noise, signal.shape)
        return np.rint(self.model.curve.forward(signal) * self.white).astype(np.uint16)
