"""Image files: formats chosen by extension, bit depths, the sRGB convention, and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from envmatte.errors import ImageReadError, UsageError
from envmatte.images import (
    EXR_MAGIC,
    FORMATS,
    linear_to_srgb,
    read_image,
    read_linear_image,
    srgb_to_linear,
    write_image,
    write_png,
)


@pytest.fixture
def ramp():
    """Linear light over the whole range, (8, 16, 3) float32."""
    return np.linspace(0.0, 1.0, 8 * 16 * 3, dtype=np.float32).reshape(8, 16, 3)


def test_srgb_curve_matches_the_standard_at_known_points():
    # IEC 61966-2-1: mid-grey 0.5 linear is sRGB 188/255 (0.7354); the linear toe is v / 12.92.
    assert srgb_to_linear(np.float32(188 / 255)) == pytest.approx(0.5029, abs=2e-4)
    assert srgb_to_linear(np.float32(0.04)) == pytest.approx(0.04 / 12.92)
    assert float(srgb_to_linear(np.float32(1.0))) == pytest.approx(1.0)
    v = np.linspace(0, 1, 1001, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(v)), v, atol=1e-6)


def test_an_8_bit_png_is_srgb_encoded_and_decodes_to_the_linear_values(tmp_path, ramp):
    write_image(tmp_path / "a.png", ramp)
    raw = read_image(tmp_path / "a.png")
    assert raw.dtype == np.uint8
    # 0.5 linear lands on sRGB code 188, not on 128
    write_image(tmp_path / "mid.png", np.full((2, 2, 3), 0.5, np.float32))
    assert read_image(tmp_path / "mid.png")[0, 0, 0] == 188
    # half an 8-bit code, through the decoding curve's steepest slope (2.4 / 1.055 at white)
    np.testing.assert_allclose(read_linear_image(tmp_path / "a.png"), ramp, atol=0.5 / 255 * 2.28)


def test_a_known_8_bit_value_reads_as_linear_or_as_it_is(tmp_path):
    write_png(tmp_path / "g.png", np.full((2, 2, 3), 188, np.uint8))
    assert read_linear_image(tmp_path / "g.png")[0, 0, 0] == pytest.approx(0.503, abs=1e-3)
    assert read_linear_image(tmp_path / "g.png", colorspace="linear")[0, 0, 0] == pytest.approx(188 / 255)


@pytest.mark.parametrize("name, bit_depth", [("a.png", 16), ("a.tif", None), ("a.tiff", 16)])
def test_16_bit_files_round_trip_within_half_a_code(tmp_path, ramp, name, bit_depth):
    write_image(tmp_path / name, ramp, bit_depth=bit_depth)
    assert read_image(tmp_path / name).dtype == np.uint16
    back = read_linear_image(tmp_path / name)
    # half a 16-bit code, through the decoding curve's steepest slope (2.4 / 1.055 at white)
    np.testing.assert_allclose(back, ramp, atol=0.5 / 65535 * 2.28 + 1e-7)
    lin = tmp_path / f"lin-{name}"
    write_image(lin, ramp, bit_depth=bit_depth, colorspace="linear")
    np.testing.assert_allclose(read_linear_image(lin, colorspace="linear"), ramp, atol=0.5 / 65535 + 1e-7)


def test_jpeg_is_8_bit_and_close(tmp_path):
    flat = np.full((16, 16, 3), 0.25, np.float32)
    write_image(tmp_path / "a.jpg", flat)
    assert read_image(tmp_path / "a.jpg").dtype == np.uint8
    np.testing.assert_allclose(read_linear_image(tmp_path / "a.jpg"), flat, atol=0.01)
    with pytest.raises(UsageError, match="8-bit"):
        write_image(tmp_path / "b.jpg", flat, bit_depth=16)


def test_exr_round_trips_float32_exactly_or_is_refused_clearly(tmp_path):
    hdr = np.random.default_rng(0).uniform(-0.5, 40.0, (8, 16, 3)).astype(np.float32)
    path = tmp_path / "a.exr"
    try:
        write_image(path, hdr)
    except UsageError as exc:
        assert "OpenEXR" in str(exc) and ".tif with bit depth 32" in str(exc)
        assert not path.exists()
        # a real EXR from elsewhere is named as such, not as a corrupt file
        path.write_bytes(EXR_MAGIC + b"\x02\x00\x00\x00" + bytes(64))
        with pytest.raises(ImageReadError, match="OpenEXR"):
            read_linear_image(path)
        return
    assert path.read_bytes()[:4] == EXR_MAGIC
    back = read_linear_image(path)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, hdr)  # float files are linear: no curve, no clipping


def test_a_32_bit_tiff_holds_float32_linear_light_exactly(tmp_path):
    hdr = np.random.default_rng(1).uniform(-0.5, 40.0, (8, 16, 3)).astype(np.float32)
    write_image(tmp_path / "a.tif", hdr, bit_depth=32)
    back = read_linear_image(tmp_path / "a.tif")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, hdr)  # no curve, no clipping: light above white is kept


def test_unknown_extensions_and_bad_options_are_refused_before_writing(tmp_path, ramp):
    with pytest.raises(UsageError) as info:
        write_image(tmp_path / "a.bmp", ramp)
    for suffix in FORMATS:
        assert suffix in str(info.value)
    with pytest.raises(UsageError, match="without an extension"):
        write_image(tmp_path / "a", ramp)
    with pytest.raises(UsageError, match="colour space"):
        write_image(tmp_path / "a.png", ramp, colorspace="rec709")
    with pytest.raises(UsageError, match="bit depth 12"):
        write_image(tmp_path / "a.png", ramp, bit_depth=12)
    assert list(tmp_path.iterdir()) == []


def test_8_bit_output_clips_out_of_range_light(tmp_path):
    write_image(tmp_path / "a.png", np.array([[[-1.0, 0.0, 5.0]]], np.float32))
    np.testing.assert_array_equal(read_image(tmp_path / "a.png")[0, 0], [0, 0, 255])
