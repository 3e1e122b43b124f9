"""The capture engine on small fakes of the device protocols: states, pipelining, retries, resume."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from compositing.composite import composite
from compositing.preview import PREVIEW_SIDE, preview_environment
from drivers.protocols import Exposure
from envmatte.errors import DeviceError, DevicesUnavailable, DeviceTimeout, StateError
from envmatte.images import enlarge, linear_to_srgb, read_image, to_uint8
from extraction.matte import load_matte
from extraction.patterns import PatternSequence
from rigd.downloads import check_frame
from rigd.engine import Confirmations, Engine, dry_run, full_plan, plan_summary, resume_session
from rigd.plan import PLACE, REMOVE, Capture, Move, Prompt, Settle, Show, capture_plan, counts, remaining
from rigd.profile import RigProfile
from rigd.states import State
from rigd.store import SessionStore

S = State
N = 8  # texels per side: 8 patterns a face, 32 frames a session of three faces
FRAMES = 4 * len(PatternSequence(N))
FULL = [S.IDLE, S.PREPARING, S.REFERENCE, S.OBJECT, S.REGISTERING, S.EXTRACTING, S.DONE]


# -- fakes of drivers/protocols.py -------------------------------------------------


class World:
    """What the fake devices share: the screens, the object, and a timeline of what happened."""

    def __init__(self) -> None:
        self.shown: dict[str, np.ndarray] = {}
        self.object = False
        self.lock = threading.Lock()
        self.timeline: list[tuple[float, str]] = []

    def log(self, what: str) -> None:
        with self.lock:
            self.timeline.append((time.monotonic(), what))

    def photograph(self) -> np.ndarray:
        back = self.shown.get("back", np.zeros((N, N, 3), np.float32))
        image = back.astype(np.float64).copy()
        if self.object:
            # A "lens" over the middle: a shifted, dimmed backdrop plus light from the sidedrops.
            y, x = np.mgrid[:N, :N]
            disk = (x - N / 2 + 0.5) ** 2 + (y - N / 2 + 0.5) ** 2 <= 6.5
            side = sum(float(self.shown[f].mean()) for f in ("left", "right") if f in self.shown)
            image[disk] = 0.5 * np.roll(back, 1, axis=1)[disk] + 0.2 * side + 0.05
        return np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16)


class FakeDevice:
    def __init__(self, name: str, world: World, fail_open: str | None = None) -> None:
        self.name, self.world, self.fail_open, self.is_open = name, world, fail_open, False

    def open(self) -> None:
        if self.fail_open:
            raise DeviceError(self.name, self.fail_open)
        self.is_open = True

    def close(self) -> None:
        self.is_open = False


class FakeDisplay(FakeDevice):
    def __init__(self, face: str, world: World, show_s: float = 0.0, **kw) -> None:
        super().__init__(f"{face} monitor", world, **kw)
        self.face, self.show_s = face, show_s

    resolution = (N, N)

    def show(self, image: np.ndarray) -> None:
        assert image.shape == (N, N, 3) and image.dtype == np.float32
        time.sleep(self.show_s)
        self.world.shown[self.face] = image
        self.world.log(f"show {self.face}")

    def blank(self) -> None:
        self.world.shown.pop(self.face, None)


class FakeCamera(FakeDevice):
    """Fails as told: ``timeouts`` and ``corrupt`` are trigger indices; ``hang_after`` stops answering."""

    def __init__(self, world: World, *, timeouts=(), corrupt=(), hang_after=None, download_s=0.0, **kw) -> None:
        super().__init__("camera", world, **kw)
        self.timeouts, self.corrupt, self.hang_after, self.download_s = set(timeouts), set(corrupt), hang_after, download_s
        self.count = 0
        self.held: dict[int, np.ndarray] = {}
        self.configured = None

    response = {"kind": "linear", "white": 65535}
    frame = "texture"

    def configure(self, settings) -> None:
        self.configured = dict(settings)

    def trigger(self, *, timeout: float) -> Exposure:
        index, self.count = self.count, self.count + 1
        if index in self.timeouts or (self.hang_after is not None and index >= self.hang_after):
            raise DeviceTimeout(self.name, f"trigger {index}: no answer within {timeout:g} s")
        self.held[index] = self.world.photograph()
        self.world.log(f"trigger {index}")
        return Exposure(self.name, index, {"shape": (N, N, 3)})

    def download(self, exposure: Exposure, *, timeout: float) -> np.ndarray:
        self.world.log(f"download-start {exposure.handle}")
        time.sleep(self.download_s)
        image = self.held.pop(exposure.handle)
        self.world.log(f"download-end {exposure.handle}")
        return image[: N // 2] if exposure.handle in self.corrupt else image


class FakeButton(FakeDevice):
    def __init__(self, world: World, confirm: bool = True, **kw) -> None:
        super().__init__("button", world, **kw)
        self.confirm, self.messages = confirm, []

    def wait_confirm(self, message: str, *, object_present: bool, timeout: float) -> bool:
        self.messages.append(message)
        if not self.confirm:
            return False
        self.world.object = object_present
        return True


class FakeRig:
    """A set of fake devices; :meth:`open` is the engine's ``open_devices``, as drivers.registry.open_rig is."""

    def __init__(self, *, button=True, camera=None, fail=None, **camera_kw) -> None:
        self.world = World()
        fail = fail or {}
        self.displays = {f: FakeDisplay(f, self.world, fail_open=fail.get(f)) for f in ("back", "left", "right")}
        self.camera = camera or FakeCamera(self.world, fail_open=fail.get("camera"), **camera_kw)
        self.button = FakeButton(self.world, fail_open=fail.get("button")) if button else None
        self.stage = None
        self.opened = 0

    def __iter__(self):
        yield from self.displays.values()
        yield self.camera
        if self.button:
            yield self.button

    def open(self, profile) -> "FakeRig":
        failures = {}
        for device in self:
            try:
                device.open()
            except DeviceError as exc:
                failures[device.name] = exc
        if failures:
            raise DevicesUnavailable(failures)
        self.opened += 1
        return self

    def close(self) -> None:
        for device in self:
            device.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_profile(tmp_path, *, button=True, **timing) -> RigProfile:
    return RigProfile.model_validate(
        {
            "name": "fake",
            "monitors": [{"role": r, "driver": "fake", "resolution": [N, N]} for r in ("back", "left", "right")],
            "camera": {"driver": "fake", "settings": {"iso": 100}},
            "patterns": {"resolution": N},
            "button": {"driver": "fake"} if button else None,
            "timing": {"settle_s": 0.0, "capture_timeout_s": 1.0, "retries": 2, "prompt_timeout_s": 1.0, **timing},
            "extraction": {"executor": "serial"},
            "storage": {"root": str(tmp_path / "sessions"), "reuse_reference": False},
        }
    )


