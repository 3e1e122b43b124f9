"""The relighting viewer: a real window under Xvfb read back against the CPU compositor, its state and backgrounds."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from compositing.composite import Compositor
from envmatte.errors import UsageError
from envmatte.images import linear_to_srgb, read_image, srgb_to_linear, to_uint8, write_png
from extraction.matte import EnvironmentMatte
from envmatte.media import StillBackground, VideoBackground, open_backgrounds
from rigd.viewer import Controls, ViewState, add_view_parser, matte_views, place

from ..xvfb import running_xvfb

H, W, ZOOM = 20, 24, 3
FACES = ("back", "left", "right")


def small_matte(seed: int = 0) -> EnvironmentMatte:
    """Random coverage, coefficients and rectangles, enough to tell every term apart."""
    rng = np.random.default_rng(seed)
    m = len(FACES)
    lo = rng.random((m, H, W, 2)) * 0.8
    hi = lo + 0.02 + rng.random((m, H, W, 2)) * 0.18
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1).astype(np.float32)
    return EnvironmentMatte(
        F=(rng.random((H, W, 3)) * 0.2).astype(np.float32), alpha=rng.random((H, W)).astype(np.float32),
        R=(rng.random((m, H, W, 3)) * 0.3).astype(np.float32), A=A,
        residual=rng.random((m, H, W)).astype(np.float32), faces=FACES,
    )


def image_file(path, seed, shape=(30, 40)):
    image = (np.random.default_rng(seed).random((*shape, 3)) * 255).astype(np.uint8)
    write_png(path, image)
    return path


@pytest.fixture
def glfw_on_xvfb(tmp_path, monkeypatch):
    with running_xvfb(tmp_path, (320, 240)) as screen:
        import glfw

        monkeypatch.setenv("DISPLAY", screen.display)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        assert glfw.init()
        try:
            yield glfw
        finally:
            glfw.terminate()


@pytest.fixture
def make_viewer(glfw_on_xvfb, tmp_path):
    from rigd.viewer import Viewer

    made = []

    def make(backgrounds, **options):
        try:
            made.append(Viewer(small_matte(), backgrounds, zoom=ZOOM, screenshots=tmp_path, **options))
        except UsageError as exc:
            if "OpenGL 4.3" not in str(exc):
                raise
            pytest.skip(str(exc))  # no OpenGL 4.3 here
        return made[-1]

    yield make
    for v in made:
        v.close()


@pytest.fixture
def viewer(make_viewer, tmp_path):
    backgrounds = [StillBackground(image_file(tmp_path / f"bg{i}.png", i)) for i in range(2)]
    fixed = {"right": StillBackground(image_file(tmp_path / "right.png", 9, (16, 16)))}
    return make_viewer(backgrounds, faces=fixed, texture_scale=1.5)


def write_clip(path, levels, fps=10.0):
    """A tiny MJPG video, each frame one grey level."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (32, 24))
    assert writer.isOpened()
    for level in levels:
        writer.write(np.full((24, 32, 3), level, np.uint8))
    writer.release()
    return path


def enlarged(image: np.ndarray, *, srgb: bool = True) -> np.ndarray:
    """What the window shows of a linear composite (or, ``srgb=False``, of a matte map): 8 bits, ZOOM times."""
    shown = linear_to_srgb(image) if srgb else np.clip(image, 0, 1)
    return to_uint8(shown).repeat(ZOOM, axis=0).repeat(ZOOM, axis=1)


