"""Facts defined once: extraction's defaults and the virtual camera's gamma agree wherever they are offered."""

from __future__ import annotations

from drivers.ptp.emulator import _scene_settings
from drivers.virtual.camera import DEFAULT_GAMMA, VirtualCamera
from drivers.virtual.devices import CameraSettings
from extraction.settings import ExtractionSettings
from rigd.cli import build_parser
from rigd.pool import extraction_settings
from rigd.profile import ExtractionPoolConfig


def test_a_profile_and_rigctl_extract_default_to_extractions_own_settings():
    assert extraction_settings(ExtractionPoolConfig()) == ExtractionSettings()
    args = build_parser().parse_args(["extract", "session"])
    assert ExtractionSettings(eps=args.eps, coarse_cells=args.coarse_cells, depth=args.depth) == ExtractionSettings()


def test_every_virtual_camera_defaults_to_one_gamma():
    assert VirtualCamera().gamma == CameraSettings().gamma == _scene_settings({}, "camera").gamma == DEFAULT_GAMMA
    assert build_parser().parse_args(["simulate", "--scene", "mirror", "-o", "s"]).gamma is None  # then DEFAULT_GAMMA