def run(profile, rig, **kw):
    return Engine(profile, open_devices=rig.open, **kw).run()


def states(result):
    return [result.transitions[0].old] + [t.new for t in result.transitions]


def events(session_dir):
    return [json.loads(line) for line in (session_dir / "events.jsonl").read_text().splitlines()]


# -- a whole session ------------------------------------------------------------------


def test_a_full_session_goes_through_every_state_and_stores_everything(tmp_path):
    profile = make_profile(tmp_path).model_copy(update={"object": "Wine glass"})  # no --object: the profile's
    rig = FakeRig()
    result = run(profile, rig)
    assert result.state is S.DONE, result.error
    assert states(result) == FULL
    log = events(result.session)
    assert [e["new"] for e in log if e["kind"] == "state"] == [s.value for s in FULL[1:]]
    frames = [e for e in log if e["kind"] == "frame"]
    manifest = json.loads((result.session / "manifest.json").read_text())
    assert manifest["rig"]["object"] == "Wine glass" and result.session.name.endswith("-wine-glass")
    assert len(frames) == len(manifest["frames"]) == FRAMES
    assert {f["sha256"] for f in frames} == {f["sha256"] for f in manifest["frames"]}
    matte = load_matte(result.matte)
    assert matte.faces == ("back", "left", "right")
    # The preview composite is the matte over the built-in sky, whatever the camera is.
    assert result.composite.name == "composite-sky.png"
    preview = enlarge(composite(matte, preview_environment(matte.faces, N)), PREVIEW_SIDE)  # big enough to see
    np.testing.assert_array_equal(read_image(result.composite), to_uint8(linear_to_srgb(preview)))  # an sRGB PNG
    assert rig.camera.configured == {"iso": 100}  # the profile's exposure settings are applied
    assert rig.button.messages == [REMOVE, PLACE]
    assert result.status.frames_done == result.status.frames_total == FRAMES
    assert all(s == "done" for s in result.status.extraction.values())


