"""Camera-frame sessions against the ray tracer: registration, extraction on the camera's grid, calibration.

The realistic virtual camera (drivers/virtual/realism.py) sees the rig as a
real one does; each test switches imperfections on or off and scores the
composite in the matte's units (rigd.evaluate.truth) over the object's
pixels that see the backdrop.
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.virtual.realism import PRESETS, Realism
from rigd.evaluate import evaluate_scene

pytestmark = pytest.mark.slow

TEXELS = 64
CAMERA = (144, 192)
PHOTOMETRIC = ("vignetting", "toe", "shoulder", "response_gamma", "black_level", "crosstalk", "gamma", "black", "primaries")


def mean_db(tmp_path, name, scene="glass-sphere", **kw) -> float:
    scores, _, _ = evaluate_scene(scene, tmp_path / name, resolution=TEXELS, spp=4, **kw)
    return float(np.mean([s.matte_db for s in scores]))


@pytest.mark.parametrize("scene", ["mirror", "diffuse"])  # the two closest to texture-aligned in the benchmark
def test_a_registered_camera_that_frames_the_backdrop_scores_within_1_db_of_the_texture_frame(tmp_path, scene):
    """The same sensor and exposure as the texture-aligned camera (white at full scale): only the frame differs.

    Measured (spp 4): mirror 55.1 against 55.2 dB, diffuse 68.8 against 68.4.
    """
    aligned = mean_db(tmp_path, "aligned", scene)
    same_sensor = Realism().updated({"camera": {"read_noise": 0.002}})
    registered = mean_db(tmp_path, "camera", scene, realism=same_sensor, camera_shape=CAMERA, exposure=1.0)
    assert registered >= aligned - 1.0, (registered, aligned)


def test_photometric_calibration_recovers_what_the_sensor_and_the_monitors_cost(tmp_path):
    """Every imperfection on: the camera's declared gamma loses > 6 dB; the calibration gets most of it back.

    Measured: geometry alone 34.2 dB, every imperfection with the declared response 25.0, calibrated 32.9.
    """
    realistic = PRESETS["realistic"]
    kw = {"camera_shape": CAMERA}
    geometry = mean_db(tmp_path, "geometry", realism=realistic.without(*PHOTOMETRIC), **kw)
    declared = mean_db(tmp_path, "declared", realism=realistic, **kw)
    calibrated = mean_db(tmp_path, "calibrated", realism=realistic, calibrated=True, **kw)
    assert declared < geometry - 6.0, (declared, geometry)
    assert calibrated > declared + 6.0 and calibrated > geometry - 3.0, (calibrated, declared, geometry)


def test_flat_fielding_takes_vignetting_out_of_the_matte(tmp_path):
    realistic = PRESETS["realistic"]
    kw = {"camera_shape": CAMERA}
    geometry = mean_db(tmp_path, "geometry", realism=realistic.without(*PHOTOMETRIC), **kw)
    vignetted = mean_db(tmp_path, "vignetted", realism=realistic.without(*(p for p in PHOTOMETRIC if p != "vignetting")), **kw)
    assert vignetted > geometry - 1.0, (vignetted, geometry)
