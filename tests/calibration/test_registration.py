import dataclasses
import io
import json
import zipfile

import numpy as np
import pytest

from calibration.decode import decode_axis
from calibration.registration import Registration, identity, register
from envmatte.errors import FileFormatError, RegistrationError, RegistrationFormatError
from extraction.patterns import PatternSequence, gray_code

from .camera_sim import PhysicalCamera

# camera pixels finer than texels (1.6 pixels a texel) and coarser (2.5 texels a pixel)
SCALES = {"finer": (PhysicalCamera(curvature=0.08), 64), "coarser": (PhysicalCamera(curvature=0.05, seed=1), 256)}


@pytest.fixture(scope="module", params=sorted(SCALES))
def scene(request):
    camera, resolution = SCALES[request.param]
    sequence = PatternSequence(resolution)
    photos = camera.photograph(sequence)
    return request.param, camera, sequence, photos, register(photos, sequence)


def test_registration_is_subtexel_against_the_geometry(scene):
    name, camera, sequence, _, reg = scene
    u, v, inside = camera.truth(sequence.resolution)
    both = inside & reg.valid
    assert both.sum() >= 0.99 * inside.sum()
    assert (reg.valid & ~inside).sum() <= 0.005 * inside.sum()
    error = np.hypot(reg.u - u, reg.v - v)[both]
    assert np.median(error) < 0.15
    assert np.percentile(error, 99) < 0.75
    assert reg.outlier_count <= 0.002 * inside.sum()
    # the finer camera resolves every level; the coarser loses the two finest
    want = sequence.bits if name == "finer" else tuple(b for b in sequence.bits if b >= 2)
    assert reg.levels == {"x": tuple(want), "y": tuple(want)}
    assert np.all(np.isfinite(reg.error[reg.valid]))


def test_a_blurring_lens_is_allowed_for():
    camera, resolution = SCALES["coarser"]
    camera = dataclasses.replace(camera, blur=0.8)
    sequence = PatternSequence(resolution)
    photos = camera.photograph(sequence)
    u, v, inside = camera.truth(resolution)
    errors = []
    for blur in (0.0, 0.8):
        reg = register(photos, sequence, blur=blur)
        both = inside & reg.valid
        errors.append(np.hypot(reg.u - u, reg.v - v)[both])
        assert reg.outlier_count <= 0.002 * inside.sum()
    assert np.median(errors[1]) < 0.15 and np.percentile(errors[1], 99) < 0.75
    # the pixel's footprint widened by the blur locates edges better than the bare pixel
    assert np.median(errors[1]) < 0.6 * np.median(errors[0])


def test_footprint_is_the_pixel_square_mapped_into_the_texture(scene):
    _, camera, sequence, _, reg = scene
    n = sequence.resolution
    u, v, inside = camera.truth(n)
    # the true Jacobian by central differences of the exact map
    uy, ux = np.gradient(u)
    vy, vx = np.gradient(v)
    core = inside & reg.valid
    core[:2], core[-2:], core[:, :2], core[:, -2:] = False, False, False, False
    l, r, t, b = np.moveaxis(reg.footprint, -1, 0)
    inner = core & (l > 0) & (r < 1) & (t > 0) & (b < 1)
    np.testing.assert_allclose(((r - l) * n)[inner], (np.abs(ux) + np.abs(uy))[inner], rtol=0.1, atol=0.02)
    np.testing.assert_allclose(((b - t) * n)[inner], (np.abs(vx) + np.abs(vy))[inner], rtol=0.1, atol=0.02)
    np.testing.assert_allclose(((l + r) / 2 * n)[inner], u[inner], atol=0.75)
    assert np.all(reg.footprint[~reg.valid] == 0)


def test_injected_bad_decodes_are_flagged_and_filled():
    camera, resolution = SCALES["finer"]
    sequence = PatternSequence(resolution)
    photos = camera.photograph(sequence)
    u, v, inside = camera.truth(resolution)
    rows, cols = np.array([40, 52, 60, 61, 75, 80]), np.array([50, 90, 70, 100, 60, 85])
    assert inside[rows, cols].all()
    # show these pixels the other colour of the coarsest x stripe: magenta <-> green
    top = f"stripe-x-{sequence.bits[0]}"
    flipped = photos["solid-0"] + photos["solid-1"] - photos[top]
    photos[top] = photos[top].copy()
    photos[top][rows, cols] = flipped[rows, cols]
    reg = register(photos, sequence)
    assert reg.outliers[rows, cols].all()
    assert reg.outlier_count <= len(rows) + 3
    assert reg.error[rows, cols].min() > 2
    assert np.hypot(reg.u - u, reg.v - v)[rows, cols].max() < 0.75
    assert reg.outlier_summary().startswith(f"{reg.outlier_count} outlier pixel(s) at (row, column) (")


def _box_fractions(position: np.ndarray, width: float, sequence: PatternSequence) -> np.ndarray:
    """Exact share of stripe colour 1 over [position - width/2, position + width/2], per bit."""
    edges = np.arange(sequence.resolution + 1)
    out = []
    for bit in sequence.bits:
        level = (gray_code(np.arange(sequence.resolution)) >> bit) & 1
        lo = np.clip(position[:, None] - width / 2, edges[None, :-1], edges[None, 1:])
        hi = np.clip(position[:, None] + width / 2, edges[None, :-1], edges[None, 1:])
        out.append(((hi - lo) * level).sum(axis=1) / width)
    return np.array(out)


