"""Sessions of the virtual rig, run by the capture engine itself on virtual devices.

A :class:`~drivers.virtual.rig.VirtualRig` built in code (its scene, sensor,
realism and exposure as the caller set them) is wrapped as the devices of a
rig (:mod:`drivers.virtual.devices`: displays, camera, operator), and the
one interpreter of plans, :class:`rigd.engine.Engine`, runs a session on
them exactly as on a real rig: pipelined downloads, frame checks, retakes,
the event log, extraction face by face, the matte and its preview. A
photometric calibration runs the same way through :mod:`rigd.calibrate`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

from drivers.registry import RigDevices
from drivers.virtual.devices import (
    CameraSettings,
    DisplaySettings,
    OperatorSettings,
    VirtualCameraDevice,
    VirtualDisplay,
    VirtualOperator,
    VirtualWorld,
)
from drivers.virtual.rig import VirtualRig
from envmatte.frame_code import margin_rows
from drivers.virtual.scenes import scene_names
from extraction.patterns import PatternSequence
from extraction.settings import ExtractionSettings
from rigd.calibrate import CalibrationResult, CalibrationJob
from rigd.engine import Engine, SessionResult, Status
from rigd.profile import RigProfile
from rigd.session import Session

#: Generous: the virtual devices never wait, but a large rig's photograph takes a while to render.
_TIMEOUT_S = 600.0


def virtual_profile(
    rig: VirtualRig,
    storage: str | os.PathLike,
    *,
    sequence: PatternSequence,
    settings: ExtractionSettings | None = None,
    calibration: str | os.PathLike | None = None,
    frame_files: str = "png",
) -> RigProfile:
    """The profile of ``rig``: its monitors, a virtual camera and operator, sessions under ``storage``.

    Extraction runs in the engine's own threads (``executor: serial``), as
    :func:`rigd.extract.extract_session` does; ``calibration`` is a
    ``calibration.json`` whose measured response new sessions record;
    ``frame_files`` how frames are stored (``storage.frame_files``).
    """
    n = sequence.resolution
    s = settings or ExtractionSettings()
    below = margin_rows(n) if sequence.frame_code else 0  # the backdrop's margin, where the frame code is drawn
    return RigProfile.model_validate({
        "name": "virtual",
        "object": rig.scene.name,
        "monitors": [
            {"role": face, "driver": "virtual", "resolution": [n, n + below], "region": [0, 0, n, n]} for face in rig.faces
        ],
        "camera": {"driver": "virtual", "calibration": "none" if calibration is None else str(calibration)},
        "button": {"driver": "virtual"},
        "patterns": {
            "resolution": n, "levels": sequence.levels, "solid_colors": sequence.solid_colors,
            "stripe_colors": sequence.stripe_colors, "frame_code": sequence.frame_code,
        },
        "timing": {"settle_s": 0.0, "capture_timeout_s": _TIMEOUT_S, "retries": 1, "prompt_timeout_s": _TIMEOUT_S},
        "extraction": {
            "executor": "serial", "eps": s.eps, "coarse_cells": s.coarse_cells, "depth": s.depth,
            "gaussian": s.gaussian, "regions": s.regions,
        },
        "storage": {"root": str(storage), "reuse_reference": False, "frame_files": frame_files},
    })


def rig_devices(rig: VirtualRig, *, faults: dict[str, Any] | None = None) -> Callable[[RigProfile], RigDevices]:
    """``open_devices`` for the engine: opens virtual displays, camera and operator that photograph ``rig``.

    The world photographs ``rig`` itself (traced once, its sensor and exposure
    as given) instead of one built from camera settings; those settings only
    say what the camera device reports (its frame, exposure and seed), and
    the ``faults`` it injects (:class:`~drivers.virtual.devices.CameraFaults`).
    """
    realistic = rig.realism is not None
    h, w = rig.shape
    settings = CameraSettings(
        # Any known name: the world photographs ``rig``, whatever its scene.
        scene=rig.scene.name if rig.scene.name in scene_names() else scene_names()[0],
        resolution=(w, h) if realistic else w,
        texture_resolution=rig.texture_resolution,
        exposure=rig.camera.exposure,
        seed=rig.seed,
        camera_model="realistic" if realistic else "texture",
        faults=faults or {},
    )

    def open_devices(profile: RigProfile) -> RigDevices:
        world = VirtualWorld()
        displays = {
            m.role: VirtualDisplay(f"{m.role} monitor", world, m.role, DisplaySettings(monitor=m.model_dump(include={"resolution", "region"})))
            for m in profile.monitors
        }
        camera = VirtualCameraDevice("camera", world, settings)
        world.sensor, world.rig = rig.camera, rig
        devices = RigDevices(displays=displays, camera=camera, button=VirtualOperator("operator", world, OperatorSettings()))
        try:
            for device in devices:
                device.open()
        except BaseException:
            devices.close()
            raise
        return devices

    return open_devices


def simulate(
    rig: VirtualRig, root: str | os.PathLike, *, progress: Callable[[int, int], None] | None = None, **options: Any
) -> SessionResult:
    """Run a whole session of ``rig``'s scene into the new directory ``root``: frames, matte and preview.

    The virtual operator places and removes the object when prompted; every
    capture goes through the virtual camera (noise, response, 16 bits).
    ``progress(done, total)`` follows the frames stored; ``options`` are
    :func:`virtual_profile`'s (``sequence``, ``settings``, ``calibration``).
    """
    root = Path(root)
    profile = virtual_profile(rig, root.parent, **options)

    def report(status: Status) -> None:
        progress(status.frames_done, status.frames_total)

    engine = Engine(
        profile, open_devices=rig_devices(rig), directory=root, progress=None if progress is None else report,
    )
    result = engine.run()
    if result.error is not None:
        raise result.error
    return result


def simulate_session(
    rig: VirtualRig,
    root: str | os.PathLike,
    *,
    sequence: PatternSequence,
    progress: Callable[[int, int], None] | None = None,
    frame_files: str = "png",
) -> Session:
    """:func:`simulate`, returning the stored session (``matte.npz`` is in it)."""
    return Session.open(simulate(rig, root, sequence=sequence, progress=progress, frame_files=frame_files).session)


def calibrate_rig(rig: VirtualRig, storage: str | os.PathLike, *, sequence: PatternSequence) -> CalibrationResult:
    """A photometric calibration of ``rig`` by :mod:`rigd.calibrate`, stored under ``storage/calibrations``.

    Its ``path`` is what :func:`simulate`'s ``calibration`` takes. The
    virtual sensor's exposure time is its gain, so the plan's exposures set
    it directly (and put it back at the end).
    """
    profile = virtual_profile(rig, storage, sequence=sequence)
    return CalibrationJob(profile, open_devices=rig_devices(rig)).run()
