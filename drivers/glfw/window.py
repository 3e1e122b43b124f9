"""One pattern window: its GLFW window, GL context and drawing. GLFW thread only.

Each window has its own GL context, sharing nothing. A frame is: clear the
whole window to black, draw the pattern into the region's exact pixel
rectangle with ``texelFetch`` at integer pixel coordinates (so neither
filtering nor interpolation can touch a texel; the texture is NEAREST-
filtered as well), swap, ``glFinish``, ``XSync``. Textures and the default
framebuffer are plain 8-bit RGB(A), ``GL_FRAMEBUFFER_SRGB``, dithering and
multisampling are off, so an 8-bit value ``v`` is stored as ``v``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import glfw
import moderngl
import numpy as np

from drivers.glfw import xlib
from drivers.glfw.settings import GlfwDisplaySettings
from envmatte.errors import DeviceError
from envmatte.shaders import full_screen_vertex

#: A grey rectangle ``(x, y, w, h, level)`` in window pixels from the top-left corner, level in [0, 1].
Cell = tuple[int, int, int, int, float]

_GL_DITHER = 0x0BD0
_GL_MULTISAMPLE = 0x809D
_GL_FRAMEBUFFER_SRGB = 0x8DB9


_FRAGMENT = """
#version 330
uniform sampler2D pattern;
uniform ivec2 origin;  // the region's lower-left pixel, GL window coordinates
uniform int rows;      // the region's height in pixels
uniform int scale;     // pixels per texel
out vec4 colour;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy) - origin;
    // Texture row 0 is the image's top row.
    ivec2 texel = ivec2(p.x / scale, (rows - 1 - p.y) / scale);
    colour = vec4(texelFetch(pattern, texel, 0).rgb, 1.0);
}
"""


@dataclass(frozen=True)
class MonitorInfo:
    """What GLFW says about one connected monitor."""

    name: str
    position: tuple[int, int]
    size: tuple[int, int]
    refresh_hz: int
    handle: Any = None

    def describe(self) -> str:
        rate = f"@{self.refresh_hz}Hz" if self.refresh_hz else ""
        return f"{self.name!r} at {list(self.position)} {self.size[0]}x{self.size[1]}{rate}"


def list_monitors() -> list[MonitorInfo]:
    """The connected monitors (GLFW thread)."""
    found = []
    for handle in glfw.get_monitors():
        raw = glfw.get_monitor_name(handle)
        name = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw or "")
        mode = glfw.get_video_mode(handle)
        found.append(
            MonitorInfo(
                name=name,
                position=tuple(glfw.get_monitor_pos(handle)),
                size=(mode.size.width, mode.size.height),
                refresh_hz=int(mode.refresh_rate),
                handle=handle,
            )
        )
    return found


def choose_monitor(
    device: str, monitors: list[MonitorInfo], match: Optional[str], position: Optional[tuple[int, int]]
) -> MonitorInfo:
    """The monitor a profile means: by name (exact, else substring), else by position.

    >>> ms = [MonitorInfo("DP-1", (0, 0), (1920, 1080), 60), MonitorInfo("DP-10", (1920, 0), (1920, 1080), 60)]
    >>> choose_monitor("back", ms, "DP-1", None).name
    'DP-1'
    >>> choose_monitor("left", ms, "HDMI", (1920, 0)).name
    'DP-10'
    """
    seen = "; ".join(m.describe() for m in monitors) or "none (is a monitor connected and enabled?)"
    at = tuple(position) if position is not None else None
    candidates: list[MonitorInfo] = []
    if match is not None:
        candidates = [m for m in monitors if m.name == match] or [
            m for m in monitors if match.lower() in m.name.lower()
        ]
        if len(candidates) > 1 and at is not None:
            candidates = [m for m in candidates if m.position == at]
        if len(candidates) > 1:
            raise DeviceError(
                device,
                f"monitor name {match!r} matches {len(candidates)} monitors "
                f"({'; '.join(m.describe() for m in candidates)}); make match longer or add position",
            )
    if not candidates and at is not None:
        candidates = [m for m in monitors if m.position == at]
    if not candidates:
        wanted = " or ".join(
            part
            for part in (
                f"a name containing {match!r}" if match is not None else "",
                f"the position {list(at)}" if at is not None else "",
            )
            if part
        )
        raise DeviceError(device, f"no monitor has {wanted}; monitors seen: {seen}")
    return candidates[0]


def _hint(name: str, value: int) -> None:
    if hasattr(glfw, name):
        glfw.window_hint(getattr(glfw, name), value)


class PatternWindow:
    """An open pattern window. Every method runs on the GLFW thread."""

    def __init__(self, device: str, settings: GlfwDisplaySettings, runner: Any) -> None:
        self.device = device
        self.settings = settings
        self.runner = runner
        self.size = settings.size
        self.region = settings.pattern_region
        self.handle = None
        self.ctx: Optional[moderngl.Context] = None
        self.vsync: Optional[bool] = None
        self._texture: Optional[moderngl.Texture] = None
        self._display = None
        self._open()

    # -- opening ------------------------------------------------------------

    def _fail(self, message: str) -> DeviceError:
        errors = self.runner.take_errors()
        if errors:
            message += " (GLFW: " + "; ".join(errors) + ")"
        return DeviceError(self.device, message)

    def _open(self) -> None:
        s = self.settings
        w, h = self.size
        self.runner.take_errors()
        monitor = None
        if s.layout == "fullscreen":
            monitor = choose_monitor(self.device, list_monitors(), s.match, s.position)
            if monitor.size != (w, h):
                raise DeviceError(
                    self.device,
                    f"monitor {monitor.describe()} runs at {monitor.size[0]}x{monitor.size[1]}, the profile "
                    f"says resolution {w}x{h}; set the monitor's mode (xrandr) or fix the profile: "
                    "the driver does not switch modes, which would let the monitor rescale the pattern",
                )
            self.screen_origin = monitor.position
        else:
            self.screen_origin = s.origin
        try:
            self._create(monitor)
            self._setup_gl()
            self.runner.windows.append(self)
            self.assign_vsync(self.runner.windows)
            self.present(None)
        except BaseException:
            self.destroy()
            raise

    def _create(self, monitor: Optional[MonitorInfo]) -> None:
        w, h = self.size
        glfw.default_window_hints()
        for name, value in (
            ("CLIENT_API", glfw.OPENGL_API),
            ("CONTEXT_VERSION_MAJOR", 3),
            ("CONTEXT_VERSION_MINOR", 3),
            ("OPENGL_PROFILE", glfw.OPENGL_CORE_PROFILE),
            ("OPENGL_FORWARD_COMPAT", True),
            ("RED_BITS", 8),
            ("GREEN_BITS", 8),
            ("BLUE_BITS", 8),
            ("DEPTH_BITS", 0),
            ("STENCIL_BITS", 0),
            ("SAMPLES", 0),
            ("SRGB_CAPABLE", False),
            ("DOUBLEBUFFER", True),
            ("TRANSPARENT_FRAMEBUFFER", False),
            ("DECORATED", False),
            ("RESIZABLE", False),
            ("FOCUSED", False),
            ("FOCUS_ON_SHOW", False),
            ("AUTO_ICONIFY", False),
            ("CENTER_CURSOR", False),
            ("SCALE_TO_MONITOR", False),
            ("SCALE_FRAMEBUFFER", False),
            ("VISIBLE", False),
        ):
            _hint(name, value)
        if monitor is not None:
            _hint("REFRESH_RATE", monitor.refresh_hz or glfw.DONT_CARE)
        else:
            _hint("FLOATING", True)  # above ordinary windows, where a window manager honours it
            _hint("POSITION_X", self.screen_origin[0])
            _hint("POSITION_Y", self.screen_origin[1])
        title = f"envmatte pattern: {self.device}"
        self.handle = glfw.create_window(w, h, title, monitor.handle if monitor else None, None)
        if not self.handle:
            raise self._fail(f"cannot create a {w}x{h} OpenGL 3.3 window")
        glfw.set_input_mode(self.handle, glfw.CURSOR, glfw.CURSOR_HIDDEN)
        if monitor is None:
            glfw.set_window_pos(self.handle, *self.screen_origin)
            glfw.show_window(self.handle)
        glfw.poll_events()
        self._display = glfw.get_x11_display() if hasattr(glfw, "get_x11_display") else None

    def _setup_gl(self) -> None:
        glfw.make_context_current(self.handle)
        try:
            ctx = moderngl.create_context(require=330)
        except Exception as exc:
            raise self._fail(f"cannot use the window's OpenGL context: {exc}") from exc
        self.ctx = ctx
        for cap in (_GL_FRAMEBUFFER_SRGB, _GL_DITHER, _GL_MULTISAMPLE):
            ctx.disable_direct(cap)
        bits = ctx.screen.bits
        if min(bits["red"], bits["green"], bits["blue"]) < 8:
            raise self._fail(f"the window's framebuffer has {bits} bits a channel; patterns need at least 8")
        self._program = ctx.program(vertex_shader=full_screen_vertex(330), fragment_shader=_FRAGMENT)
        self._vao = ctx.vertex_array(self._program, [])
        self._program["pattern"].value = 0
        self._check_placement()

    def _check_placement(self) -> None:
        w, h = self.size
        got = tuple(glfw.get_framebuffer_size(self.handle))
        if got != (w, h):
            raise self._fail(
                f"the window's framebuffer is {got[0]}x{got[1]}, not {w}x{h} (a window manager resized it, "
                "or desktop scaling is on)"
            )
        if self.settings.layout == "windowed":
            at = tuple(glfw.get_window_pos(self.handle))
            if at != tuple(self.screen_origin):
                raise self._fail(
                    f"the window is at {list(at)}, not {list(self.screen_origin)} (a window manager placed it)"
                )

    # -- vsync -------------------------------------------------------------

    @staticmethod
    def assign_vsync(windows: list["PatternWindow"]) -> None:
        """Swap interval 1 for the first window without a forced setting, 0 for the rest."""
        first_auto = True
        for window in windows:
            forced = window.settings.vsync
            if forced is None:
                want, first_auto = first_auto, False
            else:
                want = forced
            if window.vsync != want:
                glfw.make_context_current(window.handle)
                glfw.swap_interval(1 if want else 0)
                window.vsync = want

    # -- frames ------------------------------------------------------------

    def present(self, data: Optional[np.ndarray], scale: int = 1, cells: Sequence[Cell] = ()) -> None:
        """Draw ``data`` (uint8, (n, m, 3)) scaled by ``scale`` into the region, or black, and ``cells``; swap; wait.

        ``cells`` are grey rectangles ``(x, y, w, h, level)`` from the window's
        top-left corner, level in [0, 1]: the frame code in the margin, drawn
        in the same frame as the pattern.
        """
        ctx = self.ctx
        assert ctx is not None and self.handle is not None
        glfw.make_context_current(self.handle)
        if glfw.get_window_attrib(self.handle, glfw.ICONIFIED):
            glfw.restore_window(self.handle)
        glfw.set_window_should_close(self.handle, False)
        w, h = self.size
        ctx.screen.use()
        ctx.scissor = None
        ctx.viewport = (0, 0, w, h)
        ctx.clear(0.0, 0.0, 0.0, 1.0)
        if data is not None:
            rows, cols = data.shape[:2]
            texture = self._texture
            if texture is None or texture.size != (cols, rows):
                if texture is not None:
                    texture.release()
                texture = ctx.texture((cols, rows), 3, dtype="f1")
                texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
                texture.repeat_x = texture.repeat_y = False
                self._texture = texture
            texture.write(data)
            x, y, rw, rh = self.region
            gl_y = h - y - rh
            ctx.viewport = (x, gl_y, rw, rh)
            ctx.scissor = (x, gl_y, rw, rh)
            self._program["origin"].value = (x, gl_y)
            self._program["rows"].value = rh
            self._program["scale"].value = scale
            texture.use(0)
            self._vao.render(moderngl.TRIANGLES, vertices=3)
            ctx.scissor = None
        for x, y, cw, ch, level in cells:
            ctx.scissor = (x, h - y - ch, cw, ch)
            ctx.clear(level, level, level, 1.0)
        ctx.scissor = None
        glfw.swap_buffers(self.handle)
        ctx.finish()
        try:
            xlib.sync(self._display)
        except xlib.XlibError as exc:
            raise DeviceError(self.device, str(exc)) from exc
        errors = self.runner.take_errors()
        if errors:
            raise DeviceError(self.device, "presenting the frame failed: " + "; ".join(errors))

    def read_back(self, rect: Optional[tuple[int, int, int, int]] = None) -> np.ndarray:
        """The pixels of ``rect`` (default the region) as the X screen holds them, ``(h, w, 3) uint8``."""
        if not self._display:
            raise DeviceError(self.device, "reading the screen back needs X11 (GLFW runs on another platform)")
        x, y, rw, rh = self.region if rect is None else rect
        ox, oy = self.screen_origin
        try:
            return xlib.grab(self._display, ox + x, oy + y, rw, rh)
        except xlib.XlibError as exc:
            raise DeviceError(self.device, f"cannot read the pattern back from the screen: {exc}") from exc

    def verify(self, expected: np.ndarray, timeout: float) -> None:
        """Raise a DeviceError unless the region reads back as ``expected`` within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while True:
            got = self.read_back()
            if got.shape == expected.shape and np.array_equal(got, expected):
                return
            if time.monotonic() >= deadline:
                break
            time.sleep(0.005)
        raise DeviceError(self.device, mismatch_message(got, expected, self.region, self.screen_origin))

    # -- closing -----------------------------------------------------------

    def destroy(self) -> None:
        """Release GL objects and the window; safe to repeat."""
        if self in self.runner.windows:
            self.runner.windows.remove(self)
        if self.handle is not None:
            glfw.make_context_current(self.handle)
            if self.ctx is not None:
                for obj in (self._texture, getattr(self, "_vao", None), getattr(self, "_program", None)):
                    if obj is not None:
                        obj.release()
                self.ctx.release()
            glfw.make_context_current(None)
            glfw.destroy_window(self.handle)
            glfw.poll_events()
        self.handle = None
        self.ctx = None
        self._texture = None
        self.assign_vsync(self.runner.windows)


def mismatch_message(got: np.ndarray, expected: np.ndarray, region: tuple, origin: tuple) -> str:
    """Which pixels of the region differ from the expected image, in words."""
    x, y, w, h = region
    where = f"region {list(region)} at desktop {[origin[0] + x, origin[1] + y]}"
    if got.shape != expected.shape:
        return f"pattern not on screen: {where} read back as {got.shape}, expected {expected.shape}"
    bad = np.any(got != expected, axis=2)
    rows, cols = np.nonzero(bad)
    r, c = int(rows[0]), int(cols[0])
    return (
        f"pattern not on screen: {int(bad.sum())} of {bad.size} pixels of the {where} differ; "
        f"first at ({c}, {r}): read {got[r, c].tolist()}, expected {expected[r, c].tolist()}. "
        "Check for a window covering the monitor, desktop scaling, a compositor or colour "
        "management altering colours, or a wrong region in the profile"
    )
