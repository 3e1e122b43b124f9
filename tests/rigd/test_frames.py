"""Frames stored as .npy and read by windows: the same matte as in memory, in bounded pieces."""

from __future__ import annotations

import importlib.util
import json
import os
import pickle
import signal

import numpy as np
import pytest

from calibration.photometry import GammaResponse
from drivers.virtual.rig import VirtualRig
from envmatte.errors import ExtractionError, SessionFormatError
from extraction import extract as extract_module
from extraction.extract import FacePhotos, extract_matte
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from extraction.synthetic import box_photos
from extraction.windows import FaceFrames
from rigd.extract import extract_session, face_photos, stored_face
from rigd.frames import SessionFrame, decode_npy, encode_npy, face_frames
from rigd.pool import make_executor
from rigd.profile import ExtractionPoolConfig
from rigd.session import Session, rig_faces
from rigd.simulate import simulate_session

FIELDS = ("F", "alpha", "R", "A", "residual")


def _same(a, b):
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def store(root, seq, photos: list[FacePhotos], frame_files: str) -> Session:
    """``photos`` as a session's 16-bit frames (gamma 2.2, so linearising is not a plain scale)."""
    response = GammaResponse(gamma=2.2)
    session = Session.create(
        root, sequence=seq, faces=rig_faces([f.name for f in photos]), response=response, frame_files=frame_files
    )
    for face in photos:
        for pass_, images in (("reference", face.references), ("object", face.objects)):
            for name, image in (images or {}).items():
                stored = np.clip(image, 0, 1) ** (1 / 2.2) * 65535
                session.add_frame(face.name, pass_, name, np.rint(stored).astype(np.uint16))
    return session


@pytest.fixture(scope="module")
def scene():
    """A disk of covered pixels seen through three faces (box model), rows wider than tall."""
    rng = np.random.default_rng(5)
    h, w, m = 12, 16, 3
    y, x = np.mgrid[:h, :w]
    inside = ((x - 8) ** 2 + (y - 6) ** 2 <= 20)[..., None]
    F = rng.uniform(0, 0.3, (h, w, 3)) * inside
    alpha = inside[..., 0] * rng.uniform(0.5, 1.0, (h, w))
    R = rng.uniform(0.2, 0.6, (m, h, w, 3)) * inside
    lo = rng.integers(0, 8, (m, h, w, 2))
    hi = lo + rng.integers(1, 8, (m, h, w, 2))
    A = np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1) / 16 * inside
    seq = PatternSequence(16)
    return seq, box_photos(seq, F, alpha, R, A, faces=("back", "left", "right"), noise=0.002, rng=rng)


def test_npy_frames_round_trip_and_are_listed_as_such(tmp_path, scene):
    seq, photos = scene
    session = store(tmp_path / "s", seq, photos[:1], "npy")
    entry = session.frame_entry("back", "object", "solid-0")
    assert entry.path == "back/object/solid-0.npy" and (tmp_path / "s" / entry.path).is_file()
    again = Session.open(tmp_path / "s")
    assert again.manifest.frame_files == "npy"
    image = again.read_frame("back", "object", "solid-0")
    assert image.dtype == np.uint16 and image.shape == (12, 16, 3)
    assert np.array_equal(decode_npy(encode_npy(image), name="x"), image)


def test_a_session_in_npy_frames_extracts_the_matte_of_its_photographs_in_memory(tmp_path, scene, monkeypatch):
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 13)  # several tiles a face, each a few rows
    seq, photos = scene
    session = store(tmp_path / "s", seq, photos, "npy")
    faces = [stored_face(session, f.name) for f in session.faces]
    assert all(isinstance(face, FaceFrames) for face in faces)
    in_memory = extract_matte(seq, face_photos(session))
    assert in_memory.meta["tiles"] > 6
    _same(extract_session(session), in_memory)
    with make_executor(ExtractionPoolConfig(executor="process", workers=2)) as pool:
        _same(extract_matte(seq, faces, executor=pool), in_memory)


def test_png_sessions_still_extract_in_memory(tmp_path, scene):
    seq, photos = scene
    png = store(tmp_path / "png", seq, photos, "png")
    npy = store(tmp_path / "npy", seq, photos, "npy")
    assert face_frames(png, "back") is None and isinstance(stored_face(png, "back"), FacePhotos)
    _same(extract_session(png), extract_session(npy))


def test_a_camera_frame_session_in_npy_frames_extracts_as_in_memory(tmp_path):
    from drivers.virtual.realism import Realism

    rig = VirtualRig("glass-sphere", resolution=(40, 48), texture_resolution=32, spp=1, realism=Realism())
    session = simulate_session(rig, tmp_path / "s", sequence=PatternSequence(32), frame_files="npy")
    assert session.manifest.frame == "camera"
    in_memory = extract_matte(session.sequence, face_photos(session), frame=_frame(session))
    _same(extract_session(session), in_memory)


def _frame(session):
    from rigd.extract import camera_frame

    return camera_frame(session)


def test_a_damaged_npy_frame_is_refused_by_name_before_extraction(tmp_path, scene):
    seq, photos = scene
    session = store(tmp_path / "s", seq, photos[:1], "npy")
    path = tmp_path / "s" / session.frame_entry("back", "object", "stripe-x-2").path
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(SessionFormatError, match=r"stripe-x-2\.npy does not match its checksum"):
        face_frames(session, "back")


