"""Rig profiles: the shipped configs, defaults, and errors that name file, line and field."""

from __future__ import annotations

import json
import textwrap
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from envmatte.errors import ProfileError
from rigd.cli import main
from rigd.profile import DEFAULT_RESOURCE, RigProfile, default_profile, load_profile, profile_schema

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"

MINIMAL = """\
name: bench
monitors:
  - role: back
    driver: virtual
    resolution: [64, 64]
camera:
  driver: virtual
"""


def write(tmp_path: Path, text: str, name: str = "rig.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def line_of(path: Path, fragment: str) -> int:
    """1-based line of the first line of ``path`` containing ``fragment``."""
    return next(i for i, line in enumerate(path.read_text().splitlines(), 1) if fragment in line)


def profile_error(path: Path) -> str:
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    return str(exc.value)


# -- the shipped profiles ------------------------------------------------------------------


def test_virtual_profile_is_the_hardware_free_rig():
    profile = load_profile(CONFIGS / "virtual.yaml")
    assert [m.role for m in profile.monitors] == ["back", "left", "right"]
    assert {m.driver for m in profile.monitors} == {profile.camera.driver, profile.button.driver} == {"virtual"}
    settings = profile.camera.settings
    # The realistic camera: photographs in the camera's own frame, registered before extraction.
    assert {k: settings[k] for k in ("camera_model", "scene", "resolution", "texture_resolution")} == {
        "camera_model": "realistic", "scene": "glass-sphere", "resolution": [288, 216], "texture_resolution": 128,
    }
    assert all(0.0 <= settings[k] <= 0.02 for k in ("trigger_s", "exposure_s", "download_s"))
    assert profile.patterns.resolution == settings["texture_resolution"]
    assert profile.timing.settle_s <= 0.01
    assert (profile.extraction.executor, profile.extraction.workers) == ("process", 2)
    assert profile.storage.root == Path("sessions") and profile.stage is None


def test_lab_profile_validates_without_its_hardware():
    profile = load_profile(CONFIGS / "lab-3monitor.yaml")
    assert [m.role for m in profile.monitors] == ["back", "left", "right"]
    for monitor in profile.monitors:
        assert monitor.driver == "glfw" and monitor.match.startswith("DP-") and monitor.position is not None
        assert monitor.resolution == (1920, 1200) and monitor.region == (448, 88, 1024, 1024)  # centred
    assert profile.camera.driver == "ptp"
    assert profile.camera.settings == {"iso": 100, "shutter": "1/30", "aperture": 8.0}
    assert profile.patterns.resolution == 512
    assert profile.stage.driver == "grbl" and profile.stage.depths_mm == [0.0, 40.0]
    assert profile.stage.settings == {"port": "/dev/ttyUSB0", "baud": 115200, "min_mm": 0, "max_mm": 250}
    assert profile.button.driver == "hid" and {"vendor_id", "product_id", "report_size", "byte", "mask"} <= set(profile.button.settings)
    assert profile.extraction.workers == 2


def test_default_profile_is_configs_virtual_yaml():
    assert default_profile() == load_profile(CONFIGS / "virtual.yaml")


def test_default_profile_is_packaged_from_the_one_source():
    # The package resource must be configs/virtual.yaml itself, and setuptools must ship it.
    resource = resources.files("rigd") / DEFAULT_RESOURCE
    assert Path(str(resource)).resolve() == (CONFIGS / "virtual.yaml").resolve()
    package_data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert DEFAULT_RESOURCE in package_data["rigd"]


def test_every_default():
    profile = RigProfile.model_validate({"name": "n", "monitors": [{"role": "back", "driver": "d", "resolution": [8, 8]}],
                                         "camera": {"driver": "c"}})
    assert profile.model_dump() == {
        "name": "n",
        "object": "object",
        "monitors": [{"driver": "d", "settings": {}, "role": "back", "match": None, "position": None,
                      "resolution": (8, 8), "region": None}],
        "camera": {"driver": "c", "settings": {}, "calibration": "none", "calibration_max_age_days": 30.0},
        "timing": {"settle_s": 0.2, "capture_timeout_s": 10.0, "retries": 2, "prompt_timeout_s": 3600.0},
        "capture": {"check_alignment": True},
        "patterns": {"resolution": 512, "levels": 0, "solid_colors": ((1.0, 1.0, 1.0), (0.0, 0.0, 0.0)),
                     "stripe_colors": ((1.0, 0.0, 1.0), (0.0, 1.0, 0.0)), "frame_code": False},
        "stage": None,
        "button": None,
        "extraction": {"executor": "process", "workers": 2, "address": None, "eps": 0.03, "coarse_cells": 16,
                       "depth": None, "tile_pixels": None, "gaussian": False, "regions": False},
        "storage": {"root": Path("sessions"), "reuse_reference": True, "frame_files": "png"},
        "daemon": {"socket": None, "group": "rig", "user": "rigd"},
    }


# -- errors name the file, the line and the field ------------------------------------------


def test_misspelt_key_names_key_line_and_suggestion(tmp_path):
    path = write(tmp_path, MINIMAL + "timing:\n  setle_s: 0.1\n")
    assert profile_error(path) == f"{path}:{line_of(path, 'setle_s')}: timing.setle_s: unknown key, did you mean 'settle_s'?"


def test_unknown_key_without_a_close_match_lists_the_known_ones(tmp_path):
    path = write(tmp_path, MINIMAL + "storage:\n  colour: red\n")
    assert profile_error(path) == (
        f"{path}:{line_of(path, 'colour')}: storage.colour: unknown key; expected one of: root, reuse_reference, frame_files"
    )


def test_wrong_type_names_field_and_line(tmp_path):
    path = write(tmp_path, MINIMAL.replace("camera:", "  - role: left\n    driver: virtual\n    resolution: 1920x1200\ncamera:"))
    assert line_of(path, "1920x1200") == 8
    assert profile_error(path) == f"{path}:8: monitors.1.resolution: Input should be a valid tuple"


def test_tuple_item_error_points_at_its_own_line(tmp_path):
    path = write(tmp_path, MINIMAL.replace("[64, 64]", "\n      - 64\n      - wide"))
    assert profile_error(path).startswith(f"{path}:{line_of(path, 'wide')}: monitors.0.resolution.1: Input should be")


def test_missing_field_falls_back_to_its_parents_line(tmp_path):
    path = write(tmp_path, MINIMAL + "stage:\n  driver: grbl\n")
    assert profile_error(path) == f"{path}:{line_of(path, 'stage:')}: stage.depths_mm: Field required"


def test_every_problem_is_reported_in_line_order(tmp_path):
    path = write(tmp_path, MINIMAL + "extraction:\n  workers: 0\ntiming:\n  retries: -1\n")
    lines = profile_error(path).splitlines()
    assert [line.split(": ")[1] for line in lines] == ["extraction.workers", "timing.retries"]
    assert lines[0].startswith(f"{path}:{line_of(path, 'workers')}: ")


def test_yaml_syntax_error_names_the_line(tmp_path):
    path = write(tmp_path, MINIMAL + "timing:\n  settle_s: 0.1\n retries: 2\n")
    assert line_of(path, "retries") == 10
    assert profile_error(path) == (
        f"{path}:10: not valid YAML: while parsing a block mapping (from line 1), "
        "expected <block end>, but found '<block mapping start>'"
    )


def test_unclosed_bracket_names_where_it_opened(tmp_path):
    path = write(tmp_path, MINIMAL + "patterns: {resolution: 64\n")
    assert "(from line 8)" in profile_error(path)


@pytest.mark.parametrize(
    ("text", "error"),
    [
        # A control character, a duplicate key, a Python tag (refused by the safe loader).
        (MINIMAL.replace("name: bench", "name: be\x07nch"), "1: not valid YAML: character #x07: special characters are not allowed"),
        (MINIMAL + "camera:\n  driver: ptp\n", "8: camera: duplicate key (first given on line 6)"),
        (MINIMAL + "storage: !!python/object/apply:os.getcwd []\n", "8: not valid YAML: could not determine a constructor"),
    ],
    ids=["control-character", "duplicate-key", "python-tag"],
)
def test_what_the_yaml_loader_refuses_names_the_line(tmp_path, text, error):
    path = write(tmp_path, text)
    assert profile_error(path).startswith(f"{path}:{error}")


# -- the rules of a rig ----------------------------------------------------------------------


def test_backdrop_must_be_first(tmp_path):
    path = write(tmp_path, MINIMAL.replace("role: back", "role: left"))
    assert profile_error(path) == (
        f"{path}:2: monitors: the first monitor must have role 'back' (the backdrop the camera sees), got 'left'"
    )


def test_roles_must_be_distinct(tmp_path):
    path = write(tmp_path, MINIMAL.replace("camera:", "  - {role: back, driver: virtual, resolution: [8, 8]}\ncamera:"))
    assert profile_error(path) == f"{path}:2: monitors: monitor roles must be distinct; 'back' appears more than once"


@pytest.mark.parametrize(("resolution", "levels", "ok"), [(16, 4, True), (16, 5, False), (17, 5, True), (2, 2, False)])
def test_levels_beyond_the_resolution_are_refused(tmp_path, resolution, levels, ok):
    path = write(tmp_path, MINIMAL + f"patterns:\n  resolution: {resolution}\n  levels: {levels}\n")
    if ok:
        assert load_profile(path).patterns.levels == levels
    else:
        assert profile_error(path).startswith(f"{path}:{line_of(path, 'levels')}: patterns.levels: levels {levels} exceeds")


def test_region_must_lie_on_the_monitor(tmp_path):
    def region(text: str) -> Path:
        return write(tmp_path, MINIMAL.replace("camera:", f"    region: {text}\ncamera:"))

    assert load_profile(region("[0, 0, 64, 64]")).monitors[0].region == (0, 0, 64, 64)
    for bad in ("[1, 0, 64, 64]", "[0, 0, 0, 8]"):
        path = region(bad)
        assert profile_error(path) == f"{path}:6: monitors.0.region: region {bad} does not fit a 64x64 monitor"


def test_colours_are_linear_rgb_in_unit_range(tmp_path):
    path = write(tmp_path, MINIMAL + "patterns:\n  solid_colors: [[1, 1, 1], [0, 0, 255]]\n")
    assert profile_error(path) == f"{path}:9: patterns.solid_colors.1.2: Input should be less than or equal to 1"


def test_dask_address_needs_the_dask_executor(tmp_path):
    path = write(tmp_path, MINIMAL + "extraction:\n  executor: thread\n  address: tcp://10.0.0.5:8786\n")
    assert profile_error(path) == f"{path}:10: extraction.address: address is only used with executor: dask"
    path.write_text(path.read_text().replace("thread", "dask"))
    assert load_profile(path).extraction.address == "tcp://10.0.0.5:8786"


# -- files that are not profiles ------------------------------------------------------------


def test_missing_file(tmp_path):
    assert profile_error(tmp_path / "absent.yaml") == f"{tmp_path / 'absent.yaml'}: no such profile file"


@pytest.mark.parametrize("text", ["", "# just a comment\n\n"])
def test_empty_file(tmp_path, text):
    path = write(tmp_path, text)
    assert profile_error(path) == f"{path}: the profile is empty; it needs at least name, monitors and camera"


@pytest.mark.parametrize(("text", "kind"), [("- back\n- left\n", "list"), ("just words\n", "str")])
def test_top_level_must_be_a_mapping(tmp_path, text, kind):
    path = write(tmp_path, text)
    assert profile_error(path) == f"{path}:1: a profile is a mapping of keys (name:, monitors:, camera: ...), not a {kind}"


# -- rigctl profile ------------------------------------------------------------------------------


def test_rigctl_profile_check_ok(capsys):
    path = CONFIGS / "lab-3monitor.yaml"
    assert main(["profile", "check", str(path)]) == 0
    assert capsys.readouterr().out == f"{path}: ok (3 monitors: back, left, right; camera ptp)\n"


def test_rigctl_profile_check_error(tmp_path, capsys):
    path = write(tmp_path, MINIMAL.replace("[64, 64]", "64"))
    assert main(["profile", "check", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == f"rigctl: error: {path}:5: monitors.0.resolution: Input should be a valid tuple\n"


def test_rigctl_profile_check_missing_file(tmp_path, capsys):
    assert main(["profile", "check", str(tmp_path / "nope.yaml")]) == 1
    assert "nope.yaml: no such profile file" in capsys.readouterr().err


def test_rigctl_profile_needs_an_action(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["profile"])
    assert exc.value.code == 2


def test_rigctl_profile_schema_prints_the_json_schema(capsys):
    assert main(["profile", "schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema == json.loads(json.dumps(profile_schema()))
    assert {"name", "monitors", "camera"} <= set(schema["required"])
    assert {"monitors", "camera", "timing", "patterns", "stage", "button", "extraction", "storage"} <= set(
        schema["properties"]
    )
    # Unknown keys are errors, so editors should flag them too.
    assert schema["additionalProperties"] is False
    assert all(d["additionalProperties"] is False for d in schema["$defs"].values())
