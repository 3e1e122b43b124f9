"""Large objects in GetPartialObject pieces, and ObjectInfo's dates."""

from __future__ import annotations

import dataclasses
import io
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

from drivers.ptp.codes import Op
from drivers.ptp.errors import PTPProtocolError, PTPResponseError
from drivers.ptp.parser import ObjectInfo, parse_ptp_datetime


def _blob(n: int) -> bytes:
    return np.random.default_rng(n).integers(0, 256, n, dtype=np.uint8).tobytes()


def _fetch(cam, handle) -> bytes:
    buf = io.BytesIO(b"kept")  # what the file held before stays
    buf.seek(4)
    n = cam.download_to(handle, buf, timeout=10)
    assert buf.getvalue()[:4] == b"kept" and n == len(buf.getvalue()) - 4
    return buf.getvalue()[4:]


def test_a_12_mb_object_comes_in_4_mib_pieces_byte_identical(opened):
    cam, emu = opened
    data = _blob(12_000_000)
    handle = emu.add_object(data, filename="BIG.TIF")
    assert _fetch(cam, handle) == data
    assert emu.ops.count(Op.GetPartialObject) == 3 and Op.GetObject not in emu.ops  # 4 MiB, 4 MiB, 3.4 MiB


CHUNK = 65536


@pytest.mark.parametrize(
    "size, pieces",
    [
        (3 * CHUNK, 3),  # a multiple of the piece
        (3 * CHUNK + 1, 4),  # a last piece of one byte
        (CHUNK, 0),  # not above the threshold: one GetObject
        (2 * (CHUNK - 12) + 100, 3),  # pieces whose containers fill whole packets (a zero-length packet after each)
    ],
)
def test_piece_boundaries(make, size, pieces):
    chunk = CHUNK - 12 if size == 2 * (CHUNK - 12) + 100 else CHUNK
    cam, emu = make({"chunk_bytes": chunk})
    cam.open()
    data = _blob(size)
    handle = emu.add_object(data)
    assert _fetch(cam, handle) == data
    assert emu.ops.count(Op.GetPartialObject) == pieces
    assert emu.ops.count(Op.GetObject) == (0 if pieces else 1)


def test_a_piece_that_fails_once_is_fetched_again(make, ptplog):
    cam, emu = make({"chunk_bytes": CHUNK})
    cam.open()
    data = _blob(3 * CHUNK + 5)
    handle = emu.add_object(data)
    emu.add_fault("fail", op=Op.GetPartialObject, skip=1)  # the second piece answers GeneralError once
    assert _fetch(cam, handle) == data
    assert emu.ops.count(Op.GetPartialObject) == 5
    assert f"at byte {CHUNK} failed" in ptplog.text and "fetching that piece again (1/2)" in ptplog.text


def test_a_truncated_piece_is_recovered_by_the_session(make):
    cam, emu = make({"chunk_bytes": CHUNK})
    cam.open()
    data = _blob(2 * CHUNK + 7)
    handle = emu.add_object(data)
    emu.add_fault("truncate", op=Op.GetPartialObject, skip=1)
    assert _fetch(cam, handle) == data


def test_a_piece_that_keeps_failing_is_an_error_naming_the_camera(make):
    cam, emu = make({"chunk_bytes": CHUNK, "chunk_retries": 1})
    cam.open()
    handle = emu.add_object(_blob(2 * CHUNK))
    emu.add_fault("fail", op=Op.GetPartialObject, count=2)
    with pytest.raises(PTPResponseError, match="cam: GetPartialObject .* GeneralError"):
        _fetch(cam, handle)


def test_a_short_object_is_caught_against_object_info(make):
    cam, emu = make({"chunk_bytes": CHUNK})
    cam.open()
    handle = emu.add_object(_blob(2 * CHUNK + 10))
    obj = emu.objects[handle]
    obj.data = obj.data[:-10]  # the card holds less than ObjectInfo says
    words = r"the piece at byte 131072 brought 0 of 10 bytes \(ObjectInfo gives 131082 bytes\)"
    with pytest.raises(PTPProtocolError, match=words):
        _fetch(cam, handle)


def test_an_eos_body_without_the_standard_operation_downloads_with_its_variant(make, monkeypatch):
    cam, emu = make({"chunk_bytes": CHUNK}, vendor="canon")
    full = emu.device_info
    ops = tuple(o for o in full().operations if o != Op.GetPartialObject)
    monkeypatch.setattr(emu, "device_info", lambda: dataclasses.replace(full(), operations=ops))
    cam.open()
    data = _blob(2 * CHUNK + 3)
    handle = emu.add_object(data)
    assert _fetch(cam, handle) == data
    assert emu.ops.count(Op.CANON_EOS_GetPartialObject) == 3 and Op.GetPartialObject not in emu.ops


def test_object_info_dates_are_ptp_datetimes_and_the_capture_reports_its_date(opened):
    cam, emu = opened
    before = datetime.now() - timedelta(seconds=1)
    exposure = cam.trigger(timeout=3)
    info = ObjectInfo.parse(emu.objects[exposure.handle].info.pack())
    captured, modified = parse_ptp_datetime(info.capture_date), parse_ptp_datetime(info.modification_date)
    assert before <= captured <= datetime.now() and modified == captured
    assert datetime.fromisoformat(exposure.meta["capture_date"]) == captured


@pytest.mark.parametrize(
    "text, when",
    [
        ("20260101T120000", datetime(2026, 1, 1, 12, 0, 0)),
        ("20260101T120000.5", datetime(2026, 1, 1, 12, 0, 0, 500000)),
        ("20260101T120000Z", datetime(2026, 1, 1, 12, tzinfo=timezone.utc)),
        ("20260101T120000.3-0130", datetime(2026, 1, 1, 12, 0, 0, 300000, tzinfo=timezone(-timedelta(minutes=90)))),
        ("", None),
    ],
)
def test_ptp_datetimes_parse(text, when):
    assert parse_ptp_datetime(text) == when


@pytest.mark.parametrize("text", ["2026-01-01 12:00", "20261301T120000", "20260101T1200"])
def test_malformed_dates_are_protocol_errors(text):
    with pytest.raises(PTPProtocolError, match="PTP DateTime|not a valid date"):
        parse_ptp_datetime(text)


def test_a_malformed_capture_date_does_not_lose_the_picture(opened, ptplog):
    cam, emu = opened
    exposure = cam.trigger(timeout=3)
    obj = emu.objects[exposure.handle]
    obj.info = dataclasses.replace(obj.info, capture_date="yesterday")
    assert cam._run(lambda: cam._capture_date(cam.object_info(exposure.handle)), 3, "read the date") is None
    assert "'yesterday' is not a PTP DateTime" in ptplog.text
    assert cam.download(exposure, timeout=3).shape == (32, 32, 3)
