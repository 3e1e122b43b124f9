"""Photographs that show another frame, or a shifted one, are caught and taken again (rigd/frame_checks.py).

The virtual camera delivers them (drivers/virtual/devices.py faults); the
engine must never store them under the wrong name. The frame code is drawn
in the backdrop monitor's margin, below the pattern region, and read from
the realistic camera's photographs (the texture-aligned camera sees only the
pattern region).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.frame_checks import backdrop_noise, background_mask, disagreement, locate_backdrop, read_code
from calibration.photometry import linearize
from drivers.virtual.camera import VirtualCamera
from drivers.virtual.geometry import box, rotation
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from drivers.virtual.scenes import Dielectric, Scene, SceneObject
from extraction.coverage import coverage_threshold, noise_level
from extraction.frame_code import frame_value
from extraction.matte import load_matte
from extraction.patterns import PatternSequence
from envmatte.errors import ProfileError
from rigd.engine import Engine
from rigd.evaluate import evaluate_scene
from rigd.frame_checks import MIN_DISAGREEING, MISALIGNED
from rigd.profile import CaptureConfig, load_profile
from rigd.session import Session
from rigd.simulate import rig_devices, virtual_profile
from rigd.states import State

from .conftest import write_profile

RES = 64  # the frame code needs 44 texels at least
J = 2 + 2 * 6  # patterns per face at 64 texels
#: A monitor of 120 x 80 pixels showing the 64-texel patterns with 10 pixels of margin below.
MONITOR = {"driver": "virtual", "resolution": [120, 80], "region": [28, 6, RES, RES]}
CAMERA = {"camera_model": "realistic", "resolution": [128, 96], "texture_resolution": RES, "spp": 1}


def run(tmp_path, faults=None, frame_code=None):
    changes = {
        "monitors": [{"role": r, **MONITOR} for r in ("back", "left", "right")],
        "camera": {"settings": {**CAMERA, "faults": faults or {}}},
        "patterns": {"resolution": RES, "frame_code": frame_code},
        "timing": {"capture_timeout_s": 2.0, "retries": 2},
    }
    result = Engine(load_profile(write_profile(tmp_path, **changes))).run()
    assert result.state is State.DONE, result.error
    return result


def events(result, kind):
    lines = (result.session / "events.jsonl").read_text().splitlines()
    return [e for e in map(json.loads, lines) if e["kind"] == kind]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return run(tmp_path_factory.mktemp("clean"))


def test_every_stored_frame_shows_its_own_code_in_the_margin(clean):
    session = Session.open(clean.session)
    assert session.sequence.frame_code  # the default where the backdrop has a margin for it
    faces = [f.name for f in session.faces]
    names = [p.name for p in session.sequence]
    white = linearize(session.read_frame("back", "reference", "solid-0"), session.manifest.response)
    u, v = locate_backdrop(white, RES)
    for face, pass_, pattern in session.expected_frames():
        photo = linearize(session.read_frame(face, pass_, pattern), session.manifest.response)
        assert read_code(photo, u, v, RES).value == frame_value(faces.index(face), names.index(pattern), len(names))
    assert not events(clean, "retry")


@pytest.mark.parametrize(
    "faults, frames, why",
    [
        ({"stale_on": [J + 5]}, 1, "shows the code of back/stripe-x-3"),  # the backdrop's object pass: a dropped frame
        ({"stale_on": [2]}, 1, "shows the code of back/solid-1"),  # the reference pass: solid-1 repeated as stripe-x-5
        ({"swap_on": [2 * J + 3]}, 2, "shows the code of left/stripe-x-3"),  # two frames of the left sidedrop trade places
        ({"tear_on": [3]}, 1, "shows the code of back/stripe-x-5"),  # a reference stripe taken half redrawn
        ({"shift_on": {J + 4: [1.5, 0.0]}}, 1, "disagrees with its reference"),  # the camera knocked
    ],
    ids=["stale", "repeated-reference", "swapped-sidedrop", "torn", "shifted"],
)
def test_a_bad_frame_is_caught_logged_and_taken_again(tmp_path, clean, faults, frames, why):
    result = run(tmp_path, faults)
    retries = events(result, "retry")
    assert len(retries) == frames, [r["error"] for r in retries]
    assert all("taking it again" in r["error"] for r in retries)
    assert why in retries[0]["error"]
    # What is stored is what a clean session stores (the world is the same; noise differs per photograph).
    session, reference = Session.open(result.session), Session.open(clean.session)
    for key in reference.expected_frames():
        a = session.read_frame(*key).astype(np.float64)
        b = reference.read_frame(*key).astype(np.float64)
        assert np.abs(a - b).mean() < 0.01 * 65535, key
    matte, want = load_matte(result.session / "matte.npz"), load_matte(clean.session / "matte.npz")
    assert np.array_equal(matte.alpha > 0, want.alpha > 0)


def test_without_the_frame_code_a_stale_backdrop_photograph_still_fails_its_alignment(tmp_path):
    result = run(tmp_path, {"stale_on": [J + 5]}, frame_code=False)
    assert not Session.open(result.session).sequence.frame_code
    (retry,) = events(result, "retry")
    assert "disagrees with its reference" in retry["error"]


def test_a_shifted_frame_without_the_checks_grows_the_coverage(tmp_path):
    """Why the alignment check matters: with it off, one shifted stripe photograph corrupts the matte (texture frame)."""
    texture = {
        "monitors": [{"role": r, "driver": "virtual", "resolution": [RES, RES]} for r in ("back", "left", "right")],
        "patterns": {"resolution": RES},
    }
    clean = Engine(load_profile(write_profile(tmp_path, "clean.yaml", **texture, camera={"settings": {"resolution": RES, "spp": 1}}))).run()
    profile = load_profile(write_profile(tmp_path, **texture, camera={
        "settings": {"resolution": RES, "spp": 1, "faults": {"shift_on": {J + 7: [1.5, 0.0]}}},
    }))  # J + 7: the object photograph of the finest vertical stripes
    result = Engine(profile, check_frames=False).run()
    assert result.state is State.DONE
    covered = (load_matte(result.session / "matte.npz").alpha > 0).sum()
    assert covered > 2 * (load_matte(clean.session / "matte.npz").alpha > 0).sum()


def test_a_frame_code_the_backdrop_has_no_room_for_is_refused_by_the_profile(tmp_path):
    with pytest.raises(ProfileError, match="frame_code.*44 texels across, the patterns have 32"):
        load_profile(write_profile(tmp_path, patterns={"resolution": 32, "frame_code": True}))
    with pytest.raises(ProfileError, match="frame_code.*needs 6 texels .6 pixels. below the pattern region, the monitor has 0"):
        load_profile(write_profile(tmp_path, monitors=[{"role": "back", "driver": "virtual", "resolution": [RES, RES]}],
                                   patterns={"resolution": RES, "frame_code": True}))
    assert not load_profile(write_profile(tmp_path, patterns={"resolution": RES})).patterns.frame_code  # no margin: off


@pytest.mark.parametrize("ior, alarm", [(1.5, False), (1.1, True)], ids=["glass", "coated-plate"])
def test_a_clear_plate_behind_the_silhouette_shifts_the_stripes_the_alignment_check_reads(ior, alarm):
    """The alignment check's known limit, pinned: a thick tilted plate shifts the backdrop behind it.

    Plain glass (n = 1.5) loses 8% of the white to reflection, so the two
    solids show its pixels as covered and the check leaves them out; a plate
    that transmits within the coverage threshold (n = 1.1 here, as an
    anti-reflection coated plate does) looks like open backdrop in the
    solids, and its shifted stripes read as a knocked camera.
    """
    plate = SceneObject(box((0.0, 0.0, 0.0), (0.2, 0.2, 0.15), rotation((0.0, 1.0, 0.0), 35.0)), Dielectric(ior))
    rig = VirtualRig(Scene("plate", "a thick clear plate, turned", (plate,)), RES, spp=4, camera=VirtualCamera(gamma=1.0))
    sequence = PatternSequence(RES)

    def shots(pattern):
        shown = {"back": sequence.render(pattern)}
        return tuple(rig.photograph(shown, with_object=o).astype(np.float32) / 65535 for o in (True, False))

    (white, white_ref), (black, black_ref) = shots("solid-0"), shots("solid-1")
    threshold = coverage_threshold(0.03, noise_level(white_ref))
    mask = background_mask((white, black), (white_ref, black_ref), threshold=threshold)
    noise = backdrop_noise(white_ref, black_ref)
    worst = max((disagreement(*shots(p.name), mask, noise=noise, floor=0.03) for p in sequence.stripes("x")), key=lambda a: a.fraction)
    assert (worst.fraction > MISALIGNED and worst.disagreeing >= MIN_DISAGREEING) is alarm, worst


def test_a_small_coarse_camera_frame_session_raises_no_false_alarm(tmp_path):
    """The noise on the lit backdrop, not the dark room's, sets what disagrees.

    At 32 texels on a 64 x 48 camera with every imperfection on, the room's
    quieter pixels made the measured noise half the backdrop's, so ten or so
    backdrop pixels of every stripe photograph crossed it (0.5 to 0.7%), the
    same again on each retake, and the session failed.
    """
    evaluate_scene("glass-sphere", tmp_path / "s", resolution=32, spp=2, seed=2, realism=PRESETS["realistic"],
                   camera_shape=(48, 64), calibrated=True)
    lines = (tmp_path / "s" / "events.jsonl").read_text().splitlines()
    assert not [e for e in map(json.loads, lines) if e["kind"] == "retry"]


def session_of(tmp_path, rig, sequence, *, check_alignment=True, faults=None):
    """A session of ``rig`` run by the engine on virtual devices, ``faults`` injected by its camera."""
    profile = virtual_profile(rig, tmp_path, sequence=sequence)
    profile = profile.model_copy(update={"capture": CaptureConfig(check_alignment=check_alignment)})
    return Engine(profile, open_devices=rig_devices(rig, faults=faults), directory=tmp_path / "s").run()


@pytest.mark.parametrize("faults, why", [
    ({"shift_on": {12 + 4: [1.0, 0.0]}}, "disagrees with its reference"),  # one camera pixel, 1.3 texels
    ({"stale_on": [12 + 5]}, "disagrees with its reference"),  # no frame code at 32 texels
], ids=["shifted", "stale"])
def test_a_small_coarse_camera_frame_session_still_catches_a_bad_frame(tmp_path, faults, why):
    rig = VirtualRig("glass-sphere", (48, 64), texture_resolution=32, spp=2, seed=2, realism=PRESETS["realistic"])
    result = session_of(tmp_path, rig, PatternSequence(32), faults=faults)
    assert result.state is State.DONE, result.error
    (retry,) = events(result, "retry")
    assert why in retry["error"]


def plate_session(tmp_path, *, check_alignment, faults=None):
    """A camera-frame session of the coated plate (n = 1.1) on the realistic camera."""
    plate = SceneObject(box((0.0, 0.0, 0.0), (0.2, 0.2, 0.15), rotation((0.0, 1.0, 0.0), 35.0)), Dielectric(1.1))
    rig = VirtualRig(Scene("plate", "a coated plate, turned", (plate,)), CAMERA["resolution"][::-1], texture_resolution=RES,
                     spp=1, realism=PRESETS["realistic"])
    return session_of(tmp_path, rig, PatternSequence(RES, frame_code=True), check_alignment=check_alignment, faults=faults)


def test_a_coated_plate_needs_the_alignment_check_off_and_keeps_the_code(tmp_path):
    """The plate shifts the backdrop as a knocked camera would: with the check, every retake disagrees again."""
    failed = plate_session(tmp_path / "on", check_alignment=True)
    assert failed.state is State.FAILED and "disagrees with its reference" in str(failed.error)
    result = plate_session(tmp_path / "off", check_alignment=False, faults={"swap_on": [2 * J + 3]})
    assert result.state is State.DONE, result.error
    retries = events(result, "retry")
    assert len(retries) == 2 and "shows the code of left/stripe-x-3" in retries[0]["error"], [r["error"] for r in retries]
    assert load_profile(write_profile(tmp_path, capture={"check_alignment": False})).capture.check_alignment is False