def test_one_stream_of_events_writes_the_log_and_feeds_every_subscriber(tmp_path):
    seen: list = []
    result = run(make_profile(tmp_path), FakeRig(corrupt={5}), subscribers=[lambda event, status: seen.append((event, status))])
    assert result.state is S.DONE
    on_disk = events(result.session)
    assert [(e.kind, e.t) for e, _ in seen if e.logged] == [(x["kind"], x["t"]) for x in on_disk]  # each once, in order
    assert [s.frames_done for e, s in seen if e.kind == "frame"] == list(range(1, FRAMES + 1))
    assert [s.retries for e, s in seen if e.kind == "retry"] == [1]
    assert all(s.prompt == e.fields["message"] for e, s in seen if e.kind == "prompt")
    assert all(s.prompt is None for e, s in seen if e.kind == "confirmed")
    assert [str(s.state) for e, s in seen if e.kind == "state"] == [str(x) for x in FULL[1:]]
    last = seen[-1][1]
    assert last.state is S.DONE and last.extraction == {"back": "done", "left": "done", "right": "done"}


def test_the_object_given_comes_before_the_profiles(tmp_path):
    profile = make_profile(tmp_path).model_copy(update={"object": "Wine glass"})
    assert Engine(profile, object_name="Magnifier", open_devices=FakeRig().open).object_name == "Magnifier"
    assert Engine(profile, open_devices=FakeRig().open).object_name == "Wine glass"


def test_the_backdrop_is_extracted_while_the_sidedrops_are_captured(tmp_path):
    result = run(make_profile(tmp_path), FakeRig())
    log = events(result.session)
    kinds = [(e["kind"], e.get("face")) for e in log]
    back_started = kinds.index(("extraction_started", "back"))
    last_frame = max(i for i, (k, _) in enumerate(kinds) if k == "frame")
    assert back_started < last_frame
    assert kinds.index(("extraction_started", "left")) < last_frame  # left is done before right is captured


def test_a_dry_run_lists_exactly_what_the_engine_executes(tmp_path):
    profile = make_profile(tmp_path, settle_s=0.001)
    plan = dry_run(profile)
    result = run(profile, FakeRig())
    assert result.executed == plan == full_plan(profile)
    assert counts(plan) == {"prompt": 2, "show": FRAMES, "settle": FRAMES, "capture": FRAMES}
    assert plan_summary(plan).startswith(f"{FRAMES} captures, {FRAMES} shows, {FRAMES} settles")


