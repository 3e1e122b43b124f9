"""GLFW pattern displays on a private Xvfb screen: texel-exact, black elsewhere, verified."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from drivers.glfw import GlfwDisplay, create_display
from drivers.glfw.settings import parse_settings
from drivers.glfw.thread import GlfwThread
from drivers.protocols import Display
from envmatte.errors import DeviceError, DeviceTimeout
from envmatte.frame_code import CELLS, cell_size, code_box, levels
from extraction.patterns import PatternSequence

#: back / left / right as borderless windows side by side on the one wide Xvfb screen.
FACES = {"back": 0, "left": 520, "right": 1040}


def _windowed(x: int, y: int = 0, size: int = 512, **extra) -> dict:
    return {"layout": "windowed", "window_position": [x, y], "window_size": [size, size], **extra}


def _expected(image: np.ndarray, scale: int) -> np.ndarray:
    """The 8-bit pixels an image must become: each texel a scale x scale block."""
    data = np.rint(image * 255).astype(np.uint8)
    return np.repeat(np.repeat(data, scale, axis=0), scale, axis=1)


# -- on the Xvfb screen ----------------------------------------------------------


@pytest.mark.parametrize("texels, scale", [(512, 1), (64, 8)], ids=["512-1to1", "64-x8"])
def test_three_windows_show_every_pattern_texel_exact(displays, screen, texels, scale):
    faces = {name: displays(name, **_windowed(x, verify=True)) for name, x in FACES.items()}
    for display in faces.values():
        display.open()
        assert display.resolution == (512, 512)
    sequence = PatternSequence(texels)
    for pattern in sequence:
        image = sequence.render(pattern)
        want = _expected(image, scale)
        for display in faces.values():
            display.show(image)  # verify: true -> read back from the X screen inside show
        shot = screen.pixels()
        for name, x in FACES.items():
            assert np.array_equal(shot[0:512, x : x + 512], want), f"{name} differs on {pattern.name}"
            assert np.array_equal(faces[name].read_back(), want)


def test_region_inside_a_window_is_exact_and_the_rest_black(displays, screen):
    display = displays("back", **_windowed(0, size=600, region=[40, 50, 512, 512]))
    display.open()
    assert display.resolution == (512, 512)
    sequence = PatternSequence(256)
    image = sequence.render("stripe-x-0")  # finest vertical stripes: any off-by-one shows
    display.show(image)
    window = screen.pixels()[0:600, 0:600]
    assert np.array_equal(window[50:562, 40:552], _expected(image, 2))
    outside = window.copy()
    outside[50:562, 40:552] = 0
    assert not outside.any(), "the window outside the region must be black"


def test_the_frame_code_is_drawn_in_the_margin_below_the_region_in_the_same_frame(displays, screen):
    # a lab monitor's layout scaled down: 64 texels at 4 pixels each, 64 pixels of margin below
    display = displays("back", **_windowed(0, size=360, region=[40, 20, 256, 256], verify=True))
    display.open()
    image = PatternSequence(64).render("stripe-x-0")
    display.show(image, code=0b10110010)
    window = screen.pixels()[0:360, 0:360]
    assert np.array_equal(window[20:276, 40:296], _expected(image, 4))  # the pattern is untouched
    cell, gap = 4 * cell_size(64), 4 * (code_box(64)[0] - 64)
    top = 20 + 256 + gap
    row = window[top + cell // 2, 40 : 40 + CELLS * cell : cell, 0]
    assert (row // 255).tolist() == levels(0b10110010).astype(int).tolist()
    outside = window.copy()
    outside[20:276, 40:296] = 0
    outside[top : top + cell, 40 : 40 + CELLS * cell] = 0
    assert not outside.any()  # the rest of the margin stays black
    assert display.margin_code(64) == 0b10110010
    display.show(image)
    assert display.margin_code(64) is None  # no code: the margin is black


def test_a_window_without_room_below_the_region_refuses_the_code(displays, screen):
    display = displays("back", **_windowed(0, size=256))
    display.open()
    with pytest.raises(DeviceError, match="frame code 7: the frame code needs 6 texels .24 pixels. below the pattern region"):
        display.show(PatternSequence(64).render("solid-0"), code=7)


def test_fullscreen_on_the_matched_monitor_with_the_default_centred_square(displays, screen):
    # Xvfb has one monitor, called "screen", 1600x600 at (0, 0).
    display = displays("back", match="scr", resolution=[1600, 600], verify=True)
    display.open()
    assert display.resolution == (600, 600)
    image = PatternSequence(300).render("stripe-y-0")
    display.show(image)
    shot = screen.pixels()
    assert np.array_equal(shot[:, 500:1100], _expected(image, 2))
    assert not shot[:, :500].any() and not shot[:, 1100:].any()


def test_fullscreen_refuses_a_monitor_in_another_mode(displays, screen):
    display = displays("back", match="screen", resolution=[1920, 1080])
    with pytest.raises(DeviceError, match=r"runs at 1600x600.*resolution 1920x1080"):
        display.open()


def test_blank_shows_black(displays, screen):
    display = displays("left", **_windowed(520, verify=True))
    display.open()
    display.show(np.ones((512, 512, 3), np.float32))
    assert screen.pixels()[0:512, 520:1032].min() == 255
    display.blank()
    assert not screen.pixels()[0:512, 520:1032].any()
    assert not display.read_back().any()


def test_verify_catches_a_wrong_expectation(displays, screen):
    display = displays("back", **_windowed(0, verify_timeout_s=0.02))
    display.open()
    image = PatternSequence(512).render("stripe-x-3")
    display.show(image)
    display.verify(_expected(image, 1))  # the right expectation passes
    wrong = _expected(image, 1)
    wrong[100, 200] ^= 1  # one value of one pixel off by one code
    with pytest.raises(DeviceError, match=r"1 of 262144 pixels .* differ; first at \(200, 100\)") as err:
        display.verify(wrong)
    assert err.value.device == "back"


def test_verify_catches_a_window_covering_the_pattern(displays, screen):
    back = displays("back", **_windowed(0, verify=True, verify_timeout_s=0.02))
    back.open()
    back.show(np.ones((512, 512, 3), np.float32))
    cover = displays("cover", **_windowed(256))  # opened later: on top of back's right half
    cover.open()
    with pytest.raises(DeviceError, match="pattern not on screen"):
        back.show(np.ones((512, 512, 3), np.float32))


def test_unknown_monitor_name_lists_the_monitors_seen(displays, screen):
    display = displays("left", match="DELL U2720Q", resolution=[1600, 600])
    with pytest.raises(DeviceError, match=r"no monitor has a name containing 'DELL U2720Q'.*monitors seen: 'screen'"):
        display.open()
    assert not display.is_open
    assert not GlfwThread.running(), "a failed open must not keep GLFW running"


def test_position_is_the_fallback_when_no_name_matches(displays, screen):
    display = displays("back", match="HDMI-9", position=[0, 0], resolution=[1600, 600], region=[0, 0, 512, 512])
    display.open()
    display.show(np.ones((8, 8, 3), np.float32))
    assert screen.pixels()[0:512, 0:512].min() == 255


def test_vsync_on_the_first_window_only_and_handed_on(displays, screen):
    faces = [displays(name, **_windowed(x)) for name, x in FACES.items()]
    for display in faces:
        display.open()
    assert [d.vsync for d in faces] == [True, False, False]
    faces[0].close()
    assert [d.vsync for d in faces] == [None, True, False]


def test_show_is_safe_from_any_thread(displays, screen):
    faces = {name: displays(name, **_windowed(x)) for name, x in FACES.items()}
    opener = threading.Thread(target=lambda: [d.open() for d in faces.values()])
    opener.start()
    opener.join()
    sequence = PatternSequence(64)
    images = [sequence.render(p) for p in sequence]
    with ThreadPoolExecutor(4) as pool:
        for _ in pool.map(lambda job: job[0].show(job[1]), [(d, im) for im in images for d in faces.values()]):
            pass
    for display in faces.values():
        display.show(images[-1])
    shot = screen.pixels()
    for x in FACES.values():
        assert np.array_equal(shot[0:512, x : x + 512], _expected(images[-1], 8))


def test_conformance_and_idempotent_close(displays, screen):
    display = displays("back", **_windowed(0))
    assert isinstance(display, Display)
    display.close()  # never opened
    display.open()
    display.open()  # already open: nothing happens
    assert isinstance(display, Display)
    display.close()
    display.close()
    assert not GlfwThread.running()
    with pytest.raises(DeviceError, match="not open"):
        display.show(np.zeros((512, 512, 3), np.float32))
    display.open()  # and it opens again
    display.blank()
    display.close()


def test_a_stuck_glfw_thread_times_out_with_the_device_named(displays, screen):
    display = displays("right", **_windowed(1040, timeout_s=0.05))
    display.open()
    started, stuck = threading.Event(), threading.Event()

    def wedge() -> None:  # occupies the GLFW thread, as a hung driver call would
        started.set()
        stuck.wait(5.0)

    runner = display._runner
    blocker = threading.Thread(target=lambda: runner.call(wedge, device="x", what="wedge", timeout=10.0))
    blocker.start()
    try:
        assert started.wait(5.0)
        with pytest.raises(DeviceTimeout, match=r"right: show a pattern did not finish within 0.05 s"):
            display.show(np.zeros((512, 512, 3), np.float32))
    finally:
        stuck.set()
        blocker.join()
    display.blank()  # the timed-out show was cancelled, the display still works


def test_no_x_server_says_what_to_do(screen, monkeypatch):
    assert not GlfwThread.running()
    monkeypatch.delenv("DISPLAY")
    display = GlfwDisplay("back", _windowed(0))
    with pytest.raises(DeviceError, match=r"DISPLAY is unset.*Xvfb :99"):
        display.open()
    display.close()
    monkeypatch.setenv("DISPLAY", ":9999")  # nothing listens there
    with pytest.raises(DeviceError, match=r"no X server accepts a connection on DISPLAY=':9999'"):
        display.open()
    assert not GlfwThread.running()


# -- without an X server ---------------------------------------------------------


def test_factory_and_settings_need_no_x():
    display = create_display("right", {"match": "DP-2", "resolution": [1920, 1080], "role": "right"}, None)
    assert isinstance(display, Display)
    assert display.resolution == (1080, 1080)
    assert display.settings.pattern_region == (420, 0, 1080, 1080)
    display.close()


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"match": "DP-1", "resolution": [1920, 1080], "verfy": True}, "unknown setting 'verfy', did you mean 'verify'"),
        ({"match": "DP-1"}, "resolution"),
        ({"resolution": [1920, 1080]}, "give match"),
        ({"layout": "windowed", "window_size": [512, 512]}, "window_position"),
        ({"layout": "windowed", "window_position": [0, 0], "window_size": [512, 512], "region": [8, 0, 512, 512]},
         "does not lie within"),
        ({"layout": "tiled", "resolution": [512, 512], "match": "x"}, "layout"),
    ],
)
def test_bad_settings_are_refused_by_name(settings, message):
    with pytest.raises(DeviceError, match=message) as err:
        parse_settings("back", settings)
    assert err.value.device == "back"


@pytest.mark.parametrize(
    "image, message",
    [
        (np.zeros((100, 100, 3), np.float32), "does not fill the 512x512 region by a whole factor"),
        (np.zeros((64, 32, 3), np.float32), "does not fill"),
        (np.zeros((64, 64), np.float32), r"\(h, w, 3\)"),
        (np.full((64, 64, 3), 1.5, np.float32), r"within \[0, 1\]"),
        (np.zeros((64, 64, 3), np.int32), "float"),
    ],
)
def test_patterns_that_cannot_be_shown_exactly_are_refused(image, message):
    display = GlfwDisplay("back", _windowed(0))
    with pytest.raises(DeviceError, match=message):
        display.show(image)


def test_monitor_fields_as_the_registry_passes_them():
    monitor = {"role": "left", "match": None, "position": (520, 0), "resolution": (512, 512), "region": None}
    settings = parse_settings("left monitor", {"monitor": monitor, "layout": "windowed", "verify": True})
    assert settings.origin == (520, 0) and settings.size == (512, 512) and settings.verify
    with pytest.raises(DeviceError, match="resolution is \\[512, 512\\] in the monitor's profile fields"):
        parse_settings("left monitor", {"monitor": monitor, "layout": "windowed", "resolution": [600, 600]})


def test_a_rig_profile_opens_through_the_registry(screen, monkeypatch):
    registry = pytest.importorskip("drivers.registry")
    from rigd.profile import RigProfile

    class _EntryPoint:
        name, value = "glfw", "drivers.glfw:create_display"

        def load(self):
            return create_display

    real = registry._entry_points
    monkeypatch.setattr(
        registry, "_entry_points", lambda group: [_EntryPoint()] if group == "envmatte.displays" else real(group)
    )
    profile = RigProfile.model_validate(
        {
            "name": "xvfb",
            "monitors": [
                {"role": role, "driver": "glfw", "position": [x, 0], "resolution": [512, 512],
                 "settings": {"layout": "windowed", "verify": True}}
                for role, x in FACES.items()
            ],
            "camera": {"driver": "virtual"},
        }
    )
    displays = {}
    for monitor in profile.monitors:
        settings = dict(monitor.settings)
        settings[registry.MONITOR_KEY] = monitor.model_dump(mode="python", exclude={"driver", "settings"})
        displays[monitor.role] = registry.create_device("display", "glfw", f"{monitor.role} monitor", settings,
                                                        registry.DriverContext(rig="xvfb"))
    try:
        for display in displays.values():
            display.open()
        image = PatternSequence(64).render("stripe-y-2")
        for display in displays.values():
            display.show(image)
        shot = screen.pixels()
        for x in FACES.values():
            assert np.array_equal(shot[0:512, x : x + 512], _expected(image, 8))
    finally:
        for display in displays.values():
            display.close()
