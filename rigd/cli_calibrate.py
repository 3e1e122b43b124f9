"""``rigctl calibrate``: photometric calibration of a rig, run in this process.

It opens the rig itself, so it refuses to run while rigd answers on the
control socket (rigd holds the rig then). A profile without a button asks
the operator on the terminal, as ``rigctl start-session`` does.
"""

from __future__ import annotations

import argparse

from envmatte.errors import UsageError
from rigd.cli_daemon import add_socket_option, daemon_running, endpoint


def _cmd_calibrate(args: argparse.Namespace) -> None:
    from calibration.report import report_text
    from rigd.calibrate import Photograph, SetExposure, describe, dry_run, run_calibration
    from rigd.calibrations import calibrations_root
    from rigd.cli_progress import Progress
    from rigd.cli_session import TerminalConfirmations, _profile

    profile = _profile(args.profile)
    if args.dry_run:
        plan = dry_run(profile, greys=args.greys, stops=args.stops)
        width = len(str(len(plan)))
        print(f"dry run of a photometric calibration of rig {profile.name!r} (nothing is opened or written);")
        print("exposures are multiples of the camera's exposure when it runs (the one sessions use)")
        for i, command in enumerate(plan, 1):
            print(f"{i:>{width}}  {describe(command, base=' x base')}")
        photos = sum(isinstance(c, Photograph) for c in plan)
        exposures = len({c.seconds for c in plan if isinstance(c, SetExposure)})
        print(f"\n{photos} photographs at {exposures} exposures; stored under {calibrations_root(profile)}")
        return
    if daemon_running(endpoint(args, profile)):
        raise UsageError(
            "rigd is running and holds the rig; stop it (systemctl stop rigd) for the calibration, then start it again"
        )
    confirmations = TerminalConfirmations() if profile.button is None else None
    with Progress("calibrating", "photo") as progress:
        result = run_calibration(
            profile, confirmations=confirmations, progress=progress, greys=args.greys, stops=args.stops
        )
    c = result.calibration
    worst = max((k for k in c.clipped if _at(k, c.exposure_s)), key=c.clipped.get)
    print(f"calibration: {result.path}")
    print(f"id:          {c.id}")
    print(f"report:      {result.report} (and {result.report.with_suffix('.txt').name})")
    print(f"photographs: {result.photos}, {result.retries} retried")
    print(f"clipped at the base exposure: at most {100 * c.clipped[worst]:.1f}% of the pixels ({worst})")
    print(report_text(c), end="")
    print(f"use it: camera.calibration: latest (or {result.path}) in the profile")


def _at(key: str, exposure_s: float) -> bool:
    """Was the shot of ``key`` (``face/name@seconds``) taken at ``exposure_s``?"""
    return abs(float(key.rsplit("@", 1)[1]) / exposure_s - 1) < 1e-3


def register(sub) -> None:
    """Add ``calibrate`` to rigctl's subcommands."""
    cal = sub.add_parser("calibrate", help="photometric calibration of the rig's camera and monitors")
    cal.add_argument("--profile", help="rig profile (YAML); default: the embedded virtual rig")
    cal.add_argument("--dry-run", action="store_true", help="list the shots, and exit")
    cal.add_argument("--greys", type=int, default=6, help="steps of the grey ramp, black and white included (default 6)")
    cal.add_argument("--stops", type=int, default=4, help="the exposure bracket spans base / 2**STOPS .. base * 2**STOPS (default 4)")
    add_socket_option(cal)
    cal.set_defaults(func=_cmd_calibrate)