def test_show_lights_one_face_and_darkens_the_others(tmp_path):
    rig = FakeRig()
    lit = []
    original = rig.camera.trigger

    def trigger(*, timeout):
        lit.append(sorted(rig.world.shown))
        return original(timeout=timeout)

    rig.camera.trigger = trigger
    assert run(make_profile(tmp_path), rig).state is S.DONE
    assert all(len(faces) == 1 for faces in lit)
    assert [faces[0] for faces in lit] == ["back"] * (FRAMES // 2) + ["left"] * (FRAMES // 4) + ["right"] * (FRAMES // 4)


def test_downloads_overlap_the_next_show_and_settle(tmp_path):
    rig = FakeRig(download_s=0.03)
    result = run(make_profile(tmp_path, settle_s=0.03), rig)
    assert result.state is S.DONE
    t = {what: when for when, what in rig.world.timeline}
    shows = sorted(when for when, what in rig.world.timeline if what.startswith("show"))
    # Frame k's download was still running when the next pattern went on screen: the engine did not wait for it.
    overlapped = sum(
        any(t[f"trigger {k}"] < s < t[f"download-end {k}"] for s in shows) for k in range(FRAMES)
    )
    # Every frame but those before a prompt (which waits for every frame to be stored) and the last.
    assert overlapped >= FRAMES - 3
    # A trigger never waits for the download before the previous one.
    for k in range(2, FRAMES):
        assert t[f"trigger {k}"] >= t[f"download-end {k - 2}"]


# -- faults ----------------------------------------------------------------------------


def test_devices_that_fail_to_open_are_listed_together_and_nothing_is_written(tmp_path):
    rig = FakeRig(fail={"left": "no signal on DisplayPort 2", "camera": "USB device not found"})
    result = run(make_profile(tmp_path), rig)
    assert result.state is S.FAILED and result.session is None
    assert isinstance(result.error, DevicesUnavailable)
    message = str(result.error)
    assert "2 device(s)" in message and "left monitor: no signal" in message and "camera: USB device not found" in message
    assert states(result) == [S.IDLE, S.PREPARING, S.FAILED]
    assert not (tmp_path / "sessions").exists() or not any((tmp_path / "sessions").iterdir())


def test_a_timed_out_trigger_is_retried(tmp_path):
    rig = FakeRig(timeouts={3})
    result = run(make_profile(tmp_path), rig)
    assert result.state is S.DONE and result.status.retries == 1
    retries = [e for e in events(result.session) if e["kind"] == "retry"]
    assert len(retries) == 1 and retries[0]["frame"] == "back/reference/stripe-x-1" and "no answer" in retries[0]["error"]
    assert rig.camera.count == FRAMES + 1


def test_a_corrupt_frame_is_retaken_with_its_pattern_shown_again(tmp_path):
    rig = FakeRig(corrupt={5})
    result = run(make_profile(tmp_path), rig)
    assert result.state is S.DONE and result.status.retries == 1
    retry = next(e for e in events(result.session) if e["kind"] == "retry")
    assert "corrupt" in retry["error"] and "(4, 8, 3)" in retry["error"]
    frame = next(e for e in reversed(events(result.session)) if e["kind"] == "frame" and e["path"].startswith(retry["frame"]))
    assert frame["attempt"] == 2
    assert len(json.loads((result.session / "manifest.json").read_text())["frames"]) == FRAMES


def test_a_retake_goes_through_the_handlers_a_daemon_may_wrap(tmp_path):
    rig = FakeRig(corrupt={5})
    engine = Engine(make_profile(tmp_path), open_devices=rig.open)
    seen: list = []

    def wrapped(handler):
        def run_it(cmd):
            seen.append(cmd)
            handler(cmd)
        return run_it

    engine.handlers = {kind: wrapped(handler) for kind, handler in engine.handlers.items()}
    result = engine.run()
    assert result.state is S.DONE and engine.retaken
    retake = engine.retaken[0]
    captures = [c for c in seen if c == retake]
    assert len(captures) == 2  # the plan's capture and its retake, both wrapped
    again = seen.index(retake, seen.index(retake) + 1)
    show = next(c for c in reversed(seen[:again]) if isinstance(c, Show))
    assert show.face == retake.face and show.pattern == retake.pattern  # its pattern shown again, wrapped too
    assert len(seen) == len(engine.executed) + 3 * len(engine.retaken)  # each retake: its Show, Settle and Capture


def test_a_camera_that_stops_answering_fails_the_session_resumably_and_resume_finishes_it(tmp_path):
    profile = make_profile(tmp_path, retries=2)
    broken = FakeRig(hang_after=10)
    result = run(profile, broken)
    assert result.state is S.FAILED and result.resumable
    message = str(result.error)
    assert message.startswith("camera: frame back/object/stripe-x-2 failed 3 time(s)") and "rigctl resume" in message
    assert states(result) == [S.IDLE, S.PREPARING, S.REFERENCE, S.OBJECT, S.FAILED]
    assert len(json.loads((result.session / "manifest.json").read_text())["frames"]) == 10  # nothing captured is lost

    healthy = FakeRig()
    healthy.world.object = False  # a fresh rig: the prompt must put the object back
    stored = SessionStore(profile.storage.root).open(result.session)
    plan = dry_run(profile, session=stored)
    again = resume_session(result.session, open_devices=healthy.open)
    assert again.state is S.DONE, again.error
    assert states(again) == [S.FAILED, S.PREPARING, S.OBJECT, S.REGISTERING, S.EXTRACTING, S.DONE]
    assert again.executed == plan
    assert plan[0] == Prompt(PLACE, object_present=True) and healthy.button.messages == [PLACE]
    assert sum(isinstance(c, Capture) for c in plan) == FRAMES - 10
    assert healthy.camera.count == FRAMES - 10


def test_a_download_that_keeps_failing_fails_the_session_after_the_retries(tmp_path):
    rig = FakeRig(corrupt=set(range(100)))  # every download cut short
    result = run(make_profile(tmp_path, retries=2), rig)
    assert result.state is S.FAILED
    assert "frame back/reference/solid-0 failed 3 time(s)" in str(result.error)


def test_an_unconfirmed_prompt_pauses_and_resume_asks_again(tmp_path):
    profile = make_profile(tmp_path)
    rig = FakeRig()
    rig.button.confirm = False
    result = run(profile, rig)
    assert result.state is S.PAUSED and result.resumable and "did not confirm" in str(result.error)
    assert states(result) == [S.IDLE, S.PREPARING, S.REFERENCE, S.PAUSED]
    again = resume_session(result.session, open_devices=FakeRig().open)
    assert again.state is S.DONE
    assert states(again)[:3] == [S.PAUSED, S.PREPARING, S.REFERENCE]


def test_a_pause_keeps_what_is_stored_and_an_abort_is_final(tmp_path):
    profile = make_profile(tmp_path)
    engine = Engine(profile, open_devices=FakeRig().open)
    engine.progress = lambda status: status.frames_done == 5 and engine.request_pause()
    result = engine.run()
    assert result.state is S.PAUSED and 5 <= result.status.frames_done < FRAMES
    done_before = result.status.frames_done

    engine = Engine(profile, session=SessionStore(profile.storage.root).open(result.session), open_devices=FakeRig().open)
    engine.progress = lambda status: status.frames_done == done_before + 3 and engine.request_abort()
    result = engine.run()
    assert result.state is S.ABORTED and not result.resumable
    with pytest.raises(StateError, match="aborted"):
        resume_session(result.session, open_devices=FakeRig().open)


def _run_in_thread(engine):
    results: list = []
    thread = threading.Thread(target=lambda: results.append(engine.run()))
    thread.start()
    return thread, results


def _until(predicate, what):
    deadline = time.monotonic() + 30
    while not predicate():
        assert time.monotonic() < deadline, f"never got to: {what}"
        time.sleep(0.01)


def test_a_pause_is_acknowledged_once_in_effect_and_nothing_is_captured_after(tmp_path):
    rig = FakeRig(download_s=0.02)
    engine = Engine(make_profile(tmp_path), open_devices=rig.open)
    thread, results = _run_in_thread(engine)
    _until(lambda: engine.status.frames_done >= 3, "three frames stored")
    assert engine.request_pause().wait(10) is S.PAUSED
    assert engine.machine.state is S.PAUSED and not rig.camera.is_open  # the rig is let go
    triggered = rig.camera.count
    thread.join(10)
    assert rig.camera.count == triggered and results[0].state is S.PAUSED
    with pytest.raises(StateError, match="cannot abort the session: it is paused"):
        engine.request_abort()


def test_an_abort_given_at_a_prompt_takes_effect_without_an_answer(tmp_path):
    profile = make_profile(tmp_path, button=False, prompt_timeout_s=30.0)
    engine = Engine(profile, open_devices=FakeRig(button=False).open, confirmations=Confirmations())
    thread, results = _run_in_thread(engine)
    _until(lambda: engine.confirmations.pending, "the first prompt")
    assert engine.request_abort().wait(10) is S.ABORTED
    thread.join(10)
    assert results[0].state is S.ABORTED and not results[0].resumable


def test_a_pause_that_cannot_take_effect_is_refused_or_reported(tmp_path):
    engine = Engine(make_profile(tmp_path), open_devices=FakeRig().open)
    refused: list[str] = []

    def progress(status):
        if status.state is S.EXTRACTING and not refused:
            with pytest.raises(StateError) as info:
                engine.request_pause()
            refused.append(str(info.value))

    engine.progress = progress
    assert engine.run().state is S.DONE
    assert refused == ["cannot pause the session: it is extracting (every frame is captured and the matte is being "
                       "extracted; it ends on its own)"]
    with pytest.raises(StateError, match="it is done"):
        engine.request_pause()


def test_an_interrupted_session_is_recorded_as_failed_then_resumed(tmp_path):
    profile = make_profile(tmp_path)
    engine = Engine(profile, open_devices=FakeRig().open)
    engine.progress = lambda status: status.frames_done == 20 and engine.request_pause()
    paused = engine.run()
    # As if the process had been killed in the object pass: the last state event says "object".
    log = paused.session / "events.jsonl"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:-1]) + "\n" + '{"kind":"state","old":"reference","new":"obj')  # a torn last line
    lines = [json.loads(x) for x in lines[:-1]]
    assert [e for e in lines if e["kind"] == "state"][-1]["new"] == "object"
    result = resume_session(paused.session, open_devices=FakeRig().open)
    assert result.state is S.DONE
    assert states(result)[:3] == [S.OBJECT, S.FAILED, S.PREPARING]
    assert "interrupted" in result.transitions[0].info["error"]
    assert all(json.loads(x) for x in log.read_text().splitlines())  # the torn line was cut off


