import json

import numpy as np
import pytest

from envmatte.errors import MissingFrameError, SessionFormatError
from extraction.patterns import PatternSequence
from rigd.session import MANIFEST, FaceEntry, Session

FACES = [FaceEntry(name="back", role="backdrop"), FaceEntry(name="left", role="sidedrop")]


def _new(root, resolution=8):
    return Session.create(
        root,
        sequence=PatternSequence(resolution),
        faces=FACES,
        response={"kind": "gamma", "gamma": 2.2, "white": 65535},
        rig={"kind": "test"},
    )


def _image(seed, shape=(4, 5, 3)):
    return np.random.default_rng(seed).integers(0, 65535, shape, dtype=np.uint16)


def test_a_complete_session_lists_reference_and_object_frames(tmp_path):
    session = _new(tmp_path / "s")
    frames = list(session.expected_frames())
    assert len(frames) == 3 * len(session.sequence)  # back: reference + object; left: object only
    assert frames[0] == ("back", "reference", "solid-0")
    assert ("left", "reference", "solid-0") not in frames
    assert session.missing_frames() == frames


def test_frames_round_trip_with_checksums(tmp_path):
    session = _new(tmp_path / "s")
    img = _image(0)
    entry = session.add_frame("back", "reference", "solid-0", img)
    assert entry.path == "back/reference/solid-0.png"
    again = Session.open(tmp_path / "s")
    np.testing.assert_array_equal(again.read_frame("back", "reference", "solid-0"), img)
    assert again.has_frame("back", "reference", "solid-0")
    assert len(again.missing_frames()) == 3 * len(again.sequence) - 1
    manifest = json.loads((tmp_path / "s" / MANIFEST).read_text())
    assert manifest["frames"][0]["pass"] == "reference"




def test_a_manifest_write_that_lands_late_does_not_unlist_frames_stored_meanwhile(tmp_path, monkeypatch):
    """The storage worker and an extraction thread both write the manifest. One thread's write, slowed
    between its dump and its rename, must not put back a list without the frames stored in the meantime."""
    import threading
    import time

    import rigd.session as session_module

    write = session_module.atomic_write_text

    def slow(path, text):
        if threading.current_thread().name == "late":
            time.sleep(0.3)
        return write(path, text)

    monkeypatch.setattr(session_module, "atomic_write_text", slow)
    session = _new(tmp_path / "s")
    first, *later = list(session.expected_frames())[:6]
    session.add_frame(*first, _image(0))
    late = threading.Thread(target=session.forget_frame, args=first, name="late")
    late.start()
    time.sleep(0.1)  # the late write has its manifest in hand
    for i, key in enumerate(later):
        session.add_frame(*key, _image(i + 1))
    late.join()
    again = Session.open(tmp_path / "s")
    assert [k for k in later if not again.has_frame(*k)] == [] and not again.has_frame(*first)

def test_an_existing_session_is_never_overwritten(tmp_path):
    _new(tmp_path / "s")
    with pytest.raises(SessionFormatError, match="already holds a session"):
        _new(tmp_path / "s")


def test_missing_and_damaged_frames_are_named(tmp_path):
    session = _new(tmp_path / "s")
    session.add_frame("back", "object", "solid-1", _image(1))
    with pytest.raises(MissingFrameError, match="stripe-x-2.*back"):
        session.read_frame("back", "object", "stripe-x-2")
    path = tmp_path / "s" / "back/object/solid-1.png"
    data = bytearray(path.read_bytes())
    data[-20] ^= 0x55
    path.write_bytes(bytes(data))
    with pytest.raises(SessionFormatError, match="solid-1.png does not match its checksum"):
        Session.open(tmp_path / "s").read_frame("back", "object", "solid-1")
    path.unlink()
    with pytest.raises(MissingFrameError, match="missing on disk"):
        Session.open(tmp_path / "s").read_frame("back", "object", "solid-1")


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda m: m.update(respnse=m.pop("response")), "respnse"),
        (lambda m: m["faces"][0].update(role="front"), "faces.0.role"),
        (lambda m: m["response"].update(kind="sigmoid"), "response"),
        (lambda m: m.update(version=7), "version"),
        (lambda m: m["sequence"].update(resolution=1), "sequence"),
    ],
)
def test_a_broken_manifest_names_the_field(tmp_path, edit, field):
    _new(tmp_path / "s")
    path = tmp_path / "s" / MANIFEST
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))
    with pytest.raises(SessionFormatError, match=f"(?s){MANIFEST}.*{field}"):
        Session.open(tmp_path / "s")


def test_not_a_session(tmp_path):
    with pytest.raises(SessionFormatError, match="manifest.json is missing"):
        Session.open(tmp_path)
    (tmp_path / MANIFEST).write_text("{ not json")
    with pytest.raises(SessionFormatError, match="not a valid session manifest"):
        Session.open(tmp_path)


def test_a_version_1_session_still_opens_and_extracts(tmp_path):
    """Sessions written before camera frames existed: version 1, texture frame, no frame code, no registration."""
    from drivers.virtual.rig import VirtualRig
    from rigd.extract import extract_session
    from rigd.simulate import simulate_session

    rig = VirtualRig("glass-sphere", resolution=16, spp=1)
    simulate_session(rig, tmp_path / "s", sequence=PatternSequence(16))
    path = tmp_path / "s" / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["version"] = 1
    del manifest["registration"]
    del manifest["sequence"]["frame_code"]
    path.write_text(json.dumps(manifest))
    session = Session.open(tmp_path / "s")
    assert session.manifest.version == 1 and session.manifest.frame == "texture"
    matte = extract_session(session)
    assert matte.direct is None and (matte.alpha > 0).any()


def test_a_version_1_manifest_cannot_claim_camera_frames(tmp_path):
    Session.create(tmp_path / "s", sequence=PatternSequence(16), faces=[FaceEntry(name="back", role="backdrop")],
                   response={"kind": "linear", "white": 65535})
    path = tmp_path / "s" / MANIFEST
    manifest = json.loads(path.read_text())
    manifest.update(version=1, frame="camera")
    path.write_text(json.dumps(manifest))
    with pytest.raises(SessionFormatError, match="camera-frame photographs need version 2"):
        Session.open(tmp_path / "s")
