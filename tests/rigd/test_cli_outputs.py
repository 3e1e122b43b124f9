"""``rigctl composite`` outputs read back as the float composite within their precision, and ``rigctl export``."""

from __future__ import annotations

import numpy as np
import pytest

from compositing.composite import composite
from envmatte.exr import read_exr
from envmatte.images import read_image, read_linear_image, write_image
from extraction.matte import EnvironmentMatte, save_matte
from rigd.cli import main

FACES = ("back", "left", "right")


def rigctl(*args) -> int:
    return main([str(a) for a in args])


@pytest.fixture
def scene(tmp_path):
    """A refracting matte of three faces, saved, and HDR float backgrounds written as EXR."""
    rng = np.random.default_rng(0)
    h, w, m = 6, 8, len(FACES)
    lo = rng.random((m, h, w, 2)) * 0.6
    A = np.stack([lo[..., 0], lo[..., 0] + 0.4, lo[..., 1], lo[..., 1] + 0.3], axis=-1).astype(np.float32)
    matte = EnvironmentMatte(
        F=rng.random((h, w, 3)).astype(np.float32) * 0.2, alpha=rng.random((h, w)).astype(np.float32),
        R=rng.random((m, h, w, 3)).astype(np.float32) * 0.3, A=A, residual=np.zeros((m, h, w), np.float32),
        faces=FACES,
    )
    save_matte(matte, tmp_path / "m.npz")
    textures = {face: rng.uniform(0.0, 3.0, (10, 12, 3)).astype(np.float32) for face in FACES}
    for face, texture in textures.items():
        write_image(tmp_path / f"{face}.exr", texture)
    args = ("composite", tmp_path / "m.npz", *(a for f in FACES for a in (f"--{f}" if f != "back" else "--background", tmp_path / f"{f}.exr")))
    return composite(matte, textures), args


def test_exr_backgrounds_are_linear_and_an_exr_composite_is_the_float_composite(tmp_path, scene):
    truth, args = scene
    assert truth.max() > 1  # light above white, which only float outputs keep
    assert rigctl(*args, "-o", tmp_path / "o.exr") == 0
    # float32 kept exactly; the command adds the faces in another order, so the sums may differ in the last bit
    np.testing.assert_allclose(read_linear_image(tmp_path / "o.exr"), truth, rtol=2.0**-22, atol=0)
    assert rigctl(*args, "-o", tmp_path / "h.exr", "--bit-depth", 16) == 0
    assert read_exr(tmp_path / "h.exr")[0]["R"].dtype == np.float16
    np.testing.assert_allclose(read_linear_image(tmp_path / "h.exr"), truth, rtol=2.0**-11 + 2.0**-22, atol=0)


def test_a_16_bit_tiff_composite_is_the_float_composite_within_half_a_code(tmp_path, scene):
    truth, args = scene
    assert rigctl(*args, "-o", tmp_path / "o.tif") == 0
    assert read_image(tmp_path / "o.tif").dtype == np.uint16
    # half a 16-bit sRGB code through the curve's steepest slope (2.4 / 1.055 at white); above white clips
    np.testing.assert_allclose(read_linear_image(tmp_path / "o.tif"), np.clip(truth, 0, 1), atol=0.5 / 65535 * 2.28 + 1e-6)


def test_export_writes_the_layers_and_refuses_another_extension(tmp_path, scene, capsys):
    assert rigctl("export", tmp_path / "m.npz", "-o", tmp_path / "m.exr") == 0
    assert "docs/outputs.md" in capsys.readouterr().out
    channels, header = read_exr(tmp_path / "m.exr")
    assert {"R", "G", "B", "A", "R_left.G", "A_right.b", "residual.back"} <= set(channels)
    assert header["envmatte:faces"] == "back,left,right"
    assert rigctl("export", tmp_path / "m.npz", "-o", tmp_path / "m.png") == 1
    assert ".exr" in capsys.readouterr().err and not (tmp_path / "m.png").exists()
    assert rigctl("export", tmp_path / "m.npz", "--half", "-o", tmp_path / "h.exr") == 0
    assert read_exr(tmp_path / "h.exr")[0]["A"].dtype == np.float16


def test_extract_writes_readable_maps_of_alpha_R_and_the_residual_beside_the_matte(tmp_path, capsys):
    from drivers.virtual.rig import VirtualRig
    from extraction.matte import load_matte
    from extraction.patterns import PatternSequence
    from rigd.simulate import simulate_session

    n = 16
    simulate_session(VirtualRig("glass-sphere", resolution=n, spp=1), tmp_path / "s", sequence=PatternSequence(n))
    assert rigctl("extract", tmp_path / "s", "-o", tmp_path / "m.npz") == 0
    out = capsys.readouterr().out
    matte = load_matte(tmp_path / "m.npz")
    maps = {name: read_image(tmp_path / f"m-{name}.png") for name in ("alpha", "R", "residual")}
    for name, image in maps.items():
        assert f"m-{name}.png" in out
        assert image.shape == (256, 256, 3) and image.dtype == np.uint8  # each matte pixel 16 x 16
        np.testing.assert_array_equal(image, np.repeat(np.repeat(image[::16, ::16], 16, 0), 16, 1))
    # written linearly: the code is the value, not its sRGB encoding
    np.testing.assert_array_equal(maps["alpha"][::16, ::16, 0], np.rint(matte.alpha * 255))
    R = np.clip(np.abs(matte.R).sum(axis=0), 0, 1)
    np.testing.assert_array_equal(maps["R"][::16, ::16], np.rint(R * 255))
    residual = matte.residual.sum(axis=0)
    np.testing.assert_array_equal(maps["residual"][::16, ::16, 0], np.rint(residual / residual.max() * 255))
    assert f"white {residual.max():.3g}" in out
