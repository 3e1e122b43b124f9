"""``rigctl start-session --profile configs/virtual-ptp.yaml``: the virtual rig through the real drivers.

The camera is the PTP driver talking, through pyusb, to the emulated still
camera (drivers/ptp/emulator.py); the monitors are GLFW windows on a private
Xvfb screen (drivers/glfw). The emulated camera photographs what the windows
really have on screen (their ``texels``, registered in the rig's
``DriverContext.shared[drivers.protocols.SCREENS_KEY]``) through the virtual
rig's light transport, so the matte must beat alpha-only compositing against
the ray tracer's ground truth just as the session on the virtual devices does
(tests/rigd/test_start_session.py).

What the windows showed is checked twice: the profile's ``verify: true``
makes every ``show`` read its window back from X, and this test compares each
shown pattern with the pixels Xvfb holds in its ``-fbdir`` framebuffer file,
which goes through neither OpenGL nor the driver.

The quick tests below check the seam piece by piece: the emulated camera in
a rig of virtual displays photographs their world (no X needed), a retaken
frame is the same frame, a screen that cannot show the camera's texels is
refused when the rig is built, and a GLFW window's ``texels`` undo an
integer scale.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from .xvfb import running_xvfb

REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / "configs" / "virtual-ptp.yaml"
SCREEN = (1280, 400)


@pytest.fixture
def xvfb(tmp_path, monkeypatch):
    """A private Xvfb, DISPLAY pointed at it for this test (and no Wayland)."""
    fbdir = tmp_path / "xvfb"
    fbdir.mkdir()
    with running_xvfb(fbdir, SCREEN) as screen:
        monkeypatch.setenv("DISPLAY", screen.display)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        yield screen


# --- the seam, piece by piece ----------------------------------------------------------

N = 16
FAST = {"timeout_s": 2.0, "event_grace_s": 0.15, "capture_timeout_s": 5.0, "poll_interval_s": 0.02}


def _virtual_monitor_rig(**emulate):
    """open_rig of three virtual monitors, the emulated PTP camera and the virtual operator."""
    from drivers.registry import open_rig
    from rigd.profile import RigProfile

    profile = RigProfile.model_validate({
        "name": "ptp-on-virtual-monitors",
        "monitors": [{"role": r, "driver": "virtual", "resolution": [N, N]} for r in ("back", "left", "right")],
        "camera": {"driver": "ptp-emulated", "settings": {**FAST, "emulate": {
            "resolution": N, "spp": 1, "gamma": 2.2, "image_format": "png16", **emulate}}},
        "patterns": {"resolution": N},
        "button": {"driver": "virtual"},
    })
    return open_rig(profile)


def _shoot(camera):
    return camera.download(camera.trigger(timeout=5.0), timeout=5.0)


def test_the_emulated_ptp_camera_photographs_the_virtual_displays_of_its_rig():
    from drivers.virtual.camera import VirtualCamera
    from drivers.virtual.rig import VirtualRig
    from envmatte.errors import DeviceError
    from extraction.patterns import PatternSequence

    sequence = PatternSequence(N)
    stripe, solid = sequence.render("stripe-x-2"), sequence.render("solid-0")
    with _virtual_monitor_rig(noise=0.0) as rig:
        camera = rig.camera
        assert camera.emulator.scene is not None  # the rig's virtual world, not a rig of its own
        direct = VirtualRig("glass-sphere", resolution=N, spp=1,
                            camera=VirtualCamera(noise=0.0, gamma=2.2, exposure=camera.emulator.exposure_gain()))
        rig.displays["back"].show(stripe)
        np.testing.assert_array_equal(_shoot(camera), direct.photograph({"back": stripe}, with_object=False))
        assert rig.button.wait_confirm("place the object", object_present=True, timeout=1.0)
        rig.displays["back"].blank()
        rig.displays["left"].show(solid)
        np.testing.assert_array_equal(_shoot(camera), direct.photograph({"left": solid}, with_object=True))
        assert camera.response == {"kind": "gamma", "gamma": 2.2, "white": 65535}
        # The engine passes the profile's whole camera settings to configure(): the fixed ones must repeat.
        camera.configure({"iso": 100, "timeout_s": FAST["timeout_s"]})
        with pytest.raises(DeviceError, match="cannot change timeout_s of an open camera"):
            camera.configure({"timeout_s": 9.0})


def test_an_emulated_ptp_frame_retaken_is_the_same_frame():
    from extraction.patterns import PatternSequence

    sequence = PatternSequence(N)
    with _virtual_monitor_rig(noise=0.01) as rig:
        rig.displays["back"].show(sequence.render("stripe-y-1"))
        first, again = _shoot(rig.camera), _shoot(rig.camera)
        np.testing.assert_array_equal(first, again)  # the noise is drawn from what is shown
        rig.displays["back"].show(sequence.render("stripe-y-2"))
        assert not np.array_equal(_shoot(rig.camera), first)


def test_a_screen_that_cannot_show_the_camera_texels_is_refused_when_the_rig_is_built():
    pytest.importorskip("glfw", reason="the glfw package cannot load its shared library")
    from drivers.registry import DriverContext, create_device
    from drivers.protocols import SCREENS_KEY
    from envmatte.errors import DeviceError

    context = DriverContext(rig="t")
    monitor = {"role": "back", "position": [0, 0], "resolution": [60, 60], "region": None}
    display = create_device("display", "glfw", "back monitor", {"layout": "windowed", "monitor": monitor}, context)
    assert context.shared[SCREENS_KEY] == {"back": display}  # no window: registration is plain data
    with pytest.raises(DeviceError, match=r"back monitor: its pattern region is 60x60 pixels.*16x16 texels"):
        create_device("camera", "ptp-emulated", "camera", {"emulate": {"resolution": N}}, context)


def test_a_glfw_window_reads_back_as_its_pattern_texels(xvfb):
    from drivers.glfw.display import GlfwDisplay
    from drivers.protocols import ScreenSource
    from envmatte.errors import DeviceError

    rng = np.random.default_rng(1)
    pattern = rng.integers(0, 256, (32, 32, 3)).astype(np.uint8)
    display = GlfwDisplay("back monitor", {"layout": "windowed", "window_position": [10, 20],
                                           "window_size": [80, 64], "region": [8, 0, 64, 64], "verify": True})
    assert isinstance(display, ScreenSource) and display.texels(32) is None  # closed: dark
    with display:
        display.show(pattern)  # each texel as 2x2 pixels
        np.testing.assert_array_equal(display.texels(32), pattern.astype(np.float32) / 255)
        with pytest.raises(DeviceError, match="by a whole factor"):
            display.texels(24)
    assert display.texels(32) is None


@pytest.mark.slow
def test_a_session_through_the_ptp_stack_and_glfw_windows_beats_alpha_by_6_db(xvfb, tmp_path, monkeypatch, caplog, capsys):
    from drivers.glfw.display import GlfwDisplay
    from drivers.glfw.settings import integer_scale, to_uint8
    from drivers.glfw.thread import GlfwThread
    from drivers.virtual.rig import VirtualRig
    from extraction.matte import load_matte
    from rigd.cli import main
    from rigd.evaluate import score
    from rigd.extract import alpha_baseline
    from rigd.session import Session

    data = yaml.safe_load(PROFILE.read_text())
    data["storage"] = {"root": str(tmp_path / "sessions"), "reuse_reference": False}
    profile = tmp_path / "virtual-ptp.yaml"
    profile.write_text(yaml.safe_dump(data))
    assert all(m["driver"] == "glfw" and m["settings"]["verify"] for m in data["monitors"])
    emulate = data["camera"]["settings"]["emulate"]

    # Spies that keep the originals: every pattern shown is compared with Xvfb's own framebuffer,
    # and every read of a screen by the emulated camera is counted.
    shown: list[tuple[str, int]] = []
    reads: list[tuple[str, float]] = []
    show, texels = GlfwDisplay.show, GlfwDisplay.texels

    def checked_show(self, image):
        show(self, image)
        pattern = to_uint8(self.name, image)
        k = integer_scale(self.name, self.settings.pattern_region, pattern.shape)
        x, y, w, h = self.settings.pattern_region
        ox, oy = self.settings.origin
        on_screen = xvfb.pixels()[oy + y : oy + y + h, ox + x : ox + x + w]
        assert np.array_equal(on_screen, np.repeat(np.repeat(pattern, k, axis=0), k, axis=1)), self.name
        shown.append((self.name, int(pattern.astype(int).sum())))

    def counted_texels(self, resolution):
        out = texels(self, resolution)
        reads.append((self.name, -1.0 if out is None else float(out.max())))
        return out

    monkeypatch.setattr(GlfwDisplay, "show", checked_show)
    monkeypatch.setattr(GlfwDisplay, "texels", counted_texels)
    caplog.set_level(logging.INFO, logger="drivers.ptp")

    code = main(["start-session", "--profile", str(profile), "--object", "glass-sphere", "--socket", str(tmp_path / "no.sock")])
    captured = capsys.readouterr()
    assert code == 0, captured.err[-3000:]
    assert not GlfwThread.running(), "the GLFW windows were left open"

    (session_dir,) = [p for p in (tmp_path / "sessions").iterdir() if (p / "manifest.json").exists()]
    assert f"composite: {session_dir / 'composite-sky.png'}" in captured.out
    assert (session_dir / "composite-sky.png").stat().st_size > 0
    session = Session.open(session_dir)
    manifest = json.loads((session_dir / "manifest.json").read_text())
    frames = manifest["frames"]
    # Each stored frame's event says what the body reported: its capture date and exposure.
    logged = [json.loads(line) for line in (session_dir / "events.jsonl").read_text().splitlines()]
    stored_events = [e for e in logged if e["kind"] == "frame"]
    assert len(stored_events) == len(frames) and all(e.get("capture_date") for e in stored_events)
    assert session.missing_frames() == [] and len(frames) == len(list(session.expected_frames())) == 56
    assert manifest["response"] == {"kind": "gamma", "gamma": 2.2, "white": 65535.0}

    # Every frame came through the PTP stack: one capture on the emulated card per stored frame.
    ptp = [r.getMessage() for r in caplog.records if r.name == "drivers.ptp"]
    assert any("Emulated PTP camera" in m for m in ptp), ptp[:5]
    captures = [m for m in ptp if m.startswith("camera: captured IMG_") and ".PNG" in m]
    assert len(captures) == len(frames), (len(captures), len(frames))

    # Every frame's pattern was on a window, and the camera photographed the windows.
    assert len(shown) == len(frames)
    assert {name for name, _ in shown} == {"back monitor", "left monitor", "right monitor"}
    assert len(reads) == 3 * len(frames) and min(peak for _, peak in reads) >= 0  # all three open, every photograph
    # One window lit per photograph (the solid black backdrop lights none).
    assert sum(1 for _, peak in reads if peak > 0) == sum(1 for _, total in shown if total > 0) > len(frames) // 2

    matte = load_matte(session_dir / "matte.npz")
    assert matte.faces == ("back", "left", "right")
    rig = VirtualRig(emulate["scene"], resolution=emulate["resolution"], spp=emulate["spp"], seed=0)
    scores, _ = score(rig, matte, alpha_baseline(session))
    gains = {s.background: round(s.gain_db, 1) for s in scores}
    assert min(gains.values()) >= 6.0, gains
