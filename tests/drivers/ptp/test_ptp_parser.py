"""The pure PTP parser: round trips, every malformed shape refused with PTPProtocolError, bounded work and memory."""

from __future__ import annotations

import struct
import tracemalloc

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.ptp.codes import ContainerType, DataType, Event, Format, Op, Prop, Response
from drivers.ptp.errors import PTPError, PTPProtocolError
from drivers.ptp.parser import (
    HEADER_LEN,
    UNKNOWN_LENGTH,
    DeviceInfo,
    EosObjectAdded,
    ObjectInfo,
    PropDesc,
    Range,
    Reader,
    StorageInfo,
    pack_container,
    pack_data_header,
    pack_device_status,
    pack_eos_events,
    pack_eos_object_added,
    pack_nikon_events,
    pack_string,
    pack_u32_array,
    pack_value,
    parse_container,
    parse_device_status,
    parse_eos_events,
    parse_eos_object_added,
    parse_event,
    parse_header,
    parse_nikon_events,
    parse_u32_array,
    parse_value,
)
from envmatte.errors import DeviceError

DEVICE_INFO = DeviceInfo(
    standard_version=100,
    vendor_extension_id=0x0B,
    vendor_extension_version=110,
    vendor_extension_desc="microsoft.com: 1.0; canon.com: 1.0",
    functional_mode=0,
    operations=(Op.GetDeviceInfo, Op.OpenSession, Op.GetObject, Op.CANON_EOS_GetEvent),
    events=(Event.ObjectAdded, Event.CaptureComplete),
    properties=(Prop.ExposureIndex, Prop.FNumber),
    capture_formats=(Format.EXIF_JPEG,),
    image_formats=(Format.EXIF_JPEG, Format.Association),
    manufacturer="Canon Inc.",
    model="Canon EOS 5D Mark IV",
    device_version="3-1.2.0",
    serial_number="0123456789ab",
)
OBJECT_INFO = ObjectInfo(
    storage_id=0x00010001,
    format=Format.EXIF_JPEG,
    compressed_size=11_534_336,
    image_width=6000,
    image_height=4000,
    image_bit_depth=24,
    parent=7,
    filename="IMG_0042.JPG",
    capture_date="20260101T120000.0",
)


# --------------------------------------------------------------------------- containers


@pytest.mark.parametrize("ctype", [ContainerType.COMMAND, ContainerType.RESPONSE, ContainerType.EVENT])
@pytest.mark.parametrize("nparams", range(6))
def test_params_container_round_trip(ctype, nparams):
    params = tuple(range(0xFFFFFFF0, 0xFFFFFFF0 + nparams))
    blob = pack_container(ctype, 0x1009, 42, params)
    assert len(blob) == HEADER_LEN + 4 * nparams
    assert struct.unpack_from("<IHHI", blob) == (len(blob), ctype, 0x1009, 42)
    assert parse_container(blob, ctype).params == params


def test_six_parameters_do_not_pack():
    with pytest.raises(PTPProtocolError):
        pack_container(ContainerType.COMMAND, Op.GetObject, 1, range(6))


@pytest.mark.parametrize(
    "blob, words",
    [
        (b"", "shorter than"),
        (b"\x0c\x00\x00\x00\x03\x00", "shorter than"),
        (struct.pack("<IHHI", 12, 9, 0x2001, 1), "container type 9"),
        (struct.pack("<IHHI", 8, 3, 0x2001, 1), "less than its own"),
        (struct.pack("<IHHI", 16, 3, 0x2001, 1), "truncated"),
        (struct.pack("<IHHI", 12, 3, 0x2001, 1) + b"\x00" * 4, "trailing"),
        (struct.pack("<IHHI", 14, 3, 0x2001, 1) + b"\x00" * 2, "whole uint32"),
        (struct.pack("<IHHI", 36, 3, 0x2001, 1) + b"\x00" * 24, "0-5"),
        (struct.pack("<IHHI", 12, 2, 0x1001, 1), "data container"),
        (struct.pack("<IHHI", UNKNOWN_LENGTH, 3, 0x2001, 1), "unknown length"),
    ],
)
def test_malformed_containers_are_refused_with_a_reason(blob, words):
    with pytest.raises(PTPProtocolError, match=words):
        parse_container(blob)


def test_the_parsers_errors_are_device_errors():
    with pytest.raises(DeviceError) as info:
        parse_container(b"\x00")
    assert info.value.device == "ptp"


