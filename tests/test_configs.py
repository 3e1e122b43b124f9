"""Every shipped profile validates, passes `rigctl profile check`, and every device it names can be built.

Building a device checks its driver's own settings (no I/O), so a profile
whose keys drift from its drivers' fails here rather than on a lab rig.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.registry import DriverContext, create_device, device_specs
from rigd.profile import check_profile, load_profile

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_device_of_a_shipped_profile_builds_from_its_settings(path):
    profile = load_profile(path)
    assert check_profile(profile, path) == []  # every driver's settings model found, and satisfied
    context = DriverContext(rig=profile.name)
    specs = device_specs(profile)
    assert not [spec.problem for spec in specs if spec.problem]
    assert len(specs) == len(profile.monitors) + 1 + (profile.stage is not None) + (profile.button is not None)
    for spec in specs:
        device = create_device(spec.kind, spec.driver, spec.name, spec.settings, context)
        assert device.name == spec.name
        device.close()


def test_the_shipped_profiles_are_there():
    assert {p.name for p in CONFIGS} >= {"virtual.yaml", "lab-3monitor.yaml"}
