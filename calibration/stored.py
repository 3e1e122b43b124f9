"""The stored result of a photometric calibration, as JSON.

A :class:`PhotometricCalibration` holds the camera's inverse response (one
:class:`~calibration.photometry.ChannelTable` per channel), its cross-talk
matrix and, per face, the monitor's gamma, black level and the linear colours
of the patterns' stripes. It is made for one rig profile (its hash) and ages:
:meth:`PhotometricCalibration.check_for` refuses one made for another profile
and warns about an old one.

Files are written atomically and read strictly: unknown keys, NaN or
infinite numbers, non-monotone tables and damaged JSON are refused with the
file and field named.
"""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Literal, Optional
from uuid import UUID, uuid4

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from calibration.photometry import ChannelTable, Row3, TableResponse
from envmatte.atomic import atomic_write_text
from envmatte.errors import CalibrationError, FileFormatError

FORMAT = "envmatte-photometric-calibration"

Matrix3 = tuple[Row3, Row3, Row3]


class MonitorCalibration(BaseModel):
    """One face's monitor, as photographed through the calibrated camera.

    Light is in the un-mixed units of :func:`calibration.calibrate.linearize_with`:
    the reference face's primaries, 1 = its white minus black at the
    calibration's exposure. The grey ramp fits
    ``light(v) = white_level * (black + (1 - black) * v ** gamma)``.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    face: str = Field(min_length=1)
    gamma: float = Field(gt=0)
    black: float = Field(description="light at drive 0 as a fraction of the light at drive 1")
    levels: list[float] = Field(min_length=3, description="grey ramp drives")
    light: list[float] = Field(min_length=3, description="mean light of each ramp step (mean of the three channels)")
    white: Row3 = Field(description="un-mixed linear colour of the face's white")
    primaries: Matrix3 = Field(
        description="column p: the light of the face's primary p at full drive (its share of black included), "
        "in the reference primaries; the reference face's is the identity"
    )
    stripe_levels: tuple[Row3, Row3] = Field(description="drive colours of the two stripes (magenta, green)")
    stripes: tuple[Row3, Row3] = Field(description="un-mixed linear colours of the two stripes")


class PhotometricCalibration(BaseModel):
    """A camera and its monitors, calibrated for one rig profile."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    format: Literal["envmatte-photometric-calibration"] = FORMAT
    version: Literal[1] = 1
    id: UUID = Field(default_factory=uuid4)
    created: datetime = Field(default_factory=lambda: datetime.now(timezone.utc))
    profile_hash: str = Field(min_length=1, description="hash of the rig profile it was made for")
    exposure_s: float = Field(gt=0, description="the base exposure its units refer to")
    channels: tuple[ChannelTable, ChannelTable, ChannelTable]
    crosstalk: Matrix3 = Field(description="reference monitor primaries -> camera channels (columns = primaries)")
    monitors: list[MonitorCalibration] = Field(min_length=1, description="the reference face first")
    clipped: dict[str, float] = Field(default_factory=dict, description="fraction of clipped pixels per shot key")

    @field_validator("created")
    @classmethod
    def _utc(cls, value: datetime) -> datetime:
        if value.tzinfo is None:
            raise ValueError("must carry a time zone (ISO 8601 with +00:00 or Z)")
        return value.astimezone(timezone.utc)

    @field_validator("crosstalk")
    @classmethod
    def _invertible(cls, value: Matrix3) -> Matrix3:
        if np.linalg.cond(np.asarray(value)) > 1e4:
            raise ValueError("is singular or nearly so; the primaries' photographs cannot be un-mixed")
        return value

    @property
    def unmix(self) -> np.ndarray:
        """(3, 3) float64: camera channels -> reference primaries, the inverse of ``crosstalk``."""
        return np.linalg.inv(np.asarray(self.crosstalk, dtype=np.float64))

    def response(self) -> TableResponse:
        """The response a session manifest names to be linearised with this calibration."""
        return TableResponse(
            channels=self.channels, unmix=tuple(map(tuple, self.unmix.tolist())), calibration=str(self.id)
        )

    def check_for(
        self, profile_hash: str, *, now: datetime | None = None, max_age_days: float = 30.0
    ) -> Optional[str]:
        """Refuse a calibration of another rig; a warning if it is old, else None.

        Raises
        ------
        CalibrationError
            If it was made for another profile.
        """
        if profile_hash != self.profile_hash:
            raise CalibrationError(
                f"calibration {self.id} was made for rig profile {self.profile_hash}, not {profile_hash}; "
                "the monitors or the camera changed since: run the photometric calibration again"
            )
        age = (now or datetime.now(timezone.utc)) - self.created
        days = age.total_seconds() / 86400.0
        if days > max_age_days:
            return (
                f"calibration {self.id} is {days:.0f} days old (made {self.created:%Y-%m-%d}); monitors drift: "
                f"calibrate again when you can (warned past {max_age_days:g} days)"
            )
        return None


def save_calibration(calibration: PhotometricCalibration, path: str | os.PathLike) -> Path:
    """Write a calibration as JSON, atomically."""
    return atomic_write_text(path, calibration.model_dump_json(indent=1) + "\n")


def load_calibration(path: str | os.PathLike) -> PhotometricCalibration:
    """Read a calibration written by :func:`save_calibration`.

    Raises
    ------
    FileFormatError
        Naming the file and, for a field that does not validate, the field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(f"calibration {path} does not exist; run the photometric calibration") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"calibration {path} cannot be read ({exc}); restore it or calibrate again") from exc
    try:
        data = json.loads(text)  # NaN and Infinity parse; the model refuses them by field
    except ValueError as exc:
        raise FileFormatError(
            f"calibration {path} is damaged (not JSON: {exc}); restore it or calibrate again"
        ) from None
    try:
        return PhotometricCalibration.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise FileFormatError(
            f"calibration {path}: {field}: {first['msg']}"
            + (f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else "")
            + "; restore it or calibrate again"
        ) from None
