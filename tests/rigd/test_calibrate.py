"""``rigctl calibrate`` on the realistic virtual rig, and the sessions that use its calibration.

The truth is the virtual rig's physics: the sensor's tone curve and
cross-talk, the monitors' gammas and primaries (drivers/virtual/realism.py).
"""

from __future__ import annotations

import json
import logging
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.photometry import apply_table
from calibration.plan import calibration_plan
from calibration.stored import load_calibration, save_calibration
from drivers.registry import open_rig
from drivers.virtual.devices import WORLD_KEY
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from envmatte.errors import CalibrationError
from envmatte.images import read_image
from extraction.patterns import PatternSequence
from rigd.calibrate import CalibrationJob, Fill, Photograph, SetExposure, dry_run, profile_shots, run_calibration
from rigd.calibrations import calibrations_root, choose_calibration, session_response, stored_calibrations
from rigd.cli import main
from rigd.engine import sequence_of, start_session
from rigd.evaluate import HEADROOM
from rigd.plan import Show
from rigd.profile import load_profile
from rigd.simulate import calibrate_rig
from rigd.store import EventLog, fingerprint

from .conftest import write_profile

CAMERA = {"camera_model": "realistic", "resolution": [48, 36], "texture_resolution": 32, "spp": 1}
FACES = ("back", "left", "right")


def _profile(tmp_path: Path, name: str = "profile.yaml", **changes):
    camera = {"settings": {**CAMERA, **changes.pop("settings", {})}, **changes.pop("camera", {})}
    return write_profile(tmp_path, name, camera=camera, extraction={"executor": "thread"}, **changes)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """One calibration of the whole plan, and the virtual world it photographed."""
    tmp = tmp_path_factory.mktemp("calibrate")
    profile = load_profile(_profile(tmp))
    worlds = []

    def open_devices(p):
        devices = open_rig(p)
        worlds.append(devices.context.shared[WORLD_KEY])
        return devices

    result = run_calibration(profile, open_devices=open_devices)
    return tmp, profile, result, worlds[0]


def response_errors(calibration, sensor) -> list[tuple[float, float]]:
    """Per channel the largest and the rms relative error of the table against the sensor's true curve.

    Above 2% of full scale (below it the toe, slope 0 at black, turns noise
    into a bias), the table's free scale fitted by least squares.
    """
    errors = []
    for table in calibration.channels:
        z = np.linspace(table.valid[0], table.valid[1], 400)
        true = sensor.curve.inverse(z / sensor.white)
        m = true > 0.02 * true.max()
        scale = np.sum(apply_table(z[m], table) * true[m]) / np.sum(true[m] ** 2)
        error = apply_table(z[m], table) / (scale * true[m]) - 1
        errors.append((float(np.abs(error).max()), float(np.sqrt(np.mean(error**2)))))
    return errors


def assert_crosstalk(calibration, sensor, realism) -> None:
    """The calibration's cross-talk is the camera's seen through the reference monitor's primaries,
    white-balanced (rows sum to 1): measured 0.0004, asserted 0.005."""
    seen = sensor.crosstalk @ np.asarray(realism.monitor("back").primaries)
    np.testing.assert_allclose(calibration.crosstalk, seen / seen.sum(axis=1, keepdims=True), atol=0.005)


def test_the_job_recovers_the_virtual_cameras_response_and_crosstalk(calibrated):
    _, profile, result, world = calibrated
    sensor = world.sensor
    c = result.calibration
    assert c.profile_hash == fingerprint(profile) and c.exposure_s == 1.0  # the virtual gain the profile sets
    for worst, rms in response_errors(c, sensor):
        assert worst < 0.03 and rms < 0.01
    assert_crosstalk(c, sensor, world.rig.realism)
    # Against the camera's own: the monitor's primaries are not pure (0.01-0.03 of the others), which
    # moves the entries by up to 0.055.
    np.testing.assert_allclose(c.crosstalk, sensor.crosstalk, atol=0.06)
    for monitor in c.monitors:
        truth = world.rig.realism.monitor(monitor.face)
        assert monitor.gamma == pytest.approx(truth.gamma, abs=0.03)


