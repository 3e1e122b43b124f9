"""Rig profiles: what a rig is made of and how a session runs on it, validated.

A profile is a YAML file (``configs/*.yaml``) loaded into :class:`RigProfile`
by :func:`load_profile`; :func:`default_profile` is the virtual rig shipped
with the package. Every model forbids unknown keys, so a misspelt key fails
with its name. Validation never opens a device: a lab profile checks on any
machine. Every failure is a :class:`~envmatte.errors.ProfileError` naming the
file, the line and the field, one line per problem::

    configs/x.yaml:12: monitors.1.resolution: Input should be a valid tuple

:func:`check_profile` then checks the profile as its drivers will: every
device's settings against the settings model its driver publishes, and the
rig as a whole (depths within the stage's travel, one monitor per connector,
the camera's texels equal to the patterns'); ``rigctl profile check``,
``rigctl start-session`` and ``rigd`` run it (:func:`checked_profile`)
before any device is opened.

The loader's memory is bounded before anything is built: the file's size,
the nesting depth, the number of aliases and the size of the document they
expand to (a recursive alias or a "billion laughs" is refused), and the
length of numbers are limited, and every number the rig uses is finite and
range-checked.
"""

from __future__ import annotations

import difflib
import logging
import os
import stat
import typing
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from drivers.registry import MONITOR_KEY, device_specs, settings_model
from drivers.settings import describe_error
from envmatte.errors import DeviceError, ProfileError
from envmatte.frame_code import margin_problem
from extraction.patterns import BLACK, GREEN, MAGENTA, WHITE, full_levels
from extraction.settings import ExtractionSettings

# Pattern colours are linear RGB in [0, 1]; 0-255 values would be a silent mistake.
Unit = Annotated[float, Field(ge=0.0, le=1.0)]
Color = tuple[Unit, Unit, Unit]
#: Monitor and camera pixels per side: anything larger is a typing mistake.
Pixels = Annotated[int, Field(ge=1, le=32768)]
Coordinate = Annotated[int, Field(ge=-(1 << 20), le=1 << 20)]
Millimetres = Annotated[float, Field(ge=-10000.0, le=10000.0)]

log = logging.getLogger(__name__)

#: Limits of the YAML loader, far beyond any real profile (a few kB, depth 4-6).
MAX_PROFILE_BYTES = 1 << 20
MAX_DEPTH = 32
MAX_ALIASES = 64
MAX_EXPANDED_NODES = 100_000
MAX_NUMBER_CHARS = 32

#: The embedded default inside the package: a symlink to ``configs/virtual.yaml``
#: in the source tree (the one source of truth), a copy of it in a built wheel.
DEFAULT_RESOURCE = "default_profile.yaml"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class DriverConfig(_Strict):
    """A device: the registered driver's name and its own settings."""

    driver: str = Field(
        description="driver name, registered in its kind's entry-point group (envmatte.cameras, "
        "envmatte.displays, envmatte.stages, envmatte.buttons), e.g. 'virtual'",
    )
    settings: dict[str, Any] = Field(default_factory=dict, description="the driver's own settings, given to its factory as a dict")


class MonitorConfig(DriverConfig):
    """One monitor of the rig."""

    role: str = Field(pattern=r"^[a-z][a-z0-9-]*$", description="face name: back, left, right, ...")
    match: Optional[str] = Field(None, description="physical monitor, matched by name (substring)")
    position: Optional[tuple[Coordinate, Coordinate]] = Field(None, description="fallback: the monitor's desktop position (x, y)")
    resolution: tuple[Pixels, Pixels] = Field(description="monitor mode (width, height) in pixels")
    region: Optional[tuple[Coordinate, Coordinate, Coordinate, Coordinate]] = Field(
        None, description="pattern region (x, y, width, height) within the monitor; default the largest centred square"
    )

    @field_validator("region")
    @classmethod
    def _region_on_screen(cls, region, info: ValidationInfo):
        # ``resolution`` is declared first, so it is in ``info.data`` when it validated.
        if region is None or "resolution" not in info.data:
            return region
        x, y, w, h = region
        width, height = info.data["resolution"]
        if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > width or y + h > height:
            raise ValueError(f"region {list(region)} does not fit a {width}x{height} monitor")
        return region


