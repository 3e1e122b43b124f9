"""Photometric calibration against a camera and monitors of known physics (physics.py)."""

import json
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from pydantic import TypeAdapter

from calibration.calibrate import calibrate, fit_monitor, linearize_with
from calibration.photometry import Response, apply_table, linearize
from calibration.response import recover_response
from calibration.stored import load_calibration, save_calibration
from envmatte.errors import CalibrationError, FileFormatError
from extraction.patterns import PatternSequence

from .physics import Camera, Rig, srgb

BASE_S = 0.01
NOW = datetime(2026, 12, 17, 3, 0, tzinfo=timezone.utc)


@pytest.fixture(scope="module")
def rig():
    return Rig()


@pytest.fixture(scope="module")
def calibration(rig):
    full = np.ones((rig.size, rig.size), bool)
    photos = rig.calibration_photos(BASE_S, seed=7)
    return calibrate(photos, profile_hash="abc123", masks={f: full for f in rig.monitors}, created=NOW)


def assert_response_and_crosstalk(rig, calibration, *, black_codes, toe_error):
    """Response within 1% above 1% of saturation (``toe_error`` of saturation below), cross-talk within 0.01."""
    cam = rig.camera
    for c, table in enumerate(calibration.channels):
        assert table.clip == cam.full
        assert abs(table.black - cam.black) < black_codes
        error = rig.response_error(table, c, BASE_S)
        assert error["relative"] < 0.01 and error["toe"] < toe_error
        assert table.valid[1] > 0.97 * cam.full and table.valid[0] < cam.black + 0.002 * cam.full
    got = np.asarray(calibration.crosstalk)
    assert np.abs(got - rig.true_crosstalk()).max() < 0.01
    assert np.abs(got - np.eye(3)).max() > 0.1  # the camera does mix its channels


def test_the_response_and_crosstalk_are_recovered(rig, calibration):
    assert_response_and_crosstalk(rig, calibration, black_codes=2.0, toe_error=1e-4)  # black level 2048


@pytest.mark.parametrize(
    "camera, toe_error",
    [(Camera(response=srgb, black=0, read_noise=3), 1e-4), (Camera(full=255, black=8, read_noise=0.4), 1e-3)],
    ids=["srgb-16bit-black-0", "filmic-8bit"],
)
def test_other_cameras_are_recovered_as_well(camera, toe_error):
    rig = Rig(camera=camera)
    calibration = calibrate(rig.calibration_photos(BASE_S, seed=3), profile_hash="x")  # faces masked automatically
    assert_response_and_crosstalk(rig, calibration, black_codes=0.01 * camera.full, toe_error=toe_error)


def test_a_face_framed_by_the_dark_room_is_recovered_from_its_even_pixels():
    """4 x 4 blocks on the face's edge average the grey with the room: stored values of two exposures.

    Measured: 1.5% worst above 1% of saturation, cross-talk 0.005 (the face spans less vignetting than
    the whole frame, 0.3%, so fewer exposures); with every block a point, 19%, the most below 10% of it.
    """
    rig = Rig(framed=58)  # the edge off the blocks' grid
    photos = rig.calibration_photos(BASE_S, seed=11)
    calibration = calibrate(photos, profile_hash="x")
    for c, table in enumerate(calibration.channels):
        assert rig.response_error(table, c, BASE_S)["relative"] < 0.02
    assert np.abs(np.asarray(calibration.crosstalk) - rig.true_crosstalk()).max() < 0.01
    # The same photographs with every block a point, as before the face's edge was left out:
    shots = [s for s in photos if s.face == "back" and s.name.startswith("grey-")]
    bracket = sorted({s.exposure_s for s in shots})
    images = [np.concatenate([photos[s] for s in shots if s.exposure_s == t], axis=1) for t in bracket]
    for c, table in enumerate(recover_response(images, bracket)):
        z = np.linspace(*table.valid, 2000)
        x = rig.camera.true_inverse(z)
        bright = x > 0.01
        ratio = apply_table(z, table)[bright] / x[bright]
        assert np.abs(ratio / np.median(ratio) - 1).max() > 0.05


def test_each_monitor_gamma_and_black_level(rig, calibration):
    assert [m.face for m in calibration.monitors] == list(rig.monitors)
    for m in calibration.monitors:
        truth = rig.monitors[m.face]
        assert m.gamma == pytest.approx(truth.gamma, abs=0.02)
        assert m.black == pytest.approx(truth.black, abs=0.001)


def test_each_face_primaries_in_the_reference_primaries(rig, calibration):
    back = rig.monitors["back"]
    for m in calibration.monitors:
        own = rig.monitors[m.face]
        scale = own.brightness / (back.brightness * (1 - back.black))
        truth = np.linalg.inv(rig.channels("back")) @ rig.channels(m.face) * scale
        np.testing.assert_allclose(m.primaries, truth, atol=0.005)
    assert np.abs(np.asarray(calibration.monitors[1].primaries) - np.eye(3) * 0.8).max() > 0.03  # left has its own


def test_the_stripe_colours_of_every_face(rig, calibration):
    for m in calibration.monitors:
        for drive, got in zip(m.stripe_levels, m.stripes):
            truth = rig.true_unmixed(m.face, drive, BASE_S, BASE_S).reshape(-1, 3).mean(axis=0)
            np.testing.assert_allclose(got, truth, atol=0.005)
    back, left = calibration.monitors[0], calibration.monitors[1]
    # the back face's magenta has no green; the left monitor's other primaries leak into it
    assert abs(back.stripes[0][1]) < 0.01 and left.stripes[0][1] > 0.02


