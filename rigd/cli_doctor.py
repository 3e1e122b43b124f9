"""``rigctl doctor [--profile FILE]``: what this machine sees, and what a rig profile still lacks.

Prints the report of :mod:`rigd.doctor` on stdout. Exit status 0 when every
device of the profile (default: the embedded virtual profile) is available,
1 otherwise (``rigctl: error:`` names the missing devices), so a start-up
script can run ``rigctl doctor --profile ... && rigctl start-session ...``.

``--json`` prints one object instead, with the same exit status:
``{"profile": NAME, "source": FILE or null, "ready": bool, "summary": LINE,
"findings": [{"section", "item", "status", "detail"}, ...]}``.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from rigd import doctor
from rigd.cli_daemon import add_json_option
from rigd.profile import default_profile, load_profile


def _cmd_doctor(args: argparse.Namespace) -> None:
    if args.profile:
        profile, source = load_profile(args.profile), args.profile
    else:
        profile, source = default_profile(), "the embedded default profile; pass --profile FILE for a lab rig"
    if not args.json:
        print(f"rigctl doctor: this machine, and the devices of profile {profile.name} ({source})\n", flush=True)
    findings = doctor.diagnose(profile)
    line = doctor.summary(profile, findings)
    ready = not doctor.missing(findings)
    if args.json:
        report = {
            "profile": profile.name, "source": args.profile, "ready": ready, "summary": line,
            "findings": [asdict(f) for f in findings],
        }
        print(json.dumps(report))
    else:
        print(doctor.format_report(findings))
        print()
    if not ready:
        raise doctor.RigNotReady(line)
    if not args.json:
        print(line)


def register(sub) -> None:
    """Add the ``doctor`` command to ``rigctl``'s subparsers ``sub``."""
    p = sub.add_parser(
        "doctor",
        help="list the cameras, monitors, serial ports and HID devices this machine sees, and what a profile lacks",
        description="List what this machine can see (PTP cameras, monitors, serial ports, HID devices, permissions) "
        "and check every device of a rig profile: driver installed, settings accepted, hardware visible. "
        "Exit status 1 if a device of the profile is missing.",
    )
    p.add_argument("--profile", metavar="FILE", help="rig profile YAML (default: the embedded virtual profile)")
    add_json_option(p)
    p.set_defaults(func=_cmd_doctor)
