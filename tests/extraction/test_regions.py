"""Two regions per pixel (the seed's figure 9): the search against planted regions, the matte's members,
compositing, and the tilted plate on the virtual rig against the tracer's truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from compositing.composite import composite
from drivers.virtual.backgrounds import SMOOTH
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.rig import VirtualRig
from envmatte.errors import MatteFormatError
from extraction import regions as regions_module
from extraction.extract import extract_matte
from extraction.intervals import axis_grid, face_table, interval_error, interval_means, prefix_sums
from extraction.matte import TWO_BOXES, EnvironmentMatte, load_matte, save_matte
from extraction.patterns import PatternSequence
from extraction.regions import apart, rounding, two_boxes
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos
from rigd.evaluate import environments, finer, object_mask, psnr, truth
from rigd.extract import extract_session
from rigd.session import Session
from rigd.simulate import simulate

N = 64
NOISE = 0.002


def _axis():
    seq = PatternSequence(N)
    prefix = prefix_sums(np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(np.float64))
    return prefix, face_table(prefix), axis_grid(N, texels=N, coarse_cells=16, depth=None)


def _planted(rng, count):
    lo = rng.integers(0, N - 4, count)
    return lo, lo + rng.integers(1, 5, count)


def _light(prefix, interval, R):
    return R[:, None, :] * interval_means(prefix, *interval).reshape(len(R), -1, 3)


def test_two_planted_regions_of_different_colours_are_found_exactly():
    """The known geometry: two intervals per axis and two coefficients, each region's the same in both axes."""
    axis = _axis()
    prefix = axis[0]
    rng = np.random.default_rng(3)
    count = 200
    x1, x2, y1, y2 = (_planted(rng, count) for _ in range(4))
    r1, r2 = rng.uniform(0.05, 0.8, (count, 3)), rng.uniform(0.05, 0.8, (count, 3))
    dx = _light(prefix, x1, r1) + _light(prefix, x2, r2) + rng.normal(0, NOISE, (count, 6, 3))
    dy = _light(prefix, y1, r1) + _light(prefix, y2, r2) + rng.normal(0, NOISE, (count, 6, 3))
    fit = two_boxes([dx, dy], r1 + r2, [axis, axis], np.full(count, np.inf), variance=2 * NOISE**2,
                    penalty=40.0, r_min=0.01)  # fmt: skip
    one, two = np.stack([*x1, *y1], axis=1), np.stack([*x2, *y2], axis=1)
    right = np.all(fit.bounds1 == one, axis=1) & np.all(fit.bounds2 == two, axis=1)
    swapped = np.all(fit.bounds1 == two, axis=1) & np.all(fit.bounds2 == one, axis=1)
    assert np.mean(right | swapped) >= 0.9
    R1 = np.where(swapped[:, None], fit.R2, fit.R1)
    assert np.median(np.abs(R1 - r1)[right | swapped]) < 0.01
    np.testing.assert_allclose(fit.R1 + fit.R2, r1 + r2)


@pytest.mark.parametrize("texels", [32, 64])
def test_pairs_of_one_colour_are_taken_only_where_the_photographs_tell_them(texels):
    """Known geometry: two grey regions, 1 to 4 texels each. Each stripe photograph then says one number about the
    pair: at 32 texels (5 a axis) no more than a pair's 9 unknowns and one, at 64 a fit to the noise must say it."""
    seq = PatternSequence(texels)
    prefix = prefix_sums(np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(np.float64))
    axis = (prefix, face_table(prefix), axis_grid(texels, texels=texels, coarse_cells=16, depth=None))
    rng = np.random.default_rng(3)
    count = 200

    def planted():
        lo = rng.integers(0, texels - 4, count)
        return lo, lo + rng.integers(1, 5, count)

    x1, x2, y1, y2 = (planted() for _ in range(4))
    grey = rng.uniform(0.3, 0.9, (count, 1)) * np.ones(3)
    share = rng.uniform(0.2, 0.8, (count, 1))
    r1, r2 = share * grey, (1 - share) * grey
    J = len(seq.stripes("x"))
    dx = _light(prefix, x1, r1) + _light(prefix, x2, r2) + rng.normal(0, NOISE, (count, J, 3))
    dy = _light(prefix, y1, r1) + _light(prefix, y2, r2) + rng.normal(0, NOISE, (count, J, 3))
    variance = 2 * NOISE**2
    fit = two_boxes([dx, dy], r1 + r2, [axis, axis], np.full(count, np.inf), variance=variance, penalty=40.0,
                    r_min=0.01, explained=3.5 * variance)  # fmt: skip
    one, two = np.stack([*x1, *y1], axis=1), np.stack([*x2, *y2], axis=1)
    right = np.all(fit.bounds1 == one, axis=1) & np.all(fit.bounds2 == two, axis=1)
    right |= np.all(fit.bounds1 == two, axis=1) & np.all(fit.bounds2 == one, axis=1)
    if texels == 32:
        assert not fit.take.any()
    else:
        assert fit.take.sum() >= 10 and np.mean(right[fit.take]) >= 0.5, (fit.take.sum(), np.mean(right[fit.take]))