def test_a_done_session_cannot_be_resumed(tmp_path):
    result = run(make_profile(tmp_path), FakeRig())
    with pytest.raises(StateError, match="is done"):
        resume_session(result.session, open_devices=FakeRig().open)


def test_prompts_go_to_a_confirmation_queue_without_a_button(tmp_path):
    profile = make_profile(tmp_path, button=False)
    rig = FakeRig(button=False)
    queue = Confirmations()
    engine = Engine(profile, open_devices=rig.open, confirmations=queue)

    def operator(status):
        if status.prompt:  # the operator does as asked and confirms
            rig.world.object = status.prompt == PLACE
            queue.confirm()

    engine.progress = operator
    result = engine.run()
    assert result.state is S.DONE, result.error


def test_a_session_being_captured_cannot_be_resumed_elsewhere(tmp_path):
    profile = make_profile(tmp_path)
    engine = Engine(profile, open_devices=FakeRig().open)
    engine.progress = lambda status: status.frames_done == 3 and engine.request_pause()
    paused = engine.run()
    holder = SessionStore(profile.storage.root).open(paused.session)
    holder.lock()
    try:
        with pytest.raises(StateError, match="being captured by process"):
            resume_session(paused.session, open_devices=FakeRig().open)
    finally:
        holder.unlock()


