"""The pure CANopen (CiA 301) SDO codec: the expedited and segmented transfers'
frames, the abort codes, and the typed values an SDO carries.

No I/O and no state, as :mod:`~rt_ctrl.drivers.canopen_codec` (whose COB-IDs,
:class:`~rt_ctrl.drivers.canopen_codec.CodecError` and DLC check it uses):
requests and responses map to the eight data bytes of one frame and back; the
decoders check the command specifier and every field and raise ``CodecError``
naming the bad field. Imported by both ends: the driver's SDO client and the
virtual drive's SDO server. The byte-exact description is docs/protocol.md.
"""

from __future__ import annotations

import enum
import struct
from typing import Final

from rt_ctrl.drivers.canopen_codec import CodecError, check_dlc


class SdoAbort(enum.IntEnum):
    """SDO abort codes (CiA 301 table 22) used here."""

    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    INVALID_COMMAND = 0x05040001
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    PDO_MAPPING = 0x06040041
    PDO_LENGTH = 0x06040042
    LENGTH_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    VALUE_RANGE = 0x06090030
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    GENERAL = 0x08000000
    DEVICE_STATE = 0x08000022


class SdoKind(enum.Enum):
    """Which SDO frame: initiate/segment, download/upload, or abort."""

    INITIATE_DOWNLOAD = "initiate_download"
    DOWNLOAD_SEGMENT = "download_segment"
    INITIATE_UPLOAD = "initiate_upload"
    UPLOAD_SEGMENT = "upload_segment"
    ABORT = "abort"
    BLOCK = "block"  #: block transfer (ccs 5/6): not supported here


class SdoFrame:
    """One decoded SDO frame (request or response, by the decoder called).

    ``data`` is the payload (expedited data or a segment's bytes); ``size`` the
    indicated total size of a segmented transfer (None if not indicated);
    ``toggle`` and ``last`` for segments; ``abort_code`` for an abort. Read-only (``Final``
    fields, which mypy enforces). A plain class with slots rather than a named tuple or a
    frozen dataclass: the stack decodes an SDO frame every other tick, and this is the
    cheapest of the three to build, interpreted (160 ns against the named tuple's 230)
    and compiled (a native class, no Python ``__new__``).
    """

    __slots__ = (
        "abort_code",
        "data",
        "expedited",
        "index",
        "kind",
        "last",
        "size",
        "subindex",
        "toggle",
    )  # fmt: skip

    def __init__(
        self,
        kind: SdoKind,
        index: int = 0,
        subindex: int = 0,
        data: bytes = b"",
        size: int | None = None,
        expedited: bool = False,
        toggle: int = 0,
        last: bool = False,
        abort_code: int = 0,
    ) -> None:
        self.kind: Final = kind
        self.index: Final = index
        self.subindex: Final = subindex
        self.data: Final = data
        self.size: Final = size
        self.expedited: Final = expedited
        self.toggle: Final = toggle
        self.last: Final = last
        self.abort_code: Final = abort_code

    def __repr__(self) -> str:
        names = ("kind", "index", "subindex", "data", "size", "expedited", "toggle", "last")
        fields = ", ".join(f"{n}={getattr(self, n)!r}" for n in (*names, "abort_code"))
        return f"SdoFrame({fields})"


# the kinds as module names for the decoders (an enum member read through its class is a
# descriptor call in Python 3.11; the stack decodes an SDO frame every other tick)
_INITIATE_DOWNLOAD: Final = SdoKind.INITIATE_DOWNLOAD
_DOWNLOAD_SEGMENT: Final = SdoKind.DOWNLOAD_SEGMENT
_INITIATE_UPLOAD: Final = SdoKind.INITIATE_UPLOAD
_UPLOAD_SEGMENT: Final = SdoKind.UPLOAD_SEGMENT
_ABORT: Final = SdoKind.ABORT
_BLOCK: Final = SdoKind.BLOCK


_MUX: Final = struct.Struct("<BHB")
_MUX_U32: Final = struct.Struct("<BHBI")


