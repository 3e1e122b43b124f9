"""Gaussian footprints (the seed's section 5): the operator's table, its search, and rough glass on the virtual rig."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.virtual.backgrounds import SMOOTH
from extraction import gaussian, intervals
from extraction.extract import extract_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos
from rigd.evaluate import evaluate_scene

N = 64


def _profiles() -> np.ndarray:
    seq = PatternSequence(N)
    return np.stack([seq.profile(p) for p in seq.stripes("x")]).astype(np.float64)


def _weighted(profile: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """The Gaussian-weighted mean over texel centres within 3 sigma, summed directly: (J * 3,)."""
    x = np.arange(profile.shape[1]) + 0.5
    w = np.exp(-0.5 * ((x - mu) / sigma) ** 2) * (np.abs(x - mu) <= 3 * sigma)
    return (np.tensordot(profile, w, axes=([1], [0])) / w.sum()).reshape(-1)


def test_the_table_holds_gaussian_weighted_means_of_the_profiles():
    profile = _profiles()
    ladder = gaussian.sigmas(N)
    table = gaussian.blurred_table(profile, ladder)
    for k, m in [(8, 100), (12, 130), (16, 64), (20, 200)]:
        mu = m / gaussian.STEPS_PER_CELL
        np.testing.assert_allclose(table[k, m], _weighted(profile, mu, ladder[k]), atol=0.03)


def _planted(mu: np.ndarray, sigma: np.ndarray, R: np.ndarray, half: np.ndarray):
    """The search's centre, sigma and error for pixels that see Gaussians, from boxes ``mu -+ half``; and the
    boxes' error."""
    profile = _profiles()
    ladder = gaussian.sigmas(N)
    table = gaussian.blurred_table(profile, ladder)
    d = np.stack([_weighted(profile, m, s) for m, s in zip(mu, sigma)]).reshape(len(mu), -1, 3) * R[:, None, :]
    lo, hi = np.clip(np.round(mu - half), 0, N), np.clip(np.round(mu + half), 0, N)
    box_e = intervals.interval_error(d, R, intervals.prefix_sums(profile), lo, hi)
    return (*gaussian.search(d, R, table, ladder, lo, hi, box_e), box_e)


def test_the_search_finds_a_planted_gaussian_from_its_box():
    rng = np.random.default_rng(1)
    mu = rng.uniform(15, 49, 200)
    sigma = gaussian.sigmas(N)[rng.integers(10, 18, 200)]
    # The box of the same variance, as the box search would roughly find it.
    found_mu, found_sigma, e, box_e = _planted(mu, sigma, rng.uniform(0.3, 1.0, (200, 3)), np.sqrt(3.0) * sigma)
    assert np.median(np.abs(found_mu - mu)) < 0.3
    assert np.median(np.abs(np.log(found_sigma / sigma))) < 0.15
    assert np.median(e) < 0.1 * np.median(box_e)


def test_the_search_finds_centres_and_sigmas_between_the_tables_entries():
    rng = np.random.default_rng(2)
    mu = rng.uniform(20, 44, 200)
    # Half a rung from the ladder's sigmas, a centre anywhere between the quarter cells.
    sigma = gaussian.sigmas(N)[rng.integers(12, 18, 200)] * gaussian.RUNG**0.5
    found_mu, found_sigma, _, _ = _planted(mu, sigma, np.full((200, 3), 0.9), np.sqrt(3.0) * sigma)
    assert np.median(np.abs(found_mu - mu)) < 0.25 / gaussian.STEPS_PER_CELL
    assert np.median(np.abs(np.log(found_sigma / sigma))) < 0.25 * np.log(gaussian.RUNG)


def test_no_footprint_found_spans_past_the_axis_ends():
    """A rectangle cut at the texture's edge would move the centre and narrow the sigma a renderer reads."""
    mu = np.array([2.0, 4.0, 60.0, 62.5])
    sigma = np.full(4, gaussian.sigmas(N)[12])
    found_mu, found_sigma, _, _ = _planted(mu, sigma, np.full((4, 3), 0.9), 2 * sigma)
    tried = found_sigma > 0
    assert tried.any()
    reach = gaussian.SIDES * found_sigma[tried]
    assert np.all(found_mu[tried] - reach >= -1e-9) and np.all(found_mu[tried] + reach <= N + 1e-9)


@pytest.mark.slow
def test_gaussian_footprints_fit_rough_glass_better_than_boxes(tmp_path):
    """Many rays a pixel, so the tracer's lobe is smooth enough for its shape to matter (``bench_models.py --rays
    --resolution 32``: 35.6 dB as boxes, 38.8 as Gaussians at 256 rays; 31.4 and 31.6 at 16, a lobe of spikes)."""

    def smooth(**settings) -> float:
        scores, matte, _ = evaluate_scene(
            "rough-glass", tmp_path / str(settings), resolution=32, spp=256, settings=ExtractionSettings(**settings)
        )
        return float(np.mean([s.matte_db for s in scores if s.background in SMOOTH])), matte

    box, _ = smooth()
    gauss, matte = smooth(gaussian=True)
    assert gauss > box + 2.5, (box, gauss)
    assert matte.footprint is not None and matte.footprint[0].mean() > 0.1


