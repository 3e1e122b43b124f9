"""Per-pixel model selection and the flag for pixels no model explains (extraction.tiles), and their matte member."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from envmatte.errors import MatteFormatError
from extraction.extract import extract_matte
from extraction.matte import BACKGROUND, BOX, OPAQUE, UNEXPLAINED, EnvironmentMatte, load_matte, save_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos

N = 32


def _scene(rng, *, weak: float = 0.0):
    """An object in the middle of the frame: a refracting disc (one box each) inside an opaque ring."""
    y, x = np.mgrid[:N, :N]
    r = np.hypot(x - N / 2 + 0.5, y - N / 2 + 0.5)
    alpha = (r < 12).astype(np.float64)
    glass = r < 7
    F = np.where(alpha[..., None] > 0, 0.2, 0.0) * np.ones(3)
    R = np.zeros((1, N, N, 3))
    R[0, glass] = 0.8
    lo = rng.integers(0, N - 4, (N, N, 2)) / N
    A = np.concatenate([lo[..., :1], lo[..., :1] + 3 / N, lo[..., 1:], lo[..., 1:] + 2 / N], axis=-1)[None]
    A[0, ~glass] = 0.0
    return F, alpha, R, A, glass


def test_each_pixel_keeps_the_least_model_that_explains_it():
    rng = np.random.default_rng(2)
    F, alpha, R, A, glass = _scene(rng)
    seq = PatternSequence(N)
    matte = extract_matte(seq, box_photos(seq, F, alpha, R, A, noise=0.002, rng=rng))
    interior = (alpha > 0) & ~glass
    assert np.all(matte.model[alpha == 0] & 127 == BACKGROUND)
    assert np.mean(matte.model[glass] & 127 == BOX) > 0.99
    # Opaque ring pixels: F and alpha only, inside the boundary band at least.
    assert np.mean(matte.model[interior] & 127 == OPAQUE) > 0.9
    assert np.mean(matte.model >= UNEXPLAINED) < 0.02  # the box model explains box data


def test_pixels_that_see_two_regions_are_flagged_as_unexplained():
    rng = np.random.default_rng(4)
    F, alpha, R, A, glass = _scene(rng)
    seq = PatternSequence(N)
    swapped = A[..., [2, 3, 0, 1]]  # transposed: elsewhere, and of another shape
    (one,) = box_photos(seq, F, alpha, R, A, noise=0.002, rng=rng)
    (other,) = box_photos(seq, np.zeros_like(F), np.ones_like(alpha), R, swapped)
    # Each glass pixel also sees a second rectangle as brightly (figure 9 of the paper).
    for name in one.objects:
        one.objects[name] = one.objects[name] + other.objects[name]
    two = glass & np.any(swapped[0] != A[0], axis=-1)
    matte = extract_matte(seq, [one])
    assert np.mean(matte.model[two] >= UNEXPLAINED) > 0.8
    assert np.mean(matte.model[(alpha > 0) & ~glass] >= UNEXPLAINED) < 0.05


def test_model_selection_can_be_turned_off():
    rng = np.random.default_rng(2)
    F, alpha, R, A, _ = _scene(rng)
    seq = PatternSequence(N)
    photos = box_photos(seq, F, alpha, R, A, noise=0.002, rng=rng)
    off = extract_matte(seq, photos, ExtractionSettings(select=False))
    on = extract_matte(seq, photos)
    assert np.sum(off.A[..., 1] > off.A[..., 0]) >= np.sum(on.A[..., 1] > on.A[..., 0])


def _tiny() -> EnvironmentMatte:
    model = np.array([[BACKGROUND, OPAQUE], [BOX, BOX + UNEXPLAINED]], np.uint8)
    return EnvironmentMatte(
        F=np.zeros((2, 2, 3), np.float32), alpha=np.ones((2, 2), np.float32), R=np.zeros((1, 2, 2, 3), np.float32),
        A=np.zeros((1, 2, 2, 4), np.float32), residual=np.zeros((1, 2, 2), np.float32), faces=("back",), model=model,
    )


def test_the_model_member_round_trips_and_version_2_files_still_load(tmp_path):
    path = save_matte(_tiny(), tmp_path / "m.npz")
    np.testing.assert_array_equal(load_matte(path).model, _tiny().model)
    # A version-2 file: the same without the member.
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist() if n != "model.npy"}
    header = json.loads(members["meta.json"])
    header["version"] = 2
    members["meta.json"] = json.dumps(header).encode()
    old = tmp_path / "old.npz"
    with zipfile.ZipFile(old, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    assert load_matte(old).model is None


def test_unknown_model_codes_are_refused():
    bad = _tiny()
    with pytest.raises(MatteFormatError, match="model holds codes"):
        EnvironmentMatte(**{**bad.arrays(), "model": np.full((2, 2), 7, np.uint8)}, faces=bad.faces)
