"""Profiles that would exhaust memory or carry absurd numbers are one-line errors naming file and line."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from envmatte.errors import ProfileError
from rigd.profile import MAX_ALIASES, load_profile

VIRTUAL = (Path(__file__).resolve().parents[2] / "configs" / "virtual.yaml").read_text()


def _laughs(levels: int) -> str:
    """A "billion laughs": ``levels`` anchors, each a list of 9 aliases of the one before."""
    lines = ["l0: &l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, levels + 1)]
    return "    " + "\n    ".join(lines)


def _in_camera_settings(block: str) -> str:
    head, sep, tail = VIRTUAL.partition("camera:\n  driver: virtual\n  settings:\n")
    assert sep, "configs/virtual.yaml changed: the test needs its camera settings block"
    return head + sep + block + "\n" + tail


CASES = {
    "5000-digit number": (VIRTUAL + "\nextra: " + "7" * 5000 + "\n", "a number of 5000 characters"),
    "20000-deep nesting": ("name: x\nmonitors: " + "[" * 20000 + "]" * 20000 + "\n", "nested more than"),
    "recursive alias": ("name: x\nmonitors: &m [*m]\ncamera: {driver: virtual}\n", "a recursive alias"),
    "billion laughs (many aliases)": (_in_camera_settings(_laughs(9)), f"more than {MAX_ALIASES} aliases"),
    "billion laughs (few aliases)": (_in_camera_settings(_laughs(7)), "aliases expand this to more than"),
    "resolution 1e30": (
        VIRTUAL.replace("patterns:\n  resolution: 128", "patterns:\n  resolution: 1.0e+30"),
        f":{VIRTUAL.splitlines().index('patterns:') + 2}: patterns.resolution: ",
    ),
    "capture_timeout_s .inf": (VIRTUAL.replace("capture_timeout_s: 5.0", "capture_timeout_s: .inf"), "timing.capture_timeout_s: Input should be a finite number"),
    "not UTF-8": (VIRTUAL.encode() + b"\n# \xff\n", f":{len(VIRTUAL.splitlines()) + 2}: not UTF-8"),
}


@pytest.mark.parametrize("name", CASES)
def test_hostile_profiles_are_one_line_naming_the_file_and_line(tmp_path, name):
    content, expect = CASES[name]
    path = tmp_path / "p.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    message = str(info.value)
    assert message.startswith(f"{path}:") and "\n" not in message and expect in message, message


def test_the_loader_of_a_fine_profile_with_aliases_still_works(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(VIRTUAL.replace("camera:\n  driver: virtual\n  settings:\n", "camera:\n  driver: virtual\n  settings:\n    opts: &o {a: 1}\n    again: *o\n"))
    assert load_profile(path).camera.settings["again"] == {"a": 1}


@pytest.mark.parametrize("target", ["folder", "/dev/zero"])
def test_a_profile_that_is_not_a_regular_file_is_refused_without_reading_it(tmp_path, target):
    path = tmp_path / "p.yaml"
    if target == "folder":
        path.mkdir()
    else:
        if not os.path.exists(target):
            pytest.skip("no /dev/zero")
        path.symlink_to(target)
    with pytest.raises(ProfileError, match=r"not a regular file"):
        load_profile(path)