@pytest.mark.parametrize("face", ["back", "left"])
def test_linearize_with_gives_the_true_linear_light_within_noise(rig, calibration, face):
    drive = PatternSequence(rig.size).render("stripe-x-3") * 0.8 + 0.1
    drive[: rig.size // 2] *= np.float32([0.3, 0.9, 0.6])  # colours, not only the stripes' two
    truth = rig.true_unmixed(face, drive, BASE_S, BASE_S)
    one, two = (
        linearize_with(rig.photograph(face, drive, BASE_S, np.random.default_rng(seed)), calibration) for seed in (1, 2)
    )
    assert one.dtype == np.float32 and one.shape == (rig.size, rig.size, 3)
    noise = np.sqrt(np.mean((one - two) ** 2) / 2)
    assert np.sqrt(np.mean((one - truth) ** 2)) < 1.1 * noise
    # no bias: averaged over the frame, each channel is within 0.5% of the truth
    np.testing.assert_allclose((one + two).mean(axis=(0, 1)) / 2, truth.mean(axis=(0, 1)), rtol=0.005)


def test_the_table_is_a_response_a_manifest_can_name(rig, calibration):
    response = TypeAdapter(Response).validate_python(json.loads(calibration.response().model_dump_json()))
    assert response.kind == "table" and response.calibration == str(calibration.id)
    image = rig.photograph("back", (0.5, 0.5, 0.5), BASE_S, np.random.default_rng(3))
    np.testing.assert_array_equal(linearize(image, response), linearize_with(image, calibration))


def test_save_and_load_round_trip(tmp_path, calibration):
    path = save_calibration(calibration, tmp_path / "photometry.json")
    back = load_calibration(path)
    assert back == calibration
    assert json.loads(path.read_text())["created"].startswith("2026-12-17T03:00:00")


def test_a_calibration_for_another_profile_is_refused_and_an_old_one_warned(calibration):
    assert calibration.check_for("abc123", now=NOW + timedelta(days=2)) is None
    with pytest.raises(CalibrationError, match="made for rig profile abc123, not def456"):
        calibration.check_for("def456", now=NOW)
    warning = calibration.check_for("abc123", now=NOW + timedelta(days=45), max_age_days=30)
    assert "45 days old" in warning


def _edited(calibration, edit):
    data = json.loads(calibration.model_dump_json())
    edit(data)
    return data


@pytest.mark.parametrize(
    "damage, field",
    [
        (lambda text, c: text[: len(text) // 2], "not JSON"),
        (lambda text, c: json.dumps(_edited(c, lambda d: d.update(colour=1))), "colour"),
        (lambda text, c: json.dumps(_edited(c, lambda d: d["crosstalk"][0].__setitem__(0, float("nan")))), "crosstalk.0.0"),
        (lambda text, c: json.dumps(_edited(c, lambda d: d["channels"][1]["linear"].reverse())), "channels.1"),
        (lambda text, c: json.dumps(_edited(c, lambda d: d.pop("profile_hash"))), "profile_hash"),
    ],
    ids=["truncated", "unknown-key", "nan", "non-monotone", "missing-field"],
)
def test_a_damaged_file_is_refused_naming_file_and_field(tmp_path, calibration, damage, field):
    path = tmp_path / "photometry.json"
    path.write_text(damage(calibration.model_dump_json(), calibration))
    with pytest.raises(FileFormatError, match=field) as info:
        load_calibration(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_fit_monitor_recovers_a_known_power_law():
    v = np.linspace(0, 1, 9)
    gamma, black, white = fit_monitor(v, 3.0 * (0.02 + 0.98 * v**2.6))
    assert (gamma, black, white) == pytest.approx((2.6, 0.02, 3.0), rel=1e-6)


def test_the_report_shows_the_curves_and_the_clipped_shots(tmp_path, calibration):
    from calibration.report import write_report
    from envmatte.images import read_image

    png, txt = write_report(calibration, tmp_path / "report.png")
    image = read_image(png)
    assert image.shape == (480, 640, 3)
    # each channel's curve is drawn in its colour
    for c in range(3):
        others = [o for o in range(3) if o != c]
        assert np.count_nonzero((image[..., c] > 150) & (image[..., others] < 100).all(axis=-1)) > 200
    text = txt.read_text()
    clipped = [k for k, v in calibration.clipped.items() if v > 0]
    assert clipped and all(k in text for k in clipped)  # the bracket's longest exposures clip
    assert "back/grey-0.000@0.000625" not in text  # the shortest exposure of black does not
    assert "gamma 2.4" in text or "gamma 2.39" in text


def test_a_missing_shot_is_named(rig):
    photos = rig.calibration_photos(BASE_S, seed=5)
    gone = next(s for s in photos if s.face == "left" and s.name == "stripe-1")
    del photos[gone]
    with pytest.raises(CalibrationError, match="lacks shot left/stripe-1@0.01"):
        calibrate(photos, profile_hash="x")


def test_a_base_exposure_that_clips_the_white_is_refused_naming_the_exposure(rig):
    photos = rig.calibration_photos(4 * BASE_S, seed=5)  # the back face's white clips at 4x
    with pytest.raises(CalibrationError, match=r"face back: its white clips in camera channel R at the base exposure "
                       r"\(\d+% of its pixels\): lower the camera's exposure"):
        calibrate(photos, profile_hash="x")


def test_a_bracket_that_clips_all_but_one_exposure_is_refused_naming_the_channel():
    ramp = np.linspace(0.02, 1.0, 64)[None, :, None] * np.ones((16, 1, 3))
    images = [np.minimum(np.rint(ramp * t * 65535), 65535).astype(np.uint16) for t in (1.0, 50.0, 100.0)]
    with pytest.raises(CalibrationError, match=r"camera channel R: only 0 of 1024 scene points are unclipped at two "
                       r"exposures or more .*lower the base exposure"):
        recover_response(images, [1.0, 50.0, 100.0], block=1)
