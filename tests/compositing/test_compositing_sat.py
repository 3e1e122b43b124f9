"""Summed-area tables, box means and the rectangle -> texel rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from compositing.sat import (
    box_mean,
    fixed_point_rows,
    fixed_point_step,
    fixed_point_table,
    fractional_box_mean,
    summed_area_table,
    texel_bounds,
)
from envmatte.errors import UsageError


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint8, np.int16])
@pytest.mark.parametrize("shape", [(1, 1, 3), (5, 7, 3), (9, 4, 2), (6, 5)])
def test_table_equals_brute_force_sums(shape, dtype) -> None:
    rng = np.random.default_rng(sum(shape))
    T = (rng.random(shape) * 100).astype(dtype)
    S = summed_area_table(T)
    assert S.shape == (shape[0] + 1, shape[1] + 1) + shape[2:]
    assert S.dtype == np.float64
    for y in range(shape[0] + 1):
        for x in range(shape[1] + 1):
            np.testing.assert_allclose(S[y, x], T[:y, :x].astype(np.float64).sum(axis=(0, 1)), rtol=1e-12)


def test_table_dtype_option() -> None:
    T = np.arange(12, dtype=np.uint8).reshape(3, 4)
    S = summed_area_table(T, dtype=np.int64)
    assert S.dtype == np.int64 and S[-1, -1] == 66 and S[2, 3] == T[:2, :3].sum()


@pytest.mark.parametrize(
    "bad", [np.zeros(5), np.zeros((2, 2, 2, 2)), np.zeros((3, 3), complex), np.zeros((2, 2), bool)]
)
def test_table_rejects_bad_images(bad) -> None:
    with pytest.raises(UsageError):
        summed_area_table(bad)


def test_box_mean_equals_slices() -> None:
    rng = np.random.default_rng(3)
    T = rng.random((11, 8, 3))
    S = summed_area_table(T)
    r0 = rng.integers(0, 11, 50)
    r1 = r0 + 1 + rng.integers(0, 11 - r0)
    c0 = rng.integers(0, 8, 50)
    c1 = c0 + 1 + rng.integers(0, 8 - c0)
    got = box_mean(S, r0, r1, c0, c1)
    want = [T[a:b, c:d].mean(axis=(0, 1)) for a, b, c, d in zip(r0, r1, c0, c1)]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # Bounds broadcast: rows against columns give a grid of means.
    assert box_mean(S, r0[:5, None], r1[:5, None], c0[:4], c1[:4]).shape == (5, 4, 3)
    assert box_mean(summed_area_table(T[..., 0]), 0, 11, 0, 8) == pytest.approx(T[..., 0].mean())


@pytest.mark.parametrize("box", [(2, 2, 0, 1), (0, 1, 3, 2), (-1, 1, 0, 1), (0, 5, 0, 1), (0, 1, 0, 9)])
def test_box_mean_rejects_empty_or_outside_boxes(box) -> None:
    with pytest.raises(UsageError, match="non-empty boxes"):
        box_mean(summed_area_table(np.ones((4, 8, 3))), *box)


def _centres_rule(lo: float, hi: float, n: int) -> tuple[int, int]:
    """The texels whose centres lie in [lo, hi), at least one, clipped."""
    inside = [k for k in range(n) if lo <= (k + 0.5) / n < hi]
    if inside:
        return inside[0], inside[-1] + 1
    k0 = min(max(math.ceil(lo * n - 0.5), 0), n - 1)
    return k0, k0 + 1


def test_texel_bounds_takes_the_texels_whose_centres_lie_inside() -> None:
    rng = np.random.default_rng(4)
    for n in (1, 2, 5, 16, 33):
        lo = np.concatenate([rng.random(200), np.arange(2 * n + 1) / (2 * n), [0.0, 1.0]])
        hi = np.clip(lo + rng.random(lo.size) * rng.choice([0.0, 0.01, 0.3, 1.0], lo.size), 0, 1)
        k0, k1 = texel_bounds(lo, hi, n)
        assert [(a, b) for a, b in zip(k0.tolist(), k1.tolist())] == [
            _centres_rule(a, b, n) for a, b in zip(lo.tolist(), hi.tolist())
        ]


def test_texel_bounds_of_float32_fractions_scale_in_float64() -> None:
    # float32(0.3) * 5 is 1.5000001 in float64 but exactly 1.5 in float32,
    # and ties go down: the float64 product decides.
    k0, _ = texel_bounds(np.float32([0.3]), np.float32([1.0]), 5)
    assert k0.tolist() == [2]


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.uint8, np.uint16])
@pytest.mark.parametrize("shape", [(1, 1, 3), (6, 5, 3), (6, 5, 2), (300, 400)])
def test_fixed_point_table_sums_the_texels_within_half_a_step(shape, dtype) -> None:
    rng = np.random.default_rng(sum(shape))
    top = {np.uint8: 255, np.uint16: 60000}.get(dtype, 3.5)  # 16-bit: too large for step 1 on 300 x 400
    T = (rng.random(shape) * top).astype(dtype)
    S, step = fixed_point_table(T)
    assert S.dtype == np.uint32 and S.shape == summed_area_table(T).shape
    texels = shape[0] * shape[1]
    levels = (2**32 - 1) // texels
    exact = np.dtype(dtype).kind == "u" and T.max() <= levels
    # The finest step that keeps every possible table in 32 bits: the largest texel is `levels` steps.
    assert step == 1 if exact else round(float(T.max()) / step) == levels
    for y in np.linspace(0, shape[0], 4).astype(int):
        for x in np.linspace(0, shape[1], 4).astype(int):
            error = np.abs(S[y, x] * step - T[:y, :x].astype(np.float64).sum(axis=(0, 1)))
            assert np.all(error == 0) if exact else np.all(error <= y * x * step / 2)


@pytest.mark.parametrize("bad", [-1e-3, np.nan, np.inf])
def test_fixed_point_table_refuses_what_it_cannot_hold(bad) -> None:
    T = np.ones((4, 5, 3), np.float32)
    T[2, 3, 1] = bad
    assert fixed_point_table(T) is None


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.uint8, np.uint16])
@pytest.mark.parametrize("shape", [(1, 1, 3), (2, 1, 3), (7, 5, 3), (9, 4, 2), (6, 5), (64, 48, 3)])
def test_strips_of_rows_fill_the_very_table(shape, dtype) -> None:
    # Any cut of the table's rows into strips, filled in any order over a
    # table of garbage, gives the whole table's integers bit for bit.
    rng = np.random.default_rng(sum(shape) + 1)
    top = {np.uint8: 255, np.uint16: 60000}.get(dtype, 3.5)
    T = (rng.random(shape) * top).astype(dtype)
    whole, step = fixed_point_table(T)
    assert fixed_point_step(T) == step
    rows = shape[0] + 1
    for cuts in ([], [1], [rows - 1], sorted({rows // 3, rows // 2, rows - 1}), list(range(1, rows))):
        edges = [0, *cuts, rows]
        strips = rng.integers(0, 2**32, whole.shape, dtype=np.uint64).astype(np.uint32)
        for start, stop in reversed(list(zip(edges[:-1], edges[1:]))):
            fixed_point_rows(T, step, start, stop, out=strips)
        np.testing.assert_array_equal(strips, whole)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fixed_point_step_is_the_largest_texel_over_the_levels_whatever_the_sign_bits(dtype) -> None:
    T = np.random.default_rng(5).random((40, 30, 3)).astype(dtype)
    levels = (2**32 - 1) // (40 * 30)
    assert fixed_point_step(T) == float(T.max()) / levels
    T[3, 4, 1] = -0.0  # the sign bit set, the value 0: still a texture fixed point holds
    assert fixed_point_step(T) == float(T.max()) / levels
    assert fixed_point_step(T[:, ::-2]) == float(T[:, ::-2].max()) / ((2**32 - 1) // (40 * 15))  # a view
    for bad in (-1e-30, -np.nan, np.nan, np.inf):
        T[7, 8, 2] = bad
        assert fixed_point_step(T) is None


@pytest.mark.parametrize("shape", [(5, 1, 3), (3, 2), (4, 3, 3)])
def test_strips_of_a_table_summing_past_2_to_the_31_wrap_as_the_table_does(shape) -> None:
    # Every texel the largest: a column's texels above a strip sum past the
    # int32 range that the strips' casts use.
    T = np.full(shape, 2.5, np.float32)
    whole, step = fixed_point_table(T)
    assert whole.max() > 2**31
    for cut in range(1, shape[0] + 1):
        strips = np.zeros_like(whole)
        fixed_point_rows(T, step, cut, shape[0] + 1, out=strips)
        fixed_point_rows(T, step, 0, cut, out=strips)
        np.testing.assert_array_equal(strips, whole)


def test_strips_refuse_rows_outside_the_table_and_tables_that_do_not_fit() -> None:
    T = np.ones((4, 5, 3), np.float32)
    with pytest.raises(UsageError, match="rows 2 to 6"):
        fixed_point_rows(T, 1.0, 2, 6, out=np.zeros((5, 6, 3), np.uint32))
    with pytest.raises(UsageError, match="uint32"):
        fixed_point_rows(T, 1.0, 0, 5, out=np.zeros((5, 6, 3), np.float64))


def test_fractional_box_means_equal_supersampled_means() -> None:
    # Edges on a grid 8 times finer than the texels: the texture repeated 8 x 8
    # times has whole sub-texels there, so plain slices give the exact means.
    rng = np.random.default_rng(4)
    k, (h, w) = 8, (5, 7)
    T = rng.random((h, w, 3))
    fine = np.repeat(np.repeat(T, k, axis=0), k, axis=1)
    y0 = rng.integers(0, h * k, 60)
    y1 = y0 + 1 + rng.integers(0, h * k - y0)
    x0 = rng.integers(0, w * k, 60)
    x1 = x0 + 1 + rng.integers(0, w * k - x0)
    got = fractional_box_mean(summed_area_table(T), x0 / (w * k), x1 / (w * k), y0 / (h * k), y1 / (h * k))
    want = [fine[a:b, c:d].mean(axis=(0, 1)) for a, b, c, d in zip(y0, y1, x0, x1)]
    np.testing.assert_allclose(got, want, rtol=1e-10)
    # Some boxes straddle texel edges without covering a texel: snapping could not give these.
    assert np.any((x1 - x0 < k) & (x0 // k != (x1 - 1) // k))


def test_fractional_box_inside_one_texel_or_empty_is_that_texel() -> None:
    T = np.arange(12.0).reshape(3, 4)
    S = summed_area_table(T)
    # Inside texel (1, 2); empty in x at 0.6 (texel column 2); clipped off the right edge (column 3).
    got = fractional_box_mean(S, [0.51, 0.6, 1.2], [0.74, 0.6, 1.5], [0.34, 0.4, 0.0], [0.6, 0.5, 1 / 3])
    np.testing.assert_allclose(got, [T[1, 2], T[1, 2], T[0, 3]], rtol=1e-12)
