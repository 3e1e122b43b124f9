"""The one-dimensional interval search of section 3.3 on profiles of the real patterns."""

import numpy as np
import pytest

from extraction import intervals
from extraction.patterns import PatternSequence


def _profiles(res: int, n: int) -> np.ndarray:
    """Stripe profiles of a ``res``-texel sequence photographed over ``n`` pixels (box resampling)."""
    seq = PatternSequence(res)
    tex = np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(np.float64)
    cum = np.concatenate([np.zeros((len(tex), 1, 3)), np.cumsum(tex, axis=1)], axis=1)
    edges = np.arange(n + 1) * res / n
    k = np.minimum(np.floor(edges).astype(int), res - 1)
    at = cum[:, k] + (edges - k)[None, :, None] * tex[:, k]
    return (at[:, 1:] - at[:, :-1]) * (n / res)


def _setup(res: int, n: int, depth=None):
    prefix = intervals.prefix_sums(_profiles(res, n))
    return prefix, intervals.mean_table(prefix), intervals.axis_grid(n, texels=res, coarse_cells=16, depth=depth)


def _boxes(rng, n: int, count: int):
    """Intervals of log-uniform width from 1 to n, plus both extremes at both ends."""
    width = np.clip(np.round(np.exp(rng.uniform(0, np.log(n), count))).astype(int), 1, n)
    lo = (rng.uniform(0, 1, count) * (n - width + 1)).astype(int)
    lo = np.concatenate([lo, [0, n - 1, 0]])
    hi = np.concatenate([lo[:count] + width, [1, n, n]])
    return lo, hi