class CameraConfig(DriverConfig):
    """The camera and its exposure settings (ISO, shutter, aperture... in ``settings``)."""

    calibration: str = Field(
        "none",
        min_length=1,
        description="photometric calibration new sessions linearise with: 'latest' (the newest made by "
        "`rigctl calibrate` for this rig under storage.root), a calibration.json (or its folder), or 'none' "
        "(the camera's declared response)",
    )
    calibration_max_age_days: float = Field(
        30.0, gt=0, le=3650, description="a session warns when its calibration is older than this"
    )


class TimingConfig(_Strict):
    settle_s: float = Field(0.2, ge=0, le=60, description="wait after a pattern is on screen before triggering")
    capture_timeout_s: float = Field(10.0, gt=0, le=3600, description="longest a trigger or download may take")
    retries: int = Field(2, ge=0, le=100, description="captures retried after a timeout or a corrupt frame")
    prompt_timeout_s: float = Field(3600.0, gt=0, le=7 * 86400, description="longest to wait for the operator")


class CaptureConfig(_Strict):
    """How each photograph is checked before it is stored (rigd/frame_checks.py)."""

    check_alignment: bool = Field(
        True,
        description="compare each backdrop photograph of the object with its reference where the object leaves the "
        "backdrop alone, and take it again where they disagree (a knocked camera or monitor); false for an object "
        "that shifts the backdrop without dimming it, such as a coated tilted plate (the frame code is read either way)",
    )


class PatternConfig(_Strict):
    resolution: int = Field(512, ge=2, le=16384, description="pattern texels per side")
    levels: int = Field(0, ge=0, le=16, description="Gray-code levels per axis; 0 = one-texel resolution")
    solid_colors: tuple[Color, Color] = Field((WHITE, BLACK), description="the two solid backdrops, linear RGB")
    stripe_colors: tuple[Color, Color] = Field((MAGENTA, GREEN), description="the two stripe colours, linear RGB")
    frame_code: Optional[bool] = Field(
        None,
        description="draw each frame's code in the backdrop monitor's margin below the pattern region, so each "
        "photograph's identity is checked; default: wherever the backdrop's resolution and region leave room for it",
    )

    @field_validator("levels")
    @classmethod
    def _levels_fit(cls, levels: int, info: ValidationInfo) -> int:
        # A field (not model) validator, so the error points at the ``levels:`` line.
        resolution = info.data.get("resolution")
        if resolution is not None and levels > full_levels(resolution):
            raise ValueError(f"levels {levels} exceeds the {full_levels(resolution)} a resolution of {resolution} has")
        return levels


class StageConfig(DriverConfig):
    depths_mm: list[Millimetres] = Field(
        min_length=1, max_length=3,
        description="backdrop positions to capture at, in millimetres: one, or near and far (and a third between)",
    )
    connection: Literal["orientation", "third-depth", "straight", "flipped"] = Field(
        "orientation",
        description="how each pixel's rectangles at two depths are joined: per pixel from the image's orientation "
        "or from the third depth, or the same for every pixel (flipped: a focal point between the depths)",
    )

    @field_validator("depths_mm")
    @classmethod
    def _distinct(cls, depths: list[float]) -> list[float]:
        if len(set(depths)) != len(depths):
            raise ValueError("the depths must differ from one another")
        return depths


class ButtonConfig(DriverConfig):
    pass


