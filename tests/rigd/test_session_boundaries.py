"""Sessions against bad files and other people: paths stay inside, links are never followed, frames agree."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from envmatte.errors import SessionFormatError
from extraction.patterns import PatternSequence
from rigd.daemon import Daemon
from rigd.extract import face_photos
from rigd.profile import RigProfile
from rigd.session import MANIFEST, FaceEntry, Session
from rigd.store import EVENTS, EventLog, SessionStore, session_under

N = 4
FACES = [FaceEntry(name="back", role="backdrop"), FaceEntry(name="left", role="sidedrop")]


def _session(root, dtype=np.uint16) -> Session:
    session = Session.create(
        root, sequence=PatternSequence(N), faces=FACES, response={"kind": "linear", "white": 65535}
    )
    rng = np.random.default_rng(0)
    for face, pass_, pattern in session.expected_frames():
        session.add_frame(face, pass_, pattern, rng.integers(0, np.iinfo(dtype).max, (N, N, 3), dtype=dtype))
    return session


def _edit_manifest(root, change) -> None:
    data = json.loads((root / MANIFEST).read_text())
    change(data)
    (root / MANIFEST).write_text(json.dumps(data))


def _one_line_error(call) -> str:
    with pytest.raises(SessionFormatError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("path", ["/etc/passwd", "../outside.png", "back/../../outside.png", "back//solid-0.png", "./back/x.png"])
def test_a_frame_path_outside_the_session_is_refused_on_its_text(tmp_path, path):
    root = tmp_path / "s"
    _session(root)
    _edit_manifest(root, lambda d: d["frames"][3].update(path=path))
    message = _one_line_error(lambda: Session.open(root))
    assert "frames.3.path" in message and "relative" in message


def test_the_message_says_nothing_of_whether_an_outside_file_exists(tmp_path):
    root = tmp_path / "s"
    _session(root)
    outside = tmp_path / "outside.png"
    _edit_manifest(root, lambda d: d["frames"][0].update(path="../outside.png"))
    absent = _one_line_error(lambda: Session.open(root))
    outside.write_bytes((root / "back/reference/solid-0.png").read_bytes())
    present = _one_line_error(lambda: Session.open(root))
    assert absent == present


def test_duplicate_frame_entries_and_shared_paths_are_refused(tmp_path):
    root = tmp_path / "s"
    _session(root)
    _edit_manifest(root, lambda d: d["frames"].append(dict(d["frames"][2])))
    message = _one_line_error(lambda: Session.open(root))
    assert "frames[18]" in message and "again (first in frames[2])" in message
    root2 = tmp_path / "t"
    _session(root2)
    _edit_manifest(root2, lambda d: d["frames"][1].update(path=d["frames"][0]["path"]))
    message = _one_line_error(lambda: Session.open(root2))
    assert "frames[1] uses path back/reference/solid-0.png of frames[0] again" in message


def test_an_8_bit_frame_in_a_16_bit_session_is_refused_by_its_path(tmp_path):
    import hashlib

    from envmatte.images import encode_png

    root = tmp_path / "s"
    _session(root)
    odd = "left/object/stripe-x-0.png"
    data = encode_png(np.full((N, N, 3), 200, np.uint8))
    (root / odd).write_bytes(data)
    _edit_manifest(root, lambda d: next(f for f in d["frames"] if f["path"] == odd).update(sha256=hashlib.sha256(data).hexdigest()))
    message = _one_line_error(lambda: face_photos(Session.open(root)))
    assert message.startswith(f"frame {root / odd} is {N}x{N} at 8 bits") and "16 bits" in message


def test_a_frame_path_that_is_a_folder_is_one_line(tmp_path):
    root = tmp_path / "s"
    _session(root)
    _edit_manifest(root, lambda d: d["frames"][0].update(path="left"))
    session = Session.open(root)
    message = _one_line_error(lambda: session.read_frame("back", "reference", "solid-0"))
    assert f"{root / 'left'} is a folder" in message


@pytest.mark.parametrize(
    "content, expect",
    [
        (b'{"created": "x",\n "faces": "\xff\xfe"}', "manifest.json:2: not UTF-8"),
        (b'{"created": 5, "frames": "none", "faces": {}}', "not a valid session manifest"),
        (b'{"created": "x", "rig": {"n": ' + b"9" * 5000 + b"}}", "number out of range"),
        (b'{"rig": ' + b"[" * 20000 + b"]" * 20000 + b"}", "recursion limit"),
    ],
    ids=["not-utf8", "wrong-types", "5000-digits", "deep"],
)
def test_malformed_manifests_are_one_line_naming_the_file(tmp_path, content, expect):
    root = tmp_path / "s"
    root.mkdir()
    (root / MANIFEST).write_bytes(content)
    message = _one_line_error(lambda: Session.open(root))
    assert str(root / MANIFEST) in message and expect in message


# -- links ---------------------------------------------------------------------


def _store(tmp_path):
    profile = RigProfile.model_validate(
        {
            "name": "test",
            "monitors": [{"role": "back", "driver": "fake", "resolution": [N, N]}, {"role": "left", "driver": "fake", "resolution": [N, N]}],
            "camera": {"driver": "fake"},
            "patterns": {"resolution": N},
            "storage": {"root": str(tmp_path / "sessions")},
        }
    )
    store = SessionStore(profile.storage.root)
    stored = store.create(
        profile, object_name="glass", sequence=PatternSequence(N), response={"kind": "linear", "white": 65535}, events=EventLog()
    )
    return profile, store, stored


def test_a_linked_event_log_is_refused_and_its_target_untouched(tmp_path):
    profile, store, stored = _store(tmp_path)
    stored.unlock()
    secret = tmp_path / "root-only.log"
    secret.write_text("keep\n")
    (stored.root / EVENTS).unlink()
    (stored.root / EVENTS).symlink_to(secret)
    reopened = store.open(stored.root)
    message = _one_line_error(reopened.lock)
    assert f"{stored.root / EVENTS} is a symbolic link" in message
    reopened.unlock()
    assert secret.read_text() == "keep\n"


def test_a_linked_face_folder_is_refused_and_nothing_is_written_through_it(tmp_path):
    profile, store, stored = _store(tmp_path)
    elsewhere = tmp_path / "root-only"
    elsewhere.mkdir()
    (stored.root / "left").symlink_to(elsewhere, target_is_directory=True)
    message = _one_line_error(lambda: stored.store_frame("left", "object", "solid-0", np.zeros((N, N, 3), np.uint16)))
    assert f"{stored.root / 'left'} is a symbolic link" in message
    assert list(elsewhere.iterdir()) == []


def test_a_linked_frame_is_not_read_through(tmp_path):
    root = tmp_path / "s"
    _session(root)
    target = tmp_path / "elsewhere.png"
    os.replace(root / "back/reference/solid-0.png", target)
    (root / "back/reference/solid-0.png").symlink_to(target)
    message = _one_line_error(lambda: Session.open(root).read_frame("back", "reference", "solid-0"))
    assert "is a symbolic link" in message


def test_rigd_resumes_only_sessions_under_its_storage_root(tmp_path):
    profile, store, stored = _store(tmp_path)
    stored.unlock()
    elsewhere = tmp_path / "mine"
    os.rename(stored.root, elsewhere)
    link = store.root / "innocent"
    link.symlink_to(elsewhere, target_is_directory=True)
    daemon = Daemon(profile)
    for path in (elsewhere, link, store.root / ".." / "mine"):
        message = _one_line_error(lambda: daemon.resume(str(path)))
        assert "not a session under this rig's storage root" in message
    os.rename(elsewhere, stored.root)
    assert session_under(stored.root, [store.root]) == stored.root.resolve()


@pytest.mark.parametrize(
    "line, expect",
    [(b"[" * 20000, "is not a JSON object"), (b'{"n": ' + b"9" * 5000 + b"}", "is not a JSON object"), (b"[1]", "is not a JSON object"),
     (b'{"kind": "state", "new": "flying"}', "unknown state 'flying'")],
)
def test_a_damaged_event_log_is_one_line(tmp_path, line, expect):
    profile, store, stored = _store(tmp_path)
    stored.unlock()
    with open(stored.root / EVENTS, "ab") as f:
        f.write(line + b"\n" + b'{"kind": "note"}\n')
    assert expect in _one_line_error(lambda: store.open(stored.root).state())
