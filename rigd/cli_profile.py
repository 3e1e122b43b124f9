"""``rigctl profile``: validate a rig profile, or print its JSON schema.

``check`` refuses what a session's start would: the profile's schema, every
device's settings against its driver's settings model, and the rig as a whole
(:func:`rigd.profile.check_profile`); no device is opened.

Errors are raised as :class:`~envmatte.errors.ProfileError`; ``rigctl``'s
``main`` prints them as ``rigctl: error: FILE:LINE: FIELD: MESSAGE``.
``check --json`` prints one object whatever the outcome (the exit status is
the same): ``{"file", "ok": true, "profile", "monitors": [ROLE, ...],
"camera": DRIVER, "notes": [...]}``, or ``{"file", "ok": false, "error"}``.
"""

from __future__ import annotations

import argparse
import json

from envmatte.errors import EnvMatteError
from rigd.cli_daemon import add_json_option
from rigd.profile import check_profile, load_profile, profile_schema


def _cmd_check(args: argparse.Namespace) -> None:
    try:
        profile = load_profile(args.file)
        notes = check_profile(profile, args.file)
    except EnvMatteError as exc:
        if args.json:
            print(json.dumps({"file": args.file, "ok": False, "error": str(exc)}))
        raise
    roles = [m.role for m in profile.monitors]
    if args.json:
        print(json.dumps({
            "file": args.file, "ok": True, "profile": profile.name, "monitors": roles,
            "camera": profile.camera.driver, "notes": list(notes),
        }))
        return
    print(f"{args.file}: ok ({len(roles)} monitors: {', '.join(roles)}; camera {profile.camera.driver})")
    for note in notes:
        print(f"  note: {note}")


def _cmd_schema(args: argparse.Namespace) -> None:
    print(json.dumps(profile_schema(), indent=2))


def register(sub) -> None:
    """Add the ``profile`` command to ``rigctl``'s subparsers ``sub``."""
    profile = sub.add_parser("profile", help="rig profiles: check one, or print the JSON schema")
    psub = profile.add_subparsers(dest="profile_command", required=True, metavar="ACTION")
    check = psub.add_parser("check", help="validate a profile and its drivers' settings (no device is opened)")
    check.add_argument("file", metavar="FILE", help="profile YAML, e.g. configs/lab-3monitor.yaml")
    add_json_option(check)
    check.set_defaults(func=_cmd_check)
    schema = psub.add_parser("schema", help="print the profile JSON schema, for editors")
    schema.set_defaults(func=_cmd_schema)