class ExtractionPoolConfig(_Strict):
    executor: Literal["process", "thread", "dask", "serial"] = "process"
    workers: int = Field(2, ge=1, le=1024)
    address: Optional[str] = Field(None, description="dask scheduler address, e.g. tcp://10.0.0.5:8786")
    # Extraction's own defaults (extraction/settings.py), not a copy of them.
    eps: float = Field(ExtractionSettings.eps, ge=0, le=1)
    coarse_cells: int = Field(ExtractionSettings.coarse_cells, ge=1, le=1 << 16)
    depth: Optional[int] = Field(ExtractionSettings.depth, ge=0, le=32)
    tile_pixels: Optional[int] = Field(
        ExtractionSettings.tile_pixels, ge=64, le=1 << 22,
        description="covered pixels per tile, the unit of work (default 16384); with frames stored as npy "
        "it bounds what a worker holds, about 40 bytes a covered pixel per photograph",
    )
    gaussian: bool = Field(
        ExtractionSettings.gaussian,
        description="also fit Gaussian footprints (the seed's section 5), kept where they explain a pixel better than a box",
    )
    regions: bool = Field(
        ExtractionSettings.regions,
        description="a pixel one box leaves unexplained may take two rectangles of a face (the seed's figure 9); "
        "slower where many pixels are unexplained; not with several stage depths",
    )

    @field_validator("address")
    @classmethod
    def _address_needs_dask(cls, address: Optional[str], info: ValidationInfo) -> Optional[str]:
        # dask without an address starts a local cluster; an address means nothing elsewhere.
        if address is not None and info.data.get("executor", "dask") != "dask":
            raise ValueError("address is only used with executor: dask")
        return address


class StorageConfig(_Strict):
    root: Path = Field(Path("sessions"), description="sessions are stored under this directory")
    reuse_reference: bool = Field(True, description="reuse a stored reference pass of the same rig and calibration")
    frame_files: Literal["png", "npy"] = Field(
        "png",
        description="how frames are stored: png (compressed) or npy (uncompressed; extraction reads them tile by "
        "tile in bounded memory, for camera-sized sessions)",
    )


class DaemonConfig(_Strict):
    """Where rigd listens and whom it and its clients trust (docs/install.md)."""

    socket: Optional[Path] = Field(
        None, description="control socket; default $RUNTIME_DIRECTORY/rigd.sock under systemd, else $XDG_RUNTIME_DIR/rigd/rigd.sock"
    )
    group: Optional[str] = Field("rig", description="group whose members may control rigd")
    user: Optional[str] = Field("rigd", description="account the system unit runs rigd as; rigctl trusts a socket it serves")

    @field_validator("socket")
    @classmethod
    def _absolute(cls, socket: Optional[Path]) -> Optional[Path]:
        if socket is not None and not socket.is_absolute():
            raise ValueError(f"the socket must be an absolute path, got {str(socket)!r}")
        return socket


class RigProfile(_Strict):
    """A whole rig."""

    name: str = Field(min_length=1, description="the rig's name, recorded in every session")
    object: str = Field(
        "object", min_length=1, description="what is photographed when a session names none (--object): the session's name and manifest"
    )
    monitors: list[MonitorConfig] = Field(min_length=1)
    camera: CameraConfig
    timing: TimingConfig = TimingConfig()
    capture: CaptureConfig = CaptureConfig()
    patterns: PatternConfig = PatternConfig()
    stage: Optional[StageConfig] = None
    button: Optional[ButtonConfig] = None
    extraction: ExtractionPoolConfig = ExtractionPoolConfig()
    storage: StorageConfig = StorageConfig()
    daemon: DaemonConfig = DaemonConfig()

    @model_validator(mode="after")
    def _frame_code_in_the_margin(self) -> "RigProfile":
        """Resolve ``patterns.frame_code``'s default, and refuse a code the backdrop has no margin for."""
        back = self.monitors[0]
        problem = margin_problem(self.patterns.resolution, back.resolution, back.region)
        if self.patterns.frame_code and problem is not None:
            raise ValueError(
                f"patterns.frame_code: {problem} (monitors.0 {back.role}: resolution {list(back.resolution)}, "
                f"region {list(back.region) if back.region else 'all of it'}); give the backdrop a margin below its "
                "region or set frame_code false"
            )
        if self.patterns.frame_code is None:
            # frozen models: the resolved default replaces the unset one once, here
            object.__setattr__(self, "patterns", self.patterns.model_copy(update={"frame_code": problem is None}))
        return self

    @field_validator("monitors")
    @classmethod
    def _backdrop_first_and_unique(cls, monitors: list[MonitorConfig]) -> list[MonitorConfig]:
        roles = [m.role for m in monitors]
        if roles[0] != "back":
            raise ValueError(f"the first monitor must have role 'back' (the backdrop the camera sees), got {roles[0]!r}")
        twice = sorted({r for r in roles if roles.count(r) > 1})
        if twice:
            raise ValueError(f"monitor roles must be distinct; {', '.join(map(repr, twice))} appears more than once")
        return monitors