def test_a_response_where_an_event_was_due_is_refused():
    with pytest.raises(PTPProtocolError, match="event was expected"):
        parse_event(pack_container(ContainerType.RESPONSE, Response.OK, 1))


def test_data_headers_carry_the_length_or_the_unknown_marker():
    assert parse_header(pack_data_header(Op.GetObject, 3, 100)).length == 112
    assert parse_header(pack_data_header(Op.GetObject, 3, None)).length == UNKNOWN_LENGTH
    assert parse_header(pack_data_header(Op.GetObject, 3, 5 << 30)).length == UNKNOWN_LENGTH


# --------------------------------------------------------------------------- values and strings


@pytest.mark.parametrize("text", ["", "a", "IMG_0001.JPG", "Ünïcødé", "🙂 emoji (a surrogate pair)", "x" * 254])
def test_ptp_strings_round_trip(text):
    blob = pack_string(text)
    assert blob[0] == (0 if not text else len(text.encode("utf-16-le")) // 2 + 1)
    r = Reader(blob + b"tail", "test")
    assert r.string() == text and r.remaining == 4


def test_a_string_too_long_for_ptp_is_refused():
    with pytest.raises(PTPProtocolError, match="254"):
        pack_string("x" * 255)


def test_strings_without_a_terminator_or_with_bad_utf16_still_parse():
    assert Reader(b"\x02a\x00b\x00", "s").string() == "ab"
    assert Reader(b"\x01\x00\xd8", "s").string() == "\ufffd"  # a lone surrogate


def test_a_string_longer_than_the_data_is_truncated_input():
    with pytest.raises(PTPProtocolError, match="truncated"):
        Reader(b"\xffa\x00", "s").string()


@pytest.mark.parametrize(
    "dtype, value",
    [
        (DataType.INT8, -5),
        (DataType.UINT8, 200),
        (DataType.INT16, -30000),
        (DataType.UINT16, 65535),
        (DataType.INT32, -(2**31)),
        (DataType.UINT32, 2**32 - 1),
        (DataType.INT64, -(2**63)),
        (DataType.UINT64, 2**64 - 1),
        (DataType.INT128, -(2**127)),
        (DataType.UINT128, 2**128 - 1),
        (DataType.STR, "Manual"),
        (0x4000 | DataType.UINT16, (1, 2, 3)),
        (0x4000 | DataType.INT128, (-1, 7)),
    ],
)
def test_values_round_trip(dtype, value):
    assert parse_value(pack_value(dtype, value), dtype) == value


def test_values_that_do_not_fit_their_type_are_refused():
    with pytest.raises(PTPProtocolError):
        pack_value(DataType.UINT8, 256)
    with pytest.raises(PTPProtocolError):
        parse_value(b"\x00", 0x0042)


def test_an_array_count_beyond_the_data_is_refused_without_allocating():
    blob = struct.pack("<I", 0xFFFFFFFF) + b"\x01\x00\x00\x00"
    tracemalloc.start()
    try:
        with pytest.raises(PTPProtocolError, match="exceeds"):
            parse_u32_array(blob, "ObjectHandles")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024


def test_u32_arrays_round_trip():
    assert parse_u32_array(pack_u32_array([1, 2, 0xFFFFFFFF]), "StorageIDs") == (1, 2, 0xFFFFFFFF)
    assert parse_u32_array(b"\x00\x00\x00\x00", "ObjectHandles") == ()


# --------------------------------------------------------------------------- datasets


def test_device_info_round_trips_and_answers_supports():
    parsed = DeviceInfo.parse(DEVICE_INFO.pack())
    assert parsed == DEVICE_INFO
    assert parsed.supports(Op.GetObject) and not parsed.supports(Op.InitiateCapture)


def test_object_info_round_trips_and_knows_folders():
    assert ObjectInfo.parse(OBJECT_INFO.pack()) == OBJECT_INFO
    assert ObjectInfo(format=Format.Association).is_folder and not OBJECT_INFO.is_folder


def test_storage_info_round_trips():
    info = StorageInfo(4, 2, 0, 64 << 30, 12 << 30, 999, "SD card", "EOS_DIGITAL")
    assert StorageInfo.parse(info.pack()) == info


@pytest.mark.parametrize(
    "desc",
    [
        PropDesc(Prop.ExposureIndex, DataType.UINT16, True, 100, 400, (100, 200, 400, 800)),
        PropDesc(Prop.FNumber, DataType.UINT16, True, 800, 560, Range(140, 2200, 10)),
        PropDesc(Prop.BatteryLevel, DataType.UINT8, False, 100, 55, None),
        PropDesc(0xD001, DataType.STR, True, "a", "b", ("a", "b", "")),
    ],
)
def test_prop_descs_round_trip(desc):
    assert PropDesc.parse(desc.pack()) == desc


def test_prop_desc_allows():
    enum = PropDesc(Prop.ExposureIndex, DataType.UINT16, True, 100, 100, (100, 200))
    rng = PropDesc(Prop.FNumber, DataType.UINT16, True, 800, 800, Range(100, 200, 50))
    assert enum.allows(200) and not enum.allows(300)
    assert rng.allows(150) and not rng.allows(160) and not rng.allows(250)


def test_a_prop_desc_without_its_form_flag_parses_as_no_form():
    desc = PropDesc(Prop.BatteryLevel, DataType.UINT8, False, 100, 55, None)
    assert PropDesc.parse(desc.pack()[:-1]).form is None


@pytest.mark.parametrize(
    "blob, words",
    [
        (struct.pack("<HHB", 0x500F, 4, 7) + b"\x00" * 4, "GetSet"),
        (struct.pack("<HHB", 0x500F, 4, 1) + b"\x00" * 4 + b"\x09", "form flag"),
        (struct.pack("<HHB", 0x500F, 4, 1) + b"\x00" * 4 + b"\x02\xff\xff", "enumeration"),
        (struct.pack("<HHB", 0x500F, 0xFFFF, 1) + b"\x00\x00\x01", "range form"),
        (struct.pack("<HHB", 0x500F, 0x0042, 1), "unknown data type"),
    ],
)
def test_malformed_prop_descs_are_refused(blob, words):
    with pytest.raises(PTPProtocolError, match=words):
        PropDesc.parse(blob)


def test_device_status_round_trips_and_checks_its_length():
    assert parse_device_status(pack_device_status(Response.OK)).code == Response.OK
    status = parse_device_status(pack_device_status(Response.TransactionCancelled, [0x81, 0x02]))
    assert status.params == (0x81, 0x02)
    with pytest.raises(PTPProtocolError):
        parse_device_status(struct.pack("<HH", 40, Response.OK))


def test_canon_eos_event_records_round_trip():
    added = EosObjectAdded(0x9000_0001, 0x0001_0001, Format.EXIF_JPEG, 8_000_000, 0x9000_0000, "IMG_0001.JPG")
    data = pack_eos_events([pack_eos_object_added(added)])
    (record,) = parse_eos_events(data)
    assert record.type == Event.CANON_EOS_ObjectAddedEx
    assert parse_eos_object_added(record.payload) == added
    # libgphoto2's offsets (PTP_ece_OA_*), counted from the record's start
    raw = data
    assert struct.unpack_from("<I", raw, 8)[0] == added.handle
    assert struct.unpack_from("<I", raw, 0x0C)[0] == added.storage_id
    assert struct.unpack_from("<H", raw, 0x10)[0] == added.format
    assert struct.unpack_from("<I", raw, 0x1C)[0] == added.size
    assert struct.unpack_from("<I", raw, 0x20)[0] == added.parent
    assert raw[0x28 : 0x28 + 12] == b"IMG_0001.JPG"


def test_malformed_eos_records_are_refused():
    with pytest.raises(PTPProtocolError, match="< 8"):
        parse_eos_events(struct.pack("<II", 4, 0xC181))
    with pytest.raises(PTPProtocolError, match="truncated"):
        parse_eos_events(struct.pack("<II", 4096, 0xC181) + b"\x00" * 8)
    with pytest.raises(PTPProtocolError, match="too short"):
        parse_eos_object_added(b"\x00" * 8)


def test_nikon_events_round_trip_and_check_their_count():
    assert parse_nikon_events(pack_nikon_events([(0x4002, 7), (0xC101, 9)])) == [(0x4002, 7), (0xC101, 9)]
    with pytest.raises(PTPProtocolError):
        parse_nikon_events(struct.pack("<H", 1000) + b"\x00" * 6)


# --------------------------------------------------------------------------- property-based

PARSERS = {
    "container": parse_container,
    "event": parse_event,
    "header": parse_header,
    "DeviceInfo": DeviceInfo.parse,
    "ObjectInfo": ObjectInfo.parse,
    "StorageInfo": StorageInfo.parse,
    "DevicePropDesc": PropDesc.parse,
    "StorageIDs": lambda b: parse_u32_array(b, "StorageIDs"),
    "value-str": lambda b: parse_value(b, DataType.STR),
    "value-au128": lambda b: parse_value(b, 0x4000 | DataType.UINT128),
    "device-status": parse_device_status,
    "eos-events": parse_eos_events,
    "eos-object-added": parse_eos_object_added,
    "nikon-events": parse_nikon_events,
}

VALID = {
    "container": pack_container(ContainerType.RESPONSE, Response.OK, 5, (1, 2)),
    "event": pack_container(ContainerType.EVENT, Event.ObjectAdded, 0, (17,)),
    "header": pack_data_header(Op.GetObject, 9, 4096),
    "DeviceInfo": DEVICE_INFO.pack(),
    "ObjectInfo": OBJECT_INFO.pack(),
    "StorageInfo": StorageInfo(4, 2, 0, 1, 1, 1, "SD", "V").pack(),
    "DevicePropDesc": PropDesc(Prop.ExposureIndex, DataType.UINT16, True, 100, 400, (100, 200, 400)).pack(),
    "StorageIDs": pack_u32_array([0x00010001, 0x00020001]),
    "value-str": pack_string("hello"),
    "value-au128": pack_value(0x4000 | DataType.UINT128, (1, 2)),
    "device-status": pack_device_status(Response.OK, [0x81]),
    "eos-events": pack_eos_events(
        [pack_eos_object_added(EosObjectAdded(1, 2, Format.EXIF_JPEG, 3, 4, "A.JPG"))]
    ),
    "eos-object-added": pack_eos_object_added(EosObjectAdded(1, 2, Format.EXIF_JPEG, 3, 4, "A.JPG")).payload,
    "nikon-events": pack_nikon_events([(0x4002, 1)]),
}

#: Allocation allowed per input byte (a tuple of small ints costs ~36 bytes per 2-byte element) plus a constant.
PER_BYTE, FIXED = 96, 64 * 1024

FAST = settings(max_examples=150, deadline=1000, database=None, suppress_health_check=[HealthCheck.too_slow])


def _parse_bounded(parser, data):
    """Run a parser: it returns or raises a PTP error, and allocates in proportion to its input."""
    tracemalloc.start()
    try:
        try:
            parser(data)
        except PTPError as exc:
            assert isinstance(exc, PTPProtocolError), f"{type(exc).__name__}: {exc}"
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= FIXED + PER_BYTE * len(data), f"{peak} bytes allocated for {len(data)} bytes of input"


@FAST
@given(name=st.sampled_from(sorted(PARSERS)), data=st.binary(max_size=600))
def test_random_bytes_never_escape_the_projects_errors(name, data):
    _parse_bounded(PARSERS[name], data)


@st.composite
def _mutated(draw):
    name = draw(st.sampled_from(sorted(VALID)))
    blob = bytearray(VALID[name])
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "cut", "insert", "max"]))
        if not blob:
            break
        i = draw(st.integers(0, len(blob) - 1))
        if op == "flip":
            blob[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "cut":
            del blob[i:]
        elif op == "insert":
            blob[i:i] = draw(st.binary(min_size=1, max_size=8))
        else:  # a length or count field set to its maximum
            blob[i : i + 4] = b"\xff\xff\xff\xff"
    return name, bytes(blob)


@FAST
@given(case=_mutated())
def test_mutated_datasets_never_escape_the_projects_errors(case):
    name, data = case
    _parse_bounded(PARSERS[name], data)


@FAST
@given(
    code=st.integers(0, 0xFFFF),
    tid=st.integers(0, 0xFFFFFFFF),
    params=st.lists(st.integers(0, 0xFFFFFFFF), max_size=5),
    ctype=st.sampled_from([ContainerType.COMMAND, ContainerType.RESPONSE, ContainerType.EVENT]),
)
def test_any_container_round_trips(code, tid, params, ctype):
    c = parse_container(pack_container(ctype, code, tid, params))
    assert (c.type, c.code, c.transaction_id, c.params) == (ctype, code, tid, tuple(params))


_text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=60)


@FAST
@given(
    ints=st.lists(st.integers(0, 0xFFFF), max_size=40),
    strings=st.tuples(_text, _text, _text, _text, _text),
    vendor=st.integers(0, 0xFFFFFFFF),
)
def test_any_device_info_round_trips(ints, strings, vendor):
    info = DeviceInfo(
        100, vendor, 1, strings[0], 0, tuple(ints), tuple(ints[:3]), (), tuple(ints[::2]), (), *strings[1:]
    )
    assert DeviceInfo.parse(info.pack()) == info
