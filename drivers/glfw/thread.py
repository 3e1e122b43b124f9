"""The one thread of the process that drives GLFW, OpenGL and Xlib.

GLFW is a process-wide library that must be driven from a single thread
(initialisation, windows, events), and a GL context is current on one
thread at a time. Rather than require the engine to call every display
from the process's main thread (rigd's main thread runs its own loop: the
control socket, the systemd watchdog), the driver owns a thread and a
command queue: every :class:`~drivers.glfw.display.GlfwDisplay` method
submits a function and waits for its result, so ``show`` is safe to call
from any thread, several threads included (commands run one at a time, in
order). All windows of the process share this one thread, which makes the
"first window" that gets vsync well defined.

The thread starts (and GLFW initialises) when the first display opens and
stops (GLFW terminates, releasing the X connection) when the last one
closes. Between commands it polls window events every 0.1 s, so a window
manager never marks the windows as not responding.

This relies on X11, where "the main thread" of GLFW's documentation in
practice means "one thread"; macOS (Cocoa), which really needs the main
thread, is not supported.
"""

from __future__ import annotations

import atexit
import concurrent.futures
import os
import queue
import threading
import time
from typing import Any, Callable, Optional

import glfw

from envmatte.errors import DeviceError, DeviceTimeout

_STOP = object()
_POLL_S = 0.1


class _InitFailed(Exception):
    pass


class GlfwThread:
    """The process's GLFW thread; get it with :meth:`acquire`, give it back with :meth:`release`."""

    _lock = threading.Lock()
    _instance: Optional["GlfwThread"] = None
    _abandoned: Optional[threading.Thread] = None

    def __init__(self) -> None:
        self._queue: "queue.Queue[Any]" = queue.Queue()
        self._ready: concurrent.futures.Future = concurrent.futures.Future()
        self._thread = threading.Thread(target=self._main, name="glfw-displays", daemon=True)
        self._users = 0
        self._errors: list[str] = []
        #: Open windows in the order they opened (touched on the GLFW thread only).
        self.windows: list[Any] = []

    # -- lifetime -------------------------------------------------------

    @classmethod
    def acquire(cls, device: str, timeout: float) -> "GlfwThread":
        """The running thread, started (GLFW initialised) if none is; one more user."""
        with cls._lock:
            runner = cls._instance
            if runner is None:
                if cls._abandoned is not None:  # a thread whose GLFW init timed out earlier
                    cls._abandoned.join(timeout)
                    if cls._abandoned.is_alive():
                        raise DeviceTimeout(device, "an earlier GLFW initialisation is still stuck; restart the daemon")
                    cls._abandoned = None
                runner = cls()
                runner._thread.start()
                try:
                    runner._ready.result(timeout)
                except concurrent.futures.TimeoutError:
                    runner._queue.put(_STOP)
                    cls._abandoned = runner._thread
                    raise DeviceTimeout(
                        device,
                        f"GLFW did not initialise within {timeout} s; is the X server on "
                        f"DISPLAY={os.environ.get('DISPLAY')!r} responding?",
                    ) from None
                except _InitFailed as exc:
                    runner._thread.join(timeout)
                    raise DeviceError(device, str(exc)) from None
                cls._instance = runner
            runner._users += 1
            return runner

    def release(self) -> None:
        """One user less; the last one stops the thread and terminates GLFW."""
        with GlfwThread._lock:
            self._users -= 1
            if self._users > 0:
                return
            if GlfwThread._instance is self:
                GlfwThread._instance = None
            self._queue.put(_STOP)
            if threading.current_thread() is not self._thread:
                self._thread.join(10.0)

    @classmethod
    def running(cls) -> bool:
        """Whether a GLFW thread is running (some display is open)."""
        return cls._instance is not None

    # -- commands -------------------------------------------------------

    def call(self, fn: Callable[..., Any], *args: Any, device: str, what: str, timeout: float) -> Any:
        """Run ``fn(*args)`` on the GLFW thread; its result, or its exception re-raised here."""
        if threading.current_thread() is self._thread:
            return fn(*args)
        if not self._thread.is_alive():
            raise DeviceError(device, f"cannot {what}: the GLFW thread has stopped")
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._queue.put((fn, args, future))
        try:
            return future.result(timeout)
        except concurrent.futures.TimeoutError:
            future.cancel()  # not run at all if it had not started
            raise DeviceTimeout(
                device,
                f"{what} did not finish within {timeout} s: the GL driver or the X server is stuck "
                "(or an earlier command still runs)",
            ) from None

    def take_errors(self) -> list[str]:
        """GLFW's error messages since the last call (GLFW thread only)."""
        errors, self._errors[:] = list(self._errors), []
        return errors

    # -- the thread -----------------------------------------------------

    def _on_error(self, code: int, description: bytes) -> None:
        text = description.decode(errors="replace") if isinstance(description, bytes) else str(description)
        self._errors.append(f"{text} (GLFW error {code:#x})")

    def _main(self) -> None:
        glfw.set_error_callback(self._on_error)
        try:
            if hasattr(glfw, "PLATFORM") and hasattr(glfw, "PLATFORM_X11"):
                glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_X11)
            ok = glfw.init()
        except Exception as exc:  # a broken library rather than a refusal
            ok = False
            self._errors.append(repr(exc))
        if not ok:
            self._ready.set_exception(_InitFailed(init_failure_message(self.take_errors())))
            glfw.set_error_callback(None)
            return
        self._ready.set_result(None)
        last_poll = time.monotonic()
        try:
            while True:
                try:
                    item = self._queue.get(timeout=_POLL_S)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    fn, args, future = item
                    if future.set_running_or_notify_cancel():
                        try:
                            future.set_result(fn(*args))
                        except BaseException as exc:  # noqa: BLE001 - handed to the caller
                            future.set_exception(exc)
                        del future, fn, args
                if item is None or time.monotonic() - last_poll > _POLL_S:
                    glfw.poll_events()
                    last_poll = time.monotonic()
        finally:
            for window in list(self.windows):
                try:
                    window.destroy()
                except Exception:  # noqa: BLE001 - tearing down regardless
                    pass
            glfw.terminate()
            glfw.set_error_callback(None)


def init_failure_message(errors: list[str]) -> str:
    """What ``glfw.init`` failing means, and what to do about it."""
    said = "; ".join(errors) or "no reason given"
    display = os.environ.get("DISPLAY")
    if not display:
        hint = (
            "DISPLAY is unset: there is no X server to show patterns on. Run rigd in the rig's "
            "graphical session (the systemd user unit bound to graphical-session.target imports "
            "DISPLAY and XAUTHORITY; or set DISPLAY=:0 yourself), or for a test without monitors "
            "start a virtual screen: Xvfb :99 -screen 0 1920x1080x24 & export DISPLAY=:99"
        )
    else:
        hint = (
            f"no X server accepts a connection on DISPLAY={display!r}: check that the X session "
            "is running, and that this user may connect to it (XAUTHORITY, xhost)"
        )
    return f"cannot start GLFW ({said}). {hint}"


def _stop_at_exit() -> None:
    runner = GlfwThread._instance
    if runner is not None:
        runner._queue.put(_STOP)
        runner._thread.join(2.0)


atexit.register(_stop_at_exit)
