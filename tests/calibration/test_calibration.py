"""Photometric calibration against a camera and monitors of known physics (physics.py)."""

import json
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from pydantic import TypeAdapter

from calibration.calibrate import calibrate, fit_monitor, linearize_with
from calibration.photometry import Response, apply_table, linearize
from calibration.plan import calibration_plan
from calibration.stored import load_calibration, save_calibration
from envmatte.errors import CalibrationError, FileFormatError
from extraction.patterns import PatternSequence

from .physics import Rig

BASE_S = 0.01
NOW = datetime(2026, 12, 17, 3, 0, tzinfo=timezone.utc)


@pytest.fixture(scope="module")
def rig():
    return Rig()


@pytest.fixture(scope="module")
def calibration(rig):
    rng = np.random.default_rng(7)
    plan = calibration_plan(list(rig.monitors), exposure_s=BASE_S)
    photos = {shot: rig.photograph(shot.face, shot.level, shot.exposure_s, rng) for shot in plan}
    full = np.ones((rig.size, rig.size), bool)
    return calibrate(photos, profile_hash="abc123", masks={f: full for f in rig.monitors}, created=NOW)


def unit(rig):
    """Physics of the calibration's units: camera exposure of the back face's white minus black, per channel."""
    back = rig.monitors["back"]
    return rig.gain * BASE_S * rig.vignetting.mean() * back.brightness * (1 - back.black) * rig.channels("back").sum(axis=1)


def test_the_response_is_recovered_within_one_percent_over_the_unclipped_range(rig, calibration):
    cam = rig.camera
    for c, table in enumerate(calibration.channels):
        assert table.clip == cam.full
        assert abs(table.black - cam.black) < 2.0  # codes, of a black level of 2048
        z = np.linspace(*table.valid, 2000)
        truth = cam.true_inverse(z) / unit(rig)[c]
        got = apply_table(z, table)
        bright = cam.true_inverse(z) > 0.01  # above 1% of saturation: relative error
        np.testing.assert_allclose(got[bright], truth[bright], rtol=0.01)
        # in the toe, the error is below 0.01% of saturation
        assert np.abs(got - truth)[~bright].max() * unit(rig)[c] < 1e-4
        assert table.valid[1] > cam.full - 2000 and table.valid[0] < cam.black + 100


def test_the_crosstalk_matrix_is_recovered_within_0_01(rig, calibration):
    truth = rig.channels("back") / rig.channels("back").sum(axis=1, keepdims=True)
    got = np.asarray(calibration.crosstalk)
    assert np.abs(got - truth).max() < 0.01
    assert np.abs(got - np.eye(3)).max() > 0.1  # the camera does mix its channels


def test_each_monitor_gamma_and_black_level(rig, calibration):
    assert [m.face for m in calibration.monitors] == list(rig.monitors)
    for m in calibration.monitors:
        truth = rig.monitors[m.face]
        assert m.gamma == pytest.approx(truth.gamma, abs=0.02)
        assert m.black == pytest.approx(truth.black, abs=0.001)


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
    one, two = (linearize_with(rig.photograph(face, drive, BASE_S, np.random.default_rng(s)), calibration) for s in (1, 2))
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
        (lambda text, c: json.dumps(_edited(c, lambda d: d["crosstalk"][0].__setitem__(0, float("nan")))), "crosstalk"),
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