def test_the_calibration_is_stored_with_its_photographs_and_report(calibrated):
    _, profile, result, _ = calibrated
    folder = result.path.parent
    assert folder.parent == calibrations_root(profile) and folder.name.endswith(result.calibration.id.hex[:8])
    assert load_calibration(result.path) == result.calibration
    plan = profile_shots(profile, exposure_s=1.0)
    photometric = calibration_plan(FACES, exposure_s=1.0)
    assert plan[: len(photometric)] == photometric  # then the backdrop's stripes (32 texels: too few for the board)
    stripes = [p.name for axis in "xy" for p in sequence_of(profile).stripes(axis)]
    assert [s.pattern for s in plan[len(photometric) :]] == stripes
    assert "ChArUco board (4 x 4 squares):\n  not shown: the patterns' 32 texels are too few" in (folder / "report.txt").read_text()
    assert result.photos == len(plan) == len(list((folder / "frames").rglob("*.png")))
    frame = read_image(folder / "frames" / f"{plan[0].key}.png")
    assert frame.shape == (36, 48, 3) and frame.dtype == np.uint16
    assert "cross-talk" in (folder / "report.txt").read_text() and (folder / "report.png").stat().st_size > 0
    kinds = [e["kind"] for e in EventLog.read(folder / "events.jsonl")]
    assert kinds[:4] == ["started", "plan", "prompt", "confirmed"] and kinds[-1] == "calibrated"
    assert kinds.count("frame") == len(plan)
    assert [p for p in folder.parent.iterdir() if p.name.startswith(".")] == []  # nothing left half made


def test_a_session_linearises_with_the_latest_calibration(calibrated):
    tmp, _, result, _ = calibrated
    profile = load_profile(_profile(tmp, "with-calibration.yaml", camera={"calibration": "latest"}))
    assert fingerprint(profile) == result.calibration.profile_hash  # which calibration is no part of the rig
    session = start_session(profile)
    assert session.state.value == "done", session.error
    manifest = json.loads((session.session / "manifest.json").read_text())
    assert manifest["response"]["kind"] == "table"
    assert manifest["response"]["calibration"] == str(result.calibration.id)
    events = EventLog.read(session.session / "events.jsonl")
    assert any(e["kind"] == "calibration" and e["path"] == str(result.path) for e in events)
    # rigctl extract needs nothing else: the manifest names the table (and its un-mixing).
    assert main(["extract", str(session.session), "-o", str(tmp / "again.npz")]) == 0
    assert (tmp / "again.npz").stat().st_size > 0


def test_a_calibration_of_another_rig_is_refused_naming_both(calibrated, tmp_path):
    _, _, result, _ = calibrated
    other = load_profile(
        _profile(tmp_path, settings={"seed": 3}, camera={"calibration": str(result.path.parent)})
    )
    mine, theirs = fingerprint(other), result.calibration.profile_hash
    with pytest.raises(CalibrationError, match=f"{theirs}, not {mine}"):
        session_response(other, {"kind": "gamma", "gamma": 2.2}, EventLog())
    # The same through a session: it fails before it has a directory, with the one-line reason.
    session = start_session(other)
    assert session.state.value == "failed" and session.session is None
    assert isinstance(session.error, CalibrationError) and str(result.path) in str(session.error)


def test_latest_finds_none_of_this_rig_and_says_whose_it_found(calibrated, tmp_path):
    tmp, _, result, _ = calibrated
    other = load_profile(
        _profile(tmp_path, settings={"seed": 3}, camera={"calibration": "latest"}, storage={"root": str(tmp / "sessions")})
    )
    with pytest.raises(CalibrationError, match=f"made for rig profile {fingerprint(other)}.*made for {result.calibration.profile_hash}"):
        choose_calibration(other)
    empty = load_profile(_profile(tmp_path, "empty.yaml", camera={"calibration": "latest"}))
    with pytest.raises(CalibrationError, match="no calibration under .*rigctl calibrate"):
        choose_calibration(empty)


def test_an_old_calibration_warns_in_the_log_and_the_events(calibrated, tmp_path, caplog):
    _, _, result, _ = calibrated
    old = result.calibration.model_copy(update={"created": result.calibration.created - timedelta(days=40)})
    path = save_calibration(old, tmp_path / "old.json")
    profile = load_profile(_profile(tmp_path, camera={"calibration": str(path), "calibration_max_age_days": 30}))
    events = EventLog()
    with caplog.at_level(logging.WARNING, logger="rigd.calibrations"):
        response = session_response(profile, {"kind": "gamma", "gamma": 2.2}, events)
    assert response["calibration"] == str(old.id)
    assert "40 days old" in caplog.text
    warnings = [e for e in events._pending if e["kind"] == "warning"]
    assert len(warnings) == 1 and "40 days old" in warnings[0]["error"]
    fresh = load_profile(_profile(tmp_path, "fresh.yaml", camera={"calibration": str(result.path)}))
    events = EventLog()
    session_response(fresh, {}, events)
    assert [e["kind"] for e in events._pending] == ["calibration"]