@pytest.mark.parametrize("width", [0.45, 0.9])
def test_decode_axis_places_edges_inside_the_pixel(width):
    sequence = PatternSequence(64)
    rng = np.random.default_rng(3)
    position = rng.uniform(width, 64 - width, 4000)
    fraction = _box_fractions(position, width, sequence)
    flat = np.ones(position.shape, bool)
    decoded = decode_axis(
        fraction, sequence.bits, flat, (np.full(position.shape, width), np.zeros(position.shape)),
        resolution=64, fraction_noise=np.full(position.shape, 0.002),
    )  # fmt: skip
    assert np.array_equal(decoded.cell, np.floor(position).astype(int))
    error = np.abs(decoded.position - position)
    cut = decoded.variance < 0.001
    # a pixel cut by a stripe edge is located by its mixture; one inside a texel to within its slack
    assert cut.mean() > 0.4
    assert error[cut].max() < 0.01
    assert np.all(error <= np.sqrt(12 * decoded.variance) / 2 + 1e-3)


def test_identity_registration_is_exact():
    reg = identity((48, 64), 128)
    rows, cols = np.mgrid[0:48, 0:64]
    np.testing.assert_array_equal(reg.u, (cols + 0.5) * 2)
    np.testing.assert_allclose(reg.v, (rows + 0.5) * 128 / 48, rtol=1e-7)
    assert reg.valid.all() and reg.outlier_count == 0 and not np.any(reg.error)
    # the footprints tile the texture exactly
    l, r, t, b = np.moveaxis(reg.footprint, -1, 0)
    np.testing.assert_array_equal(r[:, :-1], l[:, 1:])
    np.testing.assert_array_equal(b[:-1], t[1:])
    assert l.min() == 0 and r.max() == 1 and t.min() == 0 and b.max() == 1
    np.testing.assert_allclose(((l + r) / 2 * 128, (t + b) / 2 * 128), (reg.u, reg.v), rtol=1e-6)


def test_save_load_round_trip(tmp_path, scene):
    *_, reg = scene
    path = reg.save(tmp_path / "back.zip")
    back = Registration.load(path)
    for name in ("u", "v", "valid", "error", "footprint", "outliers"):
        np.testing.assert_array_equal(getattr(back, name), getattr(reg, name))
    assert (back.resolution, back.levels, back.model) == (reg.resolution, reg.levels, reg.model)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["back.zip"]  # no temporary left behind


def _rewrite(path, *, meta=None, extra=None):
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    if meta is not None:
        members["meta.json"] = json.dumps({**json.loads(members["meta.json"]), **meta}).encode()
    members.update(extra or {})
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def test_damaged_files_are_refused_with_a_clear_error(tmp_path):
    reg = identity((30, 40), 64)
    good = reg.save(tmp_path / "good.zip").read_bytes()

    def refused(name, data, match):
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(RegistrationFormatError, match=match) as info:
            Registration.load(path)
        assert str(path) in str(info.value)
        assert isinstance(info.value, FileFormatError)
        return path

    refused("truncated.zip", good[: len(good) // 2], "not a readable registration|damaged")
    bad = bytearray(good)
    at = good.index(b"u.npy") + 200  # inside the first array's data
    bad[at] ^= 0xFF
    refused("flipped.zip", bytes(bad), "damaged")
    path = tmp_path / "version.zip"
    path.write_bytes(good)
    _rewrite(path, meta={"version": 7})
    with pytest.raises(RegistrationFormatError, match="version 7"):
        Registration.load(path)
    _rewrite(path, meta={"version": 1, "format": "envmatte"})
    with pytest.raises(RegistrationFormatError, match="of another format"):
        Registration.load(path)
    path = tmp_path / "oversized.zip"
    path.write_bytes(good)
    _rewrite(path, meta={"version": 1, "format": "envmatte-registration", "shape": [60000, 60000]})
    with pytest.raises(RegistrationFormatError, match="GiB of arrays, more than"):
        Registration.load(path)
    path.write_bytes(good)
    _rewrite(path, extra={"padding.bin": bytes(1 << 20)})
    with pytest.raises(RegistrationFormatError, match="other or repeated members"):
        Registration.load(path)
    path = tmp_path / "pickled.zip"
    path.write_bytes(good)
    member = io.BytesIO()
    np.save(member, np.array([{"a": 1}] * 4, dtype=object).reshape(2, 2), allow_pickle=True)
    _rewrite(path, extra={"valid.npy": member.getvalue()})
    with pytest.raises(RegistrationFormatError, match="declares bool"):
        Registration.load(path)
    with pytest.raises(RegistrationFormatError, match="does not exist"):
        Registration.load(tmp_path / "absent.zip")


def test_missing_photographs_and_no_backdrop_are_explained():
    camera, resolution = SCALES["finer"]
    sequence = PatternSequence(resolution)
    photos = camera.photograph(sequence)
    name = f"stripe-y-{sequence.bits[-1]}"
    with pytest.raises(RegistrationError, match=name):
        register({k: p for k, p in photos.items() if k != name}, sequence)
    dark = {k: np.zeros_like(p) for k, p in photos.items()}
    with pytest.raises(RegistrationError, match="decoded to the backdrop"):
        register(dark, sequence)
