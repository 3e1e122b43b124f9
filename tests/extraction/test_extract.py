"""Extraction end to end on photographs rendered from known box-model mattes."""

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from envmatte.errors import ExtractionError, UsageError
from extraction.alpha import alpha_only
from extraction import extract as extract_module
from extraction.coverage import BOUNDARY, FOREGROUND, classify
from extraction.extract import FacePhotos, extract_matte
from extraction.matte import load_matte, save_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos


def _boxes(rng, n, shape, widest=None):
    """Random ``[lo, hi)`` texel intervals, log-uniform widths from 1 to ``widest``."""
    widest = widest or n
    width = np.clip(np.round(np.exp(rng.uniform(0, np.log(widest), shape))).astype(int), 1, widest)
    lo = (rng.uniform(0, 1, shape) * (n - width + 1)).astype(int)
    return lo, lo + width


def _rectangles(rng, n, m, h, w, widest=None):
    """``(m, h, w, 4)`` texture fractions of random boxes on an ``n``-texel face."""
    l, r = _boxes(rng, n, (m, h, w), widest)
    t, b = _boxes(rng, n, (m, h, w), widest)
    return np.stack([l, r, t, b], axis=-1) / n


def _disk_scene(rng, n=40, radius=13.0, faces=("back", "left")):
    """A disk object: boundary pixels with alpha in {1/8, ..., 1}, background empty."""
    y, x = np.mgrid[:n, :n]
    labels = classify((x - n / 2) ** 2 + (y - n / 2) ** 2 <= radius**2)
    m = len(faces)
    inside = labels > 0
    alpha = np.where(labels == FOREGROUND, 1.0, 0.0)
    alpha[labels == BOUNDARY] = rng.integers(1, 9, np.sum(labels == BOUNDARY)) / 8
    F = rng.uniform(0, 0.3, (n, n, 3)) * inside[..., None]
    R = rng.uniform(0.2, 0.8, (m, n, n, 3)) * inside[..., None]
    A = _rectangles(rng, n, m, n, n) * inside[..., None]
    # A rectangle that is the pixel's own cell makes 1 - alpha and R
    # indistinguishable; move those one texel.
    own = np.stack(np.broadcast_arrays(x, x + 1, y, y + 1), axis=-1) / n
    i, j = np.nonzero(np.all(np.isclose(A[0], own), axis=-1) & inside)
    A[0, i, j, :2] += np.where(A[0, i, j, 1] < 1, 1 / n, -1 / n)[:, None]
    return labels, F, alpha, R, A


def _photos(n, F, alpha, R, A, faces=("back", "left"), **kw):
    seq = PatternSequence(n)
    return seq, box_photos(seq, F, alpha, R, A, faces=faces, **kw)


def _texels(matte, n):
    return np.rint(matte.A * n).astype(int)


def test_noiseless_fully_covered_face_and_sidedrop_are_recovered_exactly():
    rng = np.random.default_rng(0)
    n = 64
    F = rng.uniform(0, 0.3, (n, n, 3))
    alpha = np.ones((n, n))
    R = rng.uniform(0.1, 0.9, (2, n, n, 3))
    A = _rectangles(rng, n, 2, n, n)
    dark = (0.03, 0.02, 0.05)  # the dark faces are not black
    seq, photos = _photos(n, F, alpha, R, A, dark=dark)
    matte = extract_matte(seq, photos)
    assert matte.faces == ("back", "left")
    assert np.array_equal(_texels(matte, n), np.rint(A * n).astype(int))
    np.testing.assert_allclose(matte.R, R, atol=1e-5)
    assert np.all(matte.alpha == 1)
    # While the backdrop shows its patterns the sidedrop shows `dark`, which
    # the backdrop's photographs see as part of the foreground colour.
    np.testing.assert_allclose(matte.F, F + R[1] * dark, atol=1e-5)
    assert matte.residual.max() < 1e-10


