"""The shared virtual CAN bus's wire format: one CAN frame per Unix-socket datagram.

A datagram (SOCK_SEQPACKET, so the kernel keeps frame boundaries and order) is a
14-byte header and the payload::

    timestamp f64 [s, the sender's time.time()] | arbitration id u32 | dlc u8 | flags u8 | data

little-endian; ``flags`` has one bit per python-can ``Message`` attribute
(:data:`EXTENDED`, :data:`REMOTE`, :data:`ERROR`, :data:`FD`, :data:`BRS`,
:data:`ESI`). The payload is the frame's data bytes: 0..8 for classic CAN (dlc =
its length, or up to 8 for a remote frame, which carries none), up to 64 for CAN FD.
Pure: bytes in, values out; a malformed datagram raises :class:`BusCodecError`.
Both ends use it: the hub (drivers/unix_bus.py) and every python-can client.
"""

from __future__ import annotations

import struct

from rt_ctrl.errors import DriverIOError

HEADER = struct.Struct("<dIBB")
EXTENDED, REMOTE, ERROR, FD, BRS, ESI = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20
_KNOWN = EXTENDED | REMOTE | ERROR | FD | BRS | ESI
MAX_DATAGRAM = HEADER.size + 64
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


class BusCodecError(DriverIOError):
    """A datagram that is not a frame of this format."""


def encode(timestamp: float, arbitration_id: int, dlc: int, flags: int, data: bytes) -> bytes:
    """One datagram; raises BusCodecError for a frame CAN cannot carry."""
    if not 0 <= arbitration_id < (1 << 29 if flags & EXTENDED else 1 << 11):
        raise BusCodecError(f"arbitration id 0x{arbitration_id:X} out of range")
    n = len(data)
    if flags & FD:
        if n not in _FD_LENGTHS:
            raise BusCodecError(f"a CAN FD frame cannot carry {n} bytes")
    elif n > 8 or (not flags & REMOTE and dlc != n) or dlc > 8:
        raise BusCodecError(f"dlc {dlc} with {n} data bytes")
    return HEADER.pack(timestamp, arbitration_id, dlc, flags & _KNOWN) + bytes(data)


def decode(datagram: bytes) -> tuple[float, int, int, int, bytes]:
    """(timestamp, arbitration id, dlc, flags, data) of one datagram."""
    if len(datagram) < HEADER.size or len(datagram) > MAX_DATAGRAM:
        raise BusCodecError(f"datagram of {len(datagram)} bytes")
    ts, arb, dlc, flags = HEADER.unpack_from(datagram)
    data = datagram[HEADER.size :]
    if flags & ~_KNOWN:
        raise BusCodecError(f"unknown flags 0x{flags:02X}")
    if ts != ts:
        raise BusCodecError("timestamp is NaN")
    encode(ts, arb, dlc, flags, data)  # the same checks as the sender's
    return ts, arb, dlc, flags, data
