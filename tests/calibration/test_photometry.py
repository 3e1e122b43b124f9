import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from calibration.photometry import GammaResponse, LinearResponse, Response, linearize


@pytest.mark.parametrize("gamma", [1.0, 2.2])
def test_linearize_inverts_a_gamma_camera(gamma):
    linear = np.linspace(0, 1, 101, dtype=np.float64).reshape(1, -1, 1).repeat(3, axis=2)
    stored = np.rint(linear ** (1 / gamma) * 65535).astype(np.uint16)
    back = linearize(stored, GammaResponse(gamma=gamma))
    assert back.dtype == np.float32
    # 16-bit quantisation: the error is below one code value's worth of light
    np.testing.assert_allclose(back, linear, atol=gamma * 1.0 / 65535 + 1e-7)


def test_linear_response_and_discriminated_union():
    r = TypeAdapter(Response).validate_python({"kind": "linear", "white": 255})
    assert isinstance(r, LinearResponse)
    np.testing.assert_allclose(linearize(np.array([[[255, 0, 51]]], np.uint8), r), [[[1.0, 0.0, 0.2]]], rtol=1e-6)
    with pytest.raises(ValidationError, match="gamma"):
        TypeAdapter(Response).validate_python({"kind": "gamma"})
    with pytest.raises(ValidationError, match="extra"):
        TypeAdapter(Response).validate_python({"kind": "linear", "whte": 3})