def test_boundary_pixels_get_the_planted_alpha_step_and_background_gets_no_model():
    rng = np.random.default_rng(1)
    n = 40
    labels, F, alpha, R, A = _disk_scene(rng, n)
    seq, photos = _photos(n, F, alpha, R, A)
    matte = extract_matte(seq, photos)
    boundary = labels == BOUNDARY
    assert len(np.unique(alpha[boundary])) == 8
    assert np.array_equal(matte.alpha, alpha.astype(np.float32))
    covered = labels > 0
    assert np.array_equal(_texels(matte, n)[:, covered], np.rint(A * n).astype(int)[:, covered])
    np.testing.assert_allclose(matte.R, R, atol=1e-5)
    np.testing.assert_allclose(matte.F, F, atol=1e-5)
    background = ~covered
    assert np.all(matte.F[background] == 0) and np.all(matte.R[:, background] == 0)
    assert np.all(matte.A[:, background] == 0)
    assert matte.meta["pixels"] == {"covered": int(covered.sum()), "boundary": int(boundary.sum()), "total": n * n}


def test_an_opaque_object_gets_its_alpha_and_no_environment_like_the_alpha_only_matte():
    rng = np.random.default_rng(7)
    n = 32
    labels, _, alpha, R, A = _disk_scene(rng, n, radius=10.0)
    F = alpha[..., None] * rng.uniform(0.1, 0.9, (n, n, 3))
    seq, photos = _photos(n, F, alpha, np.zeros_like(R), np.zeros_like(A))
    matte = extract_matte(seq, photos)
    # Over its own cell, 1 - alpha and R trade off exactly (alpha = 0 with
    # R = -1 fits an opaque pixel as well); the least R wins the tie.
    assert np.array_equal(matte.alpha, alpha.astype(np.float32))
    assert np.all(matte.R == 0) and np.all(matte.A == 0)
    np.testing.assert_allclose(matte.F, F, atol=1e-5)
    back = photos[0]
    solids = [pass_[name] for pass_ in (back.objects, back.references) for name in ("solid-0", "solid-1")]
    F_baseline, alpha_baseline = alpha_only(*solids, guard=0.05)
    np.testing.assert_allclose(alpha_baseline, matte.alpha, atol=1e-5)
    np.testing.assert_allclose(F_baseline, matte.F, atol=1e-5)


def test_a_noisy_opaque_edge_comes_out_as_plain_alpha_off_the_grid():
    rng = np.random.default_rng(9)
    n = 32
    labels, _, alpha, R, A = _disk_scene(rng, n, radius=10.0)
    boundary = labels == BOUNDARY
    alpha[boundary] = rng.uniform(0.2, 1.0, np.sum(boundary))  # anywhere, not on the grid
    F = alpha[..., None] * rng.uniform(0.1, 0.9, (n, n, 3))
    seq, photos = _photos(n, F, alpha, np.zeros_like(R), np.zeros_like(A), noise=0.002, rng=rng)
    matte = extract_matte(seq, photos)
    # Noise picks one of the grid's alpha with R of the pixel's own cell
    # making up the difference; folded back, that is the pixel's own alpha.
    assert np.mean(np.all(matte.R[:, labels > 0] == 0, axis=-1)) > 0.98
    assert np.all(np.abs(matte.alpha - alpha)[labels > 0] < 0.02)


def test_a_coloured_straight_view_keeps_only_the_colour_alpha_cannot_carry():
    rng = np.random.default_rng(10)
    n = 24
    labels, F, alpha, R, A = _disk_scene(rng, n, radius=8.0, faces=("back",))
    y, x = np.mgrid[:n, :n]
    straight = labels == BOUNDARY
    A[0, straight] = (np.stack([x, x + 1, y, y + 1], axis=-1) / n)[straight]
    # A reddish tint seen through the pixel's own cell.
    R[0, straight] = rng.uniform(0.0, 0.3, (np.sum(straight), 1)) + [0.1, 0.0, 0.0]
    seq, photos = _photos(n, F, alpha, R, A, faces=("back",))
    matte = extract_matte(seq, photos)
    # The same light through the pixel's own cell: 1 - alpha + R is kept...
    through = 1 - alpha[..., None] + R[0]
    np.testing.assert_allclose((1 - matte.alpha[..., None] + matte.R[0])[straight], through[straight], atol=1e-5)
    # ...with the least R that carries the tint (within 0 <= alpha <= 1), and the rectangle.
    shift = np.clip(-R[0].mean(axis=-1), -alpha, 1 - alpha)
    np.testing.assert_allclose(matte.R[0, straight], (R[0] + shift[..., None])[straight], atol=1e-5)
    assert np.any(shift[straight] == -alpha[straight]) and np.any(np.abs(matte.R[0, straight].mean(axis=-1)) < 1e-6)
    assert np.array_equal(_texels(matte, n)[0, straight], np.rint(A[0, straight] * n).astype(int))


