"""PTP transactions over a :class:`USBTransport`, and the recovery ladder.

A transaction is command -> optional data phase (either way) -> response,
all sharing one transaction id. :meth:`Session.transaction` runs one
attempt; :meth:`Session.call` wraps it in the recovery ladder, each rung
bounded and logged (logger ``drivers.ptp``, messages start ``recovery:``):

1. a stall: Get Device Status, **clear halt** on the pipes, retry once;
2. a response or data container with an old transaction id: **skip stale**
   containers (at most a few) and read on;
3. DeviceBusy: retry with back-off, a bounded number of times;
4. SessionNotOpen (the camera restarted): open a **new session** id, retry;
5. a timeout, a malformed container or a second stall: class **Device
   Reset** (0x66), poll **Get Device Status** (0x67) until OK, new session,
   retry once;
6. still failing, or the camera left the bus: **USB reset and reopen**
   (waiting a bounded time for it to re-enumerate), new session, retry once;
7. then fail with a message that says what to check.

OpenSession answered SessionAlreadyOpened counts as success. Not
thread-safe: one thread (the camera's) owns a session.
"""

from __future__ import annotations

import array
import logging
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, BinaryIO, Callable, Protocol

from drivers.ptp.codes import ContainerType, Op, Response, describe
from drivers.ptp.errors import (
    PTPDisconnected,
    PTPError,
    PTPInterfaceBusy,
    PTPProtocolError,
    PTPResponseError,
    PTPStall,
    PTPTimeout,
    PTPTransportError,
)
from drivers.ptp.parser import (
    HEADER_LEN,
    MAX_DATASET,
    UNKNOWN_LENGTH,
    Container,
    parse_container,
    parse_event,
    parse_header,
    pack_container,
    pack_data_header,
)
from drivers.ptp.transport import USBTransport

log = logging.getLogger("drivers.ptp")

#: Stale containers skipped before giving up on a transaction.
MAX_STALE = 4
#: Zero-length packets tolerated where a container was expected.
MAX_ZLP = 2
#: Longest event container (header and five parameters).
MAX_EVENT = 32

FINAL_HINT = (
    "check the USB cable (short and direct, no unpowered hub), that the camera is on with a charged battery, "
    "not showing a menu or playback, not in mass-storage mode, and that no other program (gphoto2, the desktop's "
    "gvfs camera monitor) talks to it; power-cycle the camera if it persists"
)


class Sink(Protocol):
    def write(self, data: memoryview) -> Any: ...


@dataclass(frozen=True)
class Reply:
    """A transaction's outcome: the response code and parameters, and the data phase if collected."""

    code: int
    params: tuple[int, ...] = ()
    data: bytes | None = None
    data_length: int = 0

    @property
    def ok(self) -> bool:
        return self.code == Response.OK


class _Collect:
    """A sink that keeps the bytes, refusing more than ``limit``."""

    def __init__(self, limit: int, what: str, device: str) -> None:
        self.buf = bytearray()
        self.limit = limit
        self.what = what
        self.device = device

    def write(self, data: memoryview) -> None:
        if len(self.buf) + len(data) > self.limit:
            raise PTPProtocolError(f"{self.what} sent more than the {self.limit} bytes expected", self.device)
        self.buf += data

    def reset(self) -> None:
        self.buf.clear()


class _FileSink:
    """A sink over a file object; a retry rewinds it when it can."""

    def __init__(self, file: BinaryIO) -> None:
        self.file = file
        self.start = file.tell() if file.seekable() else None

    def write(self, data: memoryview) -> None:
        self.file.write(data)

    def reset(self) -> None:
        if self.start is None:
            raise PTPTransportError("ptp", "cannot retry a download into an unseekable file")
        self.file.seek(self.start)
        self.file.truncate()


