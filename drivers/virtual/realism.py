"""The imperfections of a real rig, each a setting with an off value.

A :class:`Realism` holds a :class:`CameraModel` (pose, lens distortion,
vignetting, response, noise, cross-talk) and a :class:`MonitorModel` per
face (tilt, curvature, photometry). Every field's default is its *off*
value, so ``Realism()`` is the ideal rig: an on-axis pinhole that frames the
backdrop exactly as the texture-aligned camera of
:mod:`drivers.virtual.geometry` does, with ideal monitors and a linear,
noiseless sensor. :data:`PRESETS` ``["realistic"]`` turns every imperfection
on at plausible strengths; :meth:`Realism.without` switches named ones off
again, so a test can measure what each one costs.

Units: the monitor box is 1 wide (see the geometry contract); radiance is
linear with 1 the white of an ideal monitor; sensor noise is in full-scale
units of linear exposure.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from drivers.virtual.geometry import BOX_HALF, CAMERA_DISTANCE, FACES, MonitorShape
from drivers.virtual.projection import PinholeCamera
from drivers.virtual.sensor import RealisticSensor, SensorModel, ToneCurve

Vec3 = tuple[float, float, float]
Matrix3 = tuple[Vec3, Vec3, Vec3]
IDENTITY: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
#: Horizontal field of view of the on-axis camera that frames the backdrop exactly.
FRAMING_HFOV_DEG = float(np.degrees(2.0 * np.arctan(BOX_HALF / (CAMERA_DISTANCE + BOX_HALF))))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    def without(self, *names: str) -> "_Model":
        """A copy with the named fields switched off (back to their defaults).

        Raises
        ------
        KeyError
            For a name that is not a field.
        """
        unknown = [n for n in names if n not in type(self).model_fields]
        if unknown:
            raise KeyError(f"{type(self).__name__} has no setting {', '.join(unknown)}")
        return self.model_copy(update={n: type(self).model_fields[n].get_default() for n in names})


class CameraModel(_Model):
    """The camera: where it stands, its lens and its sensor.

    Pose and lens: ``position``, ``look_at``, ``up``, ``hfov_deg`` (off: on
    axis at ``(0, 0, -CAMERA_DISTANCE)`` framing the backdrop), OpenCV
    distortion ``k1``, ``k2``, ``k3`` (radial) and ``p1``, ``p2``
    (tangential), all 0 off. Sensor: ``vignetting`` (fraction lost at the
    image corners, ``cos^4`` shaped, 0 off), ``toe``, ``shoulder``,
    ``response_gamma``, ``black_level`` (the :class:`ToneCurve`, linear off),
    ``shot_noise`` (variance per unit signal), ``read_noise`` (standard
    deviation), ``crosstalk`` (radiance RGB to camera channels, identity off).
    """

    position: Vec3 = (0.0, 0.0, -CAMERA_DISTANCE)
    look_at: Vec3 = (0.0, 0.0, BOX_HALF)
    up: Vec3 = (0.0, 1.0, 0.0)
    hfov_deg: float = Field(FRAMING_HFOV_DEG, gt=0, lt=170)
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    vignetting: float = Field(0.0, ge=0, lt=1)
    toe: float = Field(0.0, ge=0)
    shoulder: float = Field(0.0, ge=0)
    response_gamma: float = Field(1.0, gt=0)
    black_level: float = Field(0.0, ge=0, lt=1)
    shot_noise: float = Field(0.0, ge=0)
    read_noise: float = Field(0.0, ge=0)
    crosstalk: Matrix3 = IDENTITY

    @property
    def dist_coeffs(self) -> tuple[float, float, float, float, float]:
        """``(k1, k2, p1, p2, k3)``, OpenCV's order."""
        return (self.k1, self.k2, self.p1, self.p2, self.k3)

    @property
    def curve(self) -> ToneCurve:
        """The true camera response."""
        return ToneCurve(self.toe, self.shoulder, self.response_gamma, self.black_level)

    def pinhole(self, shape: tuple[int, int]) -> PinholeCamera:
        """The camera's geometry for an ``(H, W)`` image."""
        return PinholeCamera(tuple(shape), self.position, self.look_at, self.up, self.hfov_deg, self.dist_coeffs)

    def sensor(
        self, shape: tuple[int, int], *, bit_depth: int = 16, exposure: float = 1.0, seed: int = 0
    ) -> RealisticSensor:
        """The camera's sensor for an ``(H, W)`` image (see :class:`RealisticSensor`)."""
        vignetting = self.pinhole(shape).vignetting(self.vignetting) if self.vignetting else None
        model = SensorModel(vignetting, self.crosstalk, self.shot_noise, self.read_noise, self.curve)
        return RealisticSensor(model, bit_depth=bit_depth, exposure=exposure, seed=seed)