def load_profile(path: str | Path) -> RigProfile:
    """Read and validate a rig profile; no device is opened.

    Parameters
    ----------
    path : str or Path
        A YAML file such as ``configs/lab-3monitor.yaml``.

    Returns
    -------
    RigProfile

    Raises
    ------
    ProfileError
        The file is missing, unreadable, empty, not YAML, not a mapping, or
        fails validation; the message names the file, line and field.
    """
    return _parse(_read(path), str(path))


def _read(path: str | Path) -> str:
    """The text of profile file ``path``, bounded in size; a ProfileError naming the file otherwise."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)  # a FIFO must not block the check
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise ProfileError(f"{path}: not a regular file; a profile is a YAML file")
        with open(fd, "rb") as f:
            data = f.read(MAX_PROFILE_BYTES + 1)
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such profile file") from None
    except OSError as exc:
        raise ProfileError(f"{path}: cannot read the profile: {exc.strerror or exc}") from exc
    if len(data) > MAX_PROFILE_BYTES:
        raise ProfileError(f"{path}: more than {MAX_PROFILE_BYTES} bytes; a profile is a few kB of YAML")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ProfileError(f"{path}:{line}: not UTF-8 text (byte {exc.start}); save the profile as UTF-8") from None
    return text


def default_profile() -> RigProfile:
    """The embedded default: the virtual rig of ``configs/virtual.yaml``, no hardware.

    Read as package data, so it loads from a wheel as well as a source tree.
    """
    return _parse(*_default_text())


def _default_text() -> tuple[str, str]:
    resource = resources.files("rigd") / DEFAULT_RESOURCE
    return resource.read_text(encoding="utf-8"), f"{resource} (the embedded default profile)"


def profile_schema() -> dict[str, Any]:
    """The JSON schema of a profile, for editors (e.g. yaml-language-server)."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **RigProfile.model_json_schema()}


def _parse(text: str, source: str) -> RigProfile:
    """Validate profile ``text``; ``source`` names it in error messages."""
    root, data = _compose(text, source)
    try:
        return RigProfile.model_validate(data)
    except ValidationError as exc:
        raise _problems(source, root, [(e["loc"], _describe(e)) for e in exc.errors()]) from None


def _problems(source: str, root: yaml.Node, problems: list[tuple[tuple, str]]) -> ProfileError:
    """One ProfileError of ``(location, message)`` problems, a ``FILE:LINE: message`` line each, in file order."""
    lines = sorted((_line_of(root, loc), what) for loc, what in problems)
    return ProfileError("\n".join(f"{source}:{line}: {what}" for line, what in lines))


