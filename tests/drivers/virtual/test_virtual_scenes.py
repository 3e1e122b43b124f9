"""Traced scenes behave physically: energy, box filter, magnification, colour..."""

import numpy as np
import pytest

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.geometry import FACES
from drivers.virtual.rig import VirtualRig
from drivers.virtual.scenes import Dielectric, Scene, SceneObject, build_scene, scene_names
from drivers.virtual.tracer import trace
from drivers.virtual.transport import LightTransport, build_transport
from envmatte.errors import SimulationError

pytestmark = pytest.mark.slow
ALL_FACES = tuple(FACES)


def _footprints(transport: LightTransport, face: str, pixels: np.ndarray):
    """Per pixel: texel-space extent (u, v) of the texels that carry >= 1% of
    its weight, and the weighted centroid and standard deviation in u."""
    n = transport.texture_resolution
    matrix = transport.matrices[face][1]
    extent, centroid, spread = [], [], []
    for p in pixels:
        row = matrix.getrow(p)
        keep = row.data >= 0.01 * row.data.sum()
        v, u = np.divmod(row.indices[keep], n)
        w = row.data[keep]
        extent.append((np.ptp(u) + 1, np.ptp(v) + 1))
        cu = np.average(u, weights=w)
        centroid.append(cu)
        spread.append(np.sqrt(np.average((u - cu) ** 2, weights=w)))
    return np.array(extent), np.array(centroid), np.array(spread)


def _covered(transport: LightTransport) -> np.ndarray:
    return np.flatnonzero(transport.coverage.ravel() == 1.0)


# --- registry -------------------------------------------------------------


def test_unknown_scene_names_the_known_ones():
    with pytest.raises(SimulationError) as info:
        build_scene("teapot")
    assert "teapot" in str(info.value)
    for name in scene_names():
        assert name in str(info.value)
    with pytest.raises(SimulationError):
        VirtualRig("teapot")


@pytest.mark.parametrize("name", scene_names())
def test_every_scene_sits_inside_the_view(name):
    scene = build_scene(name)
    assert scene.name == name and scene.description
    t = VirtualRig(scene, resolution=16, spp=2).transport
    assert t.coverage.mean() > 0.05
    border = np.concatenate([t.coverage[0], t.coverage[-1], t.coverage[:, 0], t.coverage[:, -1]])
    np.testing.assert_array_equal(border, 0.0)
    assert np.all(np.isfinite(t.ambient))


# --- the empty rig ----------------------------------------------------------


def test_empty_rig_is_the_identity_at_equal_resolution():
    empty = VirtualRig("glass-sphere", resolution=12, spp=4).empty
    np.testing.assert_array_equal(empty.ambient, 0.0)
    for c in range(3):
        np.testing.assert_allclose(empty.matrices["back"][c].toarray(), np.eye(144), atol=1e-6)
    assert empty.matrices["left"][0].nnz == 0 and empty.matrices["right"][0].nnz == 0, "sides are out of view"


