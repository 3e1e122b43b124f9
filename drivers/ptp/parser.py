"""Pure PTP parsing and packing: containers and datasets, bounds-checked.

Nothing here touches USB. Every parse function takes bytes that came off the
wire and either returns a value or raises :class:`PTPProtocolError`; no other
exception escapes, no loop runs longer than the input allows, and no buffer is
sized from a length field before that length is checked against what was
received (or :data:`MAX_DATASET`).

Little-endian throughout (PTP over USB). A USB container is::

    uint32 length    whole container, header included (0xFFFFFFFF: unknown, data only)
    uint16 type      1 command, 2 data, 3 response, 4 event
    uint16 code      operation, response or event code
    uint32 transaction id
    payload          0-5 uint32 parameters, or the data phase's bytes
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field, fields
from datetime import datetime, timedelta, timezone
from typing import Any, Sequence, TypeVar

from drivers.ptp.codes import ARRAY_MASK, ContainerType, DataType, Format
from drivers.ptp.errors import PTPProtocolError

HEADER = struct.Struct("<IHHI")
HEADER_LEN = HEADER.size
MAX_PARAMS = 5
UNKNOWN_LENGTH = 0xFFFFFFFF
#: Largest data phase held in memory (datasets); objects are streamed instead.
MAX_DATASET = 16 * 1024 * 1024
#: Largest container a command, response or event may be.
MAX_PARAMS_CONTAINER = HEADER_LEN + 4 * MAX_PARAMS

_INT_FORMATS = {
    DataType.INT8: "b",
    DataType.UINT8: "B",
    DataType.INT16: "h",
    DataType.UINT16: "H",
    DataType.INT32: "i",
    DataType.UINT32: "I",
    DataType.INT64: "q",
    DataType.UINT64: "Q",
}
_WIDE = {DataType.INT128: True, DataType.UINT128: False}  # signed?


def type_size(dtype: int) -> int:
    """Bytes of one element of an integer data type."""
    if dtype in _INT_FORMATS:
        return struct.calcsize(_INT_FORMATS[dtype])
    if dtype in _WIDE:
        return 16
    raise PTPProtocolError(f"data type 0x{dtype:04x} is not an integer type")


def is_integer_type(dtype: int) -> bool:
    return dtype in _INT_FORMATS or dtype in _WIDE


# --------------------------------------------------------------------------- containers


@dataclass(frozen=True)
class Header:
    length: int
    type: int
    code: int
    transaction_id: int


@dataclass(frozen=True)
class Container:
    """A command, response or event: code, transaction id and up to five parameters."""

    type: int
    code: int
    transaction_id: int
    params: tuple[int, ...] = ()


def parse_header(buf: bytes | bytearray | memoryview) -> Header:
    """The 12-byte header at the start of ``buf``, validated."""
    if len(buf) < HEADER_LEN:
        raise PTPProtocolError(f"a {len(buf)}-byte container is shorter than the {HEADER_LEN}-byte PTP header")
    length, ctype, code, tid = HEADER.unpack_from(buf, 0)
    if ctype not in (1, 2, 3, 4):
        raise PTPProtocolError(f"container type {ctype} is not command, data, response or event")
    if length == UNKNOWN_LENGTH:
        if ctype != ContainerType.DATA:
            raise PTPProtocolError("only a data container may have the unknown length 0xFFFFFFFF")
    elif length < HEADER_LEN:
        raise PTPProtocolError(f"container declares {length} bytes, less than its own {HEADER_LEN}-byte header")
    return Header(length, ctype, code, tid)


def parse_container(buf: bytes | bytearray | memoryview, expected: int | None = None) -> Container:
    """A whole command, response or event container (exactly its declared length)."""
    h = parse_header(buf)
    if h.type == ContainerType.DATA:
        raise PTPProtocolError("got a data container where a command, response or event was expected")
    if expected is not None and h.type != expected:
        raise PTPProtocolError(
            f"got a {ContainerType(h.type).name.lower()} container where a {ContainerType(expected).name.lower()} was expected"
        )
    if h.length != len(buf):
        what = "truncated" if h.length > len(buf) else "has trailing bytes"
        raise PTPProtocolError(f"container declares {h.length} bytes but {len(buf)} arrived ({what})")
    extra = h.length - HEADER_LEN
    if extra % 4 or extra > 4 * MAX_PARAMS:
        raise PTPProtocolError(f"container carries {extra} parameter bytes; expected 0-5 whole uint32 parameters")
    params = struct.unpack_from(f"<{extra // 4}I", buf, HEADER_LEN)
    return Container(h.type, h.code, h.transaction_id, tuple(params))


def parse_event(packet: bytes | bytearray | memoryview) -> Container:
    """An event packet from the interrupt endpoint."""
    return parse_container(packet, ContainerType.EVENT)


def pack_container(ctype: int, code: int, transaction_id: int, params: Sequence[int] = ()) -> bytes:
    """Command, response or event container bytes."""
    if len(params) > MAX_PARAMS:
        raise PTPProtocolError(f"{len(params)} parameters; a PTP container carries at most {MAX_PARAMS}")
    try:
        return HEADER.pack(HEADER_LEN + 4 * len(params), ctype, code, transaction_id) + struct.pack(
            f"<{len(params)}I", *params
        )
    except struct.error as exc:
        raise PTPProtocolError(f"cannot pack container 0x{code:04x} with {list(params)}: {exc}") from None


def pack_data_header(code: int, transaction_id: int, payload_length: int | None) -> bytes:
    """Header of a data container; ``None`` length packs as 0xFFFFFFFF (unknown)."""
    if payload_length is None or payload_length + HEADER_LEN > 0xFFFFFFFE:
        length = UNKNOWN_LENGTH
    else:
        length = payload_length + HEADER_LEN
    return HEADER.pack(length, ContainerType.DATA, code, transaction_id)


# --------------------------------------------------------------------------- reading values


class Reader:
    """A cursor over received bytes that refuses to read past their end."""

    def __init__(self, data: bytes | bytearray | memoryview, what: str) -> None:
        self._data = bytes(data)
        self._pos = 0
        self.what = what

    @property
    def remaining(self) -> int:
        return len(self._data) - self._pos

    @property
    def offset(self) -> int:
        return self._pos

    def _need(self, n: int) -> None:
        if n > self.remaining:
            raise PTPProtocolError(
                f"{self.what} is truncated: {n} bytes needed at offset {self._pos}, {self.remaining} left"
            )

    def take(self, n: int) -> bytes:
        self._need(n)
        out = self._data[self._pos : self._pos + n]
        self._pos += n
        return out

    def _unpack(self, fmt: str) -> Any:
        size = struct.calcsize(fmt)
        self._need(size)
        (v,) = struct.unpack_from("<" + fmt, self._data, self._pos)
        self._pos += size
        return v

    def u8(self) -> int:
        return self._unpack("B")

    def u16(self) -> int:
        return self._unpack("H")

    def u32(self) -> int:
        return self._unpack("I")

    def u64(self) -> int:
        return self._unpack("Q")

    def integer(self, dtype: int) -> int:
        if dtype in _INT_FORMATS:
            return self._unpack(_INT_FORMATS[dtype])
        if dtype in _WIDE:
            return int.from_bytes(self.take(16), "little", signed=_WIDE[dtype])
        raise PTPProtocolError(f"{self.what}: data type 0x{dtype:04x} is not an integer type")

    def string(self) -> str:
        """A PTP string: uint8 count of UTF-16LE code units including the terminating NUL."""
        n = self.u8()
        if n == 0:
            return ""
        raw = self.take(2 * n)
        text = raw.decode("utf-16-le", errors="replace")
        nul = text.find("\x00")
        return text if nul < 0 else text[:nul]

    def array(self, elem: int) -> tuple[int, ...]:
        """A PTP array: uint32 count, then that many elements (count checked against the bytes left)."""
        size = type_size(elem)
        count = self.u32()
        if count > self.remaining // size:
            raise PTPProtocolError(
                f"{self.what}: array of {count} x {size}-byte elements at offset {self._pos - 4} "
                f"exceeds the {self.remaining} bytes left"
            )
        if elem in _INT_FORMATS:
            out = struct.unpack_from(f"<{count}{_INT_FORMATS[elem]}", self._data, self._pos)
            self._pos += count * size
            return tuple(out)
        return tuple(self.integer(elem) for _ in range(count))

    def value(self, dtype: int) -> Any:
        """One value of a PTP data type: integer, array of integers, or string."""
        if dtype == DataType.STR:
            return self.string()
        if dtype & ARRAY_MASK and is_integer_type(dtype & ~ARRAY_MASK):
            return self.array(dtype & ~ARRAY_MASK)
        if is_integer_type(dtype):
            return self.integer(dtype)
        raise PTPProtocolError(f"{self.what}: unknown data type 0x{dtype:04x}")


# --------------------------------------------------------------------------- packing values


def pack_string(text: str) -> bytes:
    if not text:
        return b"\x00"
    units = (text + "\x00").encode("utf-16-le", errors="replace")
    n = len(units) // 2
    if n > 255:
        raise PTPProtocolError(f"a PTP string holds at most 254 characters, got {len(text)}")
    return bytes([n]) + units


def pack_integer(dtype: int, value: int) -> bytes:
    try:
        if dtype in _INT_FORMATS:
            return struct.pack("<" + _INT_FORMATS[dtype], value)
        if dtype in _WIDE:
            return int(value).to_bytes(16, "little", signed=_WIDE[dtype])
    except (struct.error, OverflowError, TypeError) as exc:
        raise PTPProtocolError(f"{value!r} does not fit data type 0x{dtype:04x}: {exc}") from None
    raise PTPProtocolError(f"data type 0x{dtype:04x} is not an integer type")


def pack_array(elem: int, values: Sequence[int]) -> bytes:
    return struct.pack("<I", len(values)) + b"".join(pack_integer(elem, v) for v in values)


def pack_value(dtype: int, value: Any) -> bytes:
    if dtype == DataType.STR:
        return pack_string(str(value))
    if dtype & ARRAY_MASK and is_integer_type(dtype & ~ARRAY_MASK):
        return pack_array(dtype & ~ARRAY_MASK, value)
    return pack_integer(dtype, value)


# --------------------------------------------------------------------------- datasets


def parse_value(data: bytes | bytearray | memoryview, dtype: int, what: str = "property value") -> Any:
    """A single value (the data phase of GetDevicePropValue)."""
    return Reader(data, what).value(dtype)


def parse_u32_array(data: bytes | bytearray | memoryview, what: str) -> tuple[int, ...]:
    """StorageIDs, ObjectHandles: a uint32 array."""
    return Reader(data, what).array(DataType.UINT32)


def pack_u32_array(values: Sequence[int]) -> bytes:
    return pack_array(DataType.UINT32, values)


def _ptp(dtype: int, default: Any) -> Any:
    """A dataset field of PTP data type ``dtype``; the field order is the wire order."""
    return field(default=default, metadata={"ptp": dtype})


def _u16(default: int = 0) -> Any:
    return _ptp(DataType.UINT16, default)


def _u32(default: int = 0) -> Any:
    return _ptp(DataType.UINT32, default)


def _u64(default: int = 0) -> Any:
    return _ptp(DataType.UINT64, default)


def _str() -> Any:
    return _ptp(DataType.STR, "")


def _au16() -> Any:
    return _ptp(ARRAY_MASK | DataType.UINT16, ())


_D = TypeVar("_D", bound="_Dataset")


class _Dataset:
    """A PTP dataset read and written field by field in declaration order (PIMA 15740 section 5.5).

    Each field carries its PTP data type, so one declaration serves parsing and packing alike.
    """

    @classmethod
    def parse(cls: type[_D], data: bytes | bytearray | memoryview) -> _D:
        r = Reader(data, cls.__name__)
        return cls(**{f.name: r.value(f.metadata["ptp"]) for f in fields(cls)})  # type: ignore[arg-type]

    def pack(self) -> bytes:
        return b"".join(pack_value(f.metadata["ptp"], self._packed(f.name)) for f in fields(self))  # type: ignore[arg-type]

    def _packed(self, name: str) -> Any:
        return getattr(self, name)


@dataclass(frozen=True)
class DeviceInfo(_Dataset):
    standard_version: int = _u16(100)
    vendor_extension_id: int = _u32()
    vendor_extension_version: int = _u16()
    vendor_extension_desc: str = _str()
    functional_mode: int = _u16()
    operations: tuple[int, ...] = _au16()
    events: tuple[int, ...] = _au16()
    properties: tuple[int, ...] = _au16()
    capture_formats: tuple[int, ...] = _au16()
    image_formats: tuple[int, ...] = _au16()
    manufacturer: str = _str()
    model: str = _str()
    device_version: str = _str()
    serial_number: str = _str()

    def supports(self, op: int) -> bool:
        return op in self.operations


@dataclass(frozen=True)
class ObjectInfo(_Dataset):
    storage_id: int = _u32()
    format: int = _u16(Format.Undefined)
    protection: int = _u16()
    compressed_size: int = _u32()
    thumb_format: int = _u16()
    thumb_compressed_size: int = _u32()
    thumb_width: int = _u32()
    thumb_height: int = _u32()
    image_width: int = _u32()
    image_height: int = _u32()
    image_bit_depth: int = _u32()
    parent: int = _u32()
    association_type: int = _u16()
    association_desc: int = _u32()
    sequence_number: int = _u32()
    filename: str = _str()
    capture_date: str = _str()
    modification_date: str = _str()
    keywords: str = _str()

    @property
    def is_folder(self) -> bool:
        return self.format == Format.Association

    def _packed(self, name: str) -> Any:
        # An object of 4 GiB or more reports 0xFFFFFFFF; its size comes from GetObject's data phase.
        value = getattr(self, name)
        return min(value, 0xFFFFFFFF) if name == "compressed_size" else value


@dataclass(frozen=True)
class StorageInfo(_Dataset):
    storage_type: int = _u16()
    filesystem_type: int = _u16()
    access_capability: int = _u16()
    max_capacity: int = _u64()
    free_space_bytes: int = _u64()
    free_space_images: int = _u32()
    description: str = _str()
    volume_label: str = _str()


@dataclass(frozen=True)
class Range:
    minimum: int
    maximum: int
    step: int


@dataclass(frozen=True)
class PropDesc:
    """DevicePropDesc: a property's type, access, default, current value and allowed values."""

    code: int
    datatype: int
    writable: bool
    factory_default: Any
    current: Any
    form: None | Range | tuple = None

    @classmethod
    def parse(cls, data: bytes | bytearray | memoryview) -> "PropDesc":
        r = Reader(data, "DevicePropDesc")
        code = r.u16()
        dtype = r.u16()
        getset = r.u8()
        if getset not in (0, 1):
            raise PTPProtocolError(f"DevicePropDesc 0x{code:04x}: GetSet is {getset}, expected 0 or 1")
        default = r.value(dtype)
        current = r.value(dtype)
        form: None | Range | tuple = None
        if r.remaining:
            flag = r.u8()
            if flag == 1:
                if not is_integer_type(dtype):
                    raise PTPProtocolError(f"DevicePropDesc 0x{code:04x}: a range form on a non-integer type")
                form = Range(r.value(dtype), r.value(dtype), r.value(dtype))
            elif flag == 2:
                count = r.u16()
                # every value takes at least one byte (a string's count), so this bounds the loop
                if count > r.remaining:
                    raise PTPProtocolError(
                        f"DevicePropDesc 0x{code:04x}: enumeration of {count} values exceeds the {r.remaining} bytes left"
                    )
                form = tuple(r.value(dtype) for _ in range(count))
            elif flag != 0:
                raise PTPProtocolError(f"DevicePropDesc 0x{code:04x}: unknown form flag {flag}")
        return cls(code, dtype, bool(getset), default, current, form)

    def pack(self) -> bytes:
        out = [
            struct.pack("<HHB", self.code, self.datatype, 1 if self.writable else 0),
            pack_value(self.datatype, self.factory_default),
            pack_value(self.datatype, self.current),
        ]
        if self.form is None:
            out.append(b"\x00")
        elif isinstance(self.form, Range):
            out += [b"\x01"] + [pack_value(self.datatype, v) for v in (self.form.minimum, self.form.maximum, self.form.step)]
        else:
            out += [b"\x02", struct.pack("<H", len(self.form))] + [pack_value(self.datatype, v) for v in self.form]
        return b"".join(out)

    def allows(self, value: Any) -> bool:
        if self.form is None:
            return True
        if isinstance(self.form, Range):
            if not self.form.minimum <= value <= self.form.maximum:
                return False
            return self.form.step <= 0 or (value - self.form.minimum) % self.form.step == 0
        return value in self.form