def _compose(text: str, source: str) -> tuple[yaml.Node, dict]:
    """The YAML nodes (which keep the line numbers) of profile ``text``, and the mapping they construct."""
    loader = None
    try:
        # Compose first and construct from the same nodes: the nodes keep the line numbers.
        _check_events(text, source)
        loader = yaml.SafeLoader(text)
        root = loader.get_single_node()
        if root is not None:
            _check_expansion(root, source)
        data = loader.construct_document(root) if root is not None else None
    except yaml.MarkedYAMLError as exc:
        raise ProfileError(f"{source}{_yaml_problem(exc)}") from None
    except yaml.reader.ReaderError as exc:  # a control character: an offset, not a mark
        line = text.count("\n", 0, exc.position) + 1
        raise ProfileError(f"{source}:{line}: not valid YAML: character #x{exc.character:02x}: {exc.reason}") from None
    finally:
        if loader is not None:
            loader.dispose()
    if root is None:
        raise ProfileError(f"{source}: the profile is empty; it needs at least name, monitors and camera")
    if not isinstance(data, dict):
        raise ProfileError(
            f"{source}:{root.start_mark.line + 1}: a profile is a mapping of keys (name:, monitors:, camera: ...), "
            f"not a {type(data).__name__}"
        )
    _refuse_duplicate_keys(root, source)
    return root, data


def _check_events(text: str, source: str) -> None:
    """Refuse deep nesting and many aliases while parsing, before any node exists."""
    depth = aliases = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):  # PyYAML's parser is iterative: no recursion here
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise ProfileError(
                    f"{source}:{event.start_mark.line + 1}: nested more than {MAX_DEPTH} levels deep; "
                    "a profile is a few levels of keys"
                )
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
        elif isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_ALIASES:
                raise ProfileError(f"{source}:{event.start_mark.line + 1}: more than {MAX_ALIASES} aliases (*name)")


_NUMBER_TAGS = ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")


def _check_expansion(root: yaml.Node, source: str) -> None:
    """Refuse a recursive alias, a document that aliases expand beyond bounds, and overlong numbers.

    Sizes are counted once per node (aliases share nodes), so a "billion
    laughs" costs this check a few dozen steps, not a billion.
    """
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        children = _children(node)
        if done:
            on_path.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in children)
            depth[key] = 1 + max((depth[id(c)] for c in children), default=0)
            if size[key] > MAX_EXPANDED_NODES or depth[key] > MAX_DEPTH:
                raise ProfileError(
                    f"{source}:{node.start_mark.line + 1}: aliases expand this to more than "
                    f"{MAX_EXPANDED_NODES} values or {MAX_DEPTH} levels; write the settings out"
                )
            continue
        if key in size:
            continue
        if key in on_path:
            raise ProfileError(f"{source}:{node.start_mark.line + 1}: a recursive alias (an anchor used inside itself)")
        if isinstance(node, yaml.ScalarNode) and node.tag in _NUMBER_TAGS and len(node.value) > MAX_NUMBER_CHARS:
            raise ProfileError(
                f"{source}:{node.start_mark.line + 1}: a number of {len(node.value)} characters; "
                f"numbers have at most {MAX_NUMBER_CHARS}"
            )
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in size)


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _yaml_problem(exc: yaml.MarkedYAMLError) -> str:
    """``:LINE: not valid YAML: ...`` for a syntax error, without PyYAML's multi-line excerpt."""
    mark = exc.problem_mark or exc.context_mark
    where = f":{mark.line + 1}" if mark else ""
    context = exc.context or ""
    if context and exc.context_mark and mark is not exc.context_mark:
        context += f" (from line {exc.context_mark.line + 1})"
    return f"{where}: not valid YAML: {', '.join(filter(None, (context, exc.problem)))}"


def _refuse_duplicate_keys(root: yaml.Node, source: str) -> None:
    # YAML lets a repeated key silently replace the first (two ``camera:`` blocks): refuse it.
    stack, seen_nodes = [(root, ())], set()
    while stack:
        node, loc = stack.pop()
        if id(node) in seen_nodes:  # anchors and aliases share nodes
            continue
        seen_nodes.add(id(node))
        if isinstance(node, yaml.MappingNode):
            first: dict[str, int] = {}
            for key, value in node.value:
                name = key.value if isinstance(key, yaml.ScalarNode) else None
                if name is not None and name in first:
                    raise ProfileError(
                        f"{source}:{key.start_mark.line + 1}: {_dotted(loc + (name,))}: duplicate key "
                        f"(first given on line {first[name]})"
                    )
                first[name] = key.start_mark.line + 1
                stack.append((value, loc + (name,)))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((item, loc + (i,)) for i, item in enumerate(node.value))


