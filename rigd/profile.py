"""Rig profiles: what a rig is made of and how a session runs on it, validated.

A profile is a YAML file (``configs/*.yaml``) loaded into :class:`RigProfile`.
Every model forbids unknown keys, so a misspelt key fails with its name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from extraction.patterns import BLACK, GREEN, MAGENTA, WHITE, full_levels

Color = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DriverConfig(_Strict):
    """A device: the registered driver's name and its own settings."""

    driver: str = Field(description="driver name in the 'envmatte.drivers' entry-point group, e.g. 'virtual'")
    settings: dict[str, Any] = Field(default_factory=dict, description="passed to the driver as keyword arguments")


class MonitorConfig(DriverConfig):
    """One monitor of the rig."""

    role: str = Field(pattern=r"^[a-z][a-z0-9-]*$", description="face name: back, left, right, ...")
    match: Optional[str] = Field(None, description="physical monitor, matched by name (substring)")
    position: Optional[tuple[int, int]] = Field(None, description="fallback: the monitor's desktop position (x, y)")
    resolution: tuple[int, int] = Field(description="monitor mode (width, height) in pixels")
    region: Optional[tuple[int, int, int, int]] = Field(
        None, description="pattern region (x, y, width, height) within the monitor; default the largest centred square"
    )


class CameraConfig(DriverConfig):
    """The camera and its exposure settings (ISO, shutter, aperture... in ``settings``)."""


class TimingConfig(_Strict):
    settle_s: float = Field(0.2, ge=0, description="wait after a pattern is on screen before triggering")
    capture_timeout_s: float = Field(10.0, gt=0, description="longest a trigger or download may take")
    retries: int = Field(2, ge=0, description="captures retried after a timeout or a corrupt frame")
    prompt_timeout_s: float = Field(3600.0, gt=0, description="longest to wait for the operator")


class PatternConfig(_Strict):
    resolution: int = Field(512, ge=2, description="pattern texels per side")
    levels: int = Field(0, ge=0, description="Gray-code levels per axis; 0 = one-texel resolution")
    solid_colors: tuple[Color, Color] = (WHITE, BLACK)
    stripe_colors: tuple[Color, Color] = (MAGENTA, GREEN)

    @model_validator(mode="after")
    def _levels_fit(self) -> "PatternConfig":
        if self.levels > full_levels(self.resolution):
            raise ValueError(
                f"levels {self.levels} exceeds the {full_levels(self.resolution)} a resolution of {self.resolution} has"
            )
        return self


class StageConfig(DriverConfig):
    depths_mm: list[float] = Field(description="backdrop positions to capture at, in millimetres")


class ButtonConfig(DriverConfig):
    pass


class ExtractionPoolConfig(_Strict):
    executor: Literal["process", "thread", "dask", "serial"] = "process"
    workers: int = Field(2, ge=1)
    address: Optional[str] = Field(None, description="dask scheduler address, e.g. tcp://10.0.0.5:8786")
    eps: float = Field(0.03, ge=0)
    coarse_cells: int = Field(16, ge=1)
    depth: Optional[int] = Field(None, ge=0)

    @model_validator(mode="after")
    def _dask_needs_address_or_local(self) -> "ExtractionPoolConfig":
        if self.address is not None and self.executor != "dask":
            raise ValueError("address is only used with executor: dask")
        return self


class StorageConfig(_Strict):
    root: Path = Field(Path("sessions"), description="sessions are stored under this directory")
    reuse_reference: bool = Field(True, description="reuse a stored reference pass of the same rig and calibration")


class RigProfile(_Strict):
    """A whole rig."""

    name: str
    monitors: list[MonitorConfig] = Field(min_length=1)
    camera: CameraConfig
    timing: TimingConfig = TimingConfig()
    patterns: PatternConfig = PatternConfig()
    stage: Optional[StageConfig] = None
    button: Optional[ButtonConfig] = None
    extraction: ExtractionPoolConfig = ExtractionPoolConfig()
    storage: StorageConfig = StorageConfig()

    @field_validator("monitors")
    @classmethod
    def _backdrop_first_and_unique(cls, monitors: list[MonitorConfig]) -> list[MonitorConfig]:
        roles = [m.role for m in monitors]
        if roles[0] != "back":
            raise ValueError("the first monitor must have role 'back' (the backdrop the camera sees)")
        if len(set(roles)) != len(roles):
            raise ValueError(f"monitor roles must be distinct, got {roles}")
        return monitors