def test_no_calibration_keeps_the_cameras_declared_response(tmp_path):
    profile = load_profile(_profile(tmp_path))
    declared = {"kind": "gamma", "gamma": 2.2, "white": 65535}
    assert session_response(profile, declared, EventLog()) == declared


def test_the_dry_run_lists_the_shots(tmp_path, capsys):
    path = _profile(tmp_path)
    assert main(["calibrate", "--profile", str(path), "--dry-run", "--greys", "4", "--stops", "2"]) == 0
    out = capsys.readouterr().out
    plan = profile_shots(load_profile(path), exposure_s=1.0, greys=4, stops=2)
    listed = [line.split()[-1] for line in out.splitlines() if " photo " in line]
    assert listed == [s.key for s in plan]
    assert f"{len(plan)} photographs at 9 exposures" in out
    assert not calibrations_root(load_profile(path)).exists()  # nothing written
    commands = dry_run(load_profile(path), greys=4, stops=2)
    # Each photograph sees what the last Fill showed at the last exposure set; back to the base for the faces.
    shown = exposure = None
    for command in commands:
        if isinstance(command, (Fill, Show)):
            shown = (command.face, getattr(command, "pattern", None) or command.level)
        elif isinstance(command, SetExposure):
            exposure = command.seconds
        elif isinstance(command, Photograph):
            shot = command.shot
            assert shown == (shot.face, shot.pattern or shot.level) and exposure == shot.exposure_s
    assert sum(isinstance(c, SetExposure) for c in commands) == 10


def test_rigctl_calibrate_prints_where_it_went_and_the_figures(tmp_path, capsys):
    path = _profile(tmp_path)
    assert main(["calibrate", "--profile", str(path), "--greys", "3", "--stops", "1"]) == 0
    out = capsys.readouterr().out
    [(stored, calibration)] = stored_calibrations(calibrations_root(load_profile(path)))
    assert f"calibration: {stored}" in out and f"id:          {calibration.id}" in out
    for words in ("valid", "cross-talk", "back: gamma", "right: gamma", "clipped at the base exposure"):
        assert words in out


def test_a_failed_photograph_is_retaken(tmp_path):
    profile = load_profile(_profile(tmp_path, settings={"faults": {"corrupt_on": [2]}}))
    result = CalibrationJob(profile, greys=3, stops=1).run()
    assert result.retries == 1 and result.photos == len(profile_shots(profile, exposure_s=1.0, greys=3, stops=1))
    events = EventLog.read(result.path.parent / "events.jsonl")
    assert [e["shot"] for e in events if e["kind"] == "retry"] == ["back/grey-1.000@0.5"]


def test_a_camera_that_keeps_failing_stops_the_job_and_keeps_its_photographs(tmp_path):
    profile = load_profile(_profile(tmp_path, settings={"faults": {"corrupt_on": [4, 5]}}, timing={"retries": 1}))
    worlds = []

    def open_devices(p):
        devices = open_rig(p)
        worlds.append(devices.context.shared[WORLD_KEY])
        return devices

    with pytest.raises(CalibrationError, match=r"shot back/grey-0.500@0.75 failed 2 time\(s\).*the 4 photographs taken are kept in .*\.partial-"):
        CalibrationJob(profile, greys=3, stops=1, open_devices=open_devices).run()
    [partial] = calibrations_root(profile).iterdir()
    assert len(list((partial / "frames").rglob("*.png"))) == 4 and stored_calibrations(partial.parent) == []
    assert worlds[0].sensor.exposure == 1.0  # put back from 0.75 to the base exposure