# --------------------------------------------------------------------------- class requests and vendor data


@dataclass(frozen=True)
class DeviceStatus:
    """The answer to the still-image class request Get Device Status (0x67)."""

    code: int
    params: tuple[int, ...] = field(default_factory=tuple)


def parse_device_status(data: bytes | bytearray | memoryview) -> DeviceStatus:
    r = Reader(data, "device status")
    length = r.u16()
    if length < 4 or length > len(data):
        raise PTPProtocolError(f"device status declares {length} bytes but {len(data)} arrived")
    code = r.u16()
    params = tuple(r.u32() for _ in range((length - 4) // 4))
    return DeviceStatus(code, params)


def pack_device_status(code: int, params: Sequence[int] = ()) -> bytes:
    return struct.pack(f"<HH{len(params)}I", 4 + 4 * len(params), code, *params)


@dataclass(frozen=True)
class EosRecord:
    """One record of Canon EOS GetEvent data: ``type`` and its bytes after the 8-byte header."""

    type: int
    payload: bytes


def parse_eos_events(data: bytes | bytearray | memoryview) -> list[EosRecord]:
    """Canon EOS GetEvent data: records ``uint32 size, uint32 type, ...`` up to a (8, 0) terminator."""
    r = Reader(data, "Canon EOS event data")
    out: list[EosRecord] = []
    while r.remaining >= 8:
        start = r.offset
        size, rtype = r.u32(), r.u32()
        if size < 8:
            raise PTPProtocolError(f"Canon EOS event record at offset {start} declares {size} bytes (< 8)")
        if size == 8 and rtype == 0:
            break
        out.append(EosRecord(rtype, r.take(size - 8)))
    return out


def pack_eos_events(records: Sequence[EosRecord]) -> bytes:
    body = b"".join(struct.pack("<II", 8 + len(rec.payload), rec.type) + rec.payload for rec in records)
    return body + struct.pack("<II", 8, 0)


@dataclass(frozen=True)
class EosObjectAdded:
    handle: int
    storage_id: int
    format: int
    size: int
    parent: int
    filename: str


_EOS_OA = struct.Struct("<IIH10xII4x")  # handle, storage, ofc(+pad), size, parent, pad -> name at record offset 0x28


def parse_eos_object_added(payload: bytes) -> EosObjectAdded:
    """An ObjectAddedEx (0xC181) record's payload (offsets as libgphoto2's PTP_ece_OA_*, less the 8-byte header)."""
    if len(payload) < _EOS_OA.size:
        raise PTPProtocolError(f"Canon EOS ObjectAddedEx record of {len(payload)} bytes is too short")
    handle, storage, ofc, size, parent = _EOS_OA.unpack_from(payload, 0)
    name = payload[_EOS_OA.size :].split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return EosObjectAdded(handle, storage, ofc, size, parent, name)


def pack_eos_object_added(o: EosObjectAdded) -> EosRecord:
    from drivers.ptp.codes import Event

    payload = _EOS_OA.pack(o.handle, o.storage_id, o.format, o.size, o.parent) + o.filename.encode("ascii") + b"\x00"
    return EosRecord(Event.CANON_EOS_ObjectAddedEx, payload)


def parse_eos_prop_value(payload: bytes) -> tuple[int, int]:
    """A PropValueChanged (0xC189) record's payload: ``(property code, value)`` (PTP_cee_DPC, PTP_cee_Prop_Val_Data)."""
    r = Reader(payload, "Canon EOS PropValueChanged record")
    code = r.u32()
    if r.remaining >= 4:
        return code, r.u32()
    return code, r.integer(DataType.UINT16 if r.remaining >= 2 else DataType.UINT8)


def pack_eos_prop_value(code: int, value: int) -> EosRecord:
    from drivers.ptp.codes import Event

    return EosRecord(Event.CANON_EOS_PropValueChanged, struct.pack("<II", code, value))


def parse_eos_avail_list(payload: bytes) -> tuple[int, tuple[int, ...]]:
    """An AvailListChanged (0xC18A) record's payload: ``(property code, allowed values)``.

    Layout as libgphoto2's ptp_unpack_CANON_changes: uint32 property, uint32
    list type (3 for plain values), uint32 count, then count 4-byte slots.
    A list of another type yields no values.
    """
    r = Reader(payload, "Canon EOS AvailListChanged record")
    code, kind, count = r.u32(), r.u32(), r.u32()
    if kind != 3:
        return code, ()
    if count > r.remaining // 4:
        raise PTPProtocolError(
            f"Canon EOS AvailListChanged for 0x{code:04x} lists {count} values but holds {r.remaining // 4}"
        )
    return code, struct.unpack_from(f"<{count}I", r.take(4 * count))


def pack_eos_avail_list(code: int, values: Sequence[int]) -> EosRecord:
    from drivers.ptp.codes import Event

    return EosRecord(Event.CANON_EOS_AvailListChanged, struct.pack(f"<III{len(values)}I", code, 3, len(values), *values))


_DATETIME = re.compile(r"(\d{4})(\d\d)(\d\d)T(\d\d)(\d\d)(\d\d)(?:\.(\d))?(Z|[+-]\d{4})?")


def parse_ptp_datetime(text: str) -> datetime | None:
    """A PTP DateTime string (ISO 15740 5.3.5): ``YYYYMMDDThhmmss``, optional ``.s`` tenths and ``Z``/``+hhmm``.

    None for the empty string (the date is unknown); naive unless a zone is given.

    >>> parse_ptp_datetime("20260101T120000.5")
    datetime.datetime(2026, 1, 1, 12, 0, 0, 500000)
    >>> parse_ptp_datetime("20260101T120000Z").tzinfo
    datetime.timezone.utc
    """
    if not text:
        return None
    m = _DATETIME.fullmatch(text.strip())
    if m is None:
        raise PTPProtocolError(f"date {text!r} is not a PTP DateTime (YYYYMMDDThhmmss)")
    y, mo, d, h, mi, sec, tenth, zone = m.groups()
    tz = None
    if zone == "Z":
        tz = timezone.utc
    elif zone:
        minutes = int(zone[1:3]) * 60 + int(zone[3:5])
        tz = timezone(timedelta(minutes=minutes if zone[0] == "+" else -minutes))
    try:
        return datetime(int(y), int(mo), int(d), int(h), int(mi), int(sec), int(tenth or 0) * 100_000, tzinfo=tz)
    except ValueError as exc:
        raise PTPProtocolError(f"date {text!r} is not a valid date: {exc}") from None


def format_ptp_datetime(when: datetime) -> str:
    """``YYYYMMDDThhmmss.s``, as bodies fill ObjectInfo's dates.

    >>> format_ptp_datetime(datetime(2026, 1, 1, 12, 0, 0, 540000))
    '20260101T120000.5'
    """
    return when.strftime("%Y%m%dT%H%M%S") + f".{when.microsecond // 100_000}"


def parse_nikon_events(data: bytes | bytearray | memoryview) -> list[tuple[int, int]]:
    """Nikon CheckEvent data: uint16 count, then (uint16 code, uint32 param) pairs."""
    r = Reader(data, "Nikon event data")
    count = r.u16()
    if count > r.remaining // 6:
        raise PTPProtocolError(f"Nikon event data lists {count} events but holds {r.remaining // 6}")
    return [(r.u16(), r.u32()) for _ in range(count)]


def pack_nikon_events(events: Sequence[tuple[int, int]]) -> bytes:
    return struct.pack("<H", len(events)) + b"".join(struct.pack("<HI", c, p) for c, p in events)
