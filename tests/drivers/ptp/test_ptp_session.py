"""Transactions against a scripted wire: framing, surplus bytes, stale ids, and arbitrary device output."""

from __future__ import annotations

import struct
from collections import deque

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.ptp.codes import ContainerType, Event, Op, Response
from drivers.ptp.errors import PTPError, PTPProtocolError, PTPTimeout
from drivers.ptp.parser import DeviceStatus, pack_container, pack_data_header
from drivers.ptp.session import Session

MPS = 64


class ScriptedTransport:
    """Stands in for USBTransport: serves scripted bulk-in transfers with USB packet semantics."""

    name = "scripted"
    ep_in, ep_out, ep_int = 0x81, 0x02, 0x83

    def __init__(self, transfers=(), chunk=4 * MPS):
        self.mps_in = self.mps_out = MPS
        self.chunk = chunk
        self.transfers = deque(bytes(t) for t in transfers)
        self.written: list[bytes] = []
        self.reads = 0
        self.is_open = True

    def write(self, data, timeout_s, what):
        self.written.append(bytes(data))

    def write_phase(self, chunks, total, timeout_s, what):
        sent = b"".join(chunks)
        assert len(sent) == total
        self.written.append(sent)
        if total % self.mps_out == 0:
            self.written.append(b"")

    def read(self, buf, size, timeout_s, what):
        self.reads += 1
        if not self.transfers:
            raise PTPTimeout(self.name, f"nothing scripted while {what}")
        item = self.transfers[0]
        if len(item) > size:  # the read fills up; the rest of the transfer stays queued
            take = size - size % self.mps_in
            self.transfers[0] = item[take:]
            item = item[:take]
        else:
            self.transfers.popleft()
        memoryview(buf)[: len(item)] = item
        return len(item)

    def read_event(self, timeout_s):
        return None

    def device_status(self, timeout_s=1.0):
        return DeviceStatus(Response.OK)

    def device_reset(self, timeout_s=2.0):
        self.transfers.clear()

    def clear_halt(self, ep):
        pass

    def usb_reset(self):
        pass

    def reopen(self, timeout_s, sleep=None):
        pass


def _response(code, tid, params=()):
    return pack_container(ContainerType.RESPONSE, code, tid, params)


def _data(op, tid, payload, length=None):
    header = pack_data_header(op, tid, len(payload)) if length is None else struct.pack("<IHHI", length, 2, op, tid)
    return header + payload


def _session(transfers, **kw):
    t = ScriptedTransport(transfers, **kw)
    s = Session(t, timeout_s=0.05, recover=False, sleep=lambda _s: None)
    return t, s


def test_a_data_phase_and_response_in_separate_transfers():
    t, s = _session([_data(Op.GetDeviceInfo, 0, b"x" * 100), _response(Response.OK, 0)])
    reply = s.transaction(Op.GetDeviceInfo, want_data=True)
    assert reply.ok and reply.data == b"x" * 100
    assert t.written == [pack_container(ContainerType.COMMAND, Op.GetDeviceInfo, 0)]


