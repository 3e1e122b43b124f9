"""Extraction face by face while the next face is captured.

When a face's frames are all stored, :class:`FaceExtractor` starts its
extraction: the backdrop first (:func:`extraction.extract.prepare`, then its
solve), each sidedrop after the backdrop's preparation (a sidedrop's solve
needs the backdrop's coverage classes and texture profiles, not its alpha).
Tiles run in the extraction pool (:mod:`rigd.pool`).

A session whose frames are ``.npy`` files (``storage.frame_files: npy``) is
extracted from disk tile by tile (:mod:`rigd.frames`): while the next face
is captured the previous one is solved with a few tiles' photographs in
memory per worker, not the whole face's, however large the camera.
"""

from __future__ import annotations

import concurrent.futures
import threading
import time
from typing import Callable

import numpy as np

from envmatte.errors import EnvMatteError, ExtractionError
from extraction.extract import FaceSolution, Preparation, assemble, face_stacks, prepare, solve_face
from extraction.matte import EnvironmentMatte
from extraction.settings import ExtractionSettings
from rigd.extract import camera_frame, stored_face
from rigd.pool import peak_rss_mb, pool_peak_rss_mb
from rigd.store import StoredSession


class FaceExtractor:
    """Extracts each face as soon as its frames are stored, the backdrop first.

    One thread per face coordinates (loads and linearises the frames, then
    waits on the tiles); the tiles run in the pool. A sidedrop's thread
    waits for the backdrop's :class:`~extraction.extract.Preparation`.

    Each face's ``extraction_done`` event records the peak resident memory
    so far of this process (``peak_rss_mb``) and of the pool's extraction
    process (``pool_peak_rss_mb``, :func:`rigd.pool.pool_peak_rss_mb`; null
    where the tiles run here or on a cluster), MiB.

    Parameters
    ----------
    stored : StoredSession
        The session: its frames are read back from it, its event log told.
    settings : ExtractionSettings
    pool : concurrent.futures.Executor or None
        Where tiles run; serially here if None.
    timeout : float
        Longest wait for the backdrop's preparation and for the matte, seconds.
    report : callable, optional
        ``report(face, state)`` with ``"queued"``, ``"running"``, ``"done"`` or ``"failed"``.
    """

    def __init__(
        self,
        stored: StoredSession,
        settings: ExtractionSettings,
        pool: concurrent.futures.Executor | None,
        timeout: float,
        *,
        report: Callable[[str, str], None] = lambda face, state: None,
    ) -> None:
        self.stored = stored
        self.pool = pool
        self.timeout = timeout
        self.report = report
        session = stored.session
        self.faces = [f.name for f in session.faces]
        self.backdrop = session.backdrop
        self.settings = settings
        self._prep: concurrent.futures.Future[Preparation] = concurrent.futures.Future()
        self._jobs: dict[str, concurrent.futures.Future[FaceSolution]] = {}
        self._threads = concurrent.futures.ThreadPoolExecutor(len(self.faces), thread_name_prefix="rigd-extract")
        self._lock = threading.Lock()
        self._stacks: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # every face's R, A, residual

    def submit(self, face: str) -> None:
        """Start ``face``'s extraction (once)."""
        with self._lock:
            if face in self._jobs:
                return
            self.report(face, "queued")
            self._jobs[face] = self._threads.submit(self._job, face)

    def _job(self, face: str) -> FaceSolution:
        stored = self.stored
        self.report(face, "running")
        stored.record("extraction_started", face=face)
        start = time.monotonic()
        try:
            photos = stored_face(stored.session, face)  # read back (or by windows), checksums verified
            if face == self.backdrop:
                try:
                    session = stored.session
                    prep = prepare(
                        session.sequence, photos, self.settings, frame=camera_frame(session), executor=self.pool
                    )
                except BaseException as exc:
                    self._publish(exc)
                    raise
                self._publish(prep)
                photos = prep.backdrop
            else:
                try:
                    prep = self._prep.result(timeout=self.timeout)
                except concurrent.futures.TimeoutError:
                    raise ExtractionError(
                        f"face {face!r} waited {self.timeout:g} s for the backdrop's extraction to prepare"
                    ) from None
            solution = solve_face(prep, photos, executor=self.pool, out=self._rows(prep, face))
        except BaseException as exc:
            self.report(face, "failed")
            stored.record("extraction_failed", face=face, error=f"{type(exc).__name__}: {exc}")
            raise
        self.report(face, "done")
        stored.record(
            "extraction_done", face=face, tiles=solution.tiles, seconds=round(time.monotonic() - start, 3),
            peak_rss_mb=peak_rss_mb(), pool_peak_rss_mb=pool_peak_rss_mb(self.pool),
        )
        return solution

    def _rows(self, prep: Preparation, face: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``face``'s rows of the matte's ``R``, ``A`` and residual, solved into in place: assembled without a copy."""
        with self._lock:
            if self._stacks is None:
                self._stacks = face_stacks(prep, len(self.faces))
        i = self.faces.index(face)
        return tuple(s[i] for s in self._stacks)

    def finish(self) -> EnvironmentMatte:
        """Every face's solution (starting any not yet started), assembled into the matte."""
        for face in self.faces:
            self.submit(face)
        solutions = []
        deadline = time.monotonic() + self.timeout
        for face in self.faces:
            try:
                solutions.append(self._jobs[face].result(timeout=max(0.0, deadline - time.monotonic())))
            except concurrent.futures.TimeoutError:
                raise ExtractionError(
                    f"extraction of face {face!r} did not finish within {self.timeout:g} s; "
                    "check the extraction pool (workers, dask scheduler) and resume"
                ) from None
            except EnvMatteError:
                raise
            except Exception as exc:  # the extraction process died (a ConnectionError), a lost dask worker...
                raise ExtractionError(
                    f"extraction of face {face!r} failed in the worker pool: {type(exc).__name__}: {exc}; "
                    "resume the session to extract it again"
                ) from exc
        prep = self._prep.result(timeout=0)
        matte = assemble(prep, solutions)
        matte.meta["seconds"] = {
            "prepare": prep.seconds,
            "solve": sum(s.seconds for s in solutions),
        }
        return matte

    def _publish(self, outcome: Preparation | BaseException) -> None:
        """Hand the backdrop's preparation (or why there is none) to the sidedrops' jobs, once."""
        try:
            if isinstance(outcome, BaseException):
                self._prep.set_exception(outcome)
            else:
                self._prep.set_result(outcome)
        except concurrent.futures.InvalidStateError:  # close() got there first
            pass

    def close(self) -> None:
        # A sidedrop job waiting for a backdrop that will not come now gives up at once.
        self._publish(ExtractionError("the session stopped before the backdrop was extracted"))
        # Jobs not started are dropped; a running one finishes its tiles (they cannot be interrupted).
        self._threads.shutdown(wait=True, cancel_futures=True)
