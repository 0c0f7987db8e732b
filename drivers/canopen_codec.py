"""The pure CANopen (CiA 301) codec: frames as ``(arbitration_id, data: bytes)``.

No I/O and no state: every function maps values to the bytes on the wire or
back. Decoders check the identifier range, the DLC, the command specifier and
every field's range, and raise :class:`CodecError` (a
:class:`~rt_ctrl.errors.DriverIOError`) naming the bad field; they never assert.
All multi-byte fields are little-endian, as CiA 301 requires. The byte-exact
description is docs/protocol.md.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Final

from rt_ctrl.errors import CodecError as CodecError  # (defined there: rt_ctrl.errors)

Frame = tuple[int, bytes]

# ----------------------------------------------------------------- COB-IDs (predefined set)
COB_NMT: Final = 0x000
COB_SYNC: Final = 0x080
FC_EMCY: Final = 0x080  #: + node id
FC_TPDO1: Final = 0x180
FC_RPDO1: Final = 0x200
FC_TPDO2: Final = 0x280
FC_SDO_TX: Final = 0x580  #: server -> client (response)
FC_SDO_RX: Final = 0x600  #: client -> server (request)
FC_HEARTBEAT: Final = 0x700

COB_ID_INVALID: Final = 0x80000000  #: bit 31 of a PDO/EMCY COB-ID entry: not valid
COB_ID_MASK_11BIT: Final = 0x7FF


def _check_node(node_id: int) -> None:
    if not 1 <= node_id <= 127:
        raise CodecError("node_id", f"expected 1..127, got {node_id!r}")


def check_dlc(data: bytes | bytearray, allowed: tuple[int, ...], what: str) -> None:
    if len(data) not in allowed:
        want = "/".join(str(n) for n in allowed)
        raise CodecError("dlc", f"{what}: expected DLC {want}, got {len(data)}")


# ----------------------------------------------------------------- NMT


class NmtCommand(enum.IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """The NMT state as a heartbeat reports it."""

    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def make_nmt(command: NmtCommand | int, node_id: int = 0) -> Frame:
    """NMT module control: COB-ID 0x000, [command, node id] (node 0 = all nodes)."""
    if not 0 <= node_id <= 127:
        raise CodecError("node_id", f"expected 0..127, got {node_id!r}")
    return COB_NMT, bytes((int(NmtCommand(command)), node_id))


def decode_nmt(data: bytes | bytearray) -> tuple[NmtCommand, int]:
    """(command, target node id) of an NMT frame."""
    check_dlc(data, (2,), "NMT")
    try:
        cmd = NmtCommand(data[0])
    except ValueError:
        raise CodecError("nmt_command", f"unknown NMT command 0x{data[0]:02X}") from None
    if data[1] > 127:
        raise CodecError("node_id", f"expected 0..127, got {data[1]}")
    return cmd, data[1]


# ----------------------------------------------------------------- SYNC, heartbeat, EMCY

SYNC_FRAME: Frame = (COB_SYNC, b"")


def make_sync(counter: int | None = None, cob_id: int = COB_SYNC) -> Frame:
    """SYNC: DLC 0, or DLC 1 with a counter 1..240 (CiA 301 0x1019)."""
    if counter is None:
        return cob_id, b""
    if not 1 <= counter <= 240:
        raise CodecError("sync_counter", f"expected 1..240, got {counter!r}")
    return cob_id, bytes((counter,))


def decode_sync(data: bytes | bytearray) -> int | None:
    """The SYNC counter, or None for a DLC-0 SYNC."""
    check_dlc(data, (0, 1), "SYNC")
    if not data:
        return None
    if not 1 <= data[0] <= 240:
        raise CodecError("sync_counter", f"expected 1..240, got {data[0]}")
    return data[0]


def make_heartbeat(node_id: int, state: NmtState | int) -> Frame:
    """Heartbeat: COB-ID 0x700 + node, one byte: the NMT state."""
    _check_node(node_id)
    return FC_HEARTBEAT + node_id, bytes((int(NmtState(state)),))


def decode_heartbeat(data: bytes | bytearray) -> NmtState:
    check_dlc(data, (1,), "heartbeat")
    try:
        return NmtState(data[0] & 0x7F)  # bit 7 is the node-guarding toggle
    except ValueError:
        raise CodecError("nmt_state", f"unknown NMT state 0x{data[0]:02X}") from None


_EMCY: Final = struct.Struct("<HB5s")


@dataclass(frozen=True, slots=True)
class Emergency:
    """An EMCY: error code (CiA 301/402 table; 0x0000 = error reset), error register 0x1001."""

    error_code: int
    error_register: int
    vendor: bytes = b"\x00" * 5


def make_emcy(node_id: int, emcy: Emergency) -> Frame:
    """EMCY: COB-ID 0x080 + node, [code lo, code hi, error register, 5 vendor bytes]."""
    _check_node(node_id)
    if not 0 <= emcy.error_code <= 0xFFFF or not 0 <= emcy.error_register <= 0xFF:
        raise CodecError("emcy", f"field out of range in {emcy!r}")
    if len(emcy.vendor) != 5:
        raise CodecError("emcy_vendor", f"expected 5 bytes, got {len(emcy.vendor)}")
    return FC_EMCY + node_id, _EMCY.pack(emcy.error_code, emcy.error_register, emcy.vendor)


def decode_emcy(data: bytes | bytearray) -> Emergency:
    check_dlc(data, (8,), "EMCY")
    code, reg, vendor = _EMCY.unpack(data)
    return Emergency(code, reg, vendor)


EMCY_ERROR_RESET: Final = 0x0000
EMCY_HEARTBEAT_LOST: Final = 0x8130  #: life guard / heartbeat error
EMCY_RPDO_TIMEOUT: Final = 0x8250  #: RPDO timeout
EMCY_GENERIC: Final = 0x1000
ERROR_REGISTER_GENERIC: Final = 0x01
ERROR_REGISTER_COMMUNICATION: Final = 0x10

# ----------------------------------------------------------------- PDO


@dataclass(frozen=True, slots=True)
class PdoEntry:
    """One mapped object: index, subindex, length in bits (8/16/32), signed or not."""

    index: int
    subindex: int
    bits: int
    signed: bool

    @property
    def mapping_value(self) -> int:
        """The UINT32 a mapping parameter (0x16xx/0x1Axx) holds for this entry."""
        return (self.index << 16) | (self.subindex << 8) | self.bits


_FMT = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h"}
_FMT |= {(32, False): "I", (32, True): "i"}


class PdoLayout:
    """A PDO mapping table compiled to one precompiled :class:`struct.Struct`.

    ``pack(*values)`` and ``unpack(data)`` follow the mapping order; unpack
    checks the DLC. Values out of their type's range raise :class:`CodecError`.
    """

    __slots__ = ("entries", "length", "struct")

    def __init__(self, entries: tuple[PdoEntry, ...]) -> None:
        fmt = "<"
        for e in entries:
            key = (e.bits, e.signed)
            if key not in _FMT:
                raise CodecError("pdo_mapping", f"unsupported length {e.bits} bits in {e!r}")
            fmt += _FMT[key]
        self.entries = entries
        self.struct = struct.Struct(fmt)
        if self.struct.size > 8:
            raise CodecError("pdo_mapping", f"{self.struct.size} bytes exceed a CAN frame")
        self.length = self.struct.size

    @classmethod
    def from_mapping_values(
        cls, values: list[int] | tuple[int, ...], signed: dict[int, bool]
    ) -> PdoLayout:
        """From 0x16xx/0x1Axx UINT32 entries; ``signed`` says which indices are signed."""
        entries = []
        for v in values:
            index, sub, bits = v >> 16, (v >> 8) & 0xFF, v & 0xFF
            entries.append(PdoEntry(index, sub, bits, signed.get(index, False)))
        return cls(tuple(entries))

    def pack(self, *values: int) -> bytes:
        try:
            return self.struct.pack(*values)
        except struct.error as exc:
            raise CodecError("pdo_value", str(exc)) from None

    def unpack(self, data: bytes | bytearray) -> tuple[int, ...]:
        if len(data) != self.length:
            raise CodecError("dlc", f"PDO: expected DLC {self.length}, got {len(data)}")
        return self.struct.unpack(data)


#: The drive's RPDO1: controlword 0x6040 (UINT16), target torque 0x6071 (INT16).
RPDO1_LAYOUT = PdoLayout((PdoEntry(0x6040, 0, 16, False), PdoEntry(0x6071, 0, 16, True)))
#: The drive's TPDO1: statusword 0x6041 (UINT16), position actual 0x6064 (INT32),
#: torque actual 0x6077 (INT16).
TPDO1_LAYOUT = PdoLayout(
    (PdoEntry(0x6041, 0, 16, False), PdoEntry(0x6064, 0, 32, True), PdoEntry(0x6077, 0, 16, True))
)
#: The drive's TPDO2, the supervision PDO: modes of operation display 0x6061 (INT8),
#: max torque 0x6072 (UINT16). Sent on every SYNC, like TPDO1.
TPDO2_LAYOUT = PdoLayout((PdoEntry(0x6061, 0, 8, True), PdoEntry(0x6072, 0, 16, False)))
#: The SYNC counter's overflow value written to 0x1019 when the cycle counter is on: the
#: SYNC carries 1..240, and so does every TPDO that answers it (a replay or a frame
#: one or more periods late carries another).
SYNC_COUNTER_MAX: Final = 240


def tagged_layouts(counter_index: int) -> tuple[PdoLayout, PdoLayout]:
    """TPDO1 and TPDO2 with the drive's cycle counter object ``counter_index`` (UINT8,
    the counter of the SYNC the TPDO answers) mapped into both:

    * TPDO1: statusword 0x6041 (UINT16), position actual 0x6064 (INT32), the counter;
    * TPDO2: 0x6061 (INT8), 0x6072 (UINT16), torque actual 0x6077 (INT16), the counter.

    Torque actual moves to TPDO2: TPDO1 has no room for it beside the counter."""
    ctr = PdoEntry(counter_index, 0, 8, False)
    t1 = PdoLayout((PdoEntry(0x6041, 0, 16, False), PdoEntry(0x6064, 0, 32, True), ctr))
    t2 = PdoLayout(
        (PdoEntry(0x6061, 0, 8, True), PdoEntry(0x6072, 0, 16, False),
         PdoEntry(0x6077, 0, 16, True), ctr)
    )  # fmt: skip
    return t1, t2


_TAGGED1: Final = struct.Struct("<HiB")
_TAGGED2: Final = struct.Struct("<bHhB")
# Final: compiled, each is a C static, not a lookup in the module's dict per frame
_TAGGED1_PACK: Final = _TAGGED1.pack
_TAGGED1_UNPACK: Final = _TAGGED1.unpack
_TAGGED2_PACK: Final = _TAGGED2.pack
_TAGGED2_UNPACK: Final = _TAGGED2.unpack
_RPDO1: Final = RPDO1_LAYOUT.struct
_TPDO1: Final = TPDO1_LAYOUT.struct
_TPDO2: Final = TPDO2_LAYOUT.struct
_RPDO1_PACK: Final = _RPDO1.pack
_TPDO1_PACK: Final = _TPDO1.pack
_RPDO1_UNPACK: Final = _RPDO1.unpack
_TPDO1_UNPACK: Final = _TPDO1.unpack
_TPDO2_UNPACK: Final = _TPDO2.unpack
_TPDO2_PACK: Final = _TPDO2.pack


def encode_rpdo(controlword: int, target_torque: int) -> bytes:
    """The 4 data bytes of RPDO1: [cw UINT16, target torque INT16 per mille]."""
    try:
        return _RPDO1_PACK(controlword, target_torque)
    except struct.error as exc:
        raise CodecError("rpdo", str(exc)) from None


def make_rpdo(node_id: int, controlword: int, target_torque: int) -> Frame:
    """RPDO1 (controller -> drive), COB-ID 0x200 + node: [cw UINT16, torque INT16]."""
    return FC_RPDO1 + node_id, encode_rpdo(controlword, target_torque)


def decode_rpdo(data: bytes | bytearray) -> tuple[int, int]:
    """(controlword, target torque per mille) of RPDO1."""
    if len(data) != 4:
        raise CodecError("dlc", f"RPDO1: expected DLC 4, got {len(data)}")
    return _RPDO1_UNPACK(data)


def encode_tpdo(statusword: int, position: int, torque_actual: int) -> bytes:
    """The 8 data bytes of TPDO1: [sw UINT16, position INT32, torque actual INT16]."""
    try:
        return _TPDO1_PACK(statusword, position, torque_actual)
    except struct.error as exc:
        raise CodecError("tpdo", str(exc)) from None


def make_tpdo(node_id: int, statusword: int, position: int, torque_actual: int) -> Frame:
    """TPDO1 (drive -> controller), COB-ID 0x180 + node: [sw UINT16, pos INT32, torque INT16]."""
    return FC_TPDO1 + node_id, encode_tpdo(statusword, position, torque_actual)


def decode_tpdo(data: bytes | bytearray) -> tuple[int, int, int]:
    """(statusword, position actual [counts], torque actual per mille) of TPDO1."""
    if len(data) != 8:
        raise CodecError("dlc", f"TPDO1: expected DLC 8, got {len(data)}")
    return _TPDO1_UNPACK(data)


def encode_tpdo_tagged(statusword: int, position: int, counter: int) -> bytes:
    """The 7 data bytes of a tagged TPDO1: [sw UINT16, position INT32, SYNC counter UINT8]."""
    try:
        return _TAGGED1_PACK(statusword, position, counter)
    except struct.error as exc:
        raise CodecError("tpdo", str(exc)) from None


def decode_tpdo_tagged(data: bytes | bytearray) -> tuple[int, int, int]:
    """(statusword, position actual [counts], SYNC counter) of a tagged TPDO1."""
    if len(data) != 7:
        raise CodecError("dlc", f"TPDO1 with a cycle counter: expected DLC 7, got {len(data)}")
    return _TAGGED1_UNPACK(data)


def encode_tpdo2_tagged(mode_display: int, max_torque: int, torque: int, counter: int) -> bytes:
    """The 6 data bytes of a tagged TPDO2: [0x6061 INT8, 0x6072 UINT16, 0x6077 INT16, counter]."""
    try:
        return _TAGGED2_PACK(mode_display, max_torque, torque, counter)
    except struct.error as exc:
        raise CodecError("tpdo2", str(exc)) from None


def decode_tpdo2_tagged(data: bytes | bytearray) -> tuple[int, int, int, int]:
    """(0x6061, 0x6072 per mille, torque actual per mille, SYNC counter) of a tagged TPDO2."""
    if len(data) != 6:
        raise CodecError("dlc", f"TPDO2 with a cycle counter: expected DLC 6, got {len(data)}")
    return _TAGGED2_UNPACK(data)


def encode_tpdo2(mode_display: int, max_torque: int) -> bytes:
    """The 3 data bytes of TPDO2: [0x6061 INT8, 0x6072 UINT16 per mille]."""
    try:
        return _TPDO2_PACK(mode_display, max_torque)
    except struct.error as exc:
        raise CodecError("tpdo2", str(exc)) from None


def decode_tpdo2(data: bytes | bytearray) -> tuple[int, int]:
    """(modes of operation display 0x6061, max torque 0x6072 per mille) of TPDO2."""
    if len(data) != 3:
        raise CodecError("dlc", f"TPDO2: expected DLC 3, got {len(data)}")
    return _TPDO2_UNPACK(data)
