"""Photometric calibrations under a storage root, and the one a new session linearises with.

``rigctl calibrate`` (:mod:`rigd.calibrate`) stores each calibration in its
own folder beside the sessions::

    STORAGE_ROOT/calibrations/
      20261217-031500-1a2b3c4d/     created (UTC) and the first 8 hex digits of its id
        calibration.json           calibration.stored.PhotometricCalibration
        report.png, report.txt     calibration.report.write_report
        frames/back/grey-0.500@1.png   every photograph, 16-bit PNG, named by its shot's key
        events.jsonl               what the run did (rigd.store.EventLog)
      .partial-20261217-031500-x9/ a run in progress or one that failed (frames kept); never used

A folder is built under a ``.partial-`` name and renamed once everything in
it is written, so a calibration folder is always complete.

A profile's ``camera.calibration`` says which one a new session uses
(:func:`session_response`): ``none`` (the camera's declared response),
``latest`` (the newest made for the profile's fingerprint) or a path.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Mapping

from calibration.stored import PhotometricCalibration, load_calibration
from envmatte.errors import CalibrationError, EnvMatteError
from rigd.profile import RigProfile
from rigd.store import EventLog, fingerprint

log = logging.getLogger(__name__)

FOLDER = "calibrations"
FILE = "calibration.json"
PARTIAL = ".partial-"


def calibrations_root(profile: RigProfile) -> Path:
    """Where ``profile``'s calibrations are stored."""
    return Path(profile.storage.root) / FOLDER


def folder_name(calibration: PhotometricCalibration) -> str:
    """``YYYYmmdd-HHMMSS-<id8>``, which sorts by age."""
    return f"{calibration.created:%Y%m%d-%H%M%S}-{calibration.id.hex[:8]}"


def stored_calibrations(root: str | os.PathLike) -> list[tuple[Path, PhotometricCalibration]]:
    """Every complete, readable calibration under ``root`` (a ``calibrations`` folder), oldest first.

    A folder that cannot be read is left out with a warning: one damaged
    calibration must not stop sessions that use another.
    """
    root = Path(root)
    found = []
    if not root.is_dir():
        return found
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            found.append((folder / FILE, load_calibration(folder / FILE)))
        except EnvMatteError as exc:
            log.warning("skipping %s: %s", folder, exc)
    found.sort(key=lambda item: (item[1].created, item[0].parent.name))
    return found


def choose_calibration(profile: RigProfile) -> tuple[Path, PhotometricCalibration] | None:
    """The calibration ``profile.camera.calibration`` names, and its path; None for ``none``.

    Not yet checked against the profile (:func:`session_response` does).

    Raises
    ------
    CalibrationError
        For ``latest`` with none made for this profile (naming the newest
        one's fingerprint and this profile's).
    FileFormatError
        For a path that is not a readable calibration.
    """
    choice = profile.camera.calibration
    if choice == "none":
        return None
    fp = fingerprint(profile)
    if choice == "latest":
        root = calibrations_root(profile)
        every = stored_calibrations(root)
        mine = [item for item in every if item[1].profile_hash == fp]
        if mine:
            return mine[-1]
        if every:
            path, other = every[-1]
            raise CalibrationError(
                f"camera.calibration: latest: no calibration under {root} was made for rig profile {fp}; the newest, "
                f"{path}, was made for {other.profile_hash} (the monitors or the camera changed since): "
                "run `rigctl calibrate --profile FILE`"
            )
        raise CalibrationError(
            f"camera.calibration: latest: no calibration under {root}; run `rigctl calibrate --profile FILE` "
            "or set camera.calibration: none"
        )
    path = Path(choice)
    if path.is_dir():
        path = path / FILE
    return path, load_calibration(path)


def session_response(profile: RigProfile, declared: Mapping[str, Any], events: EventLog) -> dict[str, Any]:
    """The response a new session's manifest records: its calibration's table, or the camera's ``declared`` one.

    Records a ``calibration`` event (id and path) and, for an old
    calibration, logs a warning and records it as a ``warning`` event.

    Raises
    ------
    CalibrationError
        For a calibration made for another profile (naming both
        fingerprints), or as :func:`choose_calibration`.
    FileFormatError
        For a path that is not a readable calibration.
    """
    chosen = choose_calibration(profile)
    if chosen is None:
        return dict(declared)
    path, calibration = chosen
    try:
        warning = calibration.check_for(fingerprint(profile), max_age_days=profile.camera.calibration_max_age_days)
    except CalibrationError as exc:
        raise CalibrationError(f"camera.calibration {path}: {exc}") from None
    events.append("calibration", id=str(calibration.id), path=str(path), created=calibration.created.isoformat())
    if warning is not None:
        log.warning("%s", warning)
        events.append("warning", error=warning, calibration=str(calibration.id))
    return calibration.response().model_dump(mode="json")