def test_uncovered_pixels_that_the_close_fills_come_out_empty():
    rng = np.random.default_rng(8)
    n = 32
    labels, F, alpha, R, A = _disk_scene(rng, n, radius=10.0)
    cut = labels > 0
    cut[16, 7:9] = False  # a notch in the disk's left edge
    F[~cut], alpha[~cut], R[:, ~cut], A[:, ~cut] = 0, 0, 0, 0
    cleaned = classify(cut)
    filled = ~cut & (cleaned > 0)
    assert np.sum(filled) == 1 and np.all(cleaned[filled] == BOUNDARY)
    seq, photos = _photos(n, F, alpha, R, A)
    matte = extract_matte(seq, photos)
    assert matte.meta["pixels"]["covered"] == int(np.sum(cleaned > 0))
    # alpha = 0 fits exactly with no model; so do 1 - alpha = 7/8 with R = 1/8
    # of the pixel's own cell, and so on: the least R wins.
    assert np.all(matte.alpha[filled] == 0) and np.all(matte.F[filled] == 0)
    assert np.all(matte.R[:, filled] == 0) and np.all(matte.A[:, filled] == 0)


def test_an_empty_scene_gives_an_empty_matte():
    n = 16
    zeros = np.zeros((n, n))
    seq, photos = _photos(n, np.zeros((n, n, 3)), zeros, np.zeros((2, n, n, 3)), np.zeros((2, n, n, 4)))
    calls = []
    matte = extract_matte(seq, photos, progress=lambda done, total: calls.append((done, total)))
    assert calls == [(0, 0)] and matte.meta["tiles"] == 0
    assert np.all(matte.alpha == 0) and np.all(matte.F == 0) and np.all(matte.R == 0) and np.all(matte.A == 0)
    assert np.all(matte.residual == 0)


def test_with_noise_rectangles_are_within_one_texel():
    rng = np.random.default_rng(2)
    n = 32
    labels, F, alpha, R, A = _disk_scene(rng, n, radius=11.0)
    covered = labels > 0
    R = rng.uniform(0.5, 0.9, R.shape) * covered[..., None]
    A = _rectangles(rng, n, 2, n, n, widest=12) * covered[..., None]
    seq, photos = _photos(n, F, alpha, R, A, noise=0.01, rng=rng)
    # eps must clear the noise of a reference-object difference (sigma sqrt 2)
    # in all 36 channel-photographs, or the background turns covered.
    matte = extract_matte(seq, photos, ExtractionSettings(eps=0.1))
    assert np.all(np.abs(_texels(matte, n) - np.rint(A * n))[:, covered] <= 1)
    assert np.all(np.abs(matte.R - R)[:, covered] < 0.1)
    assert np.all(matte.alpha[labels == FOREGROUND] == 1) and np.all(matte.alpha[~covered] == 0)
    assert np.mean(matte.alpha[labels == BOUNDARY] == alpha[labels == BOUNDARY]) > 0.95
    # The residual is the noise: with F and R fitted to all twelve photographs
    # (two of twelve values per channel), ten sigma^2 per channel.
    assert np.median(matte.residual[:, covered]) == pytest.approx(3 * 10 / 12 * 1e-4, rel=0.3)


def test_photographs_at_another_resolution_than_the_pattern():
    rng = np.random.default_rng(3)
    h = w = 40  # of a 64-texel sequence: a pixel is 1.6 texels
    F = rng.uniform(0, 0.3, (h, w, 3))
    R = rng.uniform(0.2, 0.9, (1, h, w, 3))
    A = _rectangles(rng, w, 1, h, w)  # on whole pixels
    seq = PatternSequence(64)
    matte = extract_matte(seq, box_photos(seq, F, np.ones((h, w)), R, A))
    assert np.array_equal(np.rint(matte.A * w), np.rint(A * w))
    np.testing.assert_allclose(matte.R, R, atol=1e-5)


