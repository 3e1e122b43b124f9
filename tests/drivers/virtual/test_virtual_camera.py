"""The virtual camera stores what its published response says."""

import numpy as np
import pytest

from drivers.virtual.camera import VirtualCamera
from envmatte.errors import SimulationError


def _linearise(values, response):
    return (values / response["white"]) ** response["gamma"]


@pytest.mark.parametrize("gamma, bits", [(1.0, 16), (2.2, 16), (2.2, 10)])
def test_response_inverts_a_noiseless_capture(gamma, bits):
    camera = VirtualCamera(noise=0.0, gamma=gamma, bit_depth=bits)
    assert camera.response == {"kind": "gamma", "gamma": gamma, "white": 2**bits - 1}
    radiance = np.linspace(0.05, 1.0, 300).reshape(10, 10, 3)
    shot = camera.capture(radiance)
    assert shot.dtype == np.uint16 and shot.shape == (10, 10, 3)
    assert shot.max() <= 2**bits - 1
    # One code step of the encoded value, mapped back through the gamma curve.
    step = gamma * radiance ** ((gamma - 1) / gamma) / (2**bits - 1)
    assert np.all(np.abs(_linearise(shot, camera.response) - radiance) <= step)


def test_exposure_clips_at_white_and_black():
    camera = VirtualCamera(noise=0.0, exposure=2.0, bit_depth=8)
    shot = camera.capture(np.array([[[0.0, 0.25, 0.75]]]))
    assert shot.tolist() == [[[0, 128, 255]]]


def test_noise_has_the_asked_spread_and_follows_the_seed():
    flat = np.full((64, 64, 3), 0.5)
    a = VirtualCamera(noise=0.01, seed=3).capture(flat)
    b = VirtualCamera(noise=0.01, seed=3).capture(flat)
    np.testing.assert_array_equal(a, b)
    assert np.std(a / 65535.0) == pytest.approx(0.01, rel=0.05)
    camera = VirtualCamera(noise=0.01, seed=3)
    assert not np.array_equal(camera.capture(flat), camera.capture(flat)), "fresh noise per capture"


@pytest.mark.parametrize(
    "kwargs", [{"noise": -0.1}, {"gamma": 0.0}, {"bit_depth": 17}, {"bit_depth": 0}, {"exposure": 0.0}]
)
def test_impossible_cameras_are_refused(kwargs):
    with pytest.raises(SimulationError):
        VirtualCamera(**kwargs)