# -- plans and frames ----------------------------------------------------------------


def test_remaining_skips_stored_frames_and_keeps_what_the_object_state_needs():
    seq = PatternSequence(4)
    plan = list(capture_plan(seq, [("back", "backdrop"), ("left", "sidedrop")], settle_s=0.1))
    assert remaining(plan, set()) == plan
    reference = {("back", "reference", p.name) for p in seq}
    rest = remaining(plan, reference | {("back", "object", "solid-0")})
    assert rest[0] == Prompt(PLACE, object_present=True)  # the remove prompt has nothing left to protect
    assert rest[1:4] == [Show("back", "solid-1"), Settle(0.1), Capture("back", "object", "solid-1")]
    assert Show("back", "solid-0") not in rest
    everything = {(f, p_, p.name) for f, p_ in [("back", "reference"), ("back", "object"), ("left", "object")] for p in seq}
    assert remaining(plan, everything) == []
    # A missing reference frame brings its prompt back, and the place prompt after it.
    rest = remaining(plan, everything - {("back", "reference", "stripe-x-0")})
    assert rest == [Prompt(REMOVE, object_present=False), Show("back", "stripe-x-0"), Settle(0.1),
                    Capture("back", "reference", "stripe-x-0")]


def test_check_frame_refuses_what_is_not_a_photograph_of_this_session():
    good = np.zeros((4, 5, 3), np.uint16)
    assert check_frame(good, camera="cam", frame="f", shape=(4, 5, 3), dtype=np.dtype(np.uint16)) is good
    for bad, what in [
        (None, "NoneType"),
        (np.zeros((4, 5, 3), np.float32), "float32"),
        (np.zeros((4, 5), np.uint16), "shape"),
        (np.zeros((2, 5, 3), np.uint16), "cut short"),
        (np.zeros((4, 5, 3), np.uint8), "session's frames are uint16"),
    ]:
        with pytest.raises(DeviceError, match=what):
            check_frame(bad, camera="cam", frame="f", shape=(4, 5, 3), dtype=np.dtype(np.uint16))


