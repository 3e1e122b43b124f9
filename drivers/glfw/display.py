"""The GLFW pattern display: one borderless window per rig monitor.

:class:`GlfwDisplay` implements :class:`drivers.protocols.Display`. Every
call is carried out on the process's GLFW thread
(:mod:`drivers.glfw.thread`), so the engine may call it from any thread;
``show`` returns once the frame has been swapped, finished (``glFinish``)
and processed by the X server, and, with ``verify: true``, read back from
the screen equal to the expected 8-bit image.

In a rig, the factory (:func:`create_display`) also publishes the display,
by its monitor's role, in ``context.shared[SCREENS_KEY]``
(:data:`drivers.protocols.SCREENS_KEY`; the display is a
:class:`drivers.protocols.ScreenSource`). Whatever photographs the rig's
screens reads it there; this driver knows nothing of who does (today a
camera emulated on the virtual rig, ``driver: ptp-emulated`` or ``driver:
virtual``, photographing what the window really has on screen through
:meth:`GlfwDisplay.texels`, which reads the pattern region back and maps it
onto the pattern's texel grid).
"""

from __future__ import annotations

import threading
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from drivers.glfw.settings import GlfwDisplaySettings, integer_scale, parse_settings, to_uint8
from drivers.glfw.thread import GlfwThread
from drivers.glfw.window import Cell, PatternWindow
from drivers.protocols import SCREENS_KEY
from envmatte.errors import DeviceError
from envmatte.frame_code import CELLS, cell_size, code_box, decode, levels, margin_problem


