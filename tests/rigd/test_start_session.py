"""``rigctl start-session`` / ``resume`` / ``sessions`` end to end on the virtual rig (drivers/virtual/devices.py)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.virtual.rig import VirtualRig
from extraction.matte import load_matte
from rigd.cli import main
from rigd.engine import Engine, dry_run
from rigd.evaluate import score
from rigd.extract import alpha_baseline
from rigd.profile import load_profile
from rigd.session import Session
from rigd.states import State

from .conftest import FRAMES, RES, SPP, write_profile


def rigctl(*args) -> int:
    return main([str(a) for a in args])


def sessions_under(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if (p / "manifest.json").exists()) if root.exists() else []


def checksums(session: Path) -> dict[str, str]:
    return {f["path"]: f["sha256"] for f in json.loads((session / "manifest.json").read_text())["frames"]}


def events(session: Path) -> list[dict]:
    return [json.loads(line) for line in (session / "events.jsonl").read_text().splitlines()]


def test_start_session_captures_extracts_and_beats_alpha_by_6_db(tmp_path, capsys):
    profile = write_profile(tmp_path)
    assert rigctl("start-session", "--profile", profile, "--object", "glass-sphere") == 0
    out = capsys.readouterr().out
    (session,) = sessions_under(tmp_path / "sessions")
    assert f"session:   {session}" in out and f"matte:     {session / 'matte.npz'}" in out
    assert f"composite: {session / 'composite-sky.png'}" in out
    assert len(checksums(session)) == FRAMES
    assert [e["new"] for e in events(session) if e["kind"] == "state"] == [
        "preparing", "reference", "object", "registering", "extracting", "done",
    ]
    matte = load_matte(session / "matte.npz")
    rig = VirtualRig("glass-sphere", resolution=RES, spp=SPP, seed=0)  # the same world as the profile's camera
    scores, _ = score(rig, matte, alpha_baseline(Session.open(session)))
    gains = {s.background: s.gain_db for s in scores}
    assert min(gains.values()) >= 6.0, gains

    assert rigctl("sessions", "--profile", profile) == 0
    listing = capsys.readouterr().out
    assert session.name in listing and "glass-sphere" in listing and "done" in listing and f"{FRAMES}/{FRAMES}" in listing


def test_the_dry_run_lists_the_commands_the_engine_executes(tmp_path, capsys):
    profile = load_profile(write_profile(tmp_path, timing={"settle_s": 0.001}))
    plan = dry_run(profile)
    result = Engine(profile).run()
    assert result.state is State.DONE, result.error
    assert result.executed == plan
    assert rigctl("start-session", "--profile", write_profile(tmp_path), "--dry-run") == 0
    out = capsys.readouterr().out
    assert f"{len(plan)} commands: {FRAMES} captures, {FRAMES} shows, {FRAMES} settles" in out
    assert len(sessions_under(tmp_path / "sessions")) == 1  # the dry run wrote nothing


def test_devices_that_fail_to_open_are_all_named(tmp_path, capsys):
    profile = write_profile(
        tmp_path,
        camera={"settings": {"faults": {"fail_open": "no camera on USB bus 2"}}},
        monitors=[
            {"role": "back", "driver": "virtual", "resolution": [RES, RES]},
            {"role": "left", "driver": "virtual", "resolution": [RES, RES], "settings": {"faults": {"fail_open": "no signal"}}},
            {"role": "right", "driver": "virtual", "resolution": [RES, RES]},
        ],
    )
    assert rigctl("start-session", "--profile", profile) == 1
    err = capsys.readouterr().err
    assert "rigctl: error: 2 device(s) could not be opened" in err
    assert "left monitor: no signal" in err and "camera: no camera on USB bus 2" in err
    assert sessions_under(tmp_path / "sessions") == []


def test_a_capture_that_times_out_is_retried(tmp_path):
    profile = load_profile(write_profile(tmp_path, camera={"settings": {"faults": {"timeout_on": [3]}}}, timing={"capture_timeout_s": 0.2}))
    result = Engine(profile).run()
    assert result.state is State.DONE and result.status.retries == 1
    (retry,) = [e for e in events(result.session) if e["kind"] == "retry"]
    assert "trigger 3" in retry["error"]
    assert len(checksums(result.session)) == FRAMES


def test_a_corrupt_frame_is_retried(tmp_path):
    profile = load_profile(write_profile(tmp_path, camera={"settings": {"faults": {"corrupt_on": [5]}}}))
    result = Engine(profile).run()
    assert result.state is State.DONE and result.status.retries == 1
    (retry,) = [e for e in events(result.session) if e["kind"] == "retry"]
    assert "corrupt" in retry["error"] and "(16, 32, 3)" in retry["error"]
    session = Session.open(result.session)
    assert all(session.read_frame(*key).shape == (RES, RES, 3) for key in session.expected_frames())


def test_a_camera_that_hangs_fails_clearly_and_resume_continues_where_it_stopped(tmp_path, capsys):
    profile = write_profile(
        tmp_path, camera={"settings": {"faults": {"hang_after": 20}}}, timing={"capture_timeout_s": 0.2, "retries": 1}
    )
    assert rigctl("start-session", "--profile", profile) == 1
    err = capsys.readouterr().err
    (session,) = sessions_under(tmp_path / "sessions")
    assert "failed 2 time(s)" in err and "no answer within 0.2 s" in err and f"rigctl resume {session}" in err
    stored = [len(checksums(session))]
    assert 17 <= stored[0] <= 20  # every frame downloaded before the hang is kept
    # The (virtual) camera hangs again after 20 triggers of each run: each resume gets further.
    for _ in range(4):
        code = rigctl("resume", session)
        stored.append(len(checksums(session)))
        if code == 0:
            break
        assert stored[-1] > stored[-2]
    assert code == 0 and stored[-1] == FRAMES
    states = [(e["old"], e["new"]) for e in events(session) if e["kind"] == "state"]
    assert states.count(("failed", "preparing")) == len(stored) - 1
    assert states[-1] == ("extracting", "done")


def test_a_reference_pass_is_reused_by_the_next_session_of_the_same_rig(tmp_path, capsys):
    profile = write_profile(tmp_path, storage={"reuse_reference": True})
    assert rigctl("start-session", "--profile", profile) == 0
    (first,) = sessions_under(tmp_path / "sessions")
    capsys.readouterr()
    assert rigctl("start-session", "--profile", profile, "--dry-run") == 0
    assert "reference pass of an earlier session is reused" in capsys.readouterr().out
    assert rigctl("start-session", "--profile", profile, "--object", "second") == 0
    second = next(s for s in sessions_under(tmp_path / "sessions") if s != first)
    manifest = json.loads((second / "manifest.json").read_text())
    assert manifest["rig"]["reference"]["session"] == first.name
    reference = [f for f in manifest["frames"] if f["pass"] == "reference"]
    assert len(reference) == FRAMES // 4
    for f in reference:
        assert os.path.samefile(first / f["path"], second / f["path"])  # hard links: no second copy
    captures = [e for e in events(second) if e["kind"] == "frame"]
    assert len(captures) == FRAMES - FRAMES // 4
    assert load_matte(second / "matte.npz").faces == ("back", "left", "right")


@pytest.mark.slow
def test_sigkill_at_random_frames_then_resume_stores_what_an_uninterrupted_run_stores(tmp_path):
    # Checksums can only match because the virtual camera's noise is a function of the frame
    # photographed, not of how many frames came before it (drivers/virtual/devices.py).
    common = {"camera": {"settings": {"noise": 0.002, "download_s": 0.02}}, "extraction": {"executor": "serial"}}
    (tmp_path / "uninterrupted").mkdir()
    expected = Engine(load_profile(write_profile(tmp_path / "uninterrupted", **common))).run()
    assert expected.state is State.DONE
    killed = write_profile(tmp_path, **common)
    root = tmp_path / "sessions"
    seed = int(os.environ.get("KILL_SEED", time.time_ns() % 10_000))
    rng = random.Random(seed)
    kills: list[int] = []  # frames stored when each SIGKILL landed

    def run_until(args, frames_at_least):
        proc = subprocess.Popen(
            [sys.executable, "-m", "rigd.cli", *map(str, args)], cwd=tmp_path,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 120
        try:
            while time.monotonic() < deadline and proc.poll() is None:
                found = sessions_under(root)
                if found and len(checksums(found[0])) >= frames_at_least:
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=10)
                    kills.append(len(checksums(found[0])))
                    return found[0]
                time.sleep(0.002)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        return sessions_under(root)[0]

    first_kill = rng.randint(1, FRAMES // 2)
    session = run_until(["start-session", "--profile", killed], first_kill)
    second_kill = rng.randint(max(kills) + 1, FRAMES - 1) if kills else FRAMES
    run_until(["resume", session], second_kill)
    assert kills and all(k < FRAMES for k in kills), f"KILL_SEED={seed}: kills at {kills}"
    before = checksums(session)
    assert rigctl("resume", session) == 0, f"KILL_SEED={seed}: kills at {kills}"
    after = checksums(session)
    assert {p: after[p] for p in before} == before  # nothing stored was lost or changed
    assert after == checksums(expected.session), f"KILL_SEED={seed}: kills at {kills}"
    ours, theirs = load_matte(session / "matte.npz"), load_matte(expected.matte)
    for name in ("F", "alpha", "R", "A", "residual"):
        assert np.array_equal(getattr(ours, name), getattr(theirs, name)), name
    states = [(e["old"], e["new"]) for e in events(session) if e["kind"] == "state"]
    interrupted = [s for s in states if s[1] == "failed"]
    assert len(interrupted) == len(kills), states  # each kill is recorded as an interruption on resume


def test_a_full_disk_at_the_matte_fails_the_session_in_one_line_and_keeps_the_frames(tmp_path, monkeypatch):
    import errno

    import rigd.engine

    def full(matte, path, **options):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(rigd.engine, "save_matte", full)
    result = Engine(load_profile(write_profile(tmp_path))).run()
    assert result.state is State.FAILED
    message = str(result.error)
    assert "no space left writing" in message and "matte.npz" in message and "\n" not in message
    assert len(checksums(result.session)) == FRAMES
