"""rigctl end to end on a small virtual rig, and its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envmatte.images import read_float_image, read_image, to_uint8, write_png
from extraction.matte import load_matte
from extraction.patterns import PatternSequence
from rigd.cli import main


def rigctl(*args: str) -> int:
    return main([str(a) for a in args])


def test_patterns_export_writes_every_pattern_and_the_sequence(tmp_path):
    assert rigctl("patterns", "export", "--resolution", 32, "-o", tmp_path) == 0
    seq = PatternSequence.from_json((tmp_path / "sequence.json").read_text())
    assert seq.resolution == 32 and seq.levels == 5
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == sorted(f"{p.name}.png" for p in seq)
    image = read_image(tmp_path / "stripe-x-4.png")
    assert image.shape == (32, 32, 3)
    np.testing.assert_array_equal(image, to_uint8(seq.render("stripe-x-4")))


def test_simulate_list_names_every_scene(capsys):
    assert rigctl("simulate", "--list") == 0
    out = capsys.readouterr().out
    for scene in ("glass-sphere", "magnifier", "mirror", "diffuse", "rough-glass", "tinted-glasses"):
        assert scene in out


@pytest.mark.slow
def test_simulate_extract_composite(tmp_path, capsys):
    session = tmp_path / "session"
    assert rigctl("simulate", "--scene", "glass-sphere", "--resolution", 32, "--spp", 4, "-o", session) == 0
    manifest = json.loads((session / "manifest.json").read_text())
    assert len(manifest["frames"]) == 2 * 12 + 2 * 12  # back: reference + object; left, right: object
    assert rigctl("extract", session, "-o", tmp_path / "m.npz") == 0
    matte = load_matte(tmp_path / "m.npz")
    assert matte.faces == ("back", "left", "right") and matte.shape == (32, 32)
    bg = np.linspace(0, 1, 64 * 64 * 3, dtype=np.float32).reshape(64, 64, 3)
    write_png(tmp_path / "bg.png", to_uint8(bg))
    out = tmp_path / "out.png"
    assert rigctl("composite", tmp_path / "m.npz", "--background", tmp_path / "bg.png", "-o", out) == 0
    composite = read_float_image(out)
    assert composite.shape == (32, 32, 3)
    # outside the sphere the composite is the new background itself
    corner = composite[:4, :4]
    expected = bg.reshape(32, 2, 32, 2, 3).mean(axis=(1, 3))[:4, :4]
    np.testing.assert_allclose(corner, expected, atol=2 / 255)


def test_errors_are_one_clear_line(tmp_path, capsys):
    assert rigctl("extract", tmp_path) == 1
    assert "manifest.json is missing" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 truncated")
    assert rigctl("composite", tmp_path / "bad.npz", "--background", tmp_path / "x.png", "-o", tmp_path / "o.png") == 1
    err = capsys.readouterr().err
    assert err.startswith("rigctl: error:") and "bad.npz" in err
    assert rigctl("simulate", "--scene", "teapot", "-o", tmp_path / "s") == 1
    assert "glass-sphere" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_composite_names_a_missing_image_and_an_unknown_face(tmp_path, capsys):
    session = tmp_path / "session"
    assert rigctl("simulate", "--scene", "diffuse", "--resolution", 16, "--spp", 2, "--faces", "back", "-o", session) == 0
    assert rigctl("extract", session) == 0
    matte = session / "matte.npz"
    capsys.readouterr()
    assert rigctl("composite", matte, "--background", tmp_path / "nope.png", "-o", tmp_path / "o.png") == 1
    assert "nope.png does not exist" in capsys.readouterr().err
    write_png(tmp_path / "bg.png", np.zeros((16, 16, 3), np.uint8))
    assert rigctl("composite", matte, "--background", tmp_path / "bg.png", "--left", tmp_path / "bg.png", "-o", tmp_path / "o.png") == 1
    assert "no face 'left'" in capsys.readouterr().err


def test_extract_names_the_missing_frame(tmp_path, capsys):
    from drivers.virtual.rig import VirtualRig
    from rigd.simulate import simulate_session

    rig = VirtualRig("glass-sphere", resolution=16, spp=2, faces=("back",))
    simulate_session(rig, tmp_path / "s", sequence=PatternSequence(16))
    (tmp_path / "s" / "back" / "object" / "stripe-y-1.png").unlink()
    assert rigctl("extract", tmp_path / "s") == 1
    err = capsys.readouterr().err
    assert "back/object/stripe-y-1.png" in err and "missing" in err


@pytest.mark.slow
def test_demo_ends_in_a_comparison_png_and_refuses_to_overwrite(tmp_path, capsys):
    args = ("demo", "-o", tmp_path, "--resolution", 32, "--spp", 4)
    assert rigctl(*args) == 0
    out = capsys.readouterr().out
    assert "PSNR" in out and "sky" in out
    sheet = read_image(tmp_path / "comparison.png")
    assert sheet.shape == (32 + 4 * (256 + 4), 3 * 256 + 2 * 4, 3)  # titles, then four backgrounds at 256 px
    assert sheet[:32].min() < 64  # the column titles are drawn in the white header
    assert rigctl(*args) == 1
    assert "exists" in capsys.readouterr().err
