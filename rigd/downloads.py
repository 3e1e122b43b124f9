"""Frames in flight: downloaded, checked and stored by a worker thread while the next pattern shows.

The engine (:mod:`rigd.engine`) triggers the camera and hands each exposure
to :class:`FrameStorage`; the worker downloads it, checks it looks like a
photograph of this session (:func:`check_frame`) and shows the frame it is
filed under (the ``check`` it is given: :class:`rigd.frame_checks.FrameChecker`),
stores it with its checksum and tells the engine. ``max_pending`` bounds the frames exposed but not yet
stored, so downloads cannot pile up in memory.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from envmatte.errors import DeviceError, DeviceTimeout, EnvMatteError
from rigd.plan import Capture

log = logging.getLogger(__name__)


def check_frame(image: Any, *, camera: str, frame: str, shape: tuple | None, dtype: np.dtype | None) -> np.ndarray:
    """A downloaded frame if it looks like a photograph of this session, else a DeviceError.

    Parameters
    ----------
    image : any
        What ``download`` returned.
    camera, frame : str
        For the message.
    shape, dtype : optional
        What the camera announced (``Exposure.meta["shape"]``) or the
        session's earlier frames have; None accepts any RGB uint8/uint16.
    """
    where = f"frame {frame} came back corrupt"
    if not isinstance(image, np.ndarray):
        raise DeviceError(camera, f"{where}: a {type(image).__name__}, not an image array")
    if image.dtype not in (np.uint8, np.uint16):
        raise DeviceError(camera, f"{where}: samples of type {image.dtype}, expected uint8 or uint16")
    if image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise DeviceError(camera, f"{where}: shape {image.shape}, expected (H, W, 3) RGB")
    if shape is not None and tuple(image.shape) != tuple(shape):
        raise DeviceError(camera, f"{where}: shape {image.shape}, expected {tuple(shape)} (a transfer cut short?)")
    if dtype is not None and image.dtype != dtype:
        raise DeviceError(camera, f"{where}: {image.dtype} samples, but this session's frames are {dtype}")
    return image


#: Exposure metadata a camera may report (drivers/ptp: ``Exposure.meta``), logged with each frame.
EXPOSURE_META = ("exposure_s", "iso", "aperture", "capture_date")


@dataclass
class InFlight:
    """A frame exposed and waiting for (or in) download."""

    command: Capture
    exposure: Any
    attempt: int
    triggered: float


class FrameStorage:
    """The storage worker: download, check and store frames in order, off the main thread.

    Parameters
    ----------
    camera : Camera
    timeout : float
        Each download's timeout, seconds.
    max_pending : int
        Frames exposed but not yet stored that a new trigger may leave behind
        it (:meth:`wait_room`).
    store : callable
        ``store(command, image, fields)`` stores a checked frame durably
        (with ``fields`` for its event) and tells whoever waits for it.
    check : callable, optional
        ``check(command, image)`` raises :class:`~envmatte.errors.FrameMismatch`
        for a photograph that does not show its frame.
    shape, dtype : optional
        What the session's frames already are; else the first frame sets them.
    """

    def __init__(
        self,
        camera: Any,
        timeout: float,
        max_pending: int,
        *,
        store: Callable[[Capture, np.ndarray, dict[str, Any]], None],
        check: Callable[[Capture, np.ndarray], None] | None = None,
        shape: tuple | None = None,
        dtype: np.dtype | None = None,
    ) -> None:
        self.camera = camera
        self.store = store
        self.check = check
        self.frame_shape, self.frame_dtype = shape, dtype
        self.timeout = timeout
        self.max_pending = max_pending
        self._queue: queue.Queue[InFlight | None] = queue.Queue(maxsize=max_pending + 1)
        self._cond = threading.Condition()
        self._pending = 0
        self._failures: list[tuple[InFlight, DeviceError]] = []
        self.fatal: BaseException | None = None
        self._closing = False
        self._thread = threading.Thread(target=self._loop, name="rigd-storage", daemon=True)
        self._thread.start()

    @property
    def pending(self) -> int:
        with self._cond:
            return self._pending

    def _wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(predicate, timeout=timeout)

    def wait_room(self) -> None:
        """Block while ``max_pending`` frames are exposed and not stored, so one more may be exposed."""
        # Each pending frame needs at most one download timeout.
        limit = self.timeout * (self.max_pending + 1) + 5.0
        if not self._wait(lambda: self._pending < self.max_pending or self.fatal is not None, limit):
            raise DeviceTimeout(self.camera.name, f"downloads did not keep up: none finished within {limit:g} s")

    def put(self, item: InFlight) -> None:
        with self._cond:
            self._pending += 1
        self._queue.put(item, timeout=self.timeout)  # never full after wait_room; the timeout is a guard

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until every frame handed over is stored or has failed; False on timeout."""
        with self._cond:
            limit = timeout if timeout is not None else self.timeout * (self._pending + 1) + 5.0
        return self._wait(lambda: self._pending == 0, limit)

    def take_failures(self) -> list[tuple[InFlight, DeviceError]]:
        with self._cond:
            failures, self._failures = self._failures, []
            return failures

    def close(self) -> None:
        """Stop the worker once it has handled what it holds (bounded wait)."""
        self.wait_idle()
        self._closing = True
        try:
            self._queue.put(None, timeout=self.timeout)
        except queue.Full:
            pass
        self._thread.join(timeout=self.timeout + 5.0)

    def _loop(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=1.0)
            except queue.Empty:
                if self._closing:
                    return
                continue
            if item is None:
                return
            try:
                if self.fatal is None:
                    self._store(item)
            except DeviceError as exc:
                with self._cond:
                    self._failures.append((item, exc))
            except EnvMatteError as exc:  # a full disk: the session fails, frames already stored stay
                log.error("storing %s failed: %s", item.command, exc)
                self.fatal = exc
            except BaseException as exc:  # a bug: the same, with its traceback
                log.exception("storing %s failed", item.command)
                self.fatal = exc
            finally:
                with self._cond:
                    self._pending -= 1
                    self._cond.notify_all()

    def _store(self, item: InFlight) -> None:
        cmd = item.command
        name = f"{cmd.face}/{cmd.pass_}/{cmd.pattern}"
        image = self.camera.download(item.exposure, timeout=self.timeout)
        meta = getattr(item.exposure, "meta", {}) or {}
        shape = self.frame_shape or meta.get("shape")
        image = check_frame(image, camera=self.camera.name, frame=name, shape=shape, dtype=self.frame_dtype)
        if self.check is not None:
            self.check(cmd, image)  # FrameMismatch, a DeviceError: the frame is taken again
        if self.frame_shape is None:  # the session's first frame sets what the others must be
            self.frame_shape, self.frame_dtype = tuple(image.shape), image.dtype
        # What the camera says it did (a real body's exposure, ISO, aperture, clock) goes in the log with the frame.
        fields = {key: meta[key] for key in EXPOSURE_META if key in meta}
        self.store(cmd, image, {"attempt": item.attempt, "seconds": round(time.monotonic() - item.triggered, 4), **fields})