def test_the_window_shows_the_cpu_composite_at_the_same_offset_and_scale(viewer):
    viewer.state.drag(7.4, -3.0)
    viewer.state.zoom(3, (10.0, 12.0))
    # The moved background on back and left, the right sidedrop's own image unmoved.
    moved = place(viewer.backgrounds[0].image, viewer.shape, ViewState(offset=viewer.state.offset, scale=viewer.state.scale))
    textures = {"back": moved, "left": moved, "right": place(viewer.fixed["right"].image, viewer.shape, ViewState())}
    reference = Compositor(viewer.matte, {face: viewer.shape for face in FACES})
    base, faces = reference.contributions(textures)
    expected = {"environment": reference(textures), "alpha": base, "difference": sum(faces.values())}
    for key, mode in (("e", "environment"), ("a", "alpha"), ("d", "difference")):
        viewer.state.key(key, 2)
        viewer.draw(0.0)
        got = viewer.read()
        assert got.shape == (H * ZOOM, W * ZOOM, 3)
        # 8-bit display: the GPU's and the CPU's float results round alike but for ties.
        assert np.abs(got.astype(int) - enlarged(expected[mode])).max() <= 1, mode
    assert not np.array_equal(enlarged(expected["environment"]), enlarged(expected["alpha"]))


def test_keys_show_the_matte_views_and_save_a_screenshot(viewer, tmp_path):
    import glfw

    views = matte_views(viewer.matte)
    for key, name in zip((glfw.KEY_1, glfw.KEY_2, glfw.KEY_3, glfw.KEY_4), ("alpha", "|R|", "rectangle", "residual")):
        viewer.controls.on_key(viewer.window, key, 0, glfw.PRESS, 0)
        assert viewer.state.view == name
        viewer.draw(0.0)
        assert np.abs(viewer.read().astype(int) - enlarged(views[name], srgb=False)).max() <= 1, name
    viewer.controls.on_key(viewer.window, glfw.KEY_S, 0, glfw.PRESS, 0)
    viewer.run(frames=1)  # handles the screenshot the key asked for
    shot = read_image(tmp_path / "view-0001.png")
    assert np.abs(shot.astype(int) - enlarged(views["residual"], srgb=False)).max() <= 1


def test_mouse_and_keys_change_the_state():
    glfw = pytest.importorskip("glfw", reason="the glfw package cannot load its shared library")
    state = ViewState()
    controls = Controls(state, texels=(0.5, 0.25), backgrounds=3)
    controls.on_cursor(None, 10, 10)
    controls.on_cursor(None, 30, 30)  # no button: no drag
    assert state.offset == (0.0, 0.0)
    controls.on_button(None, glfw.MOUSE_BUTTON_LEFT, glfw.PRESS, 0)
    controls.on_cursor(None, 50, 70)  # 20 x 40 window pixels
    controls.on_button(None, glfw.MOUSE_BUTTON_LEFT, glfw.RELEASE, 0)
    controls.on_cursor(None, 80, 80)
    assert state.offset == pytest.approx((10.0, 10.0))
    # Scrolling scales about the cursor: the image point under it stays.
    image = np.random.default_rng(0).random((64, 64, 3)).astype(np.float32)
    before = place(image, (64, 64), state)[20, 40]  # texel under the cursor (80 * 0.5, 80 * 0.25)
    controls.on_scroll(None, 0, 2)
    assert state.scale == pytest.approx(1.21)
    assert np.array_equal(place(image, (64, 64), state)[20, 40], before)
    for key, background in ((glfw.KEY_N, 1), (glfw.KEY_RIGHT, 2), (glfw.KEY_N, 0), (glfw.KEY_LEFT, 2)):
        controls.on_key(None, key, 0, glfw.PRESS, 0)
        assert state.background == background
    controls.on_key(None, glfw.KEY_D, 0, glfw.RELEASE, 0)  # only presses count
    assert state.mode == "environment"
    controls.on_key(None, glfw.KEY_D, 0, glfw.PRESS, 0)
    assert state.mode == "difference"
    controls.on_key(None, glfw.KEY_0, 0, glfw.PRESS, 0)
    assert (state.offset, state.scale) == ((0.0, 0.0), 1.0)
    for key in (glfw.KEY_S, glfw.KEY_ESCAPE, glfw.KEY_Q):
        controls.on_key(None, key, 0, glfw.PRESS, 0)
    assert controls.actions == ["screenshot", "quit", "quit"]


