"""The realistic virtual camera: geometry against independent projections, and every imperfection's switch."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from drivers.virtual.camera import VirtualCamera
from drivers.virtual.geometry import FACES
from drivers.virtual.realism import PRESETS, CameraModel, MonitorModel, Realism
from drivers.virtual.rig import VirtualRig
from drivers.virtual.sensor import RealisticSensor, SensorModel, ToneCurve

REAL = PRESETS["realistic"]
SHAPE = (72, 96)
N = 64
FLAT_SCREENS = ("tilt_deg", "sagitta")
DISTORTION = ("k1", "k2", "k3", "p1", "p2")


_RIGS: dict[tuple, VirtualRig] = {}


def _rig(realism: Realism, shape=SHAPE, n=N, spp=4) -> VirtualRig:
    """A rig with every monitor, shared between tests (its transports are traced once)."""
    key = (realism.model_dump_json(), shape, n, spp)
    if key not in _RIGS:
        _RIGS[key] = VirtualRig("glass-sphere", resolution=shape, texture_resolution=n, spp=spp, realism=realism)
    return _RIGS[key]


def _camera_frame(model: CameraModel) -> np.ndarray:
    """World-to-camera rows (right, down, forward) by Gram-Schmidt, independently of the rig's code."""
    forward = np.subtract(model.look_at, model.position)
    forward = forward / np.linalg.norm(forward)
    up = np.asarray(model.up, dtype=float)
    down = -(up - (up @ forward) * forward)
    down /= np.linalg.norm(down)
    # The rig's world (y up) is left-handed seen from the camera: right = forward x down keeps +x on the right.
    return np.stack([np.cross(forward, down), down, forward])


def _intrinsics(model: CameraModel, shape) -> np.ndarray:
    h, w = shape
    f = (w / 2) / np.tan(np.radians(model.hfov_deg) / 2)
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


def _project(model: CameraModel, shape, world: np.ndarray, *, distortion: bool = True) -> np.ndarray:
    """cv2.projectPoints of world points, ``(M, 2)`` image coordinates."""
    cam = (world - np.asarray(model.position)) @ _camera_frame(model).T
    dist = np.array([model.k1, model.k2, model.p1, model.p2, model.k3]) if distortion else np.zeros(5)
    image, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), _intrinsics(model, shape), dist)
    return image.reshape(-1, 2)


def _backdrop_points(monitor: MonitorModel, uv: np.ndarray) -> np.ndarray:
    """World points of texture fractions ``(M, 2)`` on a flat (possibly tilted) backdrop."""
    yaw, pitch = np.radians(monitor.tilt_deg)
    turn = cv2.Rodrigues(np.array([pitch, 0.0, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, yaw, 0.0]))[0]
    across, up = turn @ [1.0, 0, 0], turn @ [0, 1.0, 0]
    return np.array([0, 0, 0.5]) + (uv[:, :1] - 0.5) * across + (0.5 - uv[:, 1:]) * up


def _dot_centroid(rig: VirtualRig, row: int, col: int) -> np.ndarray:
    """Image coordinates ``(x, y)`` of the light of one lit texel, from the empty rig's photograph."""
    dot = np.zeros((rig.texture_resolution,) * 2 + (3,), np.float32)
    dot[row, col] = 1.0
    light = (rig.empty.render({"back": dot}) - rig.empty.ambient).sum(axis=-1)
    ys, xs = np.mgrid[0 : rig.shape[0], 0 : rig.shape[1]]
    return np.array([(light * xs).sum(), (light * ys).sum()]) / light.sum()


