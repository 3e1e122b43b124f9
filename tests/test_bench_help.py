"""The benchmarks' --help works on a machine without the bench extra (matplotlib is needed for the chart only)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_core_help_needs_no_matplotlib():
    # sys.modules[...] = None makes every import of matplotlib fail, installed or not
    script = (
        "import runpy, sys; sys.modules['matplotlib'] = None; "
        f"sys.argv = ['bench_core.py', '--help']; runpy.run_path({str(ROOT / 'benchmarks' / 'bench_core.py')!r}, run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "usage: bench_core.py" in done.stdout and "--quick" in done.stdout


def test_bench_models_help_needs_no_matplotlib():
    script = (
        "import runpy, sys; sys.modules['matplotlib'] = None; "
        f"sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); "
        f"sys.argv = ['bench_models.py', '--help']; runpy.run_path({str(ROOT / 'benchmarks' / 'bench_models.py')!r}, run_name='__main__')"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "usage: bench_models.py" in done.stdout and "--quick" in done.stdout
