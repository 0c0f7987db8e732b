"""The SLCAN (Lawicel) ASCII protocol, adapter side, as python-can's ``slcan`` interface speaks it.

Lines end in CR (0x0D). What python-can's ``slcanBus`` sends (4.x): ``C``
(close), ``Sn`` (bitrate code, S8 = 1 Mbit/s), an empty line (no CAN FD data
rate), ``O`` (open), ``L`` (listen only), ``V`` (version), and frames
``tIIILDD..`` (11-bit id, 3 hex digits; DLC 1 digit; 2 hex digits a byte),
``TIIIIIIIILDD..`` (29-bit), ``rIIIL`` / ``RIIIIIIIIL`` (remote). An adapter
answers a command with CR (ok) or BEL (0x07, error) and sends received frames
in the same ``t``/``T`` format. Pure: bytes in, values out; malformed lines
raise :class:`SlcanError` (a DriverIOError).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from rt_ctrl.errors import DriverIOError

CR = b"\r"
BEL = b"\x07"
#: Bitrate command code -> bit/s (python-can's table).
BITRATES = {
    "S0": 10000,
    "S1": 20000,
    "S2": 50000,
    "S3": 100000,
    "S4": 125000,
    "S5": 250000,
    "S6": 500000,
    "S7": 750000,
    "S8": 1000000,
    "S9": 83300,
}
_HEX = frozenset(b"0123456789ABCDEFabcdef")


class SlcanError(DriverIOError):
    """A malformed SLCAN line; ``field`` names the bad part."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"slcan {field}: {message}")


@dataclass(frozen=True, slots=True)
class SlcanLine:
    """One decoded line: a frame (kind 'frame') or a command (its letter, with ``arg``)."""

    kind: str
    arbitration_id: int = 0
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int = 0
    arg: str = ""


def encode_frame(arbitration_id: int, data: bytes, extended: bool = False) -> bytes:
    """A data frame as the adapter sends it: ``t1818...\\r``."""
    n = len(data)
    if n > 8:
        raise SlcanError("dlc", f"classic CAN carries 0..8 bytes, got {n}")
    if extended:
        if not 0 <= arbitration_id < 1 << 29:
            raise SlcanError("id", f"not a 29-bit identifier: {arbitration_id!r}")
        head = b"T%08X%d" % (arbitration_id, n)
    else:
        if not 0 <= arbitration_id <= 0x7FF:
            raise SlcanError("id", f"not an 11-bit identifier: {arbitration_id!r}")
        head = b"t%03X%d" % (arbitration_id, n)
    return head + data.hex().upper().encode("ascii") + CR


def _hex(field: str, text: bytes) -> int:
    if not text or any(c not in _HEX for c in text):
        raise SlcanError(field, f"expected hex digits, got {text!r}")
    return int(text, 16)


#: A well-formed standard data frame line: the common case, parsed by one match.
_STD_FRAME = re.compile(rb"t([0-7][0-9A-Fa-f]{2})([0-8])((?:[0-9A-Fa-f]{2}){0,8})")


def decode_line(line: bytes) -> SlcanLine:
    """One line without its CR: a frame or a command."""
    m = _STD_FRAME.fullmatch(line)
    if m is not None:
        dlc = int(m.group(2))
        body = m.group(3)
        if len(body) == 2 * dlc:
            return SlcanLine("frame", int(m.group(1), 16), bytes.fromhex(body.decode()), dlc=dlc)
    return decode_line_checked(line)


def decode_line_checked(line: bytes) -> SlcanLine:
    """decode_line without the fast path: every field checked in turn, errors named.
    (decode_line takes this way for everything but a well-formed standard frame.)"""
    if not line:
        return SlcanLine("empty")
    c = line[:1]
    if c in (b"t", b"T", b"r", b"R"):
        ext = c in (b"T", b"R")
        idlen = 8 if ext else 3
        if len(line) < 1 + idlen + 1:
            raise SlcanError("length", f"frame line too short: {line!r}")
        arb = _hex("id", line[1 : 1 + idlen])
        if not ext and arb > 0x7FF:
            raise SlcanError("id", f"11-bit identifier out of range: 0x{arb:X}")
        if ext and arb >= 1 << 29:
            raise SlcanError("id", f"29-bit identifier out of range: 0x{arb:X}")
        dlc_c = line[1 + idlen : 2 + idlen]
        if dlc_c not in (b"0", b"1", b"2", b"3", b"4", b"5", b"6", b"7", b"8"):
            raise SlcanError("dlc", f"expected 0..8, got {dlc_c!r}")
        dlc = int(dlc_c)
        body = line[2 + idlen :]
        if c in (b"r", b"R"):
            if body:
                raise SlcanError("length", f"remote frame carries no data: {line!r}")
            return SlcanLine("frame", arb, b"", ext, True, dlc)
        if len(body) != 2 * dlc:
            raise SlcanError("length", f"DLC {dlc} needs {2 * dlc} hex digits, got {len(body)}")
        if any(ch not in _HEX for ch in body):
            raise SlcanError("data", f"expected hex digits, got {body!r}")
        return SlcanLine("frame", arb, bytes.fromhex(body.decode("ascii")), ext, False, dlc)
    text = line.decode("ascii", errors="replace")
    if text in BITRATES:
        return SlcanLine("bitrate", arg=text)
    if c in (b"O", b"C", b"L", b"V", b"N", b"F") and len(line) == 1:
        return SlcanLine(text)
    if c in (b"s", b"Y", b"Z", b"M", b"m", b"W", b"X", b"Q", b"U"):
        return SlcanLine(text[0], arg=text[1:])
    raise SlcanError("command", f"unknown command {line!r}")


class LineSplitter:
    """Splits a byte stream into CR-terminated lines (BEL also ends one, as an error)."""

    __slots__ = ("_buf", "max_line")

    def __init__(self, max_line: int = 64) -> None:
        self._buf = bytearray()
        self.max_line = max_line

    def feed(self, data: bytes) -> list[bytes]:
        buf = self._buf
        buf += data
        out: list[bytes] = []
        while True:
            i = buf.find(b"\r")
            if i < 0:
                if len(buf) > self.max_line:
                    buf.clear()  # garbage without a terminator: resynchronise
                return out
            out.append(bytes(buf[:i]))
            del buf[: i + 1]