def test_guard_leaves_a_dead_channel_at_zero_and_solves_the_others():
    rng = np.random.default_rng(4)
    n = 16
    F = rng.uniform(0, 0.3, (n, n, 3))
    R = rng.uniform(0.3, 0.9, (1, n, n, 3))
    A = _rectangles(rng, n, 1, n, n)
    seq, photos = _photos(n, F, np.ones((n, n)), R, A, faces=("back",))
    back = photos[0]
    # A stuck red channel in the top rows: both solids photograph the same.
    for pass_ in (back.references, back.objects):
        pass_["solid-1"][:4, :, 0] = pass_["solid-0"][:4, :, 0]
    matte = extract_matte(seq, photos)
    assert np.all(np.isfinite(matte.F)) and np.all(np.isfinite(matte.residual))
    assert np.all(matte.R[0, :4, :, 0] == 0)
    np.testing.assert_allclose(matte.R[0, :, :, 1:], R[0, :, :, 1:], atol=1e-5)
    np.testing.assert_allclose(matte.R[0, 4:], R[0, 4:], atol=1e-5)
    assert np.array_equal(_texels(matte, n), np.rint(A * n).astype(int))


def test_r_min_gives_a_face_no_rectangle_where_it_is_not_seen():
    rng = np.random.default_rng(5)
    n = 16
    F = rng.uniform(0.2, 0.3, (n, n, 3))
    R = rng.uniform(0.3, 0.9, (2, n, n, 3))
    R[0, :, :8] = 0.005  # the backdrop barely seen in the left half
    R[1, 8:] = 0.0  # the sidedrop not at all in the bottom half
    A = _rectangles(rng, n, 2, n, n)
    seq, photos = _photos(n, F, np.ones((n, n)), R, A)
    matte = extract_matte(seq, photos)
    assert np.all(matte.R[0, :, :8] == 0) and np.all(matte.A[0, :, :8] == 0)
    assert np.all(matte.R[1, 8:] == 0) and np.all(matte.A[1, 8:] == 0)
    np.testing.assert_allclose(matte.R[0, :, 8:], R[0, :, 8:], atol=1e-5)
    assert np.array_equal(_texels(matte, n)[1, :8], np.rint(A[1, :8] * n).astype(int))
    # Unexplained, the faint backdrop stays in the residual, and F absorbs its mean.
    assert np.all(matte.residual[0, :, :8] > 0) and matte.residual[0, :, :8].max() < 1e-3
    assert matte.residual[1].max() < 1e-10


def _small_scene(seed=6, n=24):
    rng = np.random.default_rng(seed)
    labels, F, alpha, R, A = _disk_scene(rng, n, radius=8.0, faces=("back", "left", "right"))
    return _photos(n, F, alpha, R, A, faces=("back", "left", "right"), noise=0.002, rng=rng)


@pytest.mark.parametrize("pool", [ThreadPoolExecutor, ProcessPoolExecutor])
def test_executors_give_the_serial_result(pool, monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 97)
    seq, photos = _small_scene()
    serial = extract_matte(seq, photos)
    with pool(max_workers=2) as executor:
        parallel = extract_matte(seq, photos, executor=executor)
    assert parallel.meta["tiles"] == serial.meta["tiles"] == 3 * int(np.ceil(serial.meta["pixels"]["covered"] / 97))
    for name in ("F", "alpha", "R", "A", "residual"):
        assert np.array_equal(getattr(parallel, name), getattr(serial, name)), name


def test_progress_counts_every_tile_once(monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 50)
    seq, photos = _small_scene()
    calls = []
    matte = extract_matte(seq, photos, progress=lambda done, total: calls.append((done, total)))
    total = matte.meta["tiles"]
    assert total > 3 and calls == [(i, total) for i in range(total + 1)]


def test_matte_saves_and_loads_with_its_settings(tmp_path):
    seq, photos = _small_scene()
    settings = ExtractionSettings(eps=0.04, depth=None, alpha_steps=4)
    matte = extract_matte(seq, photos, settings)
    loaded = load_matte(save_matte(matte, tmp_path / "matte.npz"))
    assert loaded.faces == ("back", "left", "right")
    assert loaded.meta["settings"] == settings.to_dict()
    assert set(loaded.meta["seconds"]) == {"prepare", "solve", "total"}
    for name in ("F", "alpha", "R", "A", "residual"):
        assert np.array_equal(getattr(loaded, name), getattr(matte, name))
    # Four alpha steps: every alpha is a multiple of 1/4.
    assert np.all(np.isin(matte.alpha, [0, 0.25, 0.5, 0.75, 1]))


def _copy(photos):
    return [FacePhotos(p.name, dict(p.objects), None if p.references is None else dict(p.references)) for p in photos]


