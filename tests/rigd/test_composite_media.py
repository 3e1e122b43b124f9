"""``rigctl composite`` over videos and image sequences: one composite per frame, written as a video or numbered images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from compositing.composite import composite
from drivers.virtual.rig import VirtualRig
from envmatte.images import linear_to_srgb, read_image, read_linear_image, to_uint8, write_image
from extraction.matte import load_matte, save_matte
from extraction.patterns import PatternSequence
from rigd.cli import main
from rigd.extract import extract_session
from rigd.simulate import simulate_session

N = 16
LEVELS = (0.1, 0.5, 0.9)


@pytest.fixture(scope="module")
def matte_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("matte")
    session = simulate_session(VirtualRig("glass-sphere", resolution=N, spp=1), root / "s", sequence=PatternSequence(N))
    return save_matte(extract_session(session), root / "matte.npz")


def backgrounds(k: int) -> np.ndarray:
    """Frame ``k``: a horizontal ramp of one colour, so the glass shows it moved."""
    ramp = np.linspace(0.0, 1.0, N, dtype=np.float32)[None, :, None]
    return np.broadcast_to(ramp * np.float32([LEVELS[k], 1 - LEVELS[k], 0.5]), (N, N, 3)).copy()


def test_an_image_sequence_composites_frame_by_frame(tmp_path, matte_path, capsys):
    (tmp_path / "frames").mkdir()
    for k in range(len(LEVELS)):
        write_image(tmp_path / "frames" / f"f{k}.png", backgrounds(k), bit_depth=16)
    out = tmp_path / "out_%02d.png"
    assert main(["composite", str(matte_path), "--background", str(tmp_path / "frames" / "*.png"), "-o", str(out)]) == 0
    matte = load_matte(matte_path)
    for k in range(len(LEVELS)):
        shown = read_linear_image(tmp_path / "frames" / f"f{k}.png")
        expected = to_uint8(linear_to_srgb(composite(matte, {"back": shown})))
        np.testing.assert_array_equal(read_image(tmp_path / f"out_{k:02d}.png"), expected)
    assert not (tmp_path / f"out_{len(LEVELS):02d}.png").exists()


def test_a_video_composites_into_a_video_of_as_many_frames(tmp_path, matte_path):
    clip = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (N, N))
    for k in range(len(LEVELS)):
        writer.write(np.ascontiguousarray(to_uint8(linear_to_srgb(backgrounds(k)))[..., ::-1]))
    writer.release()
    out = tmp_path / "out.avi"
    assert main(["composite", str(matte_path), "--background", str(clip), "-o", str(out)]) == 0
    capture = cv2.VideoCapture(str(out))
    assert capture.get(cv2.CAP_PROP_FRAME_COUNT) == len(LEVELS)
    means = []
    for _ in LEVELS:
        ok, frame = capture.read()
        assert ok and frame.shape == (N, N, 3)
        means.append(frame[..., 2].mean())  # red: the frames' levels rise
    capture.release()
    assert means[0] < means[1] < means[2]
    assert not list(tmp_path.glob(".out.partial*"))


def test_several_frames_into_one_image_are_refused(tmp_path, matte_path, capsys):
    for k in range(2):
        write_image(tmp_path / f"f{k}.png", backgrounds(k))
    assert main(["composite", str(matte_path), "--background", str(tmp_path), "-o", str(tmp_path / "out.png")]) == 1
    assert "has 2 frames" in capsys.readouterr().err


def test_frames_report_progress_as_plain_lines_off_a_terminal(tmp_path, matte_path, capsys):
    (tmp_path / "frames").mkdir()
    for k in range(len(LEVELS)):
        write_image(tmp_path / "frames" / f"f{k}.png", backgrounds(k))
    args = ["composite", str(matte_path), "--background", str(tmp_path / "frames"), "-o"]
    assert main([*args, str(tmp_path / "out_%02d.png")]) == 0
    captured = capsys.readouterr()
    assert "\r" not in captured.err
    assert captured.err.splitlines() == ["rigctl: compositing: 0/3 frames", "rigctl: compositing: 3/3 frames"]
    assert captured.out.strip() == f"3 composite frames written to {tmp_path / 'out_%02d.png'}"
    assert main(["-q", *args, str(tmp_path / "clip.avi")]) == 0
    assert capsys.readouterr().err == ""
