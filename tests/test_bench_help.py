"""The benchmarks' --help works on a machine without the bench extra (matplotlib is needed for the chart only)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, option", [("bench_core.py", "--quick"), ("bench_scale.py", "--tile-pixels"), ("bench_models.py", "--quick")])
def test_bench_help_needs_no_matplotlib(name, option):
    # sys.modules[...] = None makes every import of matplotlib fail, installed or not
    script = (
        "import runpy, sys; sys.modules['matplotlib'] = None; "
        f"sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); "
        f"sys.argv = [{name!r}, '--help']; runpy.run_path({str(ROOT / 'benchmarks' / name)!r}, run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert f"usage: {name}" in done.stdout and option in done.stdout