def test_backdrop_is_a_quadrilateral_at_the_pinhole_projection_of_its_corners():
    realism = REAL.without(*DISTORTION)
    rig = _rig(realism, spp=16)
    corners = [(0, 0), (0, N - 1), (N - 1, N - 1), (N - 1, 0)]  # (row, col) of the corner texels
    uv = np.array([[(c + 0.5) / N, (r + 0.5) / N] for r, c in corners])
    expected = _project(realism.camera, SHAPE, _backdrop_points(realism.monitor("back"), uv))
    found = np.array([_dot_centroid(rig, r, c) for r, c in corners])
    assert np.abs(found - expected).max() < 1.0
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
    outer = _project(realism.camera, SHAPE, _backdrop_points(realism.monitor("back"), square))
    assert np.abs(rig.backdrop_corners() - outer).max() < 1e-9
    # The room is around it: the image corners see no monitor, only dim room light.
    ambient = rig.empty.ambient
    room = rig.scene.room.ambient
    for i, j in [(0, 0), (0, -1), (-1, 0), (-1, -1)]:
        assert rig.empty.face_weight("back")[i, j].max() == 0.0
        assert ambient[i, j] == pytest.approx([room] * 3)
    assert rig.empty.face_weight("back")[SHAPE[0] // 2, SHAPE[1] // 2] == pytest.approx([1.0] * 3)
    assert ambient[SHAPE[0] // 2, SHAPE[1] // 2].max() == 0.0


@pytest.mark.parametrize(
    "lens, bends", [({}, 0.1), ({"k1": -0.4, "k2": 0.1, "p1": 0.005, "p2": -0.003, "k3": 0.05}, 0.4)]
)
def test_traced_texels_land_where_cv2_projects_them_with_the_distortion(lens, bends):
    realism = REAL.without(*FLAT_SCREENS).updated({"camera": lens})
    rig = _rig(realism)
    uv = rig.texture_coordinates()
    seen = ~np.isnan(uv[..., 0])
    assert 0.3 < seen.mean() < 0.7  # a quadrilateral with the room around it
    ys, xs = np.nonzero(seen)
    world = _backdrop_points(realism.monitor("back"), uv[seen] / N)
    centres = np.stack([xs, ys], axis=-1)
    assert np.abs(_project(realism.camera, SHAPE, world) - centres).max() < 0.01
    # Without the distortion coefficients cv2 puts them elsewhere: the lens does bend the rays.
    assert np.abs(_project(realism.camera, SHAPE, world, distortion=False) - centres).max() > bends


def test_texture_map_agrees_with_photographs_of_single_texels():
    rig = _rig(REAL, spp=16)
    uv = rig.texture_coordinates()
    for row, col in [(5, 7), (31, 40), (58, 60), (12, 50)]:
        dot = np.zeros((N, N, 3), np.float32)
        dot[row, col] = 1.0
        light = (rig.empty.render({"back": dot}) - rig.empty.ambient).sum(axis=-1)
        lit = light > 0
        # The pixels the texel lights see it on the map, weighted: their mean lands in the texel.
        mean = (uv[lit] * light[lit, None]).sum(axis=0) / light[lit].sum()
        assert np.abs(mean - [col + 0.5, row + 0.5]).max() < 0.5
        # And a pixel whose centre the map puts in the middle of the texel is lit by it.
        inside = np.all(np.abs(uv - [col + 0.5, row + 0.5]) < 0.25, axis=-1)
        assert np.all(lit[inside])


def test_texture_map_of_the_texture_camera_is_the_cell_grid():
    rig = VirtualRig("glass-sphere", resolution=(8, 12), texture_resolution=24, spp=1)
    uv = rig.texture_coordinates()
    assert np.allclose(uv[2, 3], [(3 + 0.5) * 24 / 12, (2 + 0.5) * 24 / 8])
    assert rig.backdrop_corners().tolist() == [[-0.5, -0.5], [11.5, -0.5], [11.5, 7.5], [-0.5, 7.5]]
    corners = rig.texture_coordinates(corners=True)
    assert corners.shape == (9, 13, 2)
    assert np.allclose(corners[0, 0], [0, 0]) and np.isnan(corners[8, 12]).all()  # the far edge is outside [0, N)


@pytest.mark.parametrize("n", [16, 256])
def test_texture_resolution_is_independent_of_the_camera(n):
    coarse_or_fine = _rig(REAL, n=n)
    assert coarse_or_fine.empty.matrices["back"][0].shape == (SHAPE[0] * SHAPE[1], n * n)
    covered = coarse_or_fine.empty.face_weight("back").sum()
    assert covered == pytest.approx(_rig(REAL).empty.face_weight("back").sum(), rel=0.01)
    uv = coarse_or_fine.texture_coordinates()
    assert np.nanmin(uv) >= 0 and np.nanmax(uv) < n and np.nanmax(uv) > 0.9 * n


@pytest.mark.parametrize(
    "curve",
    [
        ToneCurve(),
        ToneCurve(toe=0.03, shoulder=1.0, gamma=2.2, black=0.02),
        ToneCurve(toe=0.5, shoulder=4.0, gamma=1.0),
    ],
)
def test_response_inverse_inverts_the_forward_curve(curve):
    x = np.linspace(0.0, 1.0, 2001)
    e = curve.forward(x)
    assert np.all(np.diff(e) > 0) and e[0] == pytest.approx(curve.black) and e[-1] == pytest.approx(1.0)
    assert np.allclose(curve.inverse(e), x, atol=1e-12)
    assert curve.forward(np.array([-0.1, 1.5])).tolist() == pytest.approx([curve.black, 1.0])  # clipping


def test_realistic_response_is_not_a_power_law():
    curve = REAL.camera.curve
    x = np.geomspace(0.01, 0.9, 50)
    slope = np.diff(np.log(curve.forward(x) - curve.black)) / np.diff(np.log(x))
    assert slope.max() - slope.min() > 0.2


def test_switched_off_sensor_is_the_ideal_camera():
    radiance = np.random.default_rng(0).random((6, 5, 3)) * 0.9
    off = REAL.camera.without(
        "vignetting", "toe", "shoulder", "black_level", "shot_noise", "read_noise", "crosstalk"
    ).sensor((6, 5), bit_depth=12)
    ideal = VirtualCamera(noise=0.0, gamma=2.2, bit_depth=12)
    assert np.array_equal(off.capture(radiance), ideal.capture(radiance))
    assert off.response == ideal.response


def test_ideal_realism_is_the_texture_camera():
    texture = VirtualRig("glass-sphere", resolution=32, texture_resolution=48, spp=4)
    ideal = VirtualRig("glass-sphere", resolution=32, texture_resolution=48, spp=4, realism=REAL.without(
        *CameraModel.model_fields, *MonitorModel.model_fields))
    assert ideal.realism == Realism(monitors={f: MonitorModel() for f in FACES})
    pattern = np.random.default_rng(1).random((48, 48, 3)).astype(np.float32)
    shown = {"back": pattern, "left": pattern[::-1]}
    assert np.allclose(ideal.transport.render(ideal.emitted(shown)), texture.transport.render(shown), atol=1e-6)
    assert np.allclose(ideal.texture_coordinates(), texture.texture_coordinates())


def _switches() -> list[str]:
    """The imperfections the realistic preset turns on."""
    def on(model, fields):
        return [k for k in fields if getattr(model, k) != fields[k].default]

    return on(REAL.camera, CameraModel.model_fields) + on(REAL.monitor("back"), MonitorModel.model_fields)


def _photograph(realism: Realism) -> np.ndarray:
    rig = _rig(realism, shape=(24, 32), n=32, spp=2)
    pattern = np.random.default_rng(2).random((32, 32, 3)).astype(np.float32)
    return rig.photograph({"back": pattern}, with_object=True, rng=np.random.default_rng(3)).astype(float)


@pytest.mark.parametrize("name", _switches())
def test_each_imperfection_has_a_switch_that_matters(name):
    others = [k for k in _switches() if k != name]
    alone = _photograph(REAL.without(*others))
    assert np.abs(alone - _photograph(REAL.without(*others, name))).mean() > 0
    assert np.abs(_photograph(REAL) - _photograph(REAL.without(name))).mean() > 0


def test_all_switches_off_is_the_ideal_rig():
    assert np.array_equal(_photograph(REAL.without(*_switches())), _photograph(Realism()))


def test_vignetting_and_crosstalk_of_the_preset():
    rig = _rig(REAL)
    v = rig.sensor.model.vignetting
    assert v.max() == pytest.approx(1.0, abs=0.01) and 0.68 < v[0, 0] < 0.75
    off = rig.sensor.crosstalk - np.diag(np.diag(rig.sensor.crosstalk))
    assert 0.05 <= off[off > 0].min() and off.max() <= 0.15


def test_shot_noise_variance_grows_with_signal_and_read_noise_does_not():
    def variance(model, level):
        sensor = RealisticSensor(model, seed=4)
        shots = sensor.capture(np.full((200, 200, 3), level)) / sensor.white
        return shots.var()

    shot = SensorModel(shot_noise=1e-4)
    assert variance(shot, 0.2) == pytest.approx(0.2e-4, rel=0.05)
    assert variance(shot, 0.8) == pytest.approx(0.8e-4, rel=0.05)
    read = SensorModel(read_noise=0.01)
    assert variance(read, 0.2) == pytest.approx(1e-4, rel=0.05) == variance(read, 0.8)


def test_monitors_show_magenta_differently():
    rig = _rig(REAL)
    magenta = np.zeros((N, N, 3), np.float32)
    magenta[..., [0, 2]] = 1.0
    emitted = rig.emitted({"back": magenta, "left": magenta})
    back, left = emitted["back"][0, 0], emitted["left"][0, 0]
    assert np.abs(back - left).max() > 0.03
    # emitted = black + primaries @ d**gamma; a dark face still glows at its black level.
    assert back == pytest.approx(0.02 + np.asarray(REAL.monitor("back").primaries) @ [1.0, 0.0, 1.0])
    assert emitted["right"][0, 0] == pytest.approx([0.03] * 3)
    half = rig.emitted({"back": magenta * 0.5})["back"][0, 0]
    assert half == pytest.approx(0.02 + np.asarray(REAL.monitor("back").primaries) @ [0.5**2.2, 0.0, 0.5**2.2])


def test_realism_refuses_unknown_settings():
    with pytest.raises(KeyError, match="focus"):
        REAL.without("focus")
    with pytest.raises(ValueError, match="k9"):
        REAL.updated({"camera": {"k9": 0.1}})
    with pytest.raises(ValueError, match="top"):
        REAL.updated({"monitors": {"top": {"gamma": 2.0}}})
    assert REAL.updated({"monitors": {"back": {"gamma": 2.0}}}).monitor("back").black == REAL.monitor("back").black