class GlfwDisplay:
    """A rig monitor showing patterns texel-exact in a GLFW window.

    Parameters
    ----------
    name : str
        The device's name (the monitor's role: ``back``, ``left``...), used in errors.
    settings : mapping
        See :mod:`drivers.glfw.settings`.
    context : object, optional
        The registry's rig context; kept, not used by the display itself (GLFW
        state is per process, not per rig); :func:`create_display` registers
        the display in it.

    Construction validates the settings and does no I/O; ``open`` creates the
    window, ``close`` (idempotent) destroys it.
    """

    def __init__(self, name: str, settings: Optional[Mapping[str, Any]] = None, context: Any = None) -> None:
        self.name = name
        self.settings: GlfwDisplaySettings = parse_settings(name, settings or {})
        self.context = context
        self._lock = threading.RLock()
        self._runner: Optional[GlfwThread] = None
        self._window: Optional[PatternWindow] = None

    def __repr__(self) -> str:
        state = "open" if self._window is not None else "closed"
        region = list(self.settings.pattern_region)
        return f"GlfwDisplay({self.name!r}, {self.settings.layout}, region={region}, {state})"

    # -- the Display protocol --------------------------------------------

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the pattern region, in pixels."""
        _, _, w, h = self.settings.pattern_region
        return (w, h)

    def open(self) -> None:
        """Create the window (starting GLFW if it is the process's first); a no-op if open."""
        with self._lock:
            if self._window is not None:
                return
            s = self.settings
            runner = GlfwThread.acquire(self.name, s.open_timeout_s)
            try:
                self._window = self._call(
                    runner, PatternWindow, self.name, s, runner, what="open the window", timeout=s.open_timeout_s
                )
            except BaseException:
                runner.release()
                raise
            self._runner = runner

    def close(self) -> None:
        """Destroy the window; the last display to close stops GLFW. Safe to repeat."""
        with self._lock:
            window, runner = self._window, self._runner
            self._window = self._runner = None
            if runner is None:
                return
            try:
                if window is not None:
                    self._call(runner, window.destroy, what="close the window", timeout=self.settings.timeout_s)
            finally:
                runner.release()

    def show(self, image: np.ndarray, *, code: Optional[int] = None) -> None:
        """Show ``(h, w, 3)`` float ``[0, 1]`` (or uint8) RGB texel-exact in the region; return once it is on screen.

        The image fills the region at an integer scale (1 texel -> k x k
        pixels; a region of the image's own size maps texels to pixels 1:1);
        anything else raises a :class:`DeviceError`. ``code`` (1 to 255) is
        the frame code, drawn in the same frame in the margin below the
        region (:mod:`envmatte.frame_code`); a window without room for it
        there raises a :class:`DeviceError`.
        """
        data = to_uint8(self.name, image)
        scale = integer_scale(self.name, self.settings.pattern_region, data.shape)
        cells = () if code is None else self._code_cells(data.shape[0], code)
        expected = np.repeat(np.repeat(data, scale, axis=0), scale, axis=1) if self.settings.verify else None
        self._frame(data, scale, expected, what="show a pattern", cells=cells)

    def blank(self) -> None:
        """Show black (the whole window)."""
        expected = None
        if self.settings.verify:
            w, h = self.resolution
            expected = np.zeros((h, w, 3), np.uint8)
        self._frame(None, 1, expected, what="blank the monitor")

    # -- extras -------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        return self._window is not None

    @property
    def vsync(self) -> Optional[bool]:
        """Whether this window swaps on vblank (swap interval 1); None while closed."""
        window = self._window
        return None if window is None else window.vsync

    def read_back(self) -> np.ndarray:
        """The region as the X screen holds it now, ``(h, w, 3) uint8`` RGB, row 0 at the top."""
        runner, window = self._open_parts("read the screen back")
        return self._call(runner, window.read_back, what="read the screen back", timeout=self.settings.timeout_s)

    def texels(self, resolution: int) -> Optional[np.ndarray]:
        """What the region has on screen now on an ``N x N`` texel grid, ``(N, N, 3)`` float32 in [0, 1].

        The region shows a pattern of ``N`` texels at an integer scale ``k``
        (``show``), so each texel is the mean of its ``k x k`` pixels, divided
        by 255. None while the display is closed (the monitor is dark); a
        :class:`DeviceError` when ``N`` does not divide the region.
        """
        if not self.is_open:
            return None
        n = int(resolution)
        k = integer_scale(self.name, self.settings.pattern_region, (n, n))
        pixels = self.read_back()
        blocks = pixels.reshape(n, k, n, k, 3).astype(np.float32).mean(axis=(1, 3))
        return blocks / np.float32(255.0)

    def margin_code(self, resolution: int) -> Optional[int]:
        """The frame code the margin shows now, read back from the screen; None while closed or where none reads.

        What a camera emulated on the virtual rig photographs in the margin
        (:class:`drivers.protocols.ScreenSource`), so a code that never
        reached the screen is never photographed.
        """
        if not self.is_open or margin_problem(resolution, self.settings.size, self.settings.pattern_region):
            return None
        runner, window = self._open_parts("read the frame code back")
        boxes = self._code_boxes(resolution)
        x0, y0 = boxes[0][0], boxes[0][1]
        strip = (x0, y0, boxes[-1][0] + boxes[-1][2] - x0, boxes[0][3])
        pixels = self._call(runner, window.read_back, strip, what="read the frame code back", timeout=self.settings.timeout_s)
        means = [pixels[h // 4 : h - h // 4, x - x0 + w // 4 : x - x0 + w - w // 4].mean() for x, _, w, h in boxes]
        return decode(np.asarray(means) / 255.0)[0]

    def verify(self, expected: np.ndarray) -> None:
        """Raise a :class:`DeviceError` unless the region reads back as ``expected`` (``(h, w, 3) uint8``).

        ``show`` does this itself with ``verify: true``; this is the same check
        for an explicit expectation.
        """
        runner, window = self._open_parts("verify the screen")
        expected = np.asarray(expected)
        s = self.settings
        timeout = s.timeout_s + s.verify_timeout_s
        self._call(runner, window.verify, expected, s.verify_timeout_s, what="verify the screen", timeout=timeout)

    def __enter__(self) -> "GlfwDisplay":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- plumbing -----------------------------------------------------------

    def _open_parts(self, what: str) -> tuple[GlfwThread, PatternWindow]:
        runner, window = self._runner, self._window
        if runner is None or window is None:
            raise DeviceError(self.name, f"cannot {what}: the display is not open (call open() first)")
        return runner, window

    def _code_boxes(self, resolution: int) -> list[tuple[int, int, int, int]]:
        """Each code cell's ``(x, y, w, h)`` in window pixels."""
        x, y, rw, rh = self.settings.pattern_region
        k = rw / resolution
        c = cell_size(resolution)
        r0, r1, c0, _ = code_box(resolution)
        top, bottom = y + round(r0 * k), y + round(r1 * k)
        edges = [x + round((c0 + i * c) * k) for i in range(CELLS + 1)]
        return [(left, top, right - left, bottom - top) for left, right in zip(edges, edges[1:])]

    def _code_cells(self, resolution: int, code: int) -> list[Cell]:
        problem = margin_problem(resolution, self.settings.size, self.settings.pattern_region)
        if problem is not None:
            w, h = self.settings.size
            raise DeviceError(
                self.name,
                f"cannot draw frame code {code}: {problem} (window {w}x{h}, region {list(self.settings.pattern_region)}); "
                "move the region up or set patterns.frame_code false",
            )
        return [(*box, float(level)) for box, level in zip(self._code_boxes(resolution), levels(code))]

    def _frame(
        self, data: Optional[np.ndarray], scale: int, expected: Optional[np.ndarray], what: str, cells: Sequence[Cell] = ()
    ) -> None:
        runner, window = self._open_parts(what)
        s = self.settings

        def frame() -> None:
            window.present(data, scale, cells)
            if expected is not None:
                window.verify(expected, s.verify_timeout_s)

        self._call(runner, frame, what=what, timeout=s.timeout_s + (s.verify_timeout_s if expected is not None else 0))

    def _call(self, runner: GlfwThread, fn: Any, *args: Any, what: str, timeout: float) -> Any:
        try:
            return runner.call(fn, *args, device=self.name, what=what, timeout=timeout)
        except DeviceError:
            raise
        except Exception as exc:  # moderngl.Error, glfw.GLFWError, ctypes... at the boundary
            raise DeviceError(self.name, f"cannot {what}: {type(exc).__name__}: {exc}") from exc


def create_display(name: str, settings: Mapping[str, Any], context: Any = None) -> GlfwDisplay:
    """Registry factory (entry point ``glfw`` in ``envmatte.displays``).

    Publishes the display in ``context.shared[SCREENS_KEY]`` under its
    monitor's role (``settings["monitor"]["role"]``, which the registry
    passes), for whatever photographs the rig's screens; a context without
    ``shared``, or settings without a role, publish nothing.
    """
    display = GlfwDisplay(name, settings, context)
    monitor = settings.get("monitor") if isinstance(settings, Mapping) else None
    role = monitor.get("role") if isinstance(monitor, Mapping) else None
    shared = getattr(context, "shared", None)
    if role and isinstance(shared, dict):
        shared.setdefault(SCREENS_KEY, {})[str(role)] = display
    return display