def test_a_sidedrops_reflections_keep_their_boxes_with_gaussians_on(tmp_path):
    """Sidedrops' boxes are judged through the backdrop's black (``FaceSetup.pin``) whether or not the backdrop
    takes Gaussians: the mirror's reflections of the left sidedrop come out the same (64 x 64: 48.66 dB both)."""
    mattes = {
        g: evaluate_scene("mirror", tmp_path / str(g), resolution=24, spp=4, settings=ExtractionSettings(gaussian=g))[1]
        for g in (False, True)
    }
    left = mattes[False].faces.index("left")
    assert np.abs(mattes[False].R[left]).max() > 0.3  # the mirror does reflect the left sidedrop
    np.testing.assert_array_equal(mattes[True].R[left], mattes[False].R[left])
    np.testing.assert_array_equal(mattes[True].A[left], mattes[False].A[left])
    assert not mattes[True].footprint[left].any()


def _disc_photos(sigma: float | None, rng: np.random.Generator):
    """A refracting disc inside an opaque ring on a 32-texel rig, its pixels seeing boxes (``sigma`` None) or
    Gaussians of ``sigma`` cells at random centres; the glass mask and true centres ``(H, W, 2)`` in cells.

    A Gaussian is a mixture of uniforms (Khintchine): the centred box of half-width ``a`` weighted by ``a^2
    exp(-a^2 / 2 sigma^2)``, the chi distribution of three degrees of freedom. So its photographs are sums of box
    photographs, rendered by :mod:`extraction.synthetic` from the patterns, not from the profiles or tables."""
    n = 32
    y, x = np.mgrid[:n, :n]
    r = np.hypot(x - n / 2 + 0.5, y - n / 2 + 0.5)
    alpha, glass = (r < 12).astype(np.float64), r < 7
    F = np.where(alpha[..., None] > 0, 0.2, 0.0) * np.ones(3)
    centre = rng.uniform(10, 22, (n, n, 2))
    seq = PatternSequence(n)
    R = np.where(glass[None, ..., None], 0.7, 0.0)
    if sigma is None:
        A = np.concatenate([centre[..., :1] - 1.5, centre[..., :1] + 1.5, centre[..., 1:] - 1, centre[..., 1:] + 1], -1)
        return seq, box_photos(seq, F, alpha, R, (A / n)[None], noise=0.002, rng=rng), glass, centre
    (photos,) = box_photos(seq, F, alpha, np.zeros_like(R), np.zeros((1, n, n, 4)), noise=0.002, rng=rng)
    half = (np.arange(24) + 0.5) / 24 * 3.5 * sigma
    weight = half**2 * np.exp(-0.5 * (half / sigma) ** 2)
    for a, w in zip(half, weight / weight.sum()):
        A = np.concatenate([centre[..., :1] - a, centre[..., :1] + a, centre[..., 1:] - a, centre[..., 1:] + a], -1)
        (ring,) = box_photos(seq, np.zeros_like(F), np.ones_like(alpha), w * R, (A / n)[None])
        for name in photos.objects:
            photos.objects[name] = photos.objects[name] + ring.objects[name]
    return seq, [photos], glass, centre


@pytest.mark.parametrize("sigma", [None, 1.5])
def test_gaussians_are_searched_where_the_box_leaves_a_blurred_footprint_unexplained(sigma, monkeypatch):
    """Where a box explains the photographs to the noise, a Gaussian cannot be told from it: none is searched.
    A blurred footprint the box leaves unexplained still gets its Gaussian, at its centre and sigma."""
    searched = []

    def counting(d, *args):
        searched.append(len(d))
        return search(d, *args)

    search = gaussian.search
    monkeypatch.setattr(gaussian, "search", counting)
    seq, photos, glass, centre = _disc_photos(sigma, np.random.default_rng(5))
    matte = extract_matte(seq, photos, ExtractionSettings(gaussian=True))
    footprint = matte.footprint[0].astype(bool)
    if sigma is None:
        assert sum(searched) <= 0.02 * 2 * glass.sum(), searched  # two axes a pixel
        assert not footprint.any()
        return
    assert sum(searched) >= 2 * 0.9 * glass.sum()
    assert footprint[glass].mean() > 0.9 and not footprint[~glass].any()
    A = matte.A[0][glass & footprint] * 32  # in cells
    mid = np.stack([A[:, 0] + A[:, 1], A[:, 2] + A[:, 3]], -1) / 2
    assert np.median(np.abs(mid - centre[glass & footprint])) < 0.1
    assert np.median(np.abs((A[:, 1] - A[:, 0]) / 6 - sigma)) < 0.1 * sigma