def test_frames_and_photographs_in_memory_do_not_mix(tmp_path, scene):
    seq, photos = scene
    session = store(tmp_path / "s", seq, photos, "npy")
    with pytest.raises(ExtractionError, match="both be photographs in memory or both frames"):
        extract_matte(seq, [face_frames(session, "back"), *photos[1:]])


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed is not installed")
def test_dask_workers_read_their_tiles_and_a_worker_killed_mid_run_changes_nothing(tmp_path, monkeypatch):
    rng = np.random.default_rng(8)
    n = 32
    y, x = np.mgrid[:n, :n]
    inside = ((x - 16) ** 2 + (y - 16) ** 2 <= 100)[..., None]
    R = rng.uniform(0.2, 0.6, (1, n, n, 3)) * inside
    lo = rng.integers(0, n // 2, (1, n, n, 2))
    A = np.concatenate([lo[..., :1], lo[..., :1] + 4, lo[..., 1:], lo[..., 1:] + 3], axis=-1) / n * inside
    seq = PatternSequence(n)
    photos = box_photos(seq, 0.1 * inside * np.ones(3), inside[..., 0] * 1.0, R, A, noise=0.002, rng=rng)
    session = store(tmp_path / "s", seq, photos, "npy")
    monkeypatch.setattr(extract_module, "TILE_PIXELS", 4)
    in_memory = extract_matte(seq, face_photos(session))
    faces = [face_frames(session, "back")]
    prep = extract_module.prepare(seq, faces[0])
    _, tasks = extract_module._face_tasks(prep, faces[0], True)
    for _, task in tasks:  # where to read, not what: file paths and pixel indices, no photograph values
        assert all(isinstance(frame, SessionFrame) for frame in [*task.objects.values(), *task.references.values()])
        indices = task.pixels.nbytes + task.own.nbytes + task.boundary.nbytes
        assert len(pickle.dumps(task)) < indices + 16384
    killed = []
    with make_executor(ExtractionPoolConfig(executor="dask", workers=2)) as pool:
        victim = next(iter(pool._client.run(os.getpid).values()))

        def progress(done: int, total: int) -> None:
            if done == 2 and not killed:
                os.kill(victim, signal.SIGKILL)
                killed.append(total)

        clustered = extract_matte(seq, faces, executor=pool, progress=progress)
    assert killed and killed[0] > 50  # killed while most tiles were still to come
    _same(clustered, in_memory)


def test_a_rig_storing_npy_frames_extracts_each_face_from_disk_while_the_next_is_captured(tmp_path):
    from extraction.matte import load_matte
    from rigd.engine import Engine
    from rigd.profile import load_profile

    from .conftest import write_profile

    profile = load_profile(
        write_profile(tmp_path, storage={"frame_files": "npy"}, extraction={"executor": "thread", "tile_pixels": 64})
    )
    result = Engine(profile).run()
    assert result.error is None, result.error
    session = Session.open(result.session)
    assert all(f.path.endswith(".npy") for f in session.manifest.frames)
    log = [json.loads(line) for line in (result.session / "events.jsonl").read_text().splitlines()]
    kinds = [(e["kind"], e.get("face")) for e in log]
    assert kinds.index(("extraction_started", "back")) < max(i for i, (k, _) in enumerate(kinds) if k == "frame")
    # The thread pool's tiles are this process's: no extraction process of their own to report.
    assert all(e["peak_rss_mb"] > 0 and e["pool_peak_rss_mb"] is None for e in log if e["kind"] == "extraction_done")
    in_memory = extract_matte(session.sequence, face_photos(session), ExtractionSettings(tile_pixels=64))
    _same(load_matte(result.matte), in_memory)


@pytest.mark.parametrize("unmix", [None, ((1.0, -0.1, 0.0), (0.0, 1.0, 0.0), (0.05, 0.0, 0.9))])
def test_a_window_of_a_frame_is_the_whole_frame_linearised_at_its_pixels(tmp_path, unmix):
    from calibration.photometry import ChannelTable, TableResponse, linearize
    from rigd.frames import RawFrame, _header, linear_table, write_npy

    rng = np.random.default_rng(9)
    image = rng.integers(0, 65536, (40, 24, 3)).astype(np.uint16)
    image[0, 0] = 0, 65535, 30000  # both ends of the table, and a sample beyond its last knot
    write_npy(tmp_path / "f.npy", image)
    with open(tmp_path / "f.npy", "rb") as f:
        shape, dtype, offset = _header(f, "f.npy")
    knots = [ChannelTable(values=[500 + 100 * c, 20000, 60000], linear=[0.0, 0.3 + 0.1 * c, 1.0], black=500 + 100 * c,
                          clip=60000, valid=(800, 59000)) for c in range(3)]
    response = TableResponse(channels=tuple(knots), unmix=unmix)
    frame = SessionFrame(RawFrame(tmp_path, "f.npy", shape, dtype.str, offset), response)
    whole = linearize(image, response).reshape(-1, 3)
    assert (linear_table(response.model_dump_json(), dtype.str) is None) == (unmix is not None)
    for pixels in (np.arange(30, 200), np.array([5, 6, 7, 50, 51, 90]), np.array([3, 950]), np.arange(0)):
        window = frame.at(pixels)
        assert window.dtype == np.float32 and np.array_equal(window, whole[pixels])
