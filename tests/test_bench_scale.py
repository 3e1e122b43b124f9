"""bench_scale runs end to end on a tiny session (its --help: test_bench_help.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bench_scale.py"


def test_a_tiny_box_session_extracts_from_disk_as_in_memory(tmp_path):
    pytest.importorskip("psutil")
    command = [sys.executable, str(SCRIPT), "--sizes", "32", "--virtual-sizes", "--executors", "serial",
               "--tile-pixels", "64", "--check-up-to", "32", "--data", str(tmp_path / "data"), "--out", str(tmp_path)]
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    rows = json.loads((tmp_path / "scale.json").read_text())
    assert [r["executor"] for r in rows] == ["in-memory serial", "serial"]
    assert rows[1]["identical"] is True and rows[1]["tiles"] > 1
    assert 0.2 < rows[1]["covered"] / 32**2 < 0.4  # about the glass sphere's 27%
    assert rows[1]["peak_mb"] > 0