class MonitorModel(_Model):
    """One monitor: its shape and its photometry.

    ``tilt_deg`` and ``sagitta`` as :class:`~drivers.virtual.geometry.MonitorShape`.
    A display value ``d`` in ``[0, 1]`` emits linear RGB
    ``black + primaries @ d**gamma`` (the columns of ``primaries`` are the
    emitted RGB of the red, green and blue primaries at full drive); off:
    ``gamma = 1``, ``black = 0``, identity primaries, so emission equals the
    displayed value as in the contract.
    """

    tilt_deg: tuple[float, float] = (0.0, 0.0)
    sagitta: float = Field(0.0, ge=-0.1, le=0.1)
    gamma: float = Field(1.0, gt=0)
    black: float = Field(0.0, ge=0)
    primaries: Matrix3 = IDENTITY

    @property
    def shape(self) -> MonitorShape:
        return MonitorShape(tuple(self.tilt_deg), self.sagitta)

    def emit(self, display: np.ndarray) -> np.ndarray:
        """Emitted linear RGB of displayed values.

        Parameters
        ----------
        display : (..., 3) float
            Display values in ``[0, 1]``.

        Returns
        -------
        (..., 3) float32

        Examples
        --------
        >>> MonitorModel(black=0.01, gamma=2.0).emit(np.array([[0.5, 0.0, 1.0]])).astype(float).round(4).tolist()
        [[0.26, 0.01, 1.01]]
        """
        d = np.clip(np.asarray(display, dtype=np.float64), 0.0, 1.0) ** self.gamma
        return (self.black + d @ np.asarray(self.primaries).T).astype(np.float32)


class Realism(_Model):
    """A camera model and the monitors' models (a face left out is an ideal monitor)."""

    camera: CameraModel = CameraModel()
    monitors: dict[str, MonitorModel] = {}

    @field_validator("monitors")
    @classmethod
    def _known_faces(cls, value: dict[str, MonitorModel]) -> dict[str, MonitorModel]:
        unknown = sorted(set(value) - set(FACES))
        if unknown:
            raise ValueError(f"no monitor {', '.join(unknown)}; the faces are {', '.join(FACES)}")
        return value

    def monitor(self, face: str) -> MonitorModel:
        """The model of one face (ideal if not given)."""
        return self.monitors.get(face, MonitorModel())

    @property
    def shapes(self) -> dict[str, MonitorShape]:
        """Tilt and curvature per face, for :func:`~drivers.virtual.geometry.hit_monitors`."""
        return {face: self.monitor(face).shape for face in FACES}

    def without(self, *names: str) -> "Realism":
        """A copy with the named camera and monitor settings off, e.g. ``without("k1", "gamma")``.

        Raises
        ------
        KeyError
            For a name that is a setting of neither model.
        """
        unknown = [n for n in names if n not in CameraModel.model_fields and n not in MonitorModel.model_fields]
        if unknown:
            raise KeyError(f"no imperfection {', '.join(unknown)}")
        camera = self.camera.without(*(n for n in names if n in CameraModel.model_fields))
        screen = [n for n in names if n in MonitorModel.model_fields]
        return Realism(camera=camera, monitors={f: m.without(*screen) for f, m in self.monitors.items()})

    def updated(self, overrides: Mapping[str, Any]) -> "Realism":
        """A copy with nested overrides, e.g. ``{"camera": {"k1": 0}, "monitors": {"back": {"gamma": 2}}}``.

        Raises
        ------
        pydantic.ValidationError
            For an unknown key or a bad value, naming it.
        """
        return Realism.model_validate(_merge(self.model_dump(), overrides))


def _merge(base: dict, overrides: Mapping[str, Any]) -> dict:
    out = dict(base)
    for key, value in overrides.items():
        out[key] = _merge(out[key], value) if isinstance(value, Mapping) and isinstance(out.get(key), dict) else value
    return out


#: Named rigs: ``"ideal"`` (everything off) and ``"realistic"`` (everything on).
PRESETS: dict[str, Realism] = {
    "ideal": Realism(),
    "realistic": Realism(
        camera=CameraModel(
            # 3.4 from the backdrop (a 0.5 m monitor seen from 1.7 m), 14 degrees off axis,
            # up and to the right but within the box's width, so no side monitor hides the backdrop.
            position=(0.4, 0.75, -2.9),
            hfov_deg=28.0,
            k1=-0.1,
            k2=0.02,
            p1=0.001,
            p2=-0.0005,
            vignetting=0.3,
            toe=0.03,
            shoulder=1.0,
            response_gamma=2.2,
            black_level=0.02,
            shot_noise=5e-5,
            read_noise=0.002,
            crosstalk=((0.84, 0.10, 0.06), (0.07, 0.86, 0.07), (0.05, 0.12, 0.83)),
        ),
        # Monitor whites about 0.85 of the ideal's, so a white backdrop does not clip the sensor.
        monitors={
            "back": MonitorModel(
                tilt_deg=(1.5, -1.0),
                sagitta=0.005,
                gamma=2.2,
                black=0.02,
                primaries=((0.807, 0.025, 0.017), (0.034, 0.79, 0.025), (0.009, 0.034, 0.807)),
            ),
            "left": MonitorModel(
                tilt_deg=(-1.0, 1.5),
                sagitta=0.004,
                gamma=2.0,
                black=0.01,
                primaries=((0.738, 0.049, 0.008), (0.025, 0.795, 0.041), (0.016, 0.016, 0.746)),
            ),
            "right": MonitorModel(
                tilt_deg=(1.2, 0.8),
                sagitta=-0.005,
                gamma=2.4,
                black=0.03,
                primaries=((0.862, 0.018, 0.035), (0.044, 0.783, 0.018), (0.0, 0.053, 0.871)),
            ),
        },
    ),
}