class FakeStage(FakeDevice):
    def __init__(self, world: World) -> None:
        super().__init__("stage", world)
        self.at, self.homed = None, False

    def home(self, *, timeout: float) -> None:
        self.homed, self.at = True, 0.0

    def move_to(self, position_mm: float, *, timeout: float) -> None:
        assert self.homed, "moved before homing"
        self.at = position_mm

    def position(self) -> float:
        return self.at


def test_the_stage_is_homed_and_moved_to_the_first_depth_before_capturing(tmp_path):
    data = make_profile(tmp_path).model_dump()
    data["stage"] = {"driver": "fake", "depths_mm": [12.5, 40.0]}
    profile = RigProfile.model_validate(data)
    rig = FakeRig()
    rig.stage = FakeStage(rig.world)
    result = run(profile, rig)
    assert result.state is S.DONE and rig.stage.at == 12.5
    assert result.executed[0] == Move("stage", 12.5)
    # Out to the far depth with the rig empty, back with the object: every frame knows where the stage was.
    assert [c.position_mm for c in result.executed if isinstance(c, Move)] == [12.5, 40.0, 12.5]
    from rigd.session import Session

    session = Session.open(result.session)
    assert session.manifest.depths.depths_mm == [12.5, 40.0]
    assert all(f.stage_mm == 12.5 for f in session.manifest.frames)
    assert all(f.stage_mm == 40.0 for f in session.at_depth(40.0).manifest.frames)


def test_resume_takes_again_a_stored_frame_that_was_damaged(tmp_path):
    profile = make_profile(tmp_path)
    engine = Engine(profile, open_devices=FakeRig().open)
    engine.progress = lambda status: status.frames_done == 12 and engine.request_pause()
    paused = engine.run()
    manifest = json.loads((paused.session / "manifest.json").read_text())
    damaged = manifest["frames"][3]
    (paused.session / damaged["path"]).write_bytes(b"not a png")
    result = resume_session(paused.session, open_devices=FakeRig().open)
    assert result.state is S.DONE, result.error
    dropped = next(e for e in events(paused.session) if e["kind"] == "frame_dropped")
    assert dropped["frame"] == f"{damaged['face']}/{damaged['pass']}/{damaged['pattern']}"
    assert Capture(damaged["face"], damaged["pass"], damaged["pattern"]) in result.executed
