"""Solids, camera rays and monitor texels follow the geometry contract."""

import numpy as np
import pytest

from drivers.virtual import geometry as g


def _ray(origin, direction):
    d = np.asarray(direction, float)
    return np.array([origin], float), np.array([d / np.linalg.norm(d)])


def test_sphere_interval_and_normals():
    o, d = _ray((0.1, 0.0, -2.0), (0, 0, 1))
    t_in, t_out, n_in, n_out = g.sphere((0, 0, 0), 0.3).interval(o, d)
    half = np.sqrt(0.3**2 - 0.1**2)
    np.testing.assert_allclose([t_in[0], t_out[0]], [2.0 - half, 2.0 + half])
    np.testing.assert_allclose(n_in[0], [0.1 / 0.3, 0.0, -half / 0.3])
    np.testing.assert_allclose(n_out[0], [0.1 / 0.3, 0.0, half / 0.3])


def test_a_miss_is_an_empty_interval():
    o, d = _ray((0.5, 0.0, -2.0), (0, 0, 1))
    for solid in (g.sphere((0, 0, 0), 0.3), g.box((0, 0, 0), (0.2, 0.2, 0.2)), g.finite_cylinder((0, 0, 0), 0.3, 0.5)):
        t_in, t_out, _, _ = solid.interval(o, d)
        assert t_in[0] > t_out[0]


def test_rotated_plate_is_crossed_obliquely():
    plate = g.box((0, 0, 0), (0.25, 0.25, 0.01), g.rotation((0, 1, 0), 45.0))
    o, d = _ray((0.0, 0.0, -2.0), (0, 0, 1))
    t_in, t_out, n_in, n_out = plate.interval(o, d)
    assert t_out[0] - t_in[0] == pytest.approx(0.02 * np.sqrt(2))
    np.testing.assert_allclose(n_in[0], [-np.sqrt(0.5), 0.0, -np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(n_out[0], -n_in[0], atol=1e-12)


def test_lens_has_the_asked_thickness_and_a_rim():
    lens = g.lens((0, 0, 0), curvature_radius=0.8, thickness=0.14)
    o, d = _ray((0.0, 0.0, -2.0), (0, 0, 1))
    t_in, t_out, n_in, _ = lens.interval(o, d)
    assert t_out[0] - t_in[0] == pytest.approx(0.14)
    np.testing.assert_allclose(n_in[0], [0, 0, -1], atol=1e-12)
    rim = np.sqrt(0.8**2 - 0.73**2)
    for x, meets in ((rim - 1e-3, True), (rim + 1e-3, False)):
        t_in, t_out, _, _ = lens.interval(*_ray((x, 0.0, -2.0), (0, 0, 1)))
        assert (t_in[0] < t_out[0]) == meets


def test_finite_cylinder_is_capped():
    rod = g.finite_cylinder((0, 0, 0), radius=0.2, height=0.6)
    across = rod.interval(*_ray((-2.0, 0.1, 0.0), (1, 0, 0)))
    assert across[1][0] - across[0][0] == pytest.approx(0.4)
    np.testing.assert_allclose(across[2][0], [-1, 0, 0], atol=1e-12)
    along = rod.interval(*_ray((0.05, -2.0, 0.0), (0, 1, 0)))
    assert along[1][0] - along[0][0] == pytest.approx(0.6)
    np.testing.assert_allclose(along[2][0], [0, -1, 0])
    above = rod.interval(*_ray((-2.0, 0.31, 0.0), (1, 0, 0)))
    assert above[0][0] > above[1][0]


def test_stratified_jitter_puts_one_sample_per_stratum():
    jitter = g.stratified_jitter(8, np.random.default_rng(0), 5)  # 4 columns x 2 rows
    assert jitter.shape == (5, 8, 2)
    assert np.all((jitter >= 0) & (jitter < 1))
    cells = np.floor(jitter * [4, 2]).astype(int)
    for p in range(5):
        assert len({tuple(c) for c in cells[p]}) == 8


def test_camera_ray_lands_in_its_pixel_cell_of_the_backdrop():
    shape = (4, 8)
    pixels = np.array([0, 13, 31])
    jitter = np.array([[[0.25, 0.75]], [[0.5, 0.5]], [[0.9, 0.1]]])
    o, d = g.camera_rays(shape, pixels, jitter, camera_distance=3.0)
    np.testing.assert_allclose(o, [[0, 0, -3.0]] * 3)
    p = o + ((0.5 - o[:, 2]) / d[:, 2])[:, None] * d
    i, j = np.divmod(pixels, 8)
    np.testing.assert_allclose(p[:, 0], (j + jitter[:, 0, 0]) / 8 - 0.5)
    np.testing.assert_allclose(p[:, 1], 0.5 - (i + jitter[:, 0, 1]) / 4)


@pytest.mark.parametrize(
    "target, face, u, v",
    [
        ((-0.49, 0.49, 0.5), "back", 0, 0),
        ((0.49, -0.49, 0.5), "back", 9, 9),
        ((0.1, 0.25, 0.5), "back", 6, 2),
        ((-0.5, 0.49, -0.49), "left", 0, 0),
        ((-0.5, 0.0, 0.45), "left", 9, 5),
        ((0.5, 0.49, 0.49), "right", 0, 0),
        ((0.5, -0.3, -0.45), "right", 9, 8),
    ],
)
def test_monitor_texels_follow_the_contract(target, face, u, v):
    faces = ("back", "left", "right")
    o = np.zeros((1, 3))
    d = np.array([target]) / np.linalg.norm(target)
    hit, texel = g.hit_monitors(o, d, faces, 10)
    assert faces[hit[0]] == face
    assert divmod(int(texel[0]), 10) == (v, u)


def test_monitor_backs_are_black_and_absent_monitors_let_light_by():
    # From outside the box, through the right monitor's back toward the left one.
    o, d = _ray((1.0, 0.0, 0.0), (-1, 0, 0))
    hit, _ = g.hit_monitors(o, d, ("back", "left", "right"), 8)
    assert hit[0] == -2
    hit, _ = g.hit_monitors(o, d, ("back", "left"), 8)
    assert hit[0] == 1
    up, _ = g.hit_monitors(*_ray((0, 0, 0), (0, 1, 0)), ("back", "left", "right"), 8)
    assert up[0] == -1