def test_a_video_background_advances_in_time_and_loops(tmp_path):
    levels = [20, 120, 220, 70]
    [video] = open_backgrounds([write_clip(tmp_path / "clip.avi", levels)])
    assert isinstance(video, VideoBackground) and video.frames == 4 and video.fps == pytest.approx(10.0)
    for seconds, frame in ((0.0, 0), (0.15, 1), (0.25, 2), (0.39, 3), (0.41, 0), (0.25, 2), (0.05, 0)):
        image = video.frame(seconds)
        assert image.shape == (24, 32, 3) and image.dtype == np.float32
        # sRGB-encoded 8-bit frames, decoded to linear light (MJPG is lossy by a few codes).
        assert abs(image.mean() - srgb_to_linear(levels[frame] / 255)) < 0.01, (seconds, frame)
    video.close()


def test_backgrounds_from_folders_and_globs(tmp_path):
    for name in ("b.png", "a.png", "c.jpg"):
        image_file(tmp_path / name, 1)
    (tmp_path / "notes.txt").write_text("not an image")
    assert [b.path.name for b in open_backgrounds([tmp_path])] == ["a.png", "b.png", "c.jpg"]
    # 8-bit files are sRGB unless said otherwise.
    [srgb], [linear] = open_backgrounds([tmp_path / "a.png"]), open_backgrounds([tmp_path / "a.png"], colorspace="linear")
    np.testing.assert_allclose(srgb.image, srgb_to_linear(linear.image), atol=1e-6)
    assert [b.path.name for b in open_backgrounds([str(tmp_path / "*.png"), tmp_path / "c.jpg"])] == [
        "a.png", "b.png", "c.jpg",
    ]
    with pytest.raises(UsageError, match="missing.png does not exist"):
        open_backgrounds([tmp_path / "missing.png"])
    with pytest.raises(UsageError, match="holds no images"):
        open_backgrounds([str(tmp_path / "*.tif")])


def test_the_view_parser_reads_its_options(capsys):
    parser = argparse.ArgumentParser(prog="rigctl")
    add_view_parser(parser.add_subparsers())
    args = parser.parse_args(["view", "m.npz", "a.png", "clips/", "--face", "left=forest.png", "--zoom", "4"])
    assert (args.matte, args.backgrounds, args.face, args.zoom) == ("m.npz", ["a.png", "clips/"], [("left", "forest.png")], 4)
    assert args.texture_scale == 1.0 and args.colorspace is None and callable(args.func)
    assert parser.parse_args(["view", "m.npz", "a.exr", "--colorspace", "linear"]).colorspace == "linear"
    with pytest.raises(SystemExit):
        parser.parse_args(["view", "m.npz", "a.png", "--face", "forest.png"])
    assert "FACE=PATH" in capsys.readouterr().err


def test_a_video_background_plays_in_the_window(make_viewer, tmp_path):
    video = VideoBackground(write_clip(tmp_path / "clip.avi", [30, 200, 90]))
    viewer = make_viewer([video])
    reference = Compositor(viewer.matte, {face: viewer.shape for face in FACES})
    shown = []
    for seconds in (0.0, 0.05, 0.12, 0.25):
        viewer.draw(seconds)
        frame = place(video.frame(seconds), viewer.shape, viewer.state)
        expected = enlarged(reference({face: frame for face in FACES}))
        assert np.abs(viewer.read().astype(int) - expected).max() <= 1, seconds
        shown.append(viewer.read())
    assert np.array_equal(shown[0], shown[1]) and not np.array_equal(shown[1], shown[2])


def test_the_backdrop_cannot_be_given_a_fixed_image(make_viewer, tmp_path):
    still = StillBackground(image_file(tmp_path / "a.png", 1))
    with pytest.raises(UsageError, match="'back' is the backdrop"):
        make_viewer([still], faces={"back": still})


def test_rigctl_view_is_a_command_and_a_missing_matte_is_one_line(tmp_path, capsys):
    from rigd.cli import main

    assert main(["view", str(tmp_path / "none.npz"), str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rigctl: error:") and "none.npz" in err and "\n" not in err
