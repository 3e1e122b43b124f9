"""Sub-texel rectangles: the fractions of each stripe colour a pixel sees place its footprint's edges."""

from __future__ import annotations

import numpy as np

from compositing.composite import composite
from extraction import intervals
from extraction.extract import extract_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos

N = 64


def _setup(n: int = N):
    seq = PatternSequence(n)
    prefix = intervals.prefix_sums(np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(np.float64))
    return prefix, intervals.mean_table(prefix), intervals.axis_grid(n, texels=n, coarse_cells=16, depth=None)


def _observe(prefix: np.ndarray, lo: np.ndarray, hi: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``d^j = R M(T^j, [lo, hi))`` at fractional ends, from the profiles' exact integral."""
    cells = np.arange(prefix.shape[0])

    def at(x):
        return np.stack([np.interp(x, cells, prefix[:, i]) for i in range(prefix.shape[1])], axis=1)

    means = (at(hi) - at(lo)) / (hi - lo)[:, None]
    return means.reshape(len(lo), -1, 3) * R[:, None, :]


def _straddling(rng, count: int):
    """Footprints narrower than two texels that cross the texel edge ``edge``."""
    edge = rng.integers(1, N, count).astype(np.float64)
    left, right = rng.uniform(0.1, 0.9, count), rng.uniform(0.1, 0.9, count)
    return edge, edge - left, edge + right


def test_a_footprint_across_a_texel_edge_gets_the_edge_at_the_fraction_it_sees():
    rng = np.random.default_rng(3)
    prefix, table, grid = _setup()
    edge, lo, hi = _straddling(rng, 2000)
    R = rng.uniform(0.3, 1.0, (len(lo), 3))
    d = _observe(prefix, lo, hi, R)
    whole_lo, whole_hi, whole_e = intervals.search(d, R, prefix, table, grid)
    f_lo, f_hi, f_e = intervals.refine_fraction(d, R, prefix, whole_lo, whole_hi, whole_e, levels=4, margin=0.0)
    assert np.all((f_lo >= 0) & (f_hi <= N) & (f_hi > f_lo))
    truth = (edge - lo) / (hi - lo)
    found = np.clip((edge - f_lo) / (f_hi - f_lo), 0, 1)
    whole = np.clip((edge - whole_lo) / (whole_hi - whole_lo), 0, 1)
    # The fraction left of the edge, which is all the photographs can tell, to a 16th of a texel's steps.
    assert np.median(np.abs(found - truth)) < 0.03
    assert np.mean(np.abs(found - truth) < 0.1) > 0.95
    assert np.median(np.abs(whole - truth)) > 0.1  # whole cells cannot say it
    assert np.all(f_e <= whole_e + 1e-12) and np.median(f_e) < 0.01 * np.median(whole_e)


def test_inside_one_texel_the_whole_cell_is_kept():
    """Every sub-interval of a texel sees the same colours: no width is made up."""
    prefix, table, grid = _setup()
    lo = np.arange(N, dtype=np.float64) + 0.3
    R = np.full((N, 3), 0.8)
    d = _observe(prefix, lo, lo + 0.4, R)
    whole_lo, whole_hi, whole_e = intervals.search(d, R, prefix, table, grid)
    f_lo, f_hi, _ = intervals.refine_fraction(d, R, prefix, whole_lo, whole_hi, whole_e, levels=3, margin=1e-12)
    np.testing.assert_array_equal(f_lo, np.arange(N))
    np.testing.assert_array_equal(f_hi, np.arange(N) + 1)


def test_sub_texel_rectangles_composite_sharper_over_a_texture_finer_than_the_backdrop():
    """A magnifying object on synthetic box data: half-texel footprints at eighth-texel positions."""
    n, scale = 32, 8
    rng = np.random.default_rng(5)
    seq = PatternSequence(n)
    F = np.zeros((n, n, 3))
    alpha = np.ones((n, n))
    R = np.full((1, n, n, 3), 0.9)
    centre = rng.integers(4, 8 * n - 4, (n, n, 2)) / 8.0
    A = np.concatenate([centre[..., :1] - 0.25, centre[..., :1] + 0.25, centre[..., 1:] - 0.25, centre[..., 1:] + 0.25],
                       axis=-1)[None] / n
    photos = box_photos(seq, F, alpha, R, A, noise=0.002, rng=rng)
    texels = rng.uniform(0.0, 1.0, (n, n, 3))
    fine = {"back": np.repeat(np.repeat(texels, scale, 0), scale, 1)}
    from extraction.matte import EnvironmentMatte

    truth = composite(
        EnvironmentMatte(F=F.astype(np.float32), alpha=alpha.astype(np.float32), R=R.astype(np.float32),
                         A=A.astype(np.float32), residual=np.zeros((1, n, n), np.float32), faces=("back",)),
        fine,
    )
    errors = {}
    for sub in (0, 3):
        matte = extract_matte(seq, photos, ExtractionSettings(subtexel=sub))
        errors[sub] = float(np.mean((composite(matte, fine) - truth) ** 2))
    assert errors[3] < 0.05 * errors[0], errors
