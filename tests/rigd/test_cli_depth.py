"""rigctl composite --depth on a depth-corrected matte."""

from __future__ import annotations

import numpy as np

from compositing.composite import composite
from compositing.depth import composite_at_depth
from envmatte.images import linear_to_srgb, read_float_image, read_linear_image, to_uint8, write_png
from extraction.depth import join_mattes
from extraction.matte import EnvironmentMatte, save_matte
from rigd.cli import main


def _matte(A, R, F=0.05):
    h, w = A.shape[1:3]
    return EnvironmentMatte(
        F=np.full((h, w, 3), F, np.float32), alpha=np.ones((h, w), np.float32), R=np.asarray(R, np.float32),
        A=np.asarray(A, np.float32), residual=np.zeros(A.shape[:3], np.float32), faces=("back",),
    )  # fmt: skip


def test_composite_at_a_depth_from_the_command_line(tmp_path, capsys):
    rng = np.random.default_rng(2)
    lo = rng.uniform(0.1, 0.5, (1, 8, 8, 2))
    A = np.stack([lo[..., 0], lo[..., 0] + 0.3, lo[..., 1], lo[..., 1] + 0.2], axis=-1)
    R = rng.uniform(0.5, 0.9, (1, 8, 8, 3))
    near = _matte(A, R)
    joined = join_mattes(near, _matte(A + 0.1, R), depths_mm=(0.0, 40.0), positions_mm=[0.0, 40.0], texels=16, connection="straight")
    save_matte(joined, tmp_path / "d.npz")
    save_matte(near, tmp_path / "near.npz")
    bg = rng.uniform(0, 1, (16, 16, 3))
    write_png(tmp_path / "bg.png", to_uint8(linear_to_srgb(bg)))
    texture = {"back": read_linear_image(tmp_path / "bg.png")}

    def run(*extra):
        out = tmp_path / f"o{len(extra)}.tif"
        args = ["composite", tmp_path / "d.npz", "--background", tmp_path / "bg.png", "-o", out, "--bit-depth", "32", *extra]
        assert main([str(a) for a in args]) == 0
        return read_float_image(out)

    np.testing.assert_allclose(run(), composite(near, texture), atol=1e-6)
    np.testing.assert_allclose(run("--depth", "20"), composite_at_depth(joined, texture, {"back": 20.0}), atol=1e-6)
    capsys.readouterr()
    args = ["composite", tmp_path / "near.npz", "--background", tmp_path / "bg.png", "-o", tmp_path / "x.png", "--depth", "20"]
    assert main([str(a) for a in args]) == 1
    assert "one depth only" in capsys.readouterr().err
