"""The compiled loops of extraction.tiles' colour fit and clips against plain numpy formulas, to the bit."""

import numpy as np
import pytest

from extraction.coverage import CLIPPED_SHARE
from extraction.intervals import pairwise_sum, prefix_sums
from extraction.tiles import _clip_levels, _line, _photo_means, _residual_sums, _squares, _uniform


def _numpy_line(y, m, use):
    """The straight line per channel as numpy temporaries write it."""
    used = use.sum(axis=1)
    count = np.maximum(used, 1)
    my, mm = np.sum(y * use, axis=1) / count, np.sum(m * use, axis=1) / count
    dm, dy = (m - mm[:, None]) * use, (y - my[:, None]) * use
    spread = np.sum(dm**2, axis=1)
    safe = np.where(spread > 1e-12, spread, 1.0)
    r = np.sum(dm * dy, axis=1) / safe
    left = np.sum((dy - r[:, None] * dm) ** 2, axis=1) / np.maximum(count - 2, 1) / safe
    return r, my, mm, spread, left, used


def _photos(rng, pixels, k):
    """Lines ``y = f + r m`` with noise, some with a constant ``m`` (no slope), and random photographs left out."""
    m = rng.uniform(0.0, 1.0, (pixels, k, 3))
    m[: pixels // 8] = 0.5
    y = rng.uniform(0, 0.2, (pixels, 1, 3)) + rng.uniform(-1, 1, (pixels, 1, 3)) * m
    y += rng.normal(0, 0.01, y.shape)
    use = rng.random((pixels, k, 3)) < 0.6
    use[:, :2] = True
    return y, m, use


@pytest.mark.parametrize("k", [3, 22, 50])
def test_the_line_is_numpys_to_the_bit(k):
    y, m, use = _photos(np.random.default_rng(k), 400, k)
    for mask in (use, np.ones(use.shape, bool)):
        got, want = _line(y, m, mask), _numpy_line(y, m, mask)
        assert len(got) == len(want) == 6
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("k", [2, 22, 50])
def test_the_residual_and_the_sums_are_numpys_to_the_bit(k):
    rng = np.random.default_rng(10 + k)
    y, m, _ = _photos(rng, 300, k)
    F, R = rng.uniform(0, 0.3, (300, 3)).astype(np.float32), rng.uniform(-1, 1, (300, 3))
    error, sums = np.empty(300), np.zeros((300, 7, 3))
    _residual_sums(y, m, F, R, error, sums)
    np.testing.assert_array_equal(error, np.sum((y - F[:, None] - R[:, None] * m) ** 2, axis=(1, 2)))
    above = m - m[:, 1:2]
    want = [y.sum(axis=1), (y * y).sum(axis=1), (y * above).sum(axis=1), above.sum(axis=1), (above * above).sum(axis=1)]
    np.testing.assert_array_equal(sums[:, 2:], np.stack(want, axis=1))
    assert not sums[:, :2].any()  # the weighted estimates are the caller's


@pytest.mark.parametrize("n", [1, 7, 8, 127, 128, 129, 300, 1000, 5000])
def test_the_pairwise_sum_is_numpys(n):
    a = np.random.default_rng(n).standard_normal(n)
    assert pairwise_sum(a) == np.sum(a)


def test_the_clip_levels_are_the_least_and_greatest_values_where_enough_sit_there():
    rng = np.random.default_rng(3)
    raw = rng.uniform(0.1, 0.9, (500, 9, 3)).astype(np.float32)
    raw[rng.random(raw.shape) < 0.2] = 0.0
    raw[..., 1][rng.random(raw.shape[:2]) < 0.3] = 1.0
    raw[0, 0, 2] = 0.95  # one value at the top of channel 2: too few for a clip
    lo, hi = _clip_levels(raw)
    flat = raw.reshape(-1, 3)
    least, most = flat.min(axis=0).astype(np.float64), flat.max(axis=0).astype(np.float64)
    enough = CLIPPED_SHARE * len(flat)
    np.testing.assert_array_equal(lo, np.where(np.sum(flat == least.astype(np.float32), 0) >= enough, least, -np.inf))
    np.testing.assert_array_equal(hi, np.where(np.sum(flat == most.astype(np.float32), 0) >= enough, most, np.inf))
    assert lo.tolist() == [0.0, 0.0, 0.0] and hi[1] == 1.0 and hi[2] == np.inf


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_photographs_means_are_numpys_to_the_bit(dtype):
    photos = np.random.default_rng(5).uniform(0, 1, (700, 21, 3)).astype(dtype)
    np.testing.assert_array_equal(_photo_means(photos), photos.mean(axis=1, dtype=np.float64))


def test_uniform_is_where_no_cell_or_every_cell_the_box_touches_is_on():
    rng = np.random.default_rng(6)
    stripes = (rng.random((9, 40, 3)) < 0.5) + rng.normal(0, 0.05, (9, 40, 3))  # 9 profiles of 40 cells
    prefix = prefix_sums(stripes)
    lo = rng.uniform(-1, 38, 500)
    hi = lo + rng.uniform(0.5, 6, 500)
    on = stripes.transpose(1, 0, 2).reshape(40, -1) > 0.5
    a, b = np.clip(np.floor(lo), 0, 40).astype(int), np.clip(np.ceil(hi), 0, 40).astype(int)
    want = [on[i:j].all(axis=0) | ~on[i:j].any(axis=0) for i, j in zip(a, b)]
    np.testing.assert_array_equal(_uniform(prefix, lo, hi), np.array(want))


@pytest.mark.parametrize("k", [1, 9, 50])
def test_the_squares_are_numpys_to_the_bit(k):
    d = np.random.default_rng(k).standard_normal((200, k, 3))
    np.testing.assert_array_equal(_squares(d), np.sum(d**2, axis=(1, 2)))


def test_the_unclipped_profiles_are_made_once_for_every_tile_that_asks():
    """Each cell's level censored as if unclipped, and the same sums (one read-only array) for a copy."""
    from extraction.coverage import censored_level
    from extraction.tiles import unclipped_prefix

    rng = np.random.default_rng(4)
    clipped = np.clip(rng.choice([0.0, 1.0], (2, 40, 3)) + rng.normal(0, 0.02, (2, 40, 3)), 0.0, 1.0)
    prefix = prefix_sums(clipped)
    lo, hi = np.zeros(3), np.ones(3)
    made = unclipped_prefix(prefix, 0.02, lo, hi)
    cells = censored_level(np.diff(prefix, axis=0), 0.02, np.zeros(6), np.ones(6))
    np.testing.assert_array_equal(made, np.concatenate([np.zeros((1, 6)), np.cumsum(cells, axis=0)]))
    assert np.any(made != prefix)  # the clipped cells' levels moved
    assert unclipped_prefix(prefix.copy(), 0.02, lo, hi) is made and not made.flags.writeable
    assert unclipped_prefix(prefix, 0.03, lo, hi) is not made  # another noise, other levels


@pytest.mark.parametrize("backdrop", [True, False])
def test_the_colour_fits_photographs_are_numpys_to_the_bit(backdrop):
    from extraction.tiles import _photo_rows

    rng = np.random.default_rng(7)
    objects, references = (rng.uniform(0, 1, (50, 6, 3)).astype(np.float32) for _ in range(2))
    rows = np.sort(rng.choice(50, 30, replace=False))
    beta = rng.uniform(0, 1, 30)
    out = np.full((30, 9, 3), np.nan)
    _photo_rows(objects, references, backdrop, rows, beta, out, 2)
    y = objects[rows].astype(np.float64)
    want = y - beta[:, None, None] * references[rows] if backdrop else y
    np.testing.assert_array_equal(out[:, 2:8], want)
    assert np.all(np.isnan(out[:, :2])) and np.all(np.isnan(out[:, 8:]))  # only its own columns
