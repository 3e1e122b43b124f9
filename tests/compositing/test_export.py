"""The matte as a multi-layer OpenEXR file, read back with the OpenEXR package itself."""

from __future__ import annotations

import dataclasses

import numpy as np
import OpenEXR
import pytest

from compositing.export import export_matte
from envmatte.errors import UsageError
from extraction.matte import EnvironmentMatte

FACES = ("back", "left", "right")


def matte(rng: np.random.Generator, *, direct: bool, faces=FACES, shape=(5, 7)) -> EnvironmentMatte:
    m, (h, w) = len(faces), shape
    lo = rng.random((m, h, w, 2)) * 0.5
    A = np.stack([lo[..., 0], lo[..., 0] + 0.5, lo[..., 1], lo[..., 1] + 0.25], axis=-1).astype(np.float32)
    return EnvironmentMatte(
        F=rng.random((h, w, 3)).astype(np.float32), alpha=rng.random((h, w)).astype(np.float32),
        R=rng.random((m, h, w, 3)).astype(np.float32), A=A, residual=rng.random((m, h, w)).astype(np.float32),
        faces=faces, meta={"session": "s1"},
        direct=np.broadcast_to(np.float32([0.1, 0.2, 0.3, 0.4]), (h, w, 4)).copy() if direct else None,
    )


def read(path):
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        return {name: np.array(c.pixels) for name, c in exr.channels().items()}, dict(exr.header())


def expected_layers(m: EnvironmentMatte) -> dict[str, np.ndarray]:
    """The documented layout (docs/outputs.md), written out member by member."""
    want = {"R": m.F[..., 0], "G": m.F[..., 1], "B": m.F[..., 2], "A": m.alpha}
    for i, face in enumerate(m.faces):
        want |= {f"R_{face}.{c}": m.R[i, ..., k] for k, c in enumerate("RGB")}
        want |= {f"A_{face}.{c}": m.A[i, ..., k] for k, c in enumerate("lrtb")}
        want[f"residual.{face}"] = m.residual[i]
        if m.A2 is not None:
            want |= {f"R2_{face}.{c}": m.R2[i, ..., k] for k, c in enumerate("RGB")}
            want |= {f"A2_{face}.{c}": m.A2[i, ..., k] for k, c in enumerate("lrtb")}
    if m.direct is not None:
        want |= {f"direct.{c}": m.direct[..., k] for k, c in enumerate("lrtb")}
    return want


@pytest.mark.parametrize("direct", [False, True])
def test_every_member_is_a_named_layer_equal_to_the_matte(tmp_path, direct):
    m = matte(np.random.default_rng(int(direct)), direct=direct)
    export_matte(m, tmp_path / "m.exr")
    channels, header = read(tmp_path / "m.exr")
    want = expected_layers(m)
    assert sorted(channels) == sorted(want)
    assert len(channels) == 4 + 8 * len(FACES) + 4 * direct
    for name, values in want.items():
        assert channels[name].dtype == np.float32, name
        np.testing.assert_array_equal(channels[name], values, err_msg=name)
    assert header["envmatte:faces"] == "back,left,right"
    assert '"session": "s1"' in header["envmatte:meta"]
    assert [p.name for p in tmp_path.iterdir()] == ["m.exr"]  # no temporary left behind


def test_second_regions_are_layers_of_their_own(tmp_path):
    one = matte(np.random.default_rng(3), direct=False)
    m = dataclasses.replace(one, A2=one.A[:, ::-1].copy(), R2=one.R[:, :, ::-1] * 0.5)
    export_matte(m, tmp_path / "m.exr")
    channels, _ = read(tmp_path / "m.exr")
    assert len(channels) == 4 + 15 * len(FACES)
    for name, values in expected_layers(m).items():
        np.testing.assert_array_equal(channels[name], values, err_msg=name)
    np.testing.assert_array_equal(channels["A2_left.r"], m.A2[1, ..., 1])


def test_half_stores_colours_in_half_and_keeps_rectangles_exact(tmp_path):
    m = matte(np.random.default_rng(2), direct=True)
    export_matte(m, tmp_path / "h.exr", half=True)
    channels, _ = read(tmp_path / "h.exr")
    for name, values in expected_layers(m).items():
        rectangle = name.startswith(("A_", "direct."))
        assert channels[name].dtype == (np.float32 if rectangle else np.float16), name
        if rectangle:
            np.testing.assert_array_equal(channels[name], values, err_msg=name)
        else:  # half keeps 11 significant bits
            np.testing.assert_allclose(channels[name], values, rtol=2.0**-11, atol=2.0**-25, err_msg=name)


def test_a_face_name_that_cannot_name_a_layer_is_refused_before_writing(tmp_path):
    m = matte(np.random.default_rng(3), direct=False, faces=("back", "left.1"))
    with pytest.raises(UsageError, match="'left.1'"):
        export_matte(m, tmp_path / "m.exr")
    assert not (tmp_path / "m.exr").exists()


def test_openimageio_reads_every_layer_by_name(tmp_path):
    oiio = pytest.importorskip("OpenImageIO", reason="OpenImageIO is not installed (pip install OpenImageIO)")
    m = matte(np.random.default_rng(3), direct=True)
    export_matte(m, tmp_path / "m.exr")
    image = oiio.ImageInput.open(str(tmp_path / "m.exr"))
    assert image, oiio.geterror()
    try:
        spec = image.spec()
        pixels = image.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        image.close()
    assert (spec.width, spec.height) == (7, 5) and spec.alpha_channel == spec.channelnames.index("A")
    want = expected_layers(m)
    assert sorted(spec.channelnames) == sorted(want)
    for k, name in enumerate(spec.channelnames):
        np.testing.assert_array_equal(pixels[..., k], want[name], err_msg=name)
    assert spec.getattribute("envmatte:faces") == "back,left,right"