def _observe(prefix, lo, hi, R):
    """``d^j = R M(T^j, [lo, hi))`` for each pixel: (P, J, 3)."""
    n1, k = prefix.shape
    means = (prefix[hi] - prefix[lo]) / (hi - lo)[:, None]
    return means.reshape(len(lo), k // 3, 3) * R[:, None, :]


@pytest.mark.parametrize("res, n", [(512, 512), (64, 64), (100, 100), (37, 37), (512, 300), (256, 200)])
def test_noiseless_boxes_are_found_exactly(res, n):
    rng = np.random.default_rng(res * 1000 + n)
    prefix, table, grid = _setup(res, n)
    lo, hi = _boxes(rng, n, 6000)
    R = rng.uniform(0.05, 1.0, (len(lo), 3))
    found_lo, found_hi, error = intervals.search(_observe(prefix, lo, hi, R), R, prefix, table, grid)
    wrong = np.flatnonzero((found_lo != lo) | (found_hi != hi))
    assert wrong.size == 0, [(lo[i], hi[i], found_lo[i], found_hi[i]) for i in wrong[:5]]
    assert np.all(error < 1e-20)


def test_every_single_texel_and_every_width_from_the_left_edge():
    n = 128
    prefix, table, grid = _setup(n, n)
    lo = np.concatenate([np.arange(n), np.zeros(n, int), np.arange(n)])
    hi = np.concatenate([np.arange(n) + 1, np.arange(n) + 1, np.full(n, n)])
    R = np.tile([0.8, 0.5, 0.3], (len(lo), 1))
    found_lo, found_hi, _ = intervals.search(_observe(prefix, lo, hi, R), R, prefix, table, grid)
    assert np.array_equal(found_lo, lo) and np.array_equal(found_hi, hi)


def test_one_channel_of_reflectance_is_enough():
    rng = np.random.default_rng(3)
    prefix, table, grid = _setup(64, 64)
    lo, hi = _boxes(rng, 64, 2000)
    R = np.zeros((len(lo), 3))
    R[:, 1] = rng.uniform(0.1, 1.0, len(lo))  # green only: the complement of every bit
    found_lo, found_hi, _ = intervals.search(_observe(prefix, lo, hi, R), R, prefix, table, grid)
    assert np.array_equal(found_lo, lo) and np.array_equal(found_hi, hi)


def test_with_noise_narrow_boxes_are_within_one_texel_and_the_optimum_is_global():
    rng = np.random.default_rng(4)
    n = 64
    prefix, table, grid = _setup(n, n)
    width = rng.integers(1, 17, 1500)
    lo = rng.integers(0, n - width + 1)
    hi = lo + width
    R = rng.uniform(0.5, 1.0, (len(lo), 3))
    d = _observe(prefix, lo, hi, R) + rng.normal(0, 0.01, (len(lo), prefix.shape[1] // 3, 3))
    R_seen = R + rng.normal(0, 0.014, R.shape)
    found_lo, found_hi, error = intervals.search(d, R_seen, prefix, table, grid)
    assert np.all(np.abs(found_lo - lo) <= 1) and np.all(np.abs(found_hi - hi) <= 1)
    # Exhaustively: no interval fits better than the one found.
    a, b = np.triu_indices(n + 1, 1)
    means = ((prefix[b] - prefix[a]) / (b - a)[:, None]).reshape(len(a), -1, 3)
    for p in range(0, len(lo), 15):
        every = np.sum((d[p][None] - R_seen[p] * means) ** 2, axis=(1, 2))
        assert error[p] <= every.min() + 1e-12


def test_depth_limits_refinement_to_coarser_ends():
    n = 512
    prefix, table, grid = _setup(n, n, depth=2)
    assert grid.offsets.shape == (2, 2 * intervals.WINDOW + 1)
    lo, hi = np.array([43, 0]), np.array([203, 5])
    R = np.full((2, 3), 0.7)
    found_lo, found_hi, _ = intervals.search(_observe(prefix, lo, hi, R), R, prefix, table, grid)
    # Two halvings of 32-texel cells: ends on multiples of 8.
    assert np.all(found_lo % 8 == 0) and np.all(found_hi % 8 == 0)
    assert np.all(np.abs(found_lo - lo) <= 8) and np.all(np.abs(found_hi - hi) <= 8)


def test_profiles_average_across_the_axis_and_prefix_sums_start_at_zero():
    rng = np.random.default_rng(5)
    refs = [rng.uniform(size=(4, 6, 3)).astype(np.float32) for _ in range(2)]
    px = intervals.profiles(refs, "x")
    py = intervals.profiles(refs, "y")
    assert px.shape == (2, 6, 3) and py.shape == (2, 4, 3)
    np.testing.assert_allclose(px[1, 2], refs[1][:, 2].mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(py[0, 3], refs[0][3].mean(axis=0), rtol=1e-6)
    prefix = intervals.prefix_sums(px)
    assert prefix.shape == (7, 6) and np.all(prefix[0] == 0)
    np.testing.assert_allclose(prefix[6, 3:6], px[1].sum(axis=0))
    table = intervals.mean_table(prefix)
    np.testing.assert_allclose(table[1, 4], np.sum(px[:, 1:4].mean(axis=1) ** 2, axis=0))


def test_coarse_cells_are_power_of_two_blocks_of_texels():
    grid = intervals.axis_grid(100, texels=100, coarse_cells=16, depth=None)
    assert grid.coarse.tolist() == list(range(0, 100, 8)) + [100]
    assert grid.offsets[:, -1].tolist() == [8, 4, 2]
    # Photographs at another scale than the pattern keep the blocks' edges.
    grid = intervals.axis_grid(256, texels=512, coarse_cells=16, depth=None)
    assert grid.coarse[1] == 16 and grid.offsets[-1, -1] == 2


def test_with_noise_the_beam_almost_always_reaches_the_global_optimum():
    rng = np.random.default_rng(6)
    n = 256
    prefix, table, grid = _setup(n, n)
    lo, hi = _boxes(rng, n, 2000)
    R = rng.uniform(0.05, 1.0, (len(lo), 3))
    d = _observe(prefix, lo, hi, R) + rng.normal(0, 0.01, (len(lo), prefix.shape[1] // 3, 3))
    _, _, error = intervals.search(d, R, prefix, table, grid)
    # Every interval, by the expanded form of the module notes.
    a, b = np.triu_indices(n + 1, 1)
    weights = (R[:, None, :] * d).reshape(len(lo), -1)
    best = np.concatenate([
        np.min(
            np.sum(d[s] ** 2, axis=(1, 2))[:, None]
            - 2 * ((weights[s] @ prefix[b].T) - (weights[s] @ prefix[a].T)) / (b - a)
            + R[s] ** 2 @ table[a, b].T,
            axis=1,
        )
        for s in np.array_split(np.arange(len(lo)), 20)
    ])
    missed = np.sum(error > best + 1e-9)
    assert missed <= 4  # a greedy search without the beam misses about twenty


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_compiled_interval_error_is_numpys_sum_to_the_bit(dtype):
    rng = np.random.default_rng(7)
    prefix, _, _ = _setup(64, 64)
    lo = rng.uniform(0, 40, 300)
    hi = lo + rng.uniform(0, 20, 300)
    hi[:10] = lo[:10]  # empty: nothing explained
    d = rng.normal(0, 0.5, (300, prefix.shape[1] // 3, 3)).astype(dtype)
    R = rng.uniform(-0.2, 1.0, (300, 3)).astype(dtype)
    means = intervals.interval_means(prefix, lo, hi).reshape(d.shape)
    expected = np.sum((d - R[:, None, :] * means) ** 2, axis=(1, 2))
    got = intervals.interval_error(d, R, prefix, lo, hi)
    assert np.array_equal(got, expected)
    assert np.array_equal(got[:10], np.sum(d[:10].astype(np.float64) ** 2, axis=(1, 2)))