def _replace(face, kind, pattern, image):
    """Photographs with one replaced (``image``) or removed (None)."""

    def change(photos):
        photos = _copy(photos)
        pass_ = getattr(photos[face], kind)
        if image is None:
            del pass_[pattern]
        else:
            pass_[pattern] = image(pass_["solid-0"])
        return photos

    return change


def _set_references(face, references):
    def change(photos):
        photos = _copy(photos)
        photos[face].references = references(photos)
        return photos

    return change


FAULTS = {
    "missing": (_replace(1, "objects", "stripe-y-0", None), ["'left'", "'stripe-y-0'", "lacks"]),
    "shape": (_replace(1, "objects", "stripe-x-2", lambda im: im[:-1]), ["'left'", "'stripe-x-2'", "shape"]),
    "unknown": (_replace(0, "objects", "stripe-x-9", lambda im: im), ["'back'", "'stripe-x-9'"]),
    "integer": (_replace(0, "references", "solid-1", lambda im: im.astype(np.uint8)), ["'back'", "'solid-1'", "uint8"]),
    "nan": (_replace(0, "objects", "stripe-y-1", lambda im: im * np.nan), ["'back'", "'stripe-y-1'", "NaN"]),
    "sidedrop references": (_set_references(1, lambda photos: photos[0].references), ["'left'", "sidedrop"]),
    "no references": (_set_references(0, lambda photos: None), ["'back'", "reference"]),
    "twice": (lambda photos: [photos[0], photos[1], photos[1]], ["'left'", "twice"]),
    "none": (lambda photos: [], ["no faces"]),
}


@pytest.mark.parametrize("case", list(FAULTS))
def test_bad_photographs_raise_naming_the_face_and_pattern(case):
    seq, photos = _small_scene(n=8)
    change, words = FAULTS[case]
    with pytest.raises(ExtractionError) as info:
        extract_matte(seq, change(photos[:2]))
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize("bad", [{"eps": -1.0}, {"guard": 0.0}, {"coarse_cells": 0}, {"depth": -1}, {"alpha_steps": 0}])
def test_bad_settings_are_refused(bad):
    with pytest.raises(UsageError):
        ExtractionSettings(**bad)


def test_synthetic_photographs_follow_the_box_model():
    n = 8
    seq = PatternSequence(n)
    zeros = np.zeros((n, n))
    A = np.zeros((1, n, n, 4))
    A[0, 2, 3] = [5 / n, 6 / n, 0, 1]  # one texel column, the full height
    R = np.zeros((1, n, n, 3))
    R[0, 2, 3] = 0.5
    photos = box_photos(seq, np.zeros((n, n, 3)), zeros, R, A)[0]
    for p in seq:
        texture = seq.render(p)
        np.testing.assert_allclose(photos.references[p.name], texture, atol=1e-6)
        expected = texture.copy()
        expected[2, 3] += 0.5 * texture[:, 5].mean(axis=0)
        np.testing.assert_allclose(photos.objects[p.name], expected, atol=1e-6)


def test_box_rows_render_the_photographs_of_box_photos_a_band_at_a_time():
    from extraction.synthetic import box_rows

    rng = np.random.default_rng(2)
    h, w = 12, 16
    seq = PatternSequence(16, levels=3)
    F = rng.uniform(0, 0.2, (h, w, 3))
    alpha = rng.uniform(0, 1, (h, w))
    R = rng.uniform(0, 0.5, (1, h, w, 3))
    lo = rng.uniform(0, 0.6, (1, h, w, 2))
    A = np.concatenate([lo[..., :1], lo[..., :1] + rng.uniform(0, 0.4, (1, h, w, 1)), lo[..., 1:], lo[..., 1:] + 0.3], -1)
    A[0, 0, 0, 1] = A[0, 0, 0, 0]  # an empty rectangle
    whole = box_photos(seq, F, alpha, R, A)[0]
    for p in seq:
        for top in (0, 5):
            rows = slice(top, top + 5)
            obj, ref = box_rows(seq, p.name, F[rows], alpha[rows], R[0, rows], A[0, rows], top=top, height=h)
            np.testing.assert_allclose(obj, whole.objects[p.name][rows], atol=2e-6)
            np.testing.assert_allclose(ref, whole.references[p.name][rows], atol=2e-6)
