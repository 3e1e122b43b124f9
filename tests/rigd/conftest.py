"""Small virtual rigs for the daemon and session tests."""

from __future__ import annotations

from pathlib import Path

import yaml

VIRTUAL = Path(__file__).resolve().parents[2] / "configs" / "virtual.yaml"
RES, SPP = 32, 2
FRAMES = 4 * (2 + 2 * 5)  # back reference + object, left and right object; 12 patterns at 32 texels


def _merge(base: dict, changes: dict) -> dict:
    out = dict(base)
    for key, value in changes.items():
        out[key] = _merge(base.get(key, {}), value) if isinstance(value, dict) and isinstance(base.get(key), dict) else value
    return out


def write_profile(tmp_path: Path, name: str = "profile.yaml", **changes) -> Path:
    """configs/virtual.yaml made small, with the texture-aligned camera: 32 texels, 2 rays a pixel, sessions under tmp_path."""
    data = yaml.safe_load(VIRTUAL.read_text())
    # The texture-aligned camera: small and quick (the shipped realistic one is tested on its own).
    data["camera"]["settings"] = {"scene": "glass-sphere", "gamma": 2.2, "noise": 0.002}
    small = {
        "monitors": [{**m, "resolution": [RES, RES], "region": None} for m in data["monitors"]],
        "camera": {"settings": {"resolution": RES, "spp": SPP, "exposure_s": 0.0, "download_s": 0.0}},
        "patterns": {"resolution": RES},
        "timing": {"capture_timeout_s": 1.0},
        "storage": {"root": str(tmp_path / "sessions"), "reuse_reference": False},
    }
    data = _merge(_merge(data, small), changes)
    if data["camera"]["settings"].get("camera_model") == "realistic":
        # The realistic sensor's noise and response are its imperfections.
        data["camera"]["settings"] = {k: v for k, v in data["camera"]["settings"].items() if k not in ("gamma", "noise")}
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path
