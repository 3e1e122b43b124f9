"""Run a capture plan on the virtual rig, storing a session exactly as a real rig would."""

from __future__ import annotations

import os
from typing import Any, Callable, Mapping

import numpy as np

from drivers.virtual.rig import VirtualRig
from extraction.frame_code import screens
from extraction.patterns import PatternSequence
from rigd.plan import Capture, Prompt, Show, capture_plan
from rigd.session import Session, rig_faces


def simulate_session(
    rig: VirtualRig,
    root: str | os.PathLike,
    *,
    sequence: PatternSequence,
    response: Mapping[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    frame_files: str = "png",
) -> Session:
    """Capture a whole session of ``rig``'s scene into the new directory ``root``.

    The virtual operator places and removes the object when prompted; every
    ``Capture`` goes through the virtual camera (noise, response, 16 bits).
    ``response`` is what the manifest records instead of the camera's own
    (e.g. a photometric calibration's measured table); ``frame_files``
    how frames are stored (:class:`rigd.session.Manifest`).
    """
    faces = rig_faces(rig.faces)
    session = Session.create(
        root,
        sequence=sequence,
        faces=faces,
        response=rig.camera.response if response is None else response,
        # A camera that frames the backdrop texel for texel needs no registration.
        frame="texture" if rig.optics is None else "camera",
        frame_files=frame_files,
        rig={
            "kind": "virtual",
            "scene": rig.scene.name,
            "spp": rig.spp,
            "seed": rig.seed,
            "camera": {"noise": rig.camera.noise, "gamma": rig.camera.gamma, "bit_depth": rig.camera.bit_depth},
        },
    )
    plan = list(capture_plan(sequence, [(f.name, f.role) for f in faces]))
    total = sum(isinstance(c, Capture) for c in plan)
    done = 0
    shown: dict[str, np.ndarray] = {}
    object_present = False
    for command in plan:
        if isinstance(command, Prompt):
            object_present = command.object_present
        elif isinstance(command, Show):
            lit = screens(sequence, rig.faces, command.face, command.pattern)
            shown = {face: image for face, image in lit.items() if image is not None}
        elif isinstance(command, Capture):
            photo = rig.photograph(shown, with_object=object_present)
            session.add_frame(command.face, command.pass_, command.pattern, photo)
            done += 1
            if progress is not None:
                progress(done, total)
    return session