def test_a_64x48_camera_without_a_black_level_is_calibrated(tmp_path):
    """The rig of the accuracy benchmark's ``response_gamma`` row, whose tables came out 1/2000 of the truth.

    The sensor stores 0 at black, so its darkest values are the noise's upper
    half and the response's first knots pool into a flat step; the black
    level is found from the table's lowest rise. Measured 2.6% worst and
    0.6% rms (the same rig at 192 x 144: 1.5% and 0.4%, the toe's noise bias).
    """
    photometric = ("vignetting", "toe", "shoulder", "black_level", "crosstalk", "gamma", "black", "primaries")
    realism = PRESETS["realistic"].without(*photometric)
    rig = VirtualRig("glass-sphere", resolution=(48, 64), texture_resolution=32, spp=2, seed=0, realism=realism)
    rig.sensor.exposure = HEADROOM
    c = calibrate_rig(rig, tmp_path, sequence=PatternSequence(32)).calibration
    for (worst, rms), table in zip(response_errors(c, rig.sensor), c.channels):
        assert worst < 0.05 and rms < 0.012
        assert 1.0 < table.linear[-1] < 1.5  # the white at the base exposure is 1, with the headroom above it
    assert_crosstalk(c, rig.sensor, realism)
    for monitor in c.monitors:
        assert monitor.gamma == pytest.approx(1.0, abs=0.03) and abs(monitor.black) < 0.02  # ideal monitors


def test_a_calibration_its_photographs_cannot_determine_is_refused_with_a_report(tmp_path):
    """Exposed 4 times too long the backdrop's white clips at the base exposure: refused, the report says why."""
    profile = load_profile(_profile(tmp_path, settings={"exposure": 4.0}))
    refused = r"face back: its white clips in camera channel . at the base exposure \(\d+% of its pixels\): "
    with pytest.raises(CalibrationError, match=refused + r"lower the camera's exposure.*photographs taken are kept in .*\.partial-"):
        CalibrationJob(profile, greys=3, stops=1).run()
    [partial] = calibrations_root(profile).iterdir()
    text = (partial / "report.txt").read_text()
    assert text.startswith("photometric calibration refused: face back: its white clips")
    assert "  back/grey-1.000@4: " in text and stored_calibrations(partial.parent) == []


def test_a_ptp_body_is_bracketed_through_its_shutter_speeds(tmp_path):
    ptp = {"iso": 100, "shutter": "1/30", "aperture": 8.0, "emulate": {**CAMERA, "image_format": "png16"}}
    path = _profile(tmp_path)
    data = yaml.safe_load(path.read_text())
    data["camera"] = {"driver": "ptp-emulated", "settings": ptp}
    path.write_text(yaml.safe_dump(data))
    result = CalibrationJob(load_profile(path), greys=3, stops=1).run()
    # 1/60 .. 1/15 s in steps of x1.5 and x4/3: shutter speeds a body has, keyed as the body reports them.
    exposures = sorted({float(key.rsplit("@", 1)[1]) for key in result.calibration.clipped})
    np.testing.assert_allclose(exposures, [1 / 60, 1 / 40, 1 / 30, 1 / 20, 1 / 15], rtol=0.01)
    assert result.calibration.exposure_s == pytest.approx(1 / 30, rel=0.01)


def test_a_plan_too_small_is_refused_before_the_rig_is_opened(tmp_path, capsys):
    path = _profile(tmp_path)
    assert main(["calibrate", "--profile", str(path), "--greys", "2"]) == 1
    assert "need greys >= 3" in capsys.readouterr().err
    assert not calibrations_root(load_profile(path)).exists()


def test_the_board_gives_the_initial_pose_and_focus_at_the_main_jobs_camera(tmp_path):
    """At 288 x 216 (the README's main job) the 4-square board is found, and its corners, exact texels, check the registration."""
    camera = {"resolution": [288, 216], "texture_resolution": 128, "spp": 4}  # as the main job: 4 rays a pixel smooth the edges
    profile = load_profile(_profile(tmp_path, settings=camera, patterns={"resolution": 128}))
    result = CalibrationJob(profile, greys=3, stops=1).run()
    board = result.board
    assert board.detection is not None and len(board.detection.ids) >= 6, board.note  # of 9: the markers are small here
    assert board.note == "" and 3.5 < board.pixels_a_bit < 6
    assert np.median(board.registration_error) < 0.25  # the registration at the corners' true texels
    assert np.median(board.pose_error) < 0.75  # a homography ignores the lens: most of a texel at the corners
    assert 0.4 < board.detection.focus <= 0.55  # the virtual lens is sharp
    folder = result.path.parent
    text = (folder / "report.txt").read_text()
    assert f"{len(board.detection.ids)} of 9 inner corners found; focus" in text and "the board's homography against the registration" in text
    assert read_image(folder / "registration.png").shape == (216 + 20, 2 * 288, 3)
