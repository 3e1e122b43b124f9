"""The session store: event log, fingerprints, listing, locks and reused reference passes."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from envmatte.errors import SessionFormatError, StateError
from extraction.patterns import PatternSequence
from rigd.profile import RigProfile
from rigd.store import EVENTS, PROFILE, EventLog, SessionStore, fingerprint, is_locked, last_state, load_session_profile
from rigd.states import State

N = 4


def profile(tmp_path, **changes) -> RigProfile:
    data = {
        "name": "test",
        "monitors": [{"role": "back", "driver": "fake", "resolution": [N, N]}, {"role": "left", "driver": "fake", "resolution": [N, N]}],
        "camera": {"driver": "fake", "settings": {"iso": 100}},
        "patterns": {"resolution": N},
        "storage": {"root": str(tmp_path / "sessions")},
    }
    data.update(changes)
    return RigProfile.model_validate(data)


def create(store, prof, name="glass"):
    stored = store.create(
        prof,
        object_name=name,
        sequence=PatternSequence(N),
        response={"kind": "linear", "white": 65535},
        events=EventLog(),
    )
    return stored


def image(seed):
    return np.random.default_rng(seed).integers(0, 65535, (N, N, 3), dtype=np.uint16)


def fill(stored, passes=("reference", "object")):
    for i, (face, pass_, pattern) in enumerate(stored.session.expected_frames()):
        if pass_ in passes:
            stored.store_frame(face, pass_, pattern, image(i))


def test_events_are_json_lines_and_buffered_until_the_log_has_a_file(tmp_path):
    log = EventLog()
    log.append("state", old="idle", new="preparing")
    path = tmp_path / EVENTS
    assert not path.exists()
    log.attach(path)
    log.append("frame", sha256="ab")
    events = EventLog.read(path)
    assert [e["kind"] for e in events] == ["state", "frame"] and events[1]["sha256"] == "ab"
    assert last_state(events) is State.PREPARING


def test_a_torn_last_line_is_skipped_and_cut_off_before_the_next_append(tmp_path):
    path = tmp_path / EVENTS
    log = EventLog(path)
    log.append("state", old="idle", new="preparing")
    with open(path, "ab") as f:
        f.write(b'{"kind":"frame","sha2')  # a crash in the middle of a write
    assert len(EventLog.read(path)) == 1
    EventLog(path).append("state", old="preparing", new="failed")
    assert [e["kind"] for e in EventLog.read(path)] == ["state", "state"]
    path.write_text('{"kind":"a"}\nnot json\n{"kind":"b"}\n')
    with pytest.raises(SessionFormatError, match="line 2"):
        EventLog.read(path)


def test_the_fingerprint_follows_the_monitors_camera_and_patterns_only(tmp_path):
    base = profile(tmp_path)
    assert fingerprint(base) == fingerprint(profile(tmp_path))
    assert fingerprint(base) == fingerprint(profile(tmp_path, timing={"retries": 5}, storage={"root": "/elsewhere"}))
    assert fingerprint(base) != fingerprint(profile(tmp_path, camera={"driver": "fake", "settings": {"iso": 200}}))
    assert fingerprint(base) != fingerprint(profile(tmp_path, patterns={"resolution": N, "levels": 1}))


def test_a_created_session_records_its_profile_and_lists_in_the_store(tmp_path):
    prof = profile(tmp_path)
    store = SessionStore(prof.storage.root)
    stored = create(store, prof, "Wine glass")
    assert stored.root.name.endswith("-wine-glass") and is_locked(stored.root)
    fill(stored, passes=("reference",))
    assert load_session_profile(stored.root) == prof
    manifest = json.loads((stored.root / "manifest.json").read_text())
    assert manifest["rig"]["object"] == "Wine glass" and manifest["rig"]["fingerprint"] == fingerprint(prof)
    frames = [e for e in stored.read_events() if e["kind"] == "frame"]
    assert [f["sha256"] for f in frames] == [f["sha256"] for f in manifest["frames"]]
    (row,) = store.sessions()
    assert (row.object, row.frames, row.expected, row.running) == ("Wine glass", 2 + 2 * 2, 3 * 6, True)
    stored.unlock()
    assert not is_locked(stored.root)
    assert store.sessions()[0].state == "unknown"  # no state event recorded by hand here


def test_a_session_lock_is_exclusive(tmp_path):
    prof = profile(tmp_path)
    store = SessionStore(prof.storage.root)
    stored = create(store, prof)
    other = store.open(stored.root)
    with pytest.raises(StateError, match=f"process {os.getpid()}"):
        other.lock()
    stored.unlock()
    other.lock()
    other.unlock()


def test_a_reference_pass_is_reused_from_the_newest_done_session_of_the_same_rig(tmp_path):
    prof = profile(tmp_path)
    store = SessionStore(prof.storage.root)
    old = create(store, prof, "first")
    fill(old)
    old.record("state", old="extracting", new="done")
    old.unlock()
    unfinished = create(store, prof, "second")
    fill(unfinished, passes=("reference",))
    unfinished.unlock()
    other_rig = create(store, profile(tmp_path, camera={"driver": "fake", "settings": {"iso": 400}}), "third")
    fill(other_rig)
    other_rig.record("state", old="extracting", new="done")
    other_rig.unlock()

    source = store.reference_source(fingerprint(prof))
    assert source is not None and source.root == old.root  # neither unfinished nor another rig's
    new = create(store, prof, "fourth")
    info = new.reuse_reference(source)
    assert info["frames"] == 6 and info["method"] == "link" and info["session"] == old.name
    for entry in old.session.manifest.frames:
        if entry.pass_ == "reference":
            np.testing.assert_array_equal(
                new.session.read_frame(entry.face, "reference", entry.pattern),
                old.session.read_frame(entry.face, "reference", entry.pattern),
            )
    manifest = json.loads((new.root / "manifest.json").read_text())
    assert manifest["rig"]["reference"]["session"] == old.name
    assert any(e["kind"] == "reference_reused" for e in new.read_events())


def test_a_damaged_reference_is_not_reused(tmp_path):
    prof = profile(tmp_path)
    store = SessionStore(prof.storage.root)
    old = create(store, prof)
    fill(old)
    entry = old.session.manifest.frames[0]
    path = old.root / entry.path
    path.unlink()  # a hard link would share the damage: write a new file instead
    path.write_bytes(b"\x89PNG damaged")
    new = create(store, prof)
    with pytest.raises(SessionFormatError, match="does not match its checksum"):
        new.reuse_reference(old)


def test_temporaries_of_a_killed_writer_are_removed(tmp_path):
    prof = profile(tmp_path)
    stored = create(SessionStore(prof.storage.root), prof)
    (stored.root / "back" / "object").mkdir(parents=True)
    (stored.root / "back" / "object" / ".solid-0.png.x1y2.tmp").write_bytes(b"half")
    assert stored.remove_temporaries() == ["back/object/.solid-0.png.x1y2.tmp"]


def test_a_hand_made_session_needs_a_profile_to_resume(tmp_path):
    prof = profile(tmp_path)
    stored = create(SessionStore(prof.storage.root), prof)
    (stored.root / PROFILE).unlink()
    with pytest.raises(SessionFormatError, match="pass --profile"):
        SessionStore(prof.storage.root).open(stored.root)
    assert SessionStore(prof.storage.root).open(stored.root, profile=prof).profile == prof


def test_a_session_is_found_by_its_directory_or_its_name_under_the_root_and_only_here(tmp_path):
    from pathlib import Path

    from rigd.store import find_session

    store = SessionStore(tmp_path / "sessions")
    stored = create(store, profile(tmp_path))
    stored.unlock()
    assert find_session(stored.root) == stored.root
    assert find_session(stored.name, store.root) == store.root / stored.name
    with pytest.raises(SessionFormatError, match=f"no session 'nope'.* nor a session under {store.root}"):
        find_session("nope", store.root)
    # The one resolution: no other module of rigd looks for a session's manifest itself.
    rigd = Path(__file__).resolve().parents[2] / "rigd"
    others = [p.name for p in rigd.glob("*.py") if p.name not in ("session.py", "store.py")]
    assert [n for n in others if "MANIFEST" in (rigd / n).read_text() or '"manifest.json"' in (rigd / n).read_text()] == []