def _line_of(root: yaml.Node, loc: tuple) -> int:
    """1-based line of the node at pydantic ``loc``, or of its nearest parent in the file."""
    node, line = root, root.start_mark.line
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            pair = next((kv for kv in node.value if isinstance(kv[0], yaml.ScalarNode) and kv[0].value == str(part)), None)
            if pair is None:  # e.g. a missing key: point at its parent
                break
            line, node = pair[0].start_mark.line, pair[1]  # the key's line, where the value may start
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line
        else:
            break
    return line + 1


def _describe(error: dict) -> str:
    """``field.path: message`` for one pydantic error, in the technician's words."""
    loc, msg = error["loc"], error["msg"]
    if error["type"] == "extra_forbidden":
        known = _known_keys(loc[:-1])
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        msg = f"unknown key, did you mean {close[0]!r}?" if close else f"unknown key; expected one of: {', '.join(known)}"
    elif error["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
    return f"{_dotted(loc)}: {msg}" if loc else msg


def _known_keys(loc: tuple) -> list[str]:
    """Field names of the model found at ``loc`` from :class:`RigProfile`."""
    tp: Any = RigProfile
    for part in (*loc, None):
        # Unwrap Optional[X] and list[X] down to X.
        while not (isinstance(tp, type) and issubclass(tp, BaseModel)):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if not args:
                return []
            tp = args[0]
        if isinstance(part, str):
            if part not in tp.model_fields:
                return []
            tp = tp.model_fields[part].annotation
    return list(tp.model_fields)


def _dotted(loc: tuple) -> str:
    return ".".join(str(part) for part in loc)


# --- the rig as its drivers see it --------------------------------------------


def check_profile(profile: RigProfile, path: str | Path | None = None) -> list[str]:
    """Refuse what the profile's drivers or the rig as a whole would refuse at a session's start.

    Every device's ``settings`` are validated with the settings model its
    installed driver publishes (:func:`drivers.registry.settings_model`), as
    the driver's factory would validate them; then the rig is cross-checked:
    the stage's ``depths_mm`` within its soft limits, one monitor per
    ``match`` (connector), and a camera that photographs a virtual rig at
    ``patterns.resolution`` texels per side. No device is opened.

    Parameters
    ----------
    profile : RigProfile
        As :func:`load_profile` (or :func:`default_profile`) made it.
    path : str or Path, optional
        The file it was loaded from, read again for line numbers; None for
        the embedded default.

    Returns
    -------
    list of str
        Notes: drivers that publish no settings model, whose settings are
        checked only when their device is set up.

    Raises
    ------
    ProfileError
        Every problem, one ``FILE:LINE: field: message`` line each, with the
        nearest known name for an unknown driver or setting.
    """
    text, source = _default_text() if path is None else (_read(path), str(path))
    root, _ = _compose(text, source)
    prefixes = [("monitors", i) for i in range(len(profile.monitors))] + [("camera",)]
    prefixes += [(kind,) for kind in ("stage", "button") if getattr(profile, kind) is not None]
    specs = device_specs(profile)
    problems: list[tuple[tuple, str]] = []
    notes: list[str] = []
    parsed: dict[tuple, BaseModel] = {}
    for prefix, spec in zip(prefixes, specs, strict=True):
        if spec.problem is not None:
            problems.append(_at((*prefix, "settings", MONITOR_KEY), spec.problem.reason))
            continue
        try:
            model = settings_model(spec.kind, spec.driver, spec.name)
        except DeviceError as exc:  # not installed, or not importable
            problems.append(_at((*prefix, "driver"), exc.reason))
            continue
        if model is None:
            notes.append(
                f"{spec.name}: the {spec.kind} driver {spec.driver!r} publishes no settings model; "
                "its settings are checked when the session starts"
            )
            continue
        try:
            parsed[prefix] = model.model_validate(spec.settings)
        except ValidationError as exc:
            own = set(profile.monitors[prefix[1]].settings) if prefix[0] == "monitors" else set()
            for error in exc.errors():
                problems.append(_at(_settings_loc(prefix, tuple(error["loc"]), own), describe_error(error, model)))
    problems += _rig_problems(profile, parsed)
    if problems:
        raise _problems(source, root, problems)
    return notes


def _at(loc: tuple, message: str) -> tuple[tuple, str]:
    """A problem at ``loc``, its message led by the field's dotted name."""
    return loc, f"{_dotted(loc)}: {message}"


def _settings_loc(prefix: tuple, loc: tuple, own: set) -> tuple:
    """Where in the profile a driver's settings error ``loc`` points.

    A display's model also sees its monitor's own fields (``resolution``,
    ``match``...; under ``settings[monitor_key]`` or folded in): an error on
    one that the monitor's ``settings`` do not give points at the monitor's field.
    """
    if prefix[0] == "monitors" and not (loc and loc[0] in own):
        if not loc and not own:  # the model as a whole, of the monitor's own fields only
            return prefix
        if loc and loc[0] == MONITOR_KEY:
            return (*prefix, *loc[1:])
        if loc and loc[0] in MonitorConfig.model_fields:
            return (*prefix, *loc)
    return (*prefix, "settings", *loc)


def _rig_problems(profile: RigProfile, parsed: dict[tuple, BaseModel]) -> list[tuple[tuple, str]]:
    """Problems between devices: depths beyond the stage's travel, a connector matched twice, texels."""
    problems: list[tuple[tuple, str]] = []
    limits = getattr(parsed.get(("stage",)), "soft_limits", None)
    if profile.stage is not None and limits is not None:
        low, high = limits
        problems += [
            _at(("stage", "depths_mm", i), f"{depth:g} mm lies outside the stage's soft limits [{low:g}, {high:g}] mm "
                "(stage.settings min_mm, max_mm)")
            for i, depth in enumerate(profile.stage.depths_mm)
            if not low <= depth <= high
        ]
    if profile.extraction.regions and profile.stage is not None and len(profile.stage.depths_mm) > 1:
        problems.append(_at(
            ("extraction", "regions"), "second regions cannot be joined over the stage's depths yet; set "
            "extraction.regions false or list one depth in stage.depths_mm",
        ))
    first: dict[str, int] = {}
    for i, monitor in enumerate(profile.monitors):
        if monitor.match is None:
            continue
        key = monitor.match.strip().lower()  # the display matches names case-insensitively
        if key in first:
            j = first[key]
            problems.append(_at(
                ("monitors", i, "match"), f"{monitor.match!r} is also the {profile.monitors[j].role} monitor's "
                f"(monitors.{j}.match); each monitor needs its own connector",
            ))
        else:
            first[key] = i
    texels = getattr(parsed.get(("camera",)), "texels", None)
    if texels is not None and texels != profile.patterns.resolution:
        problems.append(_at(
            ("camera", "settings"), f"the camera photographs monitors of {texels} texels per side (its "
            f"texture_resolution, else resolution) but patterns.resolution is {profile.patterns.resolution}; make them equal",
        ))
    return problems


def checked_profile(path: str | Path | None = None) -> RigProfile:
    """:func:`load_profile` (the embedded default for None), then :func:`check_profile`; notes are logged."""
    profile = default_profile() if path is None else load_profile(path)
    for note in check_profile(profile, path):
        log.info("%s", note)
    return profile
