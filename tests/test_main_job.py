"""The README's main job: the shipped virtual profile, whose camera sees the rig as a real one does.

Its photographs are in the camera's frame (off axis, through a distorting
lens, the backdrop tilted and bulging, the room around it, a filmic sensor
with cross-talk and noise); the session must register them to the backdrop
and extract a matte on the camera's pixel grid. Checked against the virtual
rig's own geometry, not against the matte model.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from calibration.registration import Registration
from drivers.virtual.realism import PRESETS
from drivers.virtual.rig import VirtualRig
from extraction.matte import load_matte
from rigd.cli import main
from rigd.session import Session

VIRTUAL = Path(__file__).resolve().parents[1] / "configs" / "virtual.yaml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("main-job")
    data = yaml.safe_load(VIRTUAL.read_text())
    data["storage"]["root"] = str(root / "sessions")
    profile = root / "virtual.yaml"
    profile.write_text(yaml.safe_dump(data))
    assert main(["start-session", "--profile", str(profile), "--socket", str(root / "none.sock")]) == 0
    (found,) = [p for p in (root / "sessions").iterdir() if (p / "manifest.json").exists()]
    return found


@pytest.fixture(scope="module")
def rig() -> VirtualRig:
    settings = yaml.safe_load(VIRTUAL.read_text())["camera"]["settings"]
    w, h = settings["resolution"]
    return VirtualRig(
        settings["scene"], resolution=(h, w), texture_resolution=settings["texture_resolution"],
        spp=settings["spp"], realism=PRESETS["realistic"],
    )


def test_the_session_is_in_the_camera_frame_and_keeps_its_registration(session):
    stored = Session.open(session)
    assert stored.manifest.frame == "camera" and stored.manifest.version == 2
    assert stored.stored_registration() == session / "registration.npz"
    report = cv2.imread(str(session / "registration.png"))
    h, w = stored.read_frame("back", "reference", "solid-0").shape[:2]
    assert report.shape[:2] == (h + 20, 2 * w)
    # the preview one can see: every matte pixel repeated, at least 512 on the long side
    preview = cv2.imread(str(session / "composite-sky.png"))
    factor = preview.shape[0] // h
    assert max(preview.shape[:2]) >= 512 and preview.shape[:2] == (h * factor, w * factor)
    np.testing.assert_array_equal(preview, np.repeat(np.repeat(preview[::factor, ::factor], factor, 0), factor, 1))


def test_registration_against_the_true_geometry_is_sub_texel(session, rig):
    registration = Registration.load(session / "registration.npz")
    truth = rig.texture_coordinates()
    error = np.hypot(registration.u - truth[..., 0], registration.v - truth[..., 1])
    on = np.isfinite(error)
    assert on.sum() > 0.3 * error.size  # the backdrop is a large quadrilateral of the photograph
    assert np.median(error[on]) < 0.15 and np.quantile(error[on], 0.99) < 0.75, (
        np.median(error[on]), np.quantile(error[on], 0.99)
    )
    # ...and it says where it does not see the backdrop (the room around it).
    assert np.mean(registration.valid == np.all(np.isfinite(truth), axis=-1)) > 0.99


def test_the_matte_covers_the_object_where_it_stands_before_the_backdrop(session, rig):
    matte = load_matte(session / "matte.npz")
    assert matte.shape == rig.shape and matte.direct is not None
    on_backdrop = np.all(np.isfinite(rig.texture_coordinates()), axis=-1)
    truth = (rig.transport.coverage > 0.5) & on_backdrop
    found = (matte.alpha > 0) & on_backdrop
    assert (truth & found).sum() / (truth | found).sum() > 0.9
    # The glass refracts: its pixels see the backdrop elsewhere, not straight through.
    inside = rig.transport.coverage > 0.99
    back = matte.face_index("back")
    moved = np.abs(matte.A[back][inside] - matte.direct[inside]).max(axis=-1) > 2 / 128
    assert moved.mean() > 0.5