def _mux(cs: int, index: int, sub: int, tail: bytes = b"\x00\x00\x00\x00") -> bytes:
    if not 0 <= index <= 0xFFFF or not 0 <= sub <= 0xFF:
        raise CodecError("multiplexer", f"index 0x{index:X} sub {sub} out of range")
    return _MUX.pack(cs, index, sub) + tail


def _initiate(base: int, index: int, sub: int, data: bytes, size: int | None) -> bytes:
    if len(data) <= 4 and size is None:
        if not data:
            raise CodecError("data", "an expedited transfer carries 1..4 bytes")
        n = 4 - len(data)
        return _mux(base | (n << 2) | 0x03, index, sub, data + b"\x00" * n)
    total = len(data) if size is None else size
    return _mux(base | 0x01, index, sub, struct.pack("<I", total))


def _segment(cs: int, toggle: int, chunk: bytes, last: bool) -> bytes:
    if not 0 <= len(chunk) <= 7:
        raise CodecError("data", f"a segment carries 0..7 bytes, got {len(chunk)}")
    n = 7 - len(chunk)
    return bytes((cs | ((toggle & 1) << 4) | (n << 1) | int(last),)) + chunk + b"\x00" * n


# client -> server
def sdo_initiate_download(index: int, sub: int, data: bytes) -> bytes:
    """Expedited (1..4 bytes) or, for longer data, the initiate of a segmented download."""
    return _initiate(0x20, index, sub, data, None if len(data) <= 4 else len(data))


def sdo_download_segment(toggle: int, chunk: bytes, last: bool) -> bytes:
    return _segment(0x00, toggle, chunk, last)


def sdo_initiate_upload(index: int, sub: int) -> bytes:
    return _mux(0x40, index, sub)


def sdo_upload_segment_request(toggle: int) -> bytes:
    return bytes((0x60 | ((toggle & 1) << 4),)) + b"\x00" * 7


def sdo_abort(index: int, sub: int, code: int) -> bytes:
    """Abort (either direction): [0x80, index, sub, code UINT32]."""
    if not 0 <= code <= 0xFFFFFFFF:
        raise CodecError("abort_code", f"out of UINT32: {code!r}")
    return _mux(0x80, index, sub, struct.pack("<I", code))


# server -> client
def sdo_download_response(index: int, sub: int) -> bytes:
    return _mux(0x60, index, sub)


def sdo_download_segment_response(toggle: int) -> bytes:
    return bytes((0x20 | ((toggle & 1) << 4),)) + b"\x00" * 7


def sdo_upload_response(index: int, sub: int, data: bytes) -> bytes:
    """Expedited upload response for 1..4 bytes, else the initiate with the size."""
    return _initiate(0x40, index, sub, data, None if len(data) <= 4 else len(data))


def sdo_upload_segment(toggle: int, chunk: bytes, last: bool) -> bytes:
    return _segment(0x00, toggle, chunk, last)


def _decode_initiate(kind: SdoKind, data: bytes | bytearray) -> SdoFrame:
    b0 = data[0]
    _, index, sub = _MUX.unpack_from(data)
    e, s = bool(b0 & 0x02), bool(b0 & 0x01)
    if e:
        n = (b0 >> 2) & 0x03 if s else 0
        return SdoFrame(kind, index, sub, bytes(data[4 : 8 - n]), None, True)
    size = struct.unpack_from("<I", data, 4)[0] if s else None
    return SdoFrame(kind, index, sub, b"", size, False)


def _decode_segment(kind: SdoKind, data: bytes | bytearray) -> SdoFrame:
    b0 = data[0]
    n = (b0 >> 1) & 0x07
    return SdoFrame(kind, data=bytes(data[1 : 8 - n]), toggle=(b0 >> 4) & 1, last=bool(b0 & 1))


def _decode_abort(data: bytes | bytearray) -> SdoFrame:
    _, index, sub, code = _MUX_U32.unpack(data)
    return SdoFrame(_ABORT, index, sub, abort_code=code)