def test_empty_photograph_is_the_box_filtered_pattern():
    rig = VirtualRig("magnifier", resolution=16, texture_resolution=32, spp=16, camera=VirtualCamera(noise=0.0))
    pattern = np.random.default_rng(0).random((32, 32, 3))
    box = pattern.reshape(16, 2, 16, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(rig.empty.render({"back": pattern}), box, atol=1e-6)
    shot = rig.photograph({"back": pattern}, with_object=False)
    assert np.abs(shot - box * 65535).max() <= 0.51  # rounding, and float32 transport


# --- energy -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["glass-sphere", "magnifier", "glass-cylinder"])
def test_clear_glass_conserves_energy(name):
    """Without absorption every ray's throughput ends on a monitor or in the room."""
    result = trace(build_scene(name), (24, 24), 24, 8, ALL_FACES, seed=0, max_depth=24, min_weight=1e-9)
    total = result.room_weight.reshape(-1, 3).copy()
    for dep in result.deposits.values():
        for c in range(3):
            total[:, c] += np.bincount(dep.pixel, weights=dep.weight[:, c], minlength=len(total))
    assert total.max() <= 1.0 + 1e-9
    assert total.min() >= 0.995
    # At the default depth and pruning the losses stay small.
    t = VirtualRig(name, resolution=24, spp=8).transport
    default = sum(t.face_weight(f) for f in t.faces) + t.room_weight
    assert default.max() <= 1.0 + 1e-5 and default.mean() > 0.999


def test_absorbing_glass_loses_light():
    t = VirtualRig("tinted-glasses", resolution=24, spp=4).transport
    total = sum(t.face_weight(f) for f in t.faces) + t.room_weight
    assert total[t.coverage == 1.0].min() < 0.5


# --- what objects do to footprints ------------------------------------------


def test_magnifier_footprints_are_smaller_than_a_pixel_cell():
    rig = VirtualRig("magnifier", resolution=32, texture_resolution=128, spp=16, faces=("back",))
    rows, cols = np.divmod(_covered(rig.transport), 32)
    centre = _covered(rig.transport)[np.hypot(rows - 15.5, cols - 15.5) < 6]
    extent, _, spread = _footprints(rig.transport, "back", centre)
    own_extent, _, own_spread = _footprints(rig.empty, "back", centre)
    np.testing.assert_array_equal(own_extent, 4)  # the empty rig: a pixel's own 4 x 4 texel cell
    assert np.all(extent < 4)
    assert np.median(spread) < 0.6 * np.median(own_spread)
    # Neighbouring pixels see points of the backdrop less than a cell apart, in order.
    row16 = np.array([p for p in centre if p // 32 == 16])
    step = np.median(np.diff(_footprints(rig.transport, "back", row16)[1]))
    assert 0 < step < 4 / 1.5, "upright and magnified at least 1.5x"


def test_glass_sphere_inverts_the_backdrop():
    t = VirtualRig("glass-sphere", resolution=32, texture_resolution=128, spp=8, faces=("back",)).transport
    middle = np.array([16 * 32 + j for j in range(12, 21)])
    assert np.all(t.coverage.ravel()[middle] == 1.0)
    steps = np.diff(_footprints(t, "back", middle)[1])
    assert np.all(steps < 0), "left and right swap through a ball lens"
    assert np.median(-steps) < 4 / 3, "and it magnifies"


def test_rough_glass_sees_a_wide_blurred_region():
    rough = VirtualRig("rough-glass", resolution=24, texture_resolution=48, spp=16, faces=("back",)).transport
    solid = build_scene("rough-glass").objects[0].solid
    smooth_scene = Scene("smooth", "the same plate polished", (SceneObject(solid, Dielectric(1.5)),))
    smooth = build_transport(smooth_scene, (24, 24), 48, 16, ("back",))
    cell = 48 / 24
    assert np.median(_footprints(rough, "back", _covered(rough))[2]) > 1.5 * cell
    assert np.median(_footprints(smooth, "back", _covered(smooth))[2]) < 0.5 * cell


def test_mirror_shows_the_left_sidedrop_and_hides_the_backdrop():
    t = VirtualRig("mirror", resolution=32, spp=8).transport
    covered = t.coverage == 1.0
    assert covered.sum() > 100
    np.testing.assert_array_equal(t.face_weight("back")[covered], 0.0)
    left = t.face_weight("left")[covered]
    assert np.mean(left.min(axis=1) > 0.85) > 0.9, "aluminium reflects ~91% at 45 degrees"
    # The pixel looking at the plate's centre sees the middle of the left face.
    _, centroid, _ = _footprints(t, "left", np.array([16 * 32 + 16]))
    assert centroid[0] == pytest.approx(16, abs=1.5)


def test_diffuse_object_transports_nothing():
    t = VirtualRig("diffuse", resolution=32, spp=4).transport
    covered = t.coverage == 1.0
    for face in t.faces:
        np.testing.assert_array_equal(t.face_weight(face)[covered], 0.0)
    lit = t.ambient[covered]
    assert lit.mean() > 0.05
    assert np.all(lit[:, 0] >= lit[:, 1]) and np.all(lit[:, 1] >= lit[:, 2]), "shaded in the albedo's colour"
    # At the silhouette the backdrop shows through the uncovered part only.
    np.testing.assert_allclose(t.face_weight("back")[..., 0], 1.0 - t.coverage, atol=1e-6)


def test_tinted_glass_passes_its_own_colour():
    t = VirtualRig("tinted-glasses", resolution=48, spp=4).transport
    through = sum(t.face_weight(f) for f in t.faces)
    cols = np.broadcast_to(np.arange(48), (48, 48))
    covered = t.coverage == 1.0
    red = through[covered & (cols < 16)].sum(axis=0)
    green = through[covered & (cols >= 16) & (cols < 32)].sum(axis=0)
    blue = through[covered & (cols >= 32)].sum(axis=0)
    assert red[0] > 3 * red[2] and red[0] > 3 * red[1]
    assert green[1] > 3 * green[0] and green[1] > 3 * green[2]
    assert blue[2] > 3 * blue[0] and blue[2] > 3 * blue[1]


# --- reproducibility and rendering ------------------------------------------


def test_same_seed_same_transport():
    def build(seed):
        return VirtualRig("rough-glass", resolution=16, spp=4, seed=seed).transport

    a, b, c = build(5), build(5), build(6)
    for face in a.faces:
        for ma, mb in zip(a.matrices[face], b.matrices[face]):
            assert (ma != mb).nnz == 0
    np.testing.assert_array_equal(a.ambient, b.ambient)
    assert (a.matrices["back"][0] != c.matrices["back"][0]).nnz > 0


@pytest.fixture(scope="module")
def sphere_rig():
    return VirtualRig("glass-sphere", resolution=16, texture_resolution=32, spp=4, camera=VirtualCamera(noise=0.0))


def test_render_is_linear_and_dark_without_images(sphere_rig):
    t = sphere_rig.transport
    rng = np.random.default_rng(1)
    a, b = rng.random((32, 32, 3)), rng.random((32, 32, 3))
    np.testing.assert_array_equal(t.render({}), t.ambient)
    np.testing.assert_allclose(
        t.render({"back": a + b, "left": a}),
        t.render({"back": a, "left": a}) + t.render({"back": b}) - t.ambient,
        atol=1e-5,
    )
    truth = sphere_rig.ground_truth({"back": a})
    assert truth.dtype == np.float32 and truth.shape == (16, 16, 3)
    shot = sphere_rig.photograph({"back": a}, with_object=True)
    assert np.abs(shot - np.clip(truth, 0, 1) * 65535).max() <= 0.51


def test_render_refuses_bad_images(sphere_rig):
    t = sphere_rig.transport
    with pytest.raises(SimulationError, match="back"):
        t.render({"back": np.zeros((16, 16, 3))})
    with pytest.raises(SimulationError, match="top"):
        t.render({"top": np.zeros((32, 32, 3))})


def test_impossible_rigs_are_refused():
    with pytest.raises(SimulationError):
        VirtualRig("glass-sphere", resolution=0)
    with pytest.raises(SimulationError):
        VirtualRig("glass-sphere", faces=("back", "top"))
    with pytest.raises(SimulationError):
        VirtualRig("glass-sphere", camera_distance=0.4)