class Session:
    """Transactions, transaction ids, session ids and recovery for one camera.

    Parameters
    ----------
    transport : USBTransport
    timeout_s : float
        Default per-transfer timeout.
    busy_retries : int
        DeviceBusy answers retried per call (back-off ``busy_backoff_s``, doubling, capped at 1 s).
    reset_timeout_s : float
        Longest to poll Get Device Status after a Device Reset.
    reconnect_timeout_s : float
        Longest to wait for the camera to re-enumerate after a USB reset or an unplug.
    recover : bool
        False runs every call as a single attempt (tests, diagnostics).
    """

    def __init__(
        self,
        transport: USBTransport,
        *,
        timeout_s: float = 5.0,
        busy_retries: int = 20,
        busy_backoff_s: float = 0.05,
        reset_timeout_s: float = 5.0,
        reconnect_timeout_s: float = 5.0,
        recover: bool = True,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.t = transport
        self.name = transport.name
        self.timeout_s = timeout_s
        self.busy_retries = busy_retries
        self.busy_backoff_s = busy_backoff_s
        self.reset_timeout_s = reset_timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self.recover = recover
        self.sleep = sleep
        self.session_id: int | None = None
        self._next_session = 1
        self._tid = 0
        self.last_tid = 0
        self._pending = b""
        self._buf: array.array | None = None
        self.recoveries: deque[str] = deque(maxlen=256)  # the rungs climbed, latest last
        self._tried: list[str] = []
        self.dropped_events = 0
        self.on_reopen: Callable[[], None] | None = None

    # ------------------------------------------------------------------ transaction ids

    def _take_tid(self, op: int) -> int:
        if self.session_id is None or op == Op.OpenSession:
            return 0  # outside a session (GetDeviceInfo) and OpenSession itself use 0
        self._tid = self._tid + 1 if self._tid < 0xFFFFFFFE else 1
        return self._tid

    def _buffer(self) -> array.array:
        if self._buf is None or len(self._buf) != self.t.chunk:
            self._buf = array.array("B", bytes(self.t.chunk))
        return self._buf

    # ------------------------------------------------------------------ one attempt

    def transaction(
        self,
        op: int,
        params: tuple[int, ...] = (),
        *,
        data_out: bytes | None = None,
        sink: Sink | None = None,
        want_data: bool = False,
        max_in: int = MAX_DATASET,
        timeout_s: float | None = None,
    ) -> Reply:
        """One attempt: command, data phase, response. Non-OK codes are returned, not raised."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        tid = self._take_tid(op)
        self.last_tid = tid
        what = describe(Op, op)
        self.t.write(pack_container(ContainerType.COMMAND, op, tid, params), timeout, f"sending {what}")
        if data_out is not None:
            header = pack_data_header(op, tid, len(data_out))
            self.t.write_phase(
                self._out_chunks(header + data_out), HEADER_LEN + len(data_out), timeout, f"sending {what}'s data"
            )
        collected: _Collect | None = None
        response: Container | None = None
        got = 0
        if sink is not None or want_data:
            if sink is None:
                collected = _Collect(max_in, what, self.name)
                sink = collected
            response, got = self._read_data(op, tid, sink, max_in, timeout, what)
        if response is None:
            response = self._read_response(tid, timeout, what)
        data = bytes(collected.buf) if collected is not None and response.code == Response.OK else None
        return Reply(response.code, response.params, data, got)

    def _out_chunks(self, blob: bytes):
        step = max(self.t.mps_out, self.t.chunk // self.t.mps_out * self.t.mps_out)
        for i in range(0, len(blob), step):
            yield blob[i : i + step]

    def _read(self, size: int, timeout: float, what: str) -> memoryview:
        """Bytes of the next bulk-in transfer (or what is left of the last one)."""
        if self._pending:
            out, self._pending = memoryview(self._pending), b""
            return out
        buf = self._buffer()
        n = self.t.read(buf, min(size, len(buf)), timeout, what)
        return memoryview(buf)[:n]

    def _container_start(self, timeout: float, what: str) -> tuple[memoryview, Any, bool]:
        """The next transfer that starts a container, skipping stray zero-length packets.

        The flag says whether the transfer ended (a short or zero-length packet) rather than
        filling the read; bytes left over from an earlier read count as ended.
        """
        for _ in range(MAX_ZLP + 1):
            pending = bool(self._pending)
            view = self._read(self.t.chunk, timeout, what)
            if len(view):
                return view, parse_header(view), pending or len(view) < self.t.chunk
        raise PTPProtocolError(f"only zero-length packets while {what}", self.name)

    def _keep_surplus(self, view: memoryview, used: int) -> None:
        if len(view) > used:
            self._pending = bytes(view[used:])

    def _drain(self, view: memoryview, length: int, timeout: float, what: str) -> None:
        """Discard a stale data container of ``length`` bytes whose first transfer is ``view``."""
        if length == UNKNOWN_LENGTH:
            while len(view) == self.t.chunk:
                view = self._read(self.t.chunk, timeout, what)
            return
        left = length - len(view)
        if left < 0:
            self._keep_surplus(view, length)
        while left > 0:
            view = self._read(min(self.t.chunk, self._round(left)), timeout, what)
            if not len(view):
                return
            left -= len(view)

    def _round(self, n: int) -> int:
        mps = self.t.mps_in
        return (n + mps - 1) // mps * mps

    def _stale(self, kind: str, got: int, tid: int, stale: int) -> int:
        stale += 1
        msg = f"recovery: skipping stale {kind} container (transaction id {got}, expected {tid})"
        log.warning("%s: %s", self.name, msg)
        self.recoveries.append("skip-stale")
        if stale > MAX_STALE:
            raise PTPProtocolError(f"more than {MAX_STALE} stale containers; the camera is out of step", self.name)
        return stale

    def _read_data(
        self, op: int, tid: int, sink: Sink, max_in: int, timeout: float, what: str
    ) -> tuple[Container | None, int]:
        stale = 0
        while True:
            view, h, ended = self._container_start(timeout, f"reading {what}'s data")
            if h.type == ContainerType.RESPONSE:
                resp = self._finish_response(view, h, tid, timeout, what)
                if resp is None:
                    stale = self._stale("response", h.transaction_id, tid, stale)
                    continue
                return resp, 0  # the camera skipped the data phase (an error, usually)
            if h.type != ContainerType.DATA:
                raise PTPProtocolError(f"a {ContainerType(h.type).name.lower()} container arrived during {what}'s data phase", self.name)
            if h.transaction_id != tid:
                self._drain(view, h.length, timeout, what)
                stale = self._stale("data", h.transaction_id, tid, stale)
                continue
            if h.code != op:
                raise PTPProtocolError(
                    f"data container for {describe(Op, h.code)} arrived during {what}", self.name
                )
            break
        if h.length != UNKNOWN_LENGTH and h.length - HEADER_LEN > max_in:
            raise PTPProtocolError(
                f"{what}'s data container declares {h.length - HEADER_LEN} bytes, more than the {max_in} expected",
                self.name,
            )
        if h.length == UNKNOWN_LENGTH:
            got = len(view) - HEADER_LEN
            sink.write(view[HEADER_LEN:])
            while not ended:  # until a short or zero-length packet ends the transfer
                if got > max_in:
                    raise PTPProtocolError(f"{what}'s data of unknown length exceeds {max_in} bytes", self.name)
                view = self._read(self.t.chunk, timeout, f"reading {what}'s data")
                ended = len(view) < self.t.chunk
                sink.write(view)
                got += len(view)
            return None, got
        end = min(len(view), h.length)
        sink.write(view[HEADER_LEN:end])
        self._keep_surplus(view, h.length)
        got = end - HEADER_LEN
        left = h.length - end
        total = h.length - HEADER_LEN
        if left > 0 and ended:
            raise PTPProtocolError(f"{what}'s data phase ended after {got} of {total} bytes (truncated)", self.name)
        while left > 0:
            want = min(self.t.chunk, self._round(left))
            view = self._read(want, timeout, f"reading {what}'s data")
            n = len(view)
            use = min(n, left)
            if use:
                sink.write(view[:use])
            self._keep_surplus(view, use)
            got += use
            left -= use
            if left > 0 and n < want:
                raise PTPProtocolError(f"{what}'s data phase ended after {got} of {total} bytes (truncated)", self.name)
        return None, got

    def _finish_response(self, view: memoryview, h: Any, tid: int, timeout: float, what: str) -> Container | None:
        if h.length > len(view):
            raise PTPProtocolError(
                f"{what}'s response declares {h.length} bytes but {len(view)} arrived (truncated)", self.name
            )
        resp = parse_container(view[: h.length], ContainerType.RESPONSE)
        self._keep_surplus(view, h.length)
        if resp.transaction_id != tid:
            return None
        return resp

    def _read_response(self, tid: int, timeout: float, what: str) -> Container:
        stale = 0
        while True:
            view, h, _ = self._container_start(timeout, f"reading {what}'s response")
            if h.type == ContainerType.DATA:
                self._drain(view, h.length, timeout, what)
                if h.transaction_id == tid:
                    raise PTPProtocolError(f"the camera sent a data phase {what} does not have", self.name)
                stale = self._stale("data", h.transaction_id, tid, stale)
                continue
            if h.type != ContainerType.RESPONSE:
                raise PTPProtocolError(
                    f"a {ContainerType(h.type).name.lower()} container arrived where {what}'s response was due",
                    self.name,
                )
            resp = self._finish_response(view, h, tid, timeout, what)
            if resp is not None:
                return resp
            stale = self._stale("response", h.transaction_id, tid, stale)

    # ------------------------------------------------------------------ events

    def poll_event(self, timeout_s: float) -> Container | None:
        """The next event from the interrupt endpoint, None on timeout; malformed packets are logged and dropped."""
        packet = self.t.read_event(timeout_s)
        if packet is None:
            return None
        # Some bodies (Canon) split an event over several interrupt packets: read on, briefly.
        for _ in range(3):
            if len(packet) < 4:
                break
            declared = int.from_bytes(packet[:4], "little")
            if not len(packet) < declared <= MAX_EVENT:
                break
            more = self.t.read_event(0.01)
            if not more:
                break
            packet += more
        try:
            return parse_event(packet)
        except PTPProtocolError as exc:
            self.dropped_events += 1
            log.warning("%s: dropped a malformed event packet (%d bytes): %s", self.name, len(packet), exc.reason)
            return Container(ContainerType.EVENT, 0, 0, ())

    # ------------------------------------------------------------------ sessions

    def open_session(self) -> None:
        sid = self._next_session
        self._next_session = sid + 1 if sid < 0xFFFFFFFE else 1
        self.session_id = None
        self._tid = 0
        reply = self.transaction(Op.OpenSession, (sid,))
        if reply.code == Response.SessionAlreadyOpened:
            log.info("%s: recovery: session already open; SessionAlreadyOpened counts as success", self.name)
            self.recoveries.append("session-already-open")
        elif reply.code != Response.OK:
            raise PTPResponseError(self.name, Op.OpenSession, reply.code)
        self.session_id = sid
        self._tid = 0

    def close_session(self) -> None:
        if self.session_id is None:
            return
        try:
            self.transaction(Op.CloseSession, timeout_s=min(self.timeout_s, 2.0))
        finally:
            self.session_id = None

    # ------------------------------------------------------------------ with recovery

    def call(
        self,
        op: int,
        params: tuple[int, ...] = (),
        *,
        data_out: bytes | None = None,
        sink: Sink | BinaryIO | None = None,
        want_data: bool = False,
        max_in: int = MAX_DATASET,
        timeout_s: float | None = None,
        check: bool = True,
        accept: tuple[int, ...] = (Response.OK,),
        retry_busy: bool = True,
    ) -> Reply:
        """Run ``op`` through the recovery ladder; raise :class:`PTPResponseError` unless the code is in ``accept``."""
        if sink is not None and not hasattr(sink, "reset"):
            sink = _FileSink(sink)  # type: ignore[arg-type]
        what = describe(Op, op)
        done: list[str] = []
        self._tried: list[str] = []
        busy = 0
        started = False
        last: Exception | None = None
        while True:
            if started and sink is not None:
                sink.reset()  # type: ignore[union-attr]
            started = True
            try:
                reply = self.transaction(
                    op, params, data_out=data_out, sink=sink, want_data=want_data, max_in=max_in, timeout_s=timeout_s
                )
            except PTPInterfaceBusy:
                raise
            except PTPStall as exc:
                last = exc
                if self.recover and "clear-halt" not in done:
                    done.append("clear-halt")
                    self._tried.append("clear halt")
                    self._clear_halt(what)
                    continue
            except PTPDisconnected as exc:
                last = exc
                if "device-reset" not in done:
                    done.append("device-reset")  # no point resetting a device that is gone
            except (PTPTimeout, PTPProtocolError, PTPTransportError) as exc:
                last = exc
            else:
                code = reply.code
                if code == Response.DeviceBusy and retry_busy and self.recover and busy < self.busy_retries:
                    busy += 1
                    delay = min(1.0, self.busy_backoff_s * 2 ** min(busy - 1, 5))
                    log.info("%s: recovery: %s: DeviceBusy, retry %d/%d in %.2f s", self.name, what, busy, self.busy_retries, delay)
                    if busy == 1:
                        self.recoveries.append("busy-retry")
                    self.sleep(delay)
                    continue
                if (
                    code == Response.SessionNotOpen
                    and self.recover
                    and "new-session" not in done
                    and op not in (Op.OpenSession, Op.GetDeviceInfo)
                ):
                    done.append("new-session")
                    log.warning("%s: recovery: %s: SessionNotOpen (the camera restarted?); opening a new session", self.name, what)
                    self.recoveries.append("new-session")
                    try:
                        self.open_session()
                        continue
                    except PTPError as exc:
                        last = exc
                else:
                    if check and code not in accept:
                        raise PTPResponseError(self.name, op, code)
                    return reply
            if not self.recover:
                raise last
            self._escalate(what, last, done)

    def _escalate(self, what: str, exc: Exception, done: list[str]) -> None:
        reason = getattr(exc, "reason", str(exc))
        if "device-reset" not in done:
            done.append("device-reset")
            self._tried.append("Device Reset")
            log.warning("%s: recovery: %s failed (%s); class Device Reset (0x66)", self.name, what, reason)
            self.recoveries.append("device-reset")
            try:
                self._device_reset()
                self._fresh_session()
                return
            except PTPError as step:
                log.warning("%s: recovery: Device Reset did not help: %s", self.name, step.reason)
        if "usb-reset" not in done:
            done.append("usb-reset")
            self._tried.append("USB reset and reopen")
            log.warning("%s: recovery: %s failed (%s); USB reset and reopen", self.name, what, reason)
            self.recoveries.append("usb-reset")
            try:
                self._usb_reset()
                self._fresh_session()
                return
            except PTPError as step:
                log.warning("%s: recovery: USB reset and reopen failed: %s", self.name, step.reason)
                exc = step
                reason = step.reason
        steps = ", ".join(self._tried) or "no recovery"
        message = f"{what} failed (tried: {steps}): {reason}; {FINAL_HINT}"
        if isinstance(exc, PTPTimeout):
            raise PTPTimeout(self.name, message) from exc
        if isinstance(exc, PTPProtocolError):
            raise PTPProtocolError(message, self.name) from exc
        cls = PTPDisconnected if isinstance(exc, PTPDisconnected) else PTPTransportError
        raise cls(self.name, message, getattr(exc, "errno", None)) from exc

    def _clear_halt(self, what: str) -> None:
        status = None
        try:
            status = self.t.device_status()
        except PTPError as exc:
            log.debug("%s: Get Device Status failed: %s", self.name, exc.reason)
        stalled = [p for p in (status.params if status else ()) if p]
        eps = stalled or [self.t.ep_in, self.t.ep_out]
        log.warning(
            "%s: recovery: %s stalled; clear halt on %s (device status %s) and retry once",
            self.name,
            what,
            ", ".join(f"0x{e:02x}" for e in eps),
            describe(Response, status.code) if status else "unknown",
        )
        self.recoveries.append("clear-halt")
        for ep in eps:
            try:
                self.t.clear_halt(ep)
            except PTPError as exc:
                log.debug("%s: clear halt 0x%02x: %s", self.name, ep, exc.reason)
        self._flush()

    def _flush(self) -> None:
        """Drop whatever the camera had queued on bulk-in (the rest of a cancelled phase)."""
        self._pending = b""
        buf = self._buffer()
        for _ in range(64):
            try:
                self.t.read(buf, len(buf), 0.02, "flushing the bulk-in pipe")
            except PTPError:
                return

    def _device_reset(self) -> None:
        self.t.device_reset()
        deadline = time.monotonic() + self.reset_timeout_s
        polls = 0
        while True:
            polls += 1
            try:
                status = self.t.device_status()
            except PTPTimeout:
                status = None
            if status is not None and status.code == Response.OK:
                log.warning(
                    "%s: recovery: Get Device Status (0x67) answered OK after %d poll(s)", self.name, polls
                )
                break
            if time.monotonic() >= deadline:
                raise PTPTimeout(
                    self.name,
                    f"still not ready {self.reset_timeout_s:g} s after Device Reset "
                    f"(status {describe(Response, status.code) if status else 'none'})",
                )
            self.sleep(0.05)
        for ep in (self.t.ep_in, self.t.ep_out, self.t.ep_int):
            try:
                self.t.clear_halt(ep)
            except PTPError:
                pass
        self._flush()

    def _usb_reset(self) -> None:
        if self.t.is_open:
            try:
                self.t.usb_reset()
            except PTPError as exc:
                log.debug("%s: USB reset: %s", self.name, exc.reason)
        self.t.reopen(self.reconnect_timeout_s, self.sleep)
        self._pending = b""
        self._buf = None
        if self.on_reopen is not None:
            self.on_reopen()

    def _fresh_session(self) -> None:
        """Open a new session (a new id) after a reset."""
        self.session_id = None
        self.open_session()
        log.warning("%s: recovery: new session %d", self.name, self.session_id)
        self.recoveries.append("new-session")
