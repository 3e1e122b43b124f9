"""Image files: formats chosen by extension, bit depths, the sRGB convention, and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from envmatte.errors import ImageReadError, UsageError
from envmatte.exr import read_exr, write_exr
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


def test_exr_round_trips_float32_exactly_and_half_within_its_precision(tmp_path):
    hdr = np.random.default_rng(0).uniform(-0.5, 40.0, (8, 16, 3)).astype(np.float32)
    write_image(tmp_path / "a.exr", hdr)
    assert (tmp_path / "a.exr").read_bytes()[:4] == EXR_MAGIC
    channels, _ = read_exr(tmp_path / "a.exr")  # the default layer, as other readers see it
    assert sorted(channels) == ["B", "G", "R"] and channels["R"].dtype == np.float32
    back = read_linear_image(tmp_path / "a.exr")
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, hdr)  # float files are linear: no curve, no clipping
    write_image(tmp_path / "h.exr", hdr, bit_depth=16)
    assert read_exr(tmp_path / "h.exr")[0]["G"].dtype == np.float16
    # half keeps 11 significant bits: a relative error of at most 2**-11
    np.testing.assert_allclose(read_linear_image(tmp_path / "h.exr"), hdr, rtol=2.0**-11, atol=0)
    write_image(tmp_path / "big.exr", np.full((1, 1, 3), 1e6, np.float32), bit_depth=16)
    assert read_linear_image(tmp_path / "big.exr")[0, 0, 0] == 65504  # saturates, not infinite
    with pytest.raises(UsageError, match="half"):
        write_image(tmp_path / "c.exr", hdr, bit_depth=8)


def test_an_exr_from_elsewhere_is_read_by_its_default_layer_or_refused_clearly(tmp_path):
    rgb = np.arange(2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)
    layers = {c: rgb[..., k] for k, c in enumerate("RGB")} | {"A": np.ones((2, 3), np.float32), "depth.Z": rgb[..., 0]}
    write_exr(tmp_path / "layers.exr", layers)
    np.testing.assert_array_equal(read_linear_image(tmp_path / "layers.exr"), rgb)
    write_exr(tmp_path / "grey.exr", {"Y": rgb[..., 1].astype(np.float16)})
    np.testing.assert_array_equal(read_linear_image(tmp_path / "grey.exr"), np.repeat(rgb[..., 1:2], 3, axis=2))
    write_exr(tmp_path / "z.exr", {"depth.Z": rgb[..., 0]})
    with pytest.raises(ImageReadError, match=r"z\.exr has no R, G, B .* only depth\.Z"):
        read_linear_image(tmp_path / "z.exr")
    (tmp_path / "cut.exr").write_bytes((tmp_path / "layers.exr").read_bytes()[:60])
    with pytest.raises(ImageReadError, match="cut.exr is not a readable OpenEXR"):
        read_linear_image(tmp_path / "cut.exr")
    with pytest.raises(UsageError, match="float16 or float32"):
        write_exr(tmp_path / "i.exr", {"R": np.zeros((2, 2), np.int64)})
    assert not (tmp_path / "i.exr").exists()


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
