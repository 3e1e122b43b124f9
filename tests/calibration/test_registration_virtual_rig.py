"""Registration of the realistic virtual rig's camera: another team's physics, its published truth."""

import numpy as np
import pytest

from calibration.registration import register
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from extraction.patterns import PatternSequence


@pytest.mark.parametrize("resolution", [64, 256])
def test_the_realistic_rigs_photographs_register_to_subtexel(resolution):
    rig = VirtualRig("glass-sphere", resolution=(120, 160), texture_resolution=resolution, spp=4,
                     realism=PRESETS["realistic"])  # fmt: skip
    sequence = PatternSequence(resolution)
    # linearised with the sensor's true response, as photometric calibration would
    curve, white = rig.camera.curve, rig.camera.white
    photos = {
        p.name: curve.inverse(rig.photograph({"back": sequence.render(p)}, with_object=False) / white).astype(np.float32)
        for p in sequence
    }
    reg = register(photos, sequence)
    truth = rig.texture_coordinates()
    u, v = truth[..., 0], truth[..., 1]
    inside = np.isfinite(u) & (u >= 0) & (u < resolution) & (v >= 0) & (v < resolution)
    both = inside & reg.valid
    assert both.sum() >= 0.99 * inside.sum()
    error = np.hypot(reg.u - u, reg.v - v)[both]
    assert np.median(error) < 0.15
    assert np.percentile(error, 99) < 0.75
    assert reg.outlier_count == 0
