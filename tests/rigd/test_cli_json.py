"""``--json`` of ``rigctl doctor`` and ``rigctl profile check``: one object on stdout, the usual exit status."""

from __future__ import annotations

import json
from pathlib import Path

from rigd.cli import main

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def rigctl(*args) -> int:
    return main([str(a) for a in args])


def test_doctor_json_is_the_report_as_one_object(capsys):
    assert rigctl("doctor", "--json") == 0
    report = json.loads(capsys.readouterr().out)  # stdout is nothing but the object
    assert report["profile"] == "virtual" and report["ready"] is True and report["source"] is None
    assert "every device is available" in report["summary"]
    ours = [f for f in report["findings"] if f["section"] == "profile virtual"]
    assert [f["item"] for f in ours][:2] == ["back monitor (virtual)", "left monitor (virtual)"]
    assert all(f["status"] == "ok" for f in ours)
    assert {"section", "item", "status", "detail"} == set(report["findings"][0])


def test_doctor_json_of_a_rig_that_is_not_ready_still_exits_1(tmp_path, capsys):
    profile = CONFIGS / "lab-3monitor.yaml"
    status = rigctl("doctor", "--profile", profile, "--json")
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["source"] == str(profile) and report["profile"] == "lab-3monitor"
    missing = [f for f in report["findings"] if f["status"] == "missing"]
    assert report["ready"] is (not missing) and status == (1 if missing else 0)
    if missing:
        assert captured.err.startswith("rigctl: error: profile lab-3monitor: not ready")


def test_profile_check_json_ok_and_refused(tmp_path, capsys):
    good = CONFIGS / "lab-3monitor.yaml"
    assert rigctl("profile", "check", good, "--json") == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is True and report["file"] == str(good)
    assert report["monitors"] == ["back", "left", "right"] and report["camera"] == "ptp"
    assert isinstance(report["notes"], list)

    bad = tmp_path / "bad.yaml"
    bad.write_text(good.read_text().replace("monitors:", "monitor:", 1))
    assert rigctl("profile", "check", bad, "--json") == 1
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["ok"] is False and report["file"] == str(bad) and "monitor" in report["error"]
    assert captured.err.startswith("rigctl: error:")