def test_a_pixel_that_sees_one_region_does_not_pay_for_a_second():
    axis = _axis()
    prefix = axis[0]
    rng = np.random.default_rng(4)
    count = 100
    x, y = _planted(rng, count), _planted(rng, count)
    R = rng.uniform(0.2, 0.9, (count, 3))
    dx = _light(prefix, x, R) + rng.normal(0, NOISE, (count, 6, 3))
    dy = _light(prefix, y, R) + rng.normal(0, NOISE, (count, 6, 3))
    # the one box's own error: the noise it leaves
    one = np.sum((dx - _light(prefix, x, R)) ** 2, axis=(1, 2)) + np.sum((dy - _light(prefix, y, R)) ** 2, axis=(1, 2))
    fit = two_boxes([dx, dy], R, [axis, axis], one, variance=2 * NOISE**2, penalty=40.0, r_min=0.01)
    assert fit.take.mean() <= 0.02


def test_what_rounding_a_boxs_sides_leaves_is_bounded():
    """Known geometry: boxes with sides anywhere, stored on eighths of a cell; the bound against the error left."""
    prefix = _axis()[0]
    rng = np.random.default_rng(6)
    count = 400
    lo = rng.uniform(0, N - 6, (count, 2))
    hi = lo + rng.uniform(0.3, 5.0, (count, 2))
    R = rng.uniform(0.1, 0.9, (count, 3))
    d = [_light(prefix, (lo[:, k], hi[:, k]), R) for k in range(2)]
    stored = np.round(np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1]], axis=1) * 8) / 8
    left = sum(interval_error(d[k], R, prefix, stored[:, 2 * k], stored[:, 2 * k + 1]) for k in range(2))
    bound = rounding(d, R, [prefix, prefix], stored, step=1 / 8)
    assert np.mean(bound >= left) >= 0.95
    assert np.median(left / np.maximum(bound, 1e-300)) > 0.05  # a bound, not a wall


def test_a_face_of_one_box_a_pixel_searches_almost_no_second_region(monkeypatch):
    """Noiseless photographs of one box a pixel whose sides are no eighths of a texel: every pixel's error is
    above the variance floor, yet what its stored sides leave is all of it."""
    n = 32
    rng = np.random.default_rng(8)
    width = np.exp(rng.uniform(np.log(1 / n), np.log(0.25), (2, n, n)))
    start = rng.uniform(0.0, 1.0 - width)
    A = np.stack([start[0], start[0] + width[0], start[1], start[1] + width[1]], axis=-1)[None]
    R = rng.uniform(0.2, 0.8, (1, n, n, 3))
    F = rng.uniform(0.0, 0.1, (n, n, 3))
    seq = PatternSequence(n)
    photos = box_photos(seq, F, np.ones((n, n)), R, A)
    searched = []

    def counted(offsets, *args, **kwargs):
        searched.append(len(offsets[0]))
        return two_boxes(offsets, *args, **kwargs)

    monkeypatch.setattr(regions_module, "two_boxes", counted)
    matte = extract_matte(seq, photos, ExtractionSettings(regions=True))
    assert sum(searched) <= 0.05 * n * n, searched
    assert np.mean((matte.model & 127) == TWO_BOXES) <= 0.005


def test_rectangles_apart_need_a_cell_between_them_on_one_axis():
    first = np.array([[0.0, 2.0, 0.0, 2.0]] * 3)
    second = np.array([[3.0, 4.0, 0.0, 2.0], [2.0, 4.0, 1.0, 3.0], [0.0, 2.0, 2.5, 4.0]])
    assert apart(first, second).tolist() == [True, False, False]
    assert apart(second, first).tolist() == [True, False, False]


def _matte(second: bool) -> EnvironmentMatte:
    h, w = 2, 3
    A2 = np.zeros((1, h, w, 4), np.float32)
    A2[0, 0, 0] = 0.5, 1.0, 0.0, 0.5
    R2 = np.zeros((1, h, w, 3), np.float32)
    R2[0, 0, 0] = 0.25
    return EnvironmentMatte(
        F=np.zeros((h, w, 3), np.float32), alpha=np.ones((h, w), np.float32),
        R=np.full((1, h, w, 3), 0.5, np.float32), A=np.tile(np.float32([0, 0.5, 0, 0.5]), (1, h, w, 1)),
        residual=np.zeros((1, h, w), np.float32), faces=("back",),
        A2=A2 if second else None, R2=R2 if second else None,
    )  # fmt: skip


