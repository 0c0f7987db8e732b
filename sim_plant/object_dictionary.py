"""A CANopen object dictionary loaded from a CiA 306 EDS file (parsed with configparser).

Only what the virtual drive needs: VAR, ARRAY and RECORD objects of the CiA 301
basic data types and VISIBLE_STRING, access types (ro, wo, rw, rwr, rww,
const), default values with ``$NODEID`` arithmetic, and typed reads and writes
as bytes (for the SDO server) that fail with the SDO abort code to answer.
"""

from __future__ import annotations

import configparser
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from rt_ctrl.drivers.canopen_codec import CodecError
from rt_ctrl.drivers.sdo_codec import (
    DATA_TYPES,
    DT_OCTET_STRING,
    DT_VISIBLE_STRING,
    SdoAbort,
    decode_value,
    encode_value,
)
from rt_ctrl.errors import OdAccessError as OdAccessError  # (defined there: rt_ctrl.errors)

OBJ_VAR, OBJ_ARRAY, OBJ_RECORD = 0x7, 0x8, 0x9
_READABLE: Final = frozenset({"ro", "rw", "rwr", "rww", "const"})
_WRITABLE: Final = frozenset({"wo", "rw", "rwr", "rww"})
_SIGNED: Final = frozenset({0x0002, 0x0003, 0x0004})
_SECTION = re.compile(r"^([0-9A-Fa-f]{4})(?:sub([0-9A-Fa-f]{1,2}))?$")


@dataclass(frozen=True, slots=True)
class OdEntry:
    """One sub-object: where it is, what type, how it may be accessed."""

    index: int
    subindex: int
    name: str
    data_type: int
    access: str
    default: int | str
    pdo_mappable: bool

    @property
    def signed(self) -> bool:
        return self.data_type in _SIGNED

    @property
    def bits(self) -> int:
        return 8 * DATA_TYPES[self.data_type][1] if self.data_type in DATA_TYPES else 0


def _parse_default(text: str, data_type: int, node_id: int) -> int | str:
    text = text.strip()
    if data_type in (DT_VISIBLE_STRING, DT_OCTET_STRING):
        return text
    if not text:
        return 0
    expr = text.upper().replace("$NODEID", str(node_id))
    total = 0
    for term in expr.split("+"):
        total += int(term.strip(), 0)
    return total


class ObjectDictionary:
    """Entries by (index, subindex) and their current values (defaults at load)."""

    def __init__(self, entries: dict[tuple[int, int], OdEntry], name: str = "") -> None:
        self.entries = entries
        self.name = name
        self.values: dict[tuple[int, int], int | str | bytes] = {
            k: e.default for k, e in entries.items()
        }
        self.indices = frozenset(i for i, _ in entries)

    @classmethod
    def from_eds(cls, path: str | Path, node_id: int) -> ObjectDictionary:
        """Load an EDS file; ``$NODEID`` in default values becomes ``node_id``."""
        eds = configparser.RawConfigParser(inline_comment_prefixes=(";",))
        eds.optionxform = str  # type: ignore[assignment,method-assign]
        with open(path, encoding="ascii") as fh:
            eds.read_file(fh)
        entries: dict[tuple[int, int], OdEntry] = {}
        for section in eds.sections():
            m = _SECTION.match(section)
            if m is None:
                continue
            index = int(m.group(1), 16)
            sec = eds[section]
            if m.group(2) is None:
                otype = int(sec.get("ObjectType", "0x7"), 0)
                if otype in (OBJ_ARRAY, OBJ_RECORD):
                    continue  # the subN sections carry the values
                sub = 0
            else:
                sub = int(m.group(2), 16)
            dt = int(sec["DataType"], 0)
            if dt not in DATA_TYPES and dt not in (DT_VISIBLE_STRING, DT_OCTET_STRING):
                raise ValueError(f"{path}: [{section}] unsupported DataType 0x{dt:04X}")
            entries[(index, sub)] = OdEntry(
                index,
                sub,
                sec.get("ParameterName", ""),
                dt,
                sec.get("AccessType", "rw").strip().lower(),
                _parse_default(sec.get("DefaultValue", ""), dt, node_id),
                sec.get("PDOMapping", "0").strip() in ("1", "0x1"),
            )
        name = eds.get("DeviceInfo", "ProductName", fallback="")
        return cls(entries, name)

    # ------------------------------------------------------------------ typed access

    def entry(self, index: int, sub: int) -> OdEntry:
        e = self.entries.get((index, sub))
        if e is None:
            code = SdoAbort.NO_SUBINDEX if index in self.indices else SdoAbort.NO_OBJECT
            raise OdAccessError(f"no object 0x{index:04X} sub {sub}", code=code)
        return e

    def __getitem__(self, key: tuple[int, int]) -> int | str | bytes:
        return self.values[key]

    def __setitem__(self, key: tuple[int, int], value: int | str | bytes) -> None:
        """Set a value locally (the device itself; no access check)."""
        if key not in self.entries:
            raise KeyError(key)
        self.values[key] = value

    def read_bytes(self, index: int, sub: int) -> bytes:
        """The value as SDO upload bytes; unreadable or missing raises OdAccessError."""
        e = self.entry(index, sub)
        if e.access not in _READABLE:
            raise OdAccessError(f"0x{index:04X} sub {sub} is write-only", SdoAbort.WRITE_ONLY)
        return encode_value(e.data_type, self.values[(index, sub)])

    def decode_write(self, index: int, sub: int, data: bytes) -> int | str | bytes:
        """Check an SDO download (access, length, range) and return the decoded value."""
        e = self.entry(index, sub)
        if e.access not in _WRITABLE:
            raise OdAccessError(f"0x{index:04X} sub {sub} is read-only", SdoAbort.READ_ONLY)
        if e.data_type in DATA_TYPES:
            n = DATA_TYPES[e.data_type][1]
            if len(data) != n:
                code = SdoAbort.LENGTH_TOO_HIGH if len(data) > n else SdoAbort.LENGTH_TOO_LOW
                raise OdAccessError(f"0x{index:04X} sub {sub} takes {n} bytes", code)
        try:
            return decode_value(e.data_type, data)
        except CodecError as exc:
            raise OdAccessError(str(exc), SdoAbort.LENGTH_MISMATCH) from None
