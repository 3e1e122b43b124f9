"""Coarse coverage and the three pixel classes of section 3.1."""

import numpy as np
import pytest
from scipy import ndimage

from extraction.coverage import BACKGROUND, BOUNDARY, FOREGROUND, classify, covered


def _disk(n=41, radius=12.0):
    y, x = np.mgrid[:n, :n]
    return (x - n // 2) ** 2 + (y - n // 2) ** 2 <= radius**2


def test_a_pixel_is_covered_if_any_pattern_differs_in_any_channel():
    ref = np.zeros((4, 4, 3), np.float32)
    obj_a, obj_b = ref.copy(), ref.copy()
    obj_a[1, 1, 2] = 0.031
    obj_b[2, 3, 0] = -0.5
    obj_b[0, 0, 1] = 0.029  # below eps
    mask = covered([(ref, obj_a), (ref, obj_b)], eps=0.03)
    assert mask.tolist() == [[False] * 4, [False, True, False, False], [False, False, False, True], [False] * 4]


def test_disk_classes_are_open_close_with_the_trimmed_silhouette_put_back():
    disk = _disk()
    labels = classify(disk)
    assert labels.dtype == np.uint8
    box = np.ones((5, 5), bool)
    opened = ndimage.binary_closing(ndimage.binary_opening(disk, box), box)
    assert 0 < np.sum(disk & ~opened) <= 12  # the open alone trims the pixelated disk's four tips
    assert np.array_equal(labels != BACKGROUND, disk)  # they are put back
    assert np.array_equal(labels == FOREGROUND, ndimage.binary_erosion(disk, box))
    # The band is two pixels wide: a boundary pixel is within two pixels
    # (Chebyshev) of the background, a foreground pixel farther.
    y, x = np.nonzero(~disk)
    for label, near in ((BOUNDARY, True), (FOREGROUND, False)):
        for i, j in zip(*np.nonzero(labels == label)):
            assert (np.min(np.maximum(np.abs(y - i), np.abs(x - j))) <= 2) == near
    assert labels[20, 7:12].tolist() == [BACKGROUND, BOUNDARY, BOUNDARY, BOUNDARY, FOREGROUND]


def test_a_thin_spike_on_the_silhouette_is_kept_but_a_lone_one_is_not():
    disk = _disk()
    spiky = disk.copy()
    spiky[20, 3:8] = True  # a one-pixel-wide spike out of the left edge
    spiky[2, 2:6] = True  # a lone line far from the disk
    labels = classify(spiky)
    # The open cuts the spike back to the disk's own edge (column 9 of row 20);
    # what lies within the box's reach of that (two pixels) is put back.
    assert labels[20, 7] == labels[20, 8] == BOUNDARY
    assert np.all(labels[20, 3:7] == BACKGROUND) and np.all(labels[2] == BACKGROUND)


def test_specks_and_holes_are_cleaned():
    disk = _disk()
    noisy = disk.copy()
    noisy[2, 2] = True  # a stray covered speck
    noisy[20, 20] = False  # a stray hole
    noisy[3, 30:32] = True  # a two-pixel speck
    labels = classify(noisy)
    assert np.array_equal(labels, classify(disk))


def test_a_fully_covered_image_is_all_foreground_and_an_empty_one_all_background():
    assert np.all(classify(np.ones((16, 16), bool)) == FOREGROUND)
    assert np.all(classify(np.zeros((16, 16), bool)) == BACKGROUND)


def test_noise_level_measures_the_camera_not_the_picture():
    from extraction.coverage import coverage_threshold, noise_level

    rng = np.random.default_rng(3)
    rows, cols = np.mgrid[0:120, 0:160]
    vignetted = (0.9 - 0.3 * ((rows - 60) ** 2 + (cols - 80) ** 2) / 10000.0)[..., None].repeat(3, axis=2)
    for sigma in (0.0005, 0.004, 0.02):
        noisy = vignetted + rng.normal(0.0, sigma, vignetted.shape)
        assert noise_level(noisy) == pytest.approx(sigma, rel=0.1)
    assert noise_level(vignetted) < 1e-3  # a smooth fall-off is not noise
    assert coverage_threshold(0.03, 0.001) == 0.03 and coverage_threshold(0.03, 0.02) == pytest.approx(0.14)


def test_residual_variance_sees_through_a_sensor_clipped_at_black_and_white():
    """Stripes at full scale, as the virtual camera photographs them: half of every value's noise is clipped."""
    from extraction.coverage import residual_variance

    rng = np.random.default_rng(7)
    sigma = 0.02
    pairs = []
    for k in range(12):
        level = (np.indices((64, 64))[1][..., None] >> (k % 6) & 1) * np.ones(3)  # 0 or 1, the clip's two ends
        ref, obj = (np.clip(level + rng.normal(0, sigma, level.shape), 0, 1).astype(np.float32) for _ in range(2))
        pairs.append((ref, obj))
    plain = np.mean([np.mean((o - r) ** 2) for r, o in pairs])
    assert 0.3 < plain / (2 * sigma**2) < 0.4  # what the clipped values show
    v = residual_variance(pairs, np.ones((64, 64), bool), noise=0.0)
    assert v == pytest.approx(2 * sigma**2, rel=0.1)
    # the same stripes between the clips are left as they are
    mid = [tuple((0.3 + 0.4 * (r > 0.5) + rng.normal(0, sigma, r.shape)).astype(np.float32) for _ in "ro") for r, _ in pairs]
    assert residual_variance(mid, np.ones((64, 64), bool), noise=0.0) == pytest.approx(
        np.median(np.mean([np.mean((o - r) ** 2, axis=-1) for r, o in mid], axis=0)) * 1.05
    )


def _squares_by_groups(ref, obj, where):
    """The clip-corrected squares straight from their definition, group by group, in numpy."""
    from extraction.coverage import LEVELS_APART, clipped_variance_ratio

    squares = (obj.astype(np.float64) - ref) ** 2
    for c in range(3):
        r, o, sq = ref[:, c], obj[:, c], squares[:, c]
        lo, hi = min(r[where].min(), o[where].min()), max(r[where].max(), o[where].max())
        two = hi - lo > LEVELS_APART * np.sqrt(np.mean(sq[where]))
        dark = (r + o < lo + hi) if two else np.zeros(len(r), bool)
        for group, clip in ((dark, lo), (~dark, hi)):
            size = np.count_nonzero(group & where)
            if size:
                at_clip = np.count_nonzero((r == clip) & group & where) + np.count_nonzero((o == clip) & group & where)
                sq[group] /= clipped_variance_ratio(at_clip / (2 * size))
    return squares.mean(axis=1)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_unclipped_squares_are_those_of_each_group_to_the_bit(dtype):
    """Stripes and solids, clipped or not, with and without rows left out of the measure."""
    from extraction.coverage import unclipped_squares

    rng = np.random.default_rng(3)
    for k in range(12):
        n = 500 + 97 * k
        level = rng.choice([0.0, 1.0], (n, 3)) if k % 3 else np.full((n, 3), rng.uniform(0.0, 1.0))
        ref, obj = (np.clip(level + rng.normal(0, 0.01, level.shape), 0, 1).astype(dtype) for _ in range(2))
        where = np.ones(n, bool) if k % 2 else rng.uniform(size=n) < 0.7
        assert np.array_equal(unclipped_squares(ref, obj, where=where), _squares_by_groups(ref, obj, where))
    assert np.array_equal(unclipped_squares(ref, obj), _squares_by_groups(ref, obj, np.ones(n, bool)))
    # a gap between the levels right at the noise threshold: decided on numpy's own mean
    ref = np.zeros((144, 3), dtype)
    obj = ref.copy()
    obj[0] = 0.5
    assert np.array_equal(unclipped_squares(ref, obj), _squares_by_groups(ref, obj, np.ones(144, bool)))