def test_the_second_region_composites_as_one_more_term_of_its_face():
    texture = np.random.default_rng(5).random((8, 8, 3)).astype(np.float32)
    out = composite(_matte(True), {"back": texture})
    first = 0.5 * texture[:4, :4].mean(axis=(0, 1))
    np.testing.assert_allclose(out[0, 0], first + 0.25 * texture[:4, 4:].mean(axis=(0, 1)), rtol=1e-4)
    np.testing.assert_allclose(out[1, 2], first, rtol=1e-4)
    np.testing.assert_allclose(composite(_matte(False), {"back": texture}), out * 0 + first, rtol=1e-4)


@pytest.mark.parametrize("compact", [False, True])
def test_the_second_region_survives_the_file(tmp_path, compact):
    matte = _matte(True)
    back = load_matte(save_matte(matte, tmp_path / "m.npz", compact=compact))
    np.testing.assert_array_equal(back.A2, matte.A2)
    np.testing.assert_array_equal(back.R2, matte.R2)
    assert load_matte(save_matte(_matte(False), tmp_path / "old.npz")).A2 is None


def test_a_second_rectangle_needs_its_coefficient():
    matte = _matte(True)
    with pytest.raises(MatteFormatError, match="A2 and R2 belong together"):
        dataclasses.replace(matte, R2=None)


@pytest.mark.slow
def test_the_tilted_plate_shows_most_of_its_pixels_two_separated_regions_of_the_backdrop():
    rig = VirtualRig("tilted-plate", resolution=32, spp=16, faces=("back",))
    inside = object_mask(rig) & (rig.transport.coverage >= 1.0)
    regions = rig.transport.regions("back")
    assert np.mean(regions[inside] >= 2) > 0.7
    assert np.all(regions[~object_mask(rig)] == 1)  # the empty rig's pixels see their own texel


@pytest.mark.slow
def test_two_boxes_composite_the_tilted_plates_two_region_pixels_better_than_one(tmp_path):
    """Against the tracer's truth over backgrounds never shown, on the pixels whose transport has two regions."""
    rig = VirtualRig("tilted-plate", resolution=32, spp=16, camera=VirtualCamera(noise=NOISE, gamma=2.2))
    session = Session.open(simulate(rig, tmp_path / "plate", sequence=PatternSequence(32)).session)
    inside = object_mask(rig)
    two = inside & (rig.transport.regions("back") >= 2)
    mattes = {on: extract_session(session, ExtractionSettings(regions=on)) for on in (False, True)}
    chosen = (mattes[True].model & 127) == TWO_BOXES
    assert chosen.sum() >= 0.5 * two.sum() and np.mean(two[chosen]) >= 0.9
    assert mattes[False].A2 is None and not np.any(mattes[True].A2[1:])  # the sidedrops see one region each
    gains, whole = [], []
    for name, env in environments(rig.faces, rig.texture_resolution).items():
        if name not in SMOOTH:
            continue
        expected = truth(rig, env)
        images = {on: composite(m, finer(env)) for on, m in mattes.items()}
        gains.append(psnr(images[True], expected, two) - psnr(images[False], expected, two))
        whole.append(psnr(images[True], expected, inside) - psnr(images[False], expected, inside))
    assert min(gains) > 2.0, gains
    assert min(whole) > 1.0, whole


@pytest.mark.slow
def test_two_boxes_cost_the_glass_sphere_nothing_at_32_texels(tmp_path):
    """Against the tracer's truth: clear glass, its reflections and refractions of one colour, 5 stripes an axis.
    The pairs the search found there composited 0.3 dB below one box over the smooth backgrounds."""
    rig = VirtualRig("glass-sphere", resolution=32, spp=16, camera=VirtualCamera(noise=NOISE, gamma=2.2))
    session = Session.open(simulate(rig, tmp_path / "sphere", sequence=PatternSequence(32)).session)
    inside = object_mask(rig)
    mattes = {on: extract_session(session, ExtractionSettings(regions=on)) for on in (False, True)}
    for name, env in environments(rig.faces, rig.texture_resolution).items():
        expected = truth(rig, env)
        scores = {on: psnr(composite(m, finer(env)), expected, inside) for on, m in mattes.items()}
        assert scores[True] >= scores[False] - 0.05, (name, scores)