@pytest.mark.parametrize("payload_len", [MPS - 12, 2 * MPS - 12, 8 * MPS - 12, 20 * MPS - 12])
def test_a_phase_filling_its_last_packet_with_a_zero_length_packet(payload_len):
    payload = bytes(range(256)) * (payload_len // 256 + 1)
    payload = payload[:payload_len]
    _, s = _session([_data(Op.GetObject, 0, payload), b"", _response(Response.OK, 0)])
    assert s.transaction(Op.GetObject, (1,), want_data=True).data == payload


@pytest.mark.parametrize("payload_len", [MPS - 12, 3 * MPS - 12])
def test_a_phase_filling_its_last_packet_without_a_zero_length_packet(payload_len):
    """The response then arrives in the same read; the surplus bytes are kept as the response."""
    payload = b"\xab" * payload_len
    joined = _data(Op.GetObject, 0, payload) + _response(Response.OK, 0, (7,))
    _, s = _session([joined])
    reply = s.transaction(Op.GetObject, (1,), want_data=True)
    assert reply.data == payload and reply.params == (7,)


def test_the_unknown_length_reads_until_a_short_packet():
    payload = b"\x11" * (5 * MPS + 3)
    _, s = _session([_data(Op.GetObject, 0, payload, length=0xFFFFFFFF), _response(Response.OK, 0)])
    assert s.transaction(Op.GetObject, (1,), want_data=True).data == payload


def test_the_unknown_length_ending_on_a_packet_boundary_needs_its_zero_length_packet():
    payload = b"\x22" * (4 * MPS - 12)
    _, s = _session([_data(Op.GetObject, 0, payload, length=0xFFFFFFFF), b"", _response(Response.OK, 0)])
    assert s.transaction(Op.GetObject, (1,), want_data=True).data == payload


def test_a_data_phase_cut_short_is_truncated_not_a_hang():
    whole = _data(Op.GetObject, 0, b"\x33" * 1000)
    _, s = _session([whole[:300], _response(Response.OK, 0)])
    with pytest.raises(PTPProtocolError, match="truncated"):
        s.transaction(Op.GetObject, (1,), want_data=True)


def test_an_error_response_instead_of_the_data_phase():
    _, s = _session([_response(Response.InvalidObjectHandle, 0)])
    reply = s.transaction(Op.GetObjectInfo, (9,), want_data=True)
    assert reply.code == Response.InvalidObjectHandle and reply.data is None


def test_stale_containers_are_skipped(ptplog):
    s_t, s = _session([])
    s.session_id = 1  # in a session: transaction ids count from 1
    s_t.transfers.extend(
        [
            _response(Response.OK, 0),  # an answer to an earlier, abandoned transaction
            _data(Op.GetObject, 0, b"old" * 100),
            _data(Op.GetObjectHandles, 1, b"\x00\x00\x00\x00"),
            _response(Response.OK, 1),
        ]
    )
    reply = s.transaction(Op.GetObjectHandles, (0xFFFFFFFF, 0, 0), want_data=True)
    assert reply.ok and reply.data == b"\x00\x00\x00\x00"
    assert ptplog.text.count("skipping stale") == 2


def test_too_many_stale_containers_give_up():
    t, s = _session([_response(Response.OK, 99)] * 10)
    s.session_id = 1
    with pytest.raises(PTPProtocolError, match="out of step"):
        s.transaction(Op.CloseSession)


def test_the_declared_length_is_checked_before_reading_on():
    t, s = _session([_data(Op.GetDeviceInfo, 0, b"", length=0x7FFFFFFF)])
    with pytest.raises(PTPProtocolError, match="more than the"):
        s.transaction(Op.GetDeviceInfo, want_data=True, max_in=1 << 20)
    assert t.reads == 1


def test_data_out_is_framed_and_ends_with_a_zero_length_packet_when_full():
    t, s = _session([_response(Response.OK, 0)])
    s.transaction(Op.SetDevicePropValue, (0x500F,), data_out=b"\x00" * (MPS - 12))
    assert t.written[1][:12] == pack_data_header(Op.SetDevicePropValue, 0, MPS - 12)
    assert t.written[2] == b""


def test_session_ids_and_transaction_ids():
    t, s = _session([_response(Response.OK, 0), _response(Response.OK, 1), _response(Response.OK, 2)])
    s.open_session()
    assert s.session_id == 1
    s.transaction(Op.CloseSession)
    s.transaction(Op.CloseSession)
    tids = [struct.unpack_from("<I", w, 8)[0] for w in t.written]
    assert tids == [0, 1, 2]  # OpenSession is transaction 0; the session's first is 1


def test_session_already_opened_counts_as_success(ptplog):
    _, s = _session([_response(Response.SessionAlreadyOpened, 0)])
    s.open_session()
    assert s.session_id == 1 and "SessionAlreadyOpened counts as success" in ptplog.text


def test_a_malformed_event_packet_is_dropped_not_raised(ptplog):
    t, s = _session([])
    t.read_event = lambda timeout_s: b"\x01\x02\x03"
    ev = s.poll_event(0.01)
    assert ev.code == 0 and s.dropped_events == 1 and "malformed event" in ptplog.text
    t.read_event = lambda timeout_s: pack_container(ContainerType.EVENT, Event.ObjectAdded, 0, (5,))
    assert s.poll_event(0.01).params == (5,)


# --------------------------------------------------------------------------- arbitrary device output

_containerish = st.one_of(
    st.binary(max_size=80),
    st.builds(
        lambda code, tid, params: pack_container(ContainerType.RESPONSE, code, tid, params),
        st.sampled_from([Response.OK, Response.DeviceBusy, 0x1234]),
        st.sampled_from([0, 1, 2, 0xFFFFFFFF]),
        st.lists(st.integers(0, 0xFFFFFFFF), max_size=5),
    ),
    st.builds(
        lambda op, tid, payload, length: _data(op, tid, payload, length),
        st.sampled_from([Op.GetDeviceInfo, Op.GetObject]),
        st.sampled_from([0, 1]),
        st.binary(max_size=300),
        st.one_of(st.none(), st.integers(0, 0xFFFFFFFF)),
    ),
)


@settings(max_examples=200, deadline=2000, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(transfers=st.lists(_containerish, max_size=8), recover=st.booleans())
def test_arbitrary_device_output_ends_in_a_reply_or_a_ptp_error(transfers, recover):
    t = ScriptedTransport(transfers)
    s = Session(t, timeout_s=0.01, recover=recover, busy_retries=2, sleep=lambda _s: None, reset_timeout_s=0.05)
    total = sum(len(x) for x in transfers)
    try:
        s.call(Op.GetDeviceInfo, want_data=True, max_in=4096)
    except PTPError:
        pass
    # every read consumed bytes or ended the attempt: bounded by the bytes scripted, per attempt
    assert t.reads <= 8 * (len(transfers) + total // MPS + 4)


def test_an_event_split_over_two_interrupt_packets_is_reassembled():
    t, s = _session([])
    whole = pack_container(ContainerType.EVENT, Event.ObjectAdded, 0, (5, 6))
    packets = deque([whole[:8], whole[8:]])
    t.read_event = lambda timeout_s: packets.popleft() if packets else None
    ev = s.poll_event(0.01)
    assert ev.code == Event.ObjectAdded and ev.params == (5, 6)