def decode_sdo_request(data: bytes | bytearray) -> SdoFrame:
    """A client -> server SDO frame (COB-ID 0x600 + node). DLC must be 8."""
    check_dlc(data, (8,), "SDO request")
    ccs = data[0] >> 5
    if ccs == 1:
        return _decode_initiate(_INITIATE_DOWNLOAD, data)
    if ccs == 0:
        return _decode_segment(_DOWNLOAD_SEGMENT, data)
    if ccs == 2:
        _, index, sub = _MUX.unpack_from(data)
        return SdoFrame(_INITIATE_UPLOAD, index, sub)
    if ccs == 3:
        return SdoFrame(_UPLOAD_SEGMENT, toggle=(data[0] >> 4) & 1)
    if ccs == 4:
        return _decode_abort(data)
    if ccs in (5, 6):
        _, index, sub = _MUX.unpack_from(data)
        return SdoFrame(_BLOCK, index, sub)
    raise CodecError("ccs", f"unknown client command specifier {ccs}", code=data[0])


def decode_sdo_response(data: bytes | bytearray) -> SdoFrame:
    """A server -> client SDO frame (COB-ID 0x580 + node). DLC must be 8."""
    check_dlc(data, (8,), "SDO response")
    scs = data[0] >> 5
    if scs == 2:
        return _decode_initiate(_INITIATE_UPLOAD, data)
    if scs == 0:
        return _decode_segment(_UPLOAD_SEGMENT, data)
    if scs == 3:
        _, index, sub = _MUX.unpack_from(data)
        return SdoFrame(_INITIATE_DOWNLOAD, index, sub)
    if scs == 1:
        return SdoFrame(_DOWNLOAD_SEGMENT, toggle=(data[0] >> 4) & 1)
    if scs == 4:
        return _decode_abort(data)
    raise CodecError("scs", f"unknown server command specifier {scs}", code=data[0])


# ----------------------------------------------------------------- typed values

#: CiA 301 data type codes (the object dictionary's DataType)
DT_BOOLEAN, DT_INTEGER8, DT_INTEGER16, DT_INTEGER32 = 0x0001, 0x0002, 0x0003, 0x0004
DT_UNSIGNED8, DT_UNSIGNED16, DT_UNSIGNED32 = 0x0005, 0x0006, 0x0007

#: CiA 301 data types used by the drive: code -> (struct format, length in bytes).
DATA_TYPES: dict[int, tuple[str, int]] = {
    DT_BOOLEAN: ("<B", 1),
    DT_INTEGER8: ("<b", 1),
    DT_INTEGER16: ("<h", 2),
    DT_INTEGER32: ("<i", 4),
    DT_UNSIGNED8: ("<B", 1),
    DT_UNSIGNED16: ("<H", 2),
    DT_UNSIGNED32: ("<I", 4),
}
DT_VISIBLE_STRING: Final = 0x0009
DT_OCTET_STRING: Final = 0x000A


def encode_value(data_type: int, value: int | bytes | str) -> bytes:
    """A value of a CiA 301 data type to its little-endian bytes."""
    if data_type == DT_VISIBLE_STRING:
        return value.encode("ascii") if isinstance(value, str) else bytes(value)
    if data_type == DT_OCTET_STRING:
        return bytes(value)  # type: ignore[arg-type]
    if data_type not in DATA_TYPES:
        raise CodecError("data_type", f"unsupported data type 0x{data_type:04X}")
    try:
        return struct.pack(DATA_TYPES[data_type][0], value)
    except struct.error as exc:
        raise CodecError("value", f"{value!r} out of range for type 0x{data_type:04X}") from exc


def decode_value(data_type: int, raw: bytes) -> int | bytes | str:
    """Bytes of a CiA 301 data type to the value; wrong length raises CodecError."""
    if data_type == DT_VISIBLE_STRING:
        return raw.decode("ascii", errors="replace")
    if data_type == DT_OCTET_STRING:
        return bytes(raw)
    if data_type not in DATA_TYPES:
        raise CodecError("data_type", f"unsupported data type 0x{data_type:04X}")
    fmt, n = DATA_TYPES[data_type]
    if len(raw) != n:
        raise CodecError(
            "length",
            f"type 0x{data_type:04X} needs {n} bytes, got {len(raw)}",
            code=SdoAbort.LENGTH_MISMATCH,
        )
    return struct.unpack(fmt, raw)[0]
