"""The import contracts of pyproject.toml hold (extraction free of rigd and drivers, ...).

Among them the fence around the test twins: what runs a real rig (rigd,
calibration, extraction, compositing, the production drivers) imports no
emulator or virtual device; a profile chooses a twin by its entry point.
"""

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The test twins: emulated bodies and buses, and the virtual rig.
TWINS = {"drivers.virtual", "drivers.ptp.emulator", "drivers.grbl.emulator", "drivers.grbl.protocol_grblsim", "drivers.hid.emulated"}


def _contracts() -> dict[str, dict]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["name"]: c for c in config["contracts"]}


def test_import_contracts_are_kept():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    if exe is None:
        pytest.fail("lint-imports is not installed: pip install -e '.[test]'")
    result = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "broken" in result.stdout and " 0 broken" in result.stdout
    for name in _contracts():
        assert f"{name} KEPT" in result.stdout


def test_the_twins_are_fenced_off_from_every_stage_and_production_driver():
    contracts = _contracts()
    stages = contracts["the stages after the drivers use no test twin"]
    assert set(stages["source_modules"]) == {"rigd", "extraction", "compositing", "calibration"}
    assert set(stages["forbidden_modules"]) == TWINS
    # Only the virtual rig's own tools are exempt, and nothing imports those but its commands.
    assert {i.split(" -> ")[0] for i in stages["ignore_imports"]} == {"rigd.evaluate", "rigd.simulate", "rigd.cli"}
    tools = contracts["only the virtual rig's commands use its scoring and simulation"]
    assert set(tools["forbidden_modules"]) == {"rigd.evaluate", "rigd.simulate"} and "rigd.*" in tools["source_modules"]
    drivers = contracts["production drivers do not import their twins"]
    assert TWINS <= set(drivers["forbidden_modules"]) and drivers["as_packages"] is False
    production = {p.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".").removesuffix(".__init__")
                  for p in (ROOT / "drivers").rglob("*.py")}
    production = {m for m in production if not any(m == t or m.startswith(t + ".") for t in TWINS)}
    listed = set(drivers["source_modules"])
    assert {m for m in production if m not in listed and not any(m.startswith(p[:-2]) for p in listed if p.endswith(".**"))} == set()
