"""The virtual rig as devices: displays, camera, stage and operator behind the protocols.

virtual displays -> :class:`VirtualWorld` -> virtual camera. The devices of
one rig share one world (kept in ``DriverContext.shared``): what every
monitor shows now, whether the object is in the rig, and the ray-traced
:class:`~drivers.virtual.rig.VirtualRig` that photographs it. A
session run on these devices stores the same photographs as
:func:`rigd.simulate.simulate_session` on a ``VirtualRig`` of the same
settings, so the capture engine is tested against physics, not a mock.

Settings (the ``settings`` of each device in the rig profile; unknown keys
are refused, so a misspelt key fails with its name):

camera (``driver: virtual``) - also defines the world
    ``scene`` ("glass-sphere"), ``resolution`` (128: camera pixels per side;
    with the realistic camera also ``[W, H]``), ``texture_resolution`` (the
    monitors' texels per side, so the profile's ``patterns.resolution`` must
    equal it; default ``resolution``, required when that is ``[W, H]``),
    ``spp`` (16), ``noise`` (0.002), ``gamma`` (1.0, linear: :data:`~drivers.virtual.camera.DEFAULT_GAMMA`), ``bit_depth`` (16),
    ``exposure`` (1.0, linear gain; also its exposure time in virtual seconds,
    :class:`~drivers.protocols.ExposureTime`), ``seed`` (0); latencies ``trigger_s``
    (0: shutter lag before the exposure), ``exposure_s`` (0: the exposure
    itself), ``download_s`` (0); ``camera_model`` (``texture``: the
    texture-aligned camera and ideal monitors of the geometry contract;
    ``realistic``: a camera and monitors like a real rig's,
    :data:`drivers.virtual.realism.PRESETS` ``["realistic"]``), and with it
    ``imperfections``, overrides of that preset, e.g. ``{camera: {k1: 0,
    vignetting: 0.1}, monitors: {back: {gamma: 2.0}}}`` (keys of
    :class:`~drivers.virtual.realism.CameraModel` and
    :class:`~drivers.virtual.realism.MonitorModel`; the realistic sensor's
    noise and response are there, so ``noise`` and ``gamma`` other than
    their defaults are refused; the camera's ``response`` is then nominal,
    a power law of ``response_gamma``, and the truths calibration must find
    are on :attr:`VirtualWorld.rig` and :attr:`VirtualWorld.sensor`);
    ``faults``: ``fail_open`` (message), ``timeout_on`` (trigger indices),
    ``corrupt_on`` (trigger indices), ``hang_after`` (count), ``stale_on``,
    ``swap_on``, ``tear_on`` (trigger indices), ``shift_on`` (index -> pixels).
display
    ``show_s`` (0: from ``show``/``blank`` until the image is on screen);
    ``faults``: ``fail_open``. Its face is the monitor's ``role`` (``back``,
    ``left`` or ``right``); the monitor's ``resolution`` and ``region`` say
    how large a margin the screen has around the pattern region, where
    ``show(image, code=k)`` draws the frame code (below the region;
    :mod:`drivers.virtual.margin` renders what a posed camera sees of it).
stage
    ``speed_mm_s`` (20), ``min_mm`` (0), ``max_mm`` (300) soft limits,
    ``home_mm`` (0), ``start_mm`` (``home_mm``: position at power-on),
    ``require_home`` (false: true refuses moves until ``home``);
    ``faults``: ``fail_open``, ``alarm_on`` (move indices: the move stops
    half way in alarm, and the stage must be homed again). The stage moves
    the rig's backdrop: photographs show it at the stage's position
    (:meth:`VirtualWorld.rig_at`).
button (the virtual operator)
    ``delay_s`` (0: time to place or remove the object), ``confirm``
    (true; false: never confirms, every prompt times out);
    ``faults``: ``fail_open``.

Faults are counted per trigger: the first ``trigger`` after ``open`` is
index 0, and every call counts, a failed one or a retry included.

- ``timeout_on: [k]``: trigger ``k`` waits out its timeout, then raises
  :class:`~envmatte.errors.DeviceTimeout`.
- ``corrupt_on: [k]``: the photograph of trigger ``k`` downloads truncated,
  as a transfer cut short: only its first ``H // 2`` rows, ``(H // 2, W, 3)
  uint16``, while ``Exposure.meta["shape"]`` says ``(H, W, 3)``. The store
  must refuse a frame whose shape differs from the camera's.
- ``hang_after: n``: triggers ``0 .. n-1`` work; from trigger ``n`` on, the
  camera stops answering: every ``trigger`` and ``download`` waits out its
  timeout and raises ``DeviceTimeout`` until ``close`` and ``open`` (a
  power cycle), after which counting starts again.
- ``fail_open: "message"``: ``open`` raises :class:`~envmatte.errors.DeviceError`
  with that message.
- Frames that come back as another frame, which the capture engine's frame
  checks (:mod:`rigd.frame_checks`) must catch: ``stale_on: [k]`` trigger
  ``k`` delivers trigger ``k - 1``'s photograph (a dropped or repeated
  frame); ``swap_on: [k]`` triggers ``k`` and ``k + 1`` deliver each other's
  (the download of ``k`` waits for trigger ``k + 1``); ``tear_on: [k]`` the
  lower half of trigger ``k``'s photograph is ``k - 1``'s (taken while the
  screen was half redrawn); ``shift_on: {k: [dx, dy]}`` trigger ``k``'s
  photograph is shifted by that many pixels (the camera knocked).

A call whose configured latency exceeds its ``timeout`` also waits out the
timeout and raises ``DeviceTimeout``. Timeouts really wait, as a real
device would: tests should pass small timeouts.

Thread safety: the engine may download frame k in a worker thread while it
shows frame k + 1. A trigger renders what the monitors show at the start of
its exposure (after ``trigger_s``) and keeps that photograph, so what is
shown later never leaks into it; downloads run beside triggers, triggers
one at a time.

Real screens in the virtual rig
-------------------------------
A display driver that draws real pixels (``drivers.glfw``) may stand in for
a virtual monitor: its factory registers the display, by its monitor's role,
in the dict ``DriverContext.shared[SCREENS_KEY]``
(:data:`drivers.protocols.SCREENS_KEY`, face ->
:class:`~drivers.protocols.ScreenSource`). The world then counts that face as one of
the rig's monitors, and every photograph reads what each registered screen
has on screen *now* (:meth:`ScreenSource.texels`: the pattern region read
back from the X server and averaged over each texel's ``k x k`` pixels), so
a pattern that never reached the screen is never photographed. Registration
is plain data (no import of this module, which needs scipy); the display is
read only while it is open (a closed one is dark). A face is driven by one
display: a virtual monitor and a registered screen of the same role are
refused.

The world is the scene of any camera emulated on the virtual rig: the
virtual camera above, or the PTP driver's emulated camera
(:func:`drivers.ptp.emulator.make_emulator`), which configures it from its
``emulate`` settings exactly as a virtual camera's settings would and then
photographs :meth:`VirtualWorld.photograph` at every InitiateCapture. Either
way the object is present as the virtual operator last left it, and the
noise of a photograph is drawn from what it shows, so a frame retaken after
a retry or a resume is the same frame.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import deque
from typing import Any, Literal, Mapping, Optional, Union

import numpy as np
import scipy.ndimage
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.protocols import SCREENS_KEY, Exposure
from drivers.registry import DriverContext
from drivers.settings import parse_settings, publishes
from drivers.virtual.camera import DEFAULT_GAMMA, VirtualCamera
from drivers.virtual.geometry import FACES
from drivers.virtual.realism import PRESETS, Realism
from drivers.virtual.rig import VirtualRig
from drivers.virtual.scenes import scene_names
from drivers.virtual.sensor import RealisticSensor
from envmatte.errors import DeviceError, DeviceTimeout
from envmatte.frame_code import margin_problem

#: Where the world lives in ``DriverContext.shared``.
WORLD_KEY = "drivers.virtual.world"
#: Events kept in :attr:`VirtualWorld.events` (a daemon runs for weeks).
EVENTS_KEPT = 10_000


# --- settings ---------------------------------------------------------------


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class OpenFaults(_Settings):
    """Faults every virtual device can inject."""

    fail_open: Optional[str] = Field(None, description="open() raises DeviceError with this message")


class StageFaults(OpenFaults):
    alarm_on: frozenset[int] = Field(
        frozenset(), description="move indices (homing included, from 0 after open) that stop in alarm, as at a limit switch"
    )


class CameraFaults(OpenFaults):
    timeout_on: frozenset[int] = Field(frozenset(), description="trigger indices that time out")
    corrupt_on: frozenset[int] = Field(frozenset(), description="trigger indices whose photograph downloads truncated")
    hang_after: Optional[int] = Field(None, ge=0, description="triggers answered before the camera hangs")
    stale_on: frozenset[int] = Field(
        frozenset(), description="trigger indices that deliver the previous photograph (dropped or repeated)"
    )
    swap_on: frozenset[int] = Field(frozenset(), description="trigger indices k whose photograph trades with k + 1's")
    tear_on: frozenset[int] = Field(
        frozenset(), description="trigger indices taken while the screen was half redrawn (lower half: the previous)"
    )
    shift_on: dict[int, tuple[float, float]] = Field(
        default_factory=dict, description="trigger index -> (columns, rows) the camera was knocked by"
    )


class CameraSettings(_Settings):
    """The virtual camera, and the world it photographs."""

    scene: str = "glass-sphere"
    resolution: Union[int, tuple[int, int]] = Field(
        128, description="camera pixels per side, or [W, H] with the realistic camera"
    )
    texture_resolution: Optional[int] = Field(None, ge=2, description="monitor texels per side (default: resolution)")
    spp: int = Field(16, ge=1)
    noise: float = Field(0.002, ge=0)
    gamma: float = Field(DEFAULT_GAMMA, gt=0)
    bit_depth: int = Field(16, ge=1, le=16)
    exposure: float = Field(1.0, gt=0, description="linear gain before clipping")
    seed: int = 0
    trigger_s: float = Field(0.0, ge=0)
    exposure_s: float = Field(0.0, ge=0)
    download_s: float = Field(0.0, ge=0)
    camera_model: Literal["texture", "realistic"] = "texture"
    imperfections: dict[str, Any] = Field(
        default_factory=dict, description="overrides of the realistic preset (camera_model: realistic)"
    )
    faults: CameraFaults = CameraFaults()

    @model_validator(mode="after")
    def _consistent(self) -> "CameraSettings":
        if self.scene not in scene_names():
            raise ValueError(f"unknown scene {self.scene!r}; scenes are {', '.join(scene_names())}")
        if min(self.shape) < 2:
            raise ValueError(f"resolution must be at least 2 pixels, got {self.resolution}")
        if self.camera_model == "texture":
            if not isinstance(self.resolution, int):
                raise ValueError("resolution [W, H] needs camera_model: realistic; the texture camera is square")
            if self.imperfections:
                raise ValueError("imperfections apply to camera_model: realistic only")
            return self
        if not isinstance(self.resolution, int) and self.texture_resolution is None:
            raise ValueError("with resolution [W, H] give texture_resolution (the profile's patterns.resolution)")
        # Compared with the defaults, not the keys given: configure() passes every setting back.
        ideal = [k for k in ("noise", "gamma") if getattr(self, k) != type(self).model_fields[k].default]
        if ideal:
            raise ValueError(
                f"{', '.join(ideal)} apply to camera_model: texture; the realistic sensor's are "
                "imperfections.camera read_noise, shot_noise and toe, shoulder, response_gamma, black_level"
            )
        self.realism  # noqa: B018 - refuses bad imperfections now, not at the first photograph
        return self

    @property
    def shape(self) -> tuple[int, int]:
        """Camera image size ``(H, W)``."""
        if isinstance(self.resolution, int):
            return (self.resolution, self.resolution)
        w, h = self.resolution
        return (h, w)

    @property
    def texels(self) -> int:
        """Texels per monitor side, ``N``."""
        return self.resolution if self.texture_resolution is None else self.texture_resolution

    @property
    def realism(self) -> Realism | None:
        """The realistic preset with ``imperfections`` applied; None for the texture camera.

        Raises
        ------
        ValueError
            Naming an unknown or bad imperfection.
        """
        if self.camera_model == "texture":
            return None
        try:
            return PRESETS["realistic"].updated(self.imperfections)
        except ValidationError as exc:
            problems = "; ".join(".".join(map(str, e["loc"])) + ": " + e["msg"] for e in exc.errors())
            raise ValueError(f"imperfections: {problems}") from None

    def sensor(self) -> VirtualCamera | RealisticSensor:
        """A fresh sensor of these settings."""
        realism = self.realism
        if realism is None:
            return VirtualCamera(
                noise=self.noise, gamma=self.gamma, bit_depth=self.bit_depth, exposure=self.exposure, seed=self.seed
            )
        return realism.camera.sensor(self.shape, bit_depth=self.bit_depth, exposure=self.exposure, seed=self.seed)

    def build_rig(self, faces: tuple[str, ...], sensor: VirtualCamera | RealisticSensor) -> VirtualRig:
        """The rig these settings describe, with monitors ``faces``, photographed by ``sensor`` (not traced yet)."""
        return VirtualRig(
            self.scene,
            resolution=self.shape,
            texture_resolution=self.texels,
            spp=self.spp,
            faces=faces,
            camera=sensor,
            seed=self.seed,
            realism=self.realism,
        )


#: Camera settings configure() may change on an open camera; the rest define the world.
_ADJUSTABLE = frozenset({"exposure", "trigger_s", "exposure_s", "download_s"})


class DisplaySettings(_Settings):
    show_s: float = Field(0.0, ge=0)
    faults: OpenFaults = OpenFaults()
    # open_rig passes the monitor's own profile fields; only its role matters here.
    monitor: dict[str, Any] = Field(default_factory=dict)

    @field_validator("monitor")
    @classmethod
    def _a_face_of_the_rig(cls, monitor: dict[str, Any]) -> dict[str, Any]:
        role = monitor.get("role")
        if role is not None and role not in FACES:
            raise ValueError(f"the virtual rig has monitors {', '.join(FACES)}, not {role!r}; correct the monitor's role")
        return monitor


class StageSettings(_Settings):
    speed_mm_s: float = Field(20.0, gt=0)
    min_mm: float = 0.0
    max_mm: float = 300.0
    home_mm: float = 0.0
    start_mm: Optional[float] = None
    require_home: bool = False
    faults: StageFaults = StageFaults()

    @model_validator(mode="after")
    def _inside_limits(self) -> "StageSettings":
        for key in ("home_mm", "start_mm"):
            value = getattr(self, key)
            if value is not None and not self.min_mm <= value <= self.max_mm:
                raise ValueError(f"{key} {value} lies outside the soft limits [{self.min_mm}, {self.max_mm}]")
        return self

    @property
    def soft_limits(self) -> tuple[float, float]:
        """``(min_mm, max_mm)``: the travel a move may use."""
        return (self.min_mm, self.max_mm)


class OperatorSettings(_Settings):
    delay_s: float = Field(0.0, ge=0)
    confirm: bool = True
    faults: OpenFaults = OpenFaults()


def _sleep_until(deadline: float) -> None:
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)


# --- the world --------------------------------------------------------------


def _check_screen(source: Any, face: str, n: int, camera: str) -> None:
    """A registered screen must drive a face of the rig and show N texels by an integer factor."""
    name = getattr(source, "name", face)
    if face not in FACES:
        raise DeviceError(
            name, f"the virtual rig has monitors {', '.join(FACES)}, not {face!r}; correct the monitor's role"
        )
    w, h = source.resolution
    if w != h or w % n:
        raise DeviceError(
            name,
            f"its pattern region is {w}x{h} pixels, but {camera!r} photographs {n}x{n} texels per monitor; "
            f"make the region a square of a multiple of {n} pixels (or the camera's resolution a divisor of it)",
        )


class VirtualWorld:
    """What every virtual device of one rig shares.

    Created empty by the first virtual device of a :class:`DriverContext`
    (:meth:`of`); the virtual camera's settings then define it
    (:meth:`configure`), and the camera's ``open`` traces its rig with the
    faces of the displays created so far.

    Attributes
    ----------
    settings : CameraSettings or None
        None until a virtual camera is created.
    rig : VirtualRig or None
        None until the camera is first opened.
    events : deque of (monotonic time, device name, action)
        What the devices did, the last :data:`EVENTS_KEPT`; for tests and
        benchmarks (``("camera", "trigger 3")``, ``("back monitor", "show")``...).
    """

    def __init__(self, screens: dict[str, Any] | None = None) -> None:
        self._lock = threading.Lock()
        # The sensor's noise generator is not thread-safe: one render at a time.
        self._render_lock = threading.Lock()
        self._screens: dict[str, np.ndarray] = {}
        self._codes: dict[str, int] = {}  # the frame code each monitor's margin shows
        #: Real screens of the rig, face -> drivers.protocols.ScreenSource (the context's SCREENS_KEY dict).
        self.screens: dict[str, Any] = {} if screens is None else screens
        self._object_present = False
        self._faces: dict[str, str] = {}
        self.settings: CameraSettings | None = None
        self.camera_name: str | None = None
        self.sensor: VirtualCamera | RealisticSensor | None = None
        self.rig: VirtualRig | None = None
        #: Where the stage has put the backdrop, mm (0 on a rig without a stage).
        self.stage_mm = 0.0
        self._at_depth: dict[float, VirtualRig] = {}
        self.events: deque[tuple[float, str, str]] = deque(maxlen=EVENTS_KEPT)

    @classmethod
    def of(cls, context: DriverContext) -> "VirtualWorld":
        """The world of a rig, created on first use; it sees the screens registered in the same context."""
        world = context.shared.get(WORLD_KEY)
        if world is None:
            world = context.shared.setdefault(WORLD_KEY, cls(context.shared.setdefault(SCREENS_KEY, {})))
        return world

    @property
    def faces(self) -> tuple[str, ...]:
        """The monitors of the rig so far: virtual displays and registered screens, in :data:`FACES` order."""
        with self._lock:
            have = set(self._faces) | set(self.screens)
        return tuple(f for f in FACES if f in have)

    def record(self, device: str, action: str) -> None:
        self.events.append((time.monotonic(), device, action))

    def configure(self, camera: str, settings: CameraSettings) -> None:
        """Define the world from the settings of the camera that photographs it (once).

        Raises
        ------
        DeviceError
            For a second camera, or a registered screen that cannot show the
            camera's texels (see :data:`SCREENS_KEY`).
        """
        with self._lock:
            if self.settings is not None:
                raise DeviceError(
                    camera,
                    f"this rig already has a virtual camera ({self.camera_name!r}); a virtual rig has one camera",
                )
            for face, source in self.screens.items():
                _check_screen(source, face, settings.texels, camera)
                if face in self._faces:
                    raise DeviceError(
                        getattr(source, "name", face), f"the {face} monitor is already driven by {self._faces[face]!r}"
                    )
            self.sensor = settings.sensor()
            self.settings = settings
            self.camera_name = camera

    def add_face(self, face: str, display: str) -> None:
        """Put a monitor into the rig; it must come before the camera traces the rig."""
        with self._lock:
            if face not in FACES:
                raise DeviceError(
                    display, f"the virtual rig has monitors {', '.join(FACES)}, not {face!r}; correct the monitor's role"
                )
            if face in self._faces:
                raise DeviceError(display, f"the {face} monitor is already driven by {self._faces[face]!r}")
            if face in self.screens:
                other = getattr(self.screens[face], "name", face)
                raise DeviceError(display, f"the {face} monitor is already driven by {other!r}")
            if self.rig is not None:
                raise DeviceError(
                    display,
                    "the virtual camera was opened before this display was created, so its rig has no "
                    f"{face} monitor; create every device before opening any (open_rig does)",
                )
            self._faces[face] = display

    def require_configured(self, device: str) -> CameraSettings:
        settings = self.settings
        if settings is None:
            raise DeviceError(
                device,
                "a virtual display needs the virtual camera of the same rig (it renders what the display shows); "
                "set the camera's driver to 'virtual', or see the camera's own error if it has one",
            )
        return settings

    @property
    def texture_resolution(self) -> int:
        """Texels per monitor side, ``N`` (the camera's ``texture_resolution``)."""
        return self.require_configured("virtual rig").texels

    @property
    def object_present(self) -> bool:
        with self._lock:
            return self._object_present

    @object_present.setter
    def object_present(self, value: bool) -> None:
        with self._lock:
            self._object_present = bool(value)

    def post(self, face: str, image: np.ndarray | None, code: int | None = None) -> None:
        """What a monitor shows from now on, in its pattern region and as the frame code in its margin; None is dark."""
        with self._lock:
            if image is None:
                self._screens.pop(face, None)
            else:
                self._screens[face] = image
            if code is None:
                self._codes.pop(face, None)
            else:
                self._codes[face] = code

    def shown(self) -> dict[str, np.ndarray]:
        """What the monitors show now, face -> read-only image (dark faces left out)."""
        with self._lock:
            return dict(self._screens)

    def build_rig(self) -> VirtualRig:
        """Trace the rig's light transport (once), with the faces created so far."""
        settings = self.require_configured(self.camera_name or "camera")
        with self._lock:
            if self.rig is None:
                have = set(self._faces) | set(self.screens)
                faces = tuple(f for f in FACES if f in have) or ("back",)
                rig = settings.build_rig(faces, self.sensor)
                # Trace both now, so the first trigger takes as long as any other.
                rig.transport, rig.empty  # noqa: B018
                self.rig = rig
            return self.rig

    def rig_at(self, depth_mm: float) -> VirtualRig:
        """The rig with the backdrop at ``depth_mm`` (traced once per depth)."""
        rig = self.build_rig()
        if depth_mm == 0.0:
            return rig
        with self._lock:
            if depth_mm not in self._at_depth:
                moved = rig.at_depth(depth_mm)
                moved.transport, moved.empty  # noqa: B018
                self._at_depth[depth_mm] = moved
            return self._at_depth[depth_mm]

    def _read_screens(self, faces: tuple[str, ...]) -> tuple[dict[str, np.ndarray], dict[str, int]]:
        """What each registered screen of the rig has on screen now (closed ones left out: dark), and the codes in their margins."""
        n = self.texture_resolution
        out, codes = {}, {}
        for face, source in list(self.screens.items()):
            if face not in faces:
                continue
            image = source.texels(n)
            if image is None:
                continue
            code = source.margin_code(n) if hasattr(source, "margin_code") else None
            if code is not None:
                codes[face] = code
            image = np.asarray(image, dtype=np.float32)
            if image.shape != (n, n, 3):
                raise DeviceError(
                    getattr(source, "name", face),
                    f"its screen read back as {image.shape} texels, expected ({n}, {n}, 3); the display driver is broken",
                )
            out[face] = image
        return out, codes

    def photograph(self, *, gain: float = 1.0) -> tuple[np.ndarray, bool, tuple[str, ...]]:
        """A photograph of what is shown now: (image, object present, faces lit).

        What is shown: the images the virtual displays posted, and what the
        registered screens (:data:`SCREENS_KEY`) have on screen at this
        moment. ``gain`` multiplies the sensor's exposure for this photograph
        only (an emulated camera's ISO, shutter and aperture).

        The noise is drawn from a generator seeded by what is photographed, so
        a frame retaken (after a retry, a crash and resume) is the same frame,
        byte for byte: sessions become reproducible whatever their history.
        """
        rig = self.rig_at(self.stage_mm)
        live, live_codes = self._read_screens(rig.faces) if self.screens else ({}, {})
        with self._lock:
            screens = {**self._screens, **live}
            code = {**self._codes, **live_codes}.get("back")
            present = self._object_present
        digest = hashlib.blake2b(b"object" if present else b"empty", digest_size=8)
        for face in sorted(screens):
            digest.update(face.encode())
            digest.update(np.ascontiguousarray(screens[face]).tobytes())
        digest.update(bytes([code or 0]))
        rng = np.random.default_rng([self.settings.seed, int.from_bytes(digest.digest(), "little")])
        with self._render_lock:
            sensor = rig.camera
            saved = sensor.exposure
            if gain != 1.0:
                sensor.exposure = saved * gain
            try:
                image = rig.photograph(screens, with_object=present, rng=rng, code=code)
            finally:
                sensor.exposure = saved
            return image, present, tuple(sorted(screens))


# --- devices ----------------------------------------------------------------


class _VirtualDevice:
    """Open/close bookkeeping shared by the virtual devices."""

    what = "device"

    def __init__(self, name: str, world: VirtualWorld, faults: OpenFaults) -> None:
        self.name = name
        self.world = world
        self._fail_open = faults.fail_open
        self._is_open = False

    def open(self) -> None:
        if self._fail_open is not None:
            self.world.record(self.name, "open failed")
            raise DeviceError(self.name, self._fail_open)
        self._opened()
        self._is_open = True
        self.world.record(self.name, "open")

    def close(self) -> None:
        if self._is_open:
            self._is_open = False
            self._closed()
            self.world.record(self.name, "close")

    @property
    def is_open(self) -> bool:
        return self._is_open

    def _opened(self) -> None:
        """Subclass hook: work done by open()."""

    def _closed(self) -> None:
        """Subclass hook: work done by close()."""

    def _require_open(self) -> None:
        if not self._is_open:
            raise DeviceError(self.name, f"the virtual {self.what} is not open; open() it first")

    def _time_out(self, timeout: float, why: str) -> None:
        """Wait out the caller's timeout, as a silent device makes it, then raise."""
        time.sleep(max(0.0, timeout))
        raise DeviceTimeout(self.name, f"no answer within {timeout:g} s: {why}")


class VirtualDisplay(_VirtualDevice):
    """A monitor of the virtual rig: what it shows lights the virtual camera's photographs.

    Parameters
    ----------
    name : str
        Device name, e.g. ``"back monitor"``.
    world : VirtualWorld
    face : str
        ``back``, ``left`` or ``right``.
    settings : DisplaySettings
    """

    what = "display"

    def __init__(self, name: str, world: VirtualWorld, face: str, settings: DisplaySettings) -> None:
        super().__init__(name, world, settings.faults)
        self.face = face
        self.show_s = settings.show_s
        self.monitor = settings.monitor
        world.add_face(face, name)

    def _opened(self) -> None:
        self.world.require_configured(self.name)
        self.world.post(self.face, None)

    def _closed(self) -> None:
        self.world.post(self.face, None)

    @property
    def resolution(self) -> tuple[int, int]:
        """``(N, N)``: the pattern region is the virtual monitor's texture."""
        n = self.world.require_configured(self.name).texels
        return (n, n)

    def show(self, image: np.ndarray, *, code: int | None = None) -> None:
        """Show ``(N, N, 3)`` float linear RGB in [0, 1], and ``code`` in the margin; returns ``show_s`` later.

        The monitor is its profile's ``resolution``, the pattern region its
        ``region`` (default all of it); ``code`` (1 to 255,
        :mod:`extraction.frame_code`) is drawn in the margin below the region.

        Raises
        ------
        DeviceError
            For an image of another shape, a non-float type or values outside
            [0, 1], or a code where the margin below the region is too small.
        """
        self._require_open()
        texels = self._checked(image)
        if code is not None:
            self._check_margin(code)
        time.sleep(self.show_s)
        self.world.post(self.face, texels, code)
        self.world.record(self.name, "show")

    def blank(self) -> None:
        """Show black (``show_s`` later)."""
        self._require_open()
        time.sleep(self.show_s)
        self.world.post(self.face, None)
        self.world.record(self.name, "blank")

    def _check_margin(self, code: int) -> None:
        n = self.world.require_configured(self.name).texels
        screen, region = self.monitor.get("resolution") or (n, n), self.monitor.get("region")
        problem = margin_problem(n, tuple(screen), None if region is None else tuple(region))
        if problem is not None or not 1 <= code <= 255:
            raise DeviceError(
                self.name,
                f"cannot show frame code {code}: {problem or 'a code is 1 to 255'}; give the monitor a margin "
                "(its resolution larger than its region) or set patterns.frame_code false",
            )

    def _checked(self, image: np.ndarray) -> np.ndarray:
        n = self.world.require_configured(self.name).texels
        array = np.asarray(image)
        if array.shape != (n, n, 3):
            raise DeviceError(
                self.name,
                f"cannot show an image of shape {array.shape}: the virtual monitors have {n}x{n} texels, "
                f"so show() takes ({n}, {n}, 3); make the profile's patterns.resolution equal the virtual "
                f"camera's 'texture_resolution' (default: its 'resolution') setting ({n})",
            )
        if not np.issubdtype(array.dtype, np.floating):
            raise DeviceError(
                self.name, f"show() takes float linear RGB in [0, 1], got {array.dtype}; divide by the white level first"
            )
        if not (array.min() >= 0.0 and array.max() <= 1.0):  # also False for NaN
            raise DeviceError(self.name, "show() takes linear RGB in [0, 1]; the image has values outside (or NaN)")
        # A private read-only copy: the caller may reuse its buffer for the next pattern.
        texels = array.astype(np.float32, copy=True)
        texels.flags.writeable = False
        return texels


class VirtualCameraDevice(_VirtualDevice):
    """The virtual rig's camera: photographs what the world shows at trigger time.

    Parameters
    ----------
    name : str
    world : VirtualWorld
        Configured from ``settings`` by this constructor.
    settings : CameraSettings
    """

    what = "camera"

    def __init__(self, name: str, world: VirtualWorld, settings: CameraSettings) -> None:
        super().__init__(name, world, settings.faults)
        world.configure(name, settings)
        self.settings = settings
        self.faults = settings.faults
        self._trigger_lock = threading.Lock()  # one exposure at a time
        self._lock = threading.Lock()  # frames, count and hang, shared with downloads
        self._ready = threading.Condition(self._lock)  # a frame held back by swap_on arrives
        self._frames: dict[int, np.ndarray] = {}
        self._count = 0
        self._hung = False
        self._last: np.ndarray | None = None  # the previous photograph, for stale and torn frames
        self._held: np.ndarray | None = None  # a swap_on photograph waiting for the next trigger

    def _opened(self) -> None:
        self.world.build_rig()
        with self._lock:
            self._frames.clear()
            self._count = 0
            self._hung = False
            self._last = self._held = None

    def _closed(self) -> None:
        with self._lock:
            self._frames.clear()

    @property
    def frame(self) -> str:
        """``"texture"`` for the camera that frames the backdrop texel for texel, else ``"camera"``."""
        return "texture" if self.settings.camera_model == "texture" else "camera"

    @property
    def perspective_mm(self) -> float | None:
        """How the texture frame scales with the backdrop's depth (see :attr:`VirtualRig.perspective_mm`).

        The texture-aligned camera's frame is its view of the backdrop at
        every depth (the backdrop grows with distance): the pinhole's distance
        to the backdrop at stage 0. The realistic camera sees a monitor that
        keeps its size: None.
        """
        return self.settings.build_rig(("back",), self.world.sensor).perspective_mm  # built, not traced

    @property
    def response(self) -> Mapping[str, Any]:
        """The virtual sensor's response, ``{"kind": "gamma", "gamma": g, "white": w}``.

        For the realistic camera it is nominal (see :attr:`RealisticSensor.response`).
        """
        return self.world.sensor.response

    def configure(self, settings: Mapping[str, Any]) -> None:
        """Change ``exposure`` or a latency; the other camera settings may only repeat their value.

        So the engine may pass the profile's whole camera ``settings``.

        Raises
        ------
        DeviceError
            For an unknown key, a bad value, or a change to a setting that defines the world.
        """
        merged = parse_settings(CameraSettings, self.name, "virtual camera", {**self.settings.model_dump(), **settings})
        fixed = [k for k in settings if k not in _ADJUSTABLE and getattr(merged, k) != getattr(self.settings, k)]
        if fixed:
            raise DeviceError(
                self.name,
                f"cannot change {', '.join(fixed)} of an existing virtual camera (only {', '.join(sorted(_ADJUSTABLE))}); "
                "edit the rig profile and restart the daemon",
            )
        with self._trigger_lock:
            self.settings = merged
            self.world.sensor.exposure = merged.exposure

    def exposure_time(self) -> float:
        """The exposure in virtual seconds: the sensor's gain ``exposure`` (:class:`~drivers.protocols.ExposureTime`)."""
        return self.settings.exposure

    def set_exposure_time(self, seconds: float) -> float:
        """Set the gain ``exposure`` to ``seconds``: a virtual sensor integrates radiance 1 to full scale in 1 s.

        The latency setting ``exposure_s`` (how long a trigger takes) is left as it is.
        """
        self.configure({"exposure": float(seconds)})
        return self.settings.exposure

    def trigger(self, *, timeout: float) -> Exposure:
        """Expose: after ``trigger_s``, photograph what is shown; return ``exposure_s`` later.

        Raises
        ------
        DeviceTimeout
            For an injected timeout or hang, or latencies longer than ``timeout``.
        """
        self._require_open()
        with self._trigger_lock:
            s = self.settings
            with self._lock:
                index = self._count
                self._count += 1
                if self.faults.hang_after is not None and index >= self.faults.hang_after:
                    self._hung = True
                hung = self._hung
            self.world.record(self.name, f"trigger {index}")
            if hung:
                self._time_out(
                    timeout,
                    f"trigger {index}: the camera stopped answering (injected fault hang_after={self.faults.hang_after}); "
                    "close and open it, as a power cycle would",
                )
            if index in self.faults.timeout_on:
                self._time_out(timeout, f"trigger {index} (injected fault timeout_on)")
            if s.trigger_s + s.exposure_s > timeout:
                self._time_out(
                    timeout,
                    f"trigger {index}: its latency (trigger_s + exposure_s = {s.trigger_s + s.exposure_s:g} s) "
                    "exceeds the timeout; raise timing.capture_timeout_s",
                )
            time.sleep(s.trigger_s)
            start = time.monotonic()
            photo, present, lit = self.world.photograph()
            _sleep_until(start + s.exposure_s)
            with self._lock:
                self._deliver(index, photo)
        return Exposure(
            camera=self.name,
            handle=index,
            meta={"index": index, "shape": photo.shape, "dtype": str(photo.dtype), "object_present": present, "lit": lit},
        )

    def _deliver(self, index: int, photo: np.ndarray) -> None:
        """File trigger ``index``'s photograph, as the injected faults have it (under ``_lock``)."""
        previous, self._last = self._last, photo
        if previous is not None and index in self.faults.stale_on:
            photo = previous
        elif previous is not None and index in self.faults.tear_on:
            photo = photo.copy()
            photo[photo.shape[0] // 2 :] = previous[photo.shape[0] // 2 :]
        if index in self.faults.shift_on:
            dx, dy = self.faults.shift_on[index]
            photo = scipy.ndimage.shift(photo.astype(np.float64), (dy, dx, 0), order=1, mode="nearest")
            photo = np.rint(photo).astype(np.uint16)
        if index in self.faults.swap_on:
            self._held = photo  # delivered as k + 1's; k's own waits for k + 1
            return
        if index - 1 in self.faults.swap_on and self._held is not None:
            self._frames[index - 1], photo = photo, self._held
            self._held = None
        self._frames[index] = photo
        self._ready.notify_all()

    def download(self, exposure: Exposure, *, timeout: float) -> np.ndarray:
        """The photograph of ``exposure``, ``(H, W, 3) uint16``, ``download_s`` later; once per exposure.

        A ``corrupt_on`` exposure comes back truncated to ``(H // 2, W, 3)``.

        Raises
        ------
        DeviceTimeout
            When the camera hangs or ``download_s`` exceeds ``timeout``.
        DeviceError
            For an exposure this camera does not hold.
        """
        self._require_open()
        index = exposure.handle
        with self._lock:
            if exposure.camera == self.name and index in self.faults.swap_on:
                self._ready.wait_for(lambda: index in self._frames or self._hung, timeout=timeout)
            hung = self._hung
            photo = self._frames.get(index) if exposure.camera == self.name else None
        if hung:
            self._time_out(timeout, f"download {index}: the camera stopped answering; close and open it")
        if photo is None:
            raise DeviceError(
                self.name,
                f"holds no exposure {index!r} from {exposure.camera!r}: it was downloaded already, taken by "
                "another camera, or taken before the camera was reopened; trigger again",
            )
        if self.settings.download_s > timeout:
            self._time_out(timeout, f"download {index} takes download_s = {self.settings.download_s:g} s")
        time.sleep(self.settings.download_s)
        with self._lock:
            self._frames.pop(index, None)
        self.world.record(self.name, f"download {index}")
        if index in self.faults.corrupt_on:
            return photo[: photo.shape[0] // 2].copy()
        return photo


class VirtualStage(_VirtualDevice):
    """A linear stage that takes ``distance / speed_mm_s`` seconds per move, within soft limits."""

    what = "stage"

    def __init__(self, name: str, world: VirtualWorld, settings: StageSettings) -> None:
        super().__init__(name, world, settings.faults)
        self.settings = settings
        start = settings.home_mm if settings.start_mm is None else settings.start_mm
        self._lock = threading.Lock()
        self._move_lock = threading.Lock()  # one move at a time
        # The current move: from, to, start time, end time (a stationary stage has t0 == t1).
        self._motion = (start, start, 0.0, 0.0)
        self.homed = False
        self._moves = 0
        world.stage_mm = start

    def position(self) -> float:
        """Current position in millimetres (between the ends while moving)."""
        with self._lock:
            return self._at(time.monotonic())

    def _at(self, now: float) -> float:
        p0, p1, t0, t1 = self._motion
        if now >= t1:
            return p1
        return p0 + (p1 - p0) * (now - t0) / (t1 - t0)

    def home(self, *, timeout: float) -> None:
        """Move to ``home_mm`` and mark the stage homed."""
        self._require_open()
        self._travel(self.settings.home_mm, timeout, "homing")
        self.homed = True

    def move_to(self, position_mm: float, *, timeout: float) -> None:
        """Absolute move; returns once the stage is at ``position_mm``.

        Raises
        ------
        DeviceError
            Outside the soft limits, or before ``home`` when ``require_home`` is set.
        DeviceTimeout
            When the move takes longer than ``timeout`` (the stage stops where it got to).
        """
        self._require_open()
        s = self.settings
        if not s.min_mm <= position_mm <= s.max_mm:
            raise DeviceError(
                self.name,
                f"{position_mm} mm lies outside the soft limits [{s.min_mm}, {s.max_mm}] mm; "
                "correct stage.depths_mm in the profile",
            )
        if s.require_home and not self.homed:
            raise DeviceError(self.name, "the stage has not been homed since it was opened; home() it first")
        self._travel(float(position_mm), timeout, "the move")

    def _travel(self, target: float, timeout: float, what: str) -> None:
        with self._move_lock:
            now = time.monotonic()
            with self._lock:
                origin = self._at(now)
                duration = abs(target - origin) / self.settings.speed_mm_s
                self._motion = (origin, target, now, now + duration)
            self.world.record(self.name, f"{what} to {target:g} mm")
            index, self._moves = self._moves, self._moves + 1
            if index in self.settings.faults.alarm_on:
                _sleep_until(now + min(duration, timeout) / 2)
                with self._lock:
                    stopped = self._at(now + duration / 2)
                    self._motion = (stopped, stopped, 0.0, 0.0)
                self.homed = False
                self.world.stage_mm = stopped
                raise DeviceError(
                    self.name,
                    f"ALARM: {what} to {target:g} mm stopped at {stopped:.2f} mm on a limit switch (injected fault "
                    f"alarm_on={sorted(self.settings.faults.alarm_on)}); clear the stage's path, home it, then resume",
                )
            if self.world.settings is not None and what == "the move" and duration <= timeout:
                self.world.rig_at(target)  # traced while the stage travels, as a real rig's optics cost nothing
            if duration > timeout:
                time.sleep(max(0.0, timeout))
                with self._lock:
                    stopped = self._at(now + timeout)
                    self._motion = (stopped, stopped, 0.0, 0.0)
                self.world.stage_mm = stopped
                raise DeviceTimeout(
                    self.name,
                    f"{what} to {target:g} mm takes {duration:.2f} s at {self.settings.speed_mm_s:g} mm/s, longer than "
                    f"the {timeout:g} s timeout; stopped at {stopped:.2f} mm",
                )
            _sleep_until(now + duration)
            self.world.stage_mm = target

    def _opened(self) -> None:
        self.homed = False
        self._moves = 0


class VirtualOperator(_VirtualDevice):
    """The operator at the rig: places or removes the object when prompted, then confirms."""

    what = "button"

    def __init__(self, name: str, world: VirtualWorld, settings: OperatorSettings) -> None:
        super().__init__(name, world, settings.faults)
        self.settings = settings
        self.messages: list[str] = []

    def wait_confirm(self, message: str, *, object_present: bool, timeout: float) -> bool:
        """After ``delay_s``, leave the object in the rig or not as asked, and confirm (True).

        Returns False, after ``timeout``, when ``confirm`` is false or ``delay_s`` exceeds ``timeout``;
        the object is then left as it was.
        """
        self._require_open()
        self.messages.append(message)
        self.world.record(self.name, f"prompt object_present={object_present}")
        s = self.settings
        if not s.confirm or s.delay_s > timeout:
            time.sleep(max(0.0, timeout))
            return False
        time.sleep(s.delay_s)
        self.world.object_present = object_present
        self.world.record(self.name, "confirm")
        return True


# --- factories (the entry points in pyproject.toml) --------------------------


@publishes(CameraSettings)
def create_camera(name: str, settings: Mapping[str, Any], context: DriverContext) -> VirtualCameraDevice:
    """Entry point ``envmatte.cameras: virtual``; defines the rig's virtual world."""
    return VirtualCameraDevice(name, VirtualWorld.of(context), parse_settings(CameraSettings, name, "virtual camera", settings))


@publishes(DisplaySettings)
def create_display(name: str, settings: Mapping[str, Any], context: DriverContext) -> VirtualDisplay:
    """Entry point ``envmatte.displays: virtual``.

    The face is ``settings["monitor"]["role"]`` (open_rig passes it); a display
    created by hand without it takes its face from ``name``.
    """
    parsed = parse_settings(DisplaySettings, name, "virtual display", settings)
    face = str(parsed.monitor.get("role", name))
    return VirtualDisplay(name, VirtualWorld.of(context), face, parsed)


@publishes(StageSettings)
def create_stage(name: str, settings: Mapping[str, Any], context: DriverContext) -> VirtualStage:
    """Entry point ``envmatte.stages: virtual``."""
    return VirtualStage(name, VirtualWorld.of(context), parse_settings(StageSettings, name, "virtual stage", settings))


@publishes(OperatorSettings)
def create_button(name: str, settings: Mapping[str, Any], context: DriverContext) -> VirtualOperator:
    """Entry point ``envmatte.buttons: virtual``: the virtual operator."""
    return VirtualOperator(name, VirtualWorld.of(context), parse_settings(OperatorSettings, name, "virtual button", settings))
