"""Pure codec of the serial absolute encoder protocol (see docs/protocol_encoder.md).

The controller sends one request byte; the encoder answers with one reply frame::

    offset  size    field
    0       1       echo of the request byte
    1       1       status: alarm bits 0-4, warning bits 5-6, bit 7 reserved (0)
    2       n       single-turn position, unsigned little-endian, n = ceil(bits / 8)
    2+n     2       multi-turn count, unsigned little-endian (two's complement turns)
    4+n     1       CRC-8 over bytes 0 .. 3+n

The request byte follows the style of industrial absolute encoders: bits 0-2 are
the sync pattern 0b010, bits 3-6 the 4-bit command id, bit 7 even parity over the
id, so that any single-bit error on the request line is detected.

CRC-8: polynomial x^8 + x^2 + x + 1 (0x07), init 0x00, no reflection, no final
xor (CRC-8/SMBUS). Check value: ``crc8(b"123456789") == 0xF4``.

No I/O here: the client (drivers.serial_encoder) and the virtual encoder
(sim_plant.virtual_encoder) both import this module, so the two ends cannot drift.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from rt_ctrl.errors import DriverIOError

# ---------------------------------------------------------------- request bytes

REQUEST_SYNC_MASK = 0x07  #: bits 0-2 of a request byte
REQUEST_SYNC = 0x02  #: their fixed pattern 0b010


def _request_byte(command_id: int) -> int:
    parity = bin(command_id).count("1") & 1
    return REQUEST_SYNC | (command_id << 3) | (parity << 7)


CMD_ID_POSITION = 0x0  #: read status, single-turn and multi-turn
CMD_ID_ALARM_CLEAR = 0x8  #: clear latched alarms, then reply as for a position request
CMD_ID_MULTI_TURN_RESET = 0xC  #: zero the multi-turn count, then reply as for a position request

REQUEST_POSITION = _request_byte(CMD_ID_POSITION)  #: 0x02
REQUEST_ALARM_CLEAR = _request_byte(CMD_ID_ALARM_CLEAR)  #: 0xC2
REQUEST_MULTI_TURN_RESET = _request_byte(CMD_ID_MULTI_TURN_RESET)  #: 0x62

REQUESTS: frozenset[int] = frozenset(
    {REQUEST_POSITION, REQUEST_ALARM_CLEAR, REQUEST_MULTI_TURN_RESET}
)  #: every request byte the encoder answers

# ---------------------------------------------------------------- status byte

ALARM_OVERSPEED = 0x01  #: speed exceeded the counting limit (position may be wrong)
ALARM_COUNTING = 0x02  #: single-turn counting error (optical/magnetic track fault)
ALARM_MULTI_TURN = 0x04  #: multi-turn counter error
ALARM_BATTERY = 0x08  #: backup supply lost: the multi-turn count is invalid
ALARM_OVERHEAT = 0x10  #: encoder over temperature
WARNING_BATTERY_LOW = 0x20  #: backup supply low; position still valid
WARNING_REQUEST_ERROR = 0x40  #: a malformed request byte arrived since the last reply
STATUS_RESERVED = 0x80  #: must be 0

ALARM_MASK = 0x1F  #: bits that make the position invalid: the client raises a fault
WARNING_MASK = 0x60  #: bits reported, position still valid

STATUS_NAMES: dict[int, str] = {
    ALARM_OVERSPEED: "overspeed",
    ALARM_COUNTING: "counting error",
    ALARM_MULTI_TURN: "multi-turn error",
    ALARM_BATTERY: "battery error",
    ALARM_OVERHEAT: "overheat",
    WARNING_BATTERY_LOW: "battery low",
    WARNING_REQUEST_ERROR: "request error",
}


def status_text(status: int) -> str:
    """Comma-separated names of the bits set in a status byte ("ok" if none)."""
    names = [name for bit, name in STATUS_NAMES.items() if status & bit]
    if status & STATUS_RESERVED:
        names.append("reserved bit 7")
    return ", ".join(names) or "ok"


# ---------------------------------------------------------------- CRC-8

CRC8_POLY = 0x07
CRC8_INIT = 0x00
CRC8_CHECK = 0xF4  #: crc8(b"123456789")


def _crc8_table() -> bytes:
    table = bytearray(256)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ CRC8_POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return bytes(table)


_CRC8_TABLE = _crc8_table()
_ONE_BYTE = tuple(bytes((i,)) for i in range(256))  # int -> its 1-byte bytes object


def crc8(data: bytes | bytearray) -> int:
    """CRC-8/SMBUS of data: poly 0x07, init 0x00, MSB first, no final xor."""
    crc = CRC8_INIT
    table = _CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


# ---------------------------------------------------------------- frame layout

SINGLE_TURN_BITS_MIN = 17
SINGLE_TURN_BITS_MAX = 32
MULTI_TURN_BITS = 16  #: width of the multi-turn field on the wire
MULTI_TURN_BYTES = 2


class ReplyLayout(NamedTuple):
    """Byte offsets of one reply frame for a given single-turn width."""

    single_turn_bytes: int
    multi_turn_offset: int
    crc_offset: int
    length: int


OFFSET_ECHO = 0
OFFSET_STATUS = 1
OFFSET_SINGLE_TURN = 2

_LAYOUTS: dict[int, ReplyLayout] = {}
for _bits in range(SINGLE_TURN_BITS_MIN, SINGLE_TURN_BITS_MAX + 1):
    _n = (_bits + 7) // 8
    _LAYOUTS[_bits] = ReplyLayout(
        _n, OFFSET_SINGLE_TURN + _n, OFFSET_SINGLE_TURN + _n + 2, OFFSET_SINGLE_TURN + _n + 3
    )
del _bits, _n


def layout(single_turn_bits: int) -> ReplyLayout:
    """The frame layout for single_turn_bits (17..32); ValueError outside that range."""
    try:
        return _LAYOUTS[single_turn_bits]
    except (KeyError, TypeError):
        raise ValueError(
            f"single_turn_bits must be an int in {SINGLE_TURN_BITS_MIN}..{SINGLE_TURN_BITS_MAX},"
            f" got {single_turn_bits!r}"
        ) from None


def check_geometry(counts_per_rev: int, single_turn_bits: int, multi_turn_bits: int) -> ReplyLayout:
    """The layout for an encoder of this geometry; ValueError if the fields cannot hold it."""
    lay = layout(single_turn_bits)
    if not 1 <= counts_per_rev <= (1 << single_turn_bits):
        raise ValueError(
            f"counts_per_rev {counts_per_rev} does not fit {single_turn_bits} single-turn bits"
        )
    if not 1 <= multi_turn_bits <= MULTI_TURN_BITS:
        raise ValueError(f"multi_turn_bits must be in 1..16, got {multi_turn_bits}")
    return lay


def reply_length(single_turn_bits: int = 17) -> int:
    """Length of a reply frame [bytes]: 8 for 17..24 bits, 9 for 25..32 bits."""
    return layout(single_turn_bits).length


# ---------------------------------------------------------------- errors and values


class EncoderCodecError(DriverIOError):
    """A malformed request or reply; ``field`` names what was wrong
    ("length", "crc", "command", "status", "single_turn", "multi_turn")."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        super().__init__(f"encoder frame: {field}: {message}")


@dataclass(frozen=True, slots=True)
class EncoderReply:
    """One decoded reply.

    ``status`` is the status byte (ALARM_* / WARNING_* bits); ``single_turn`` the
    unsigned position within the turn [counts]; ``multi_turn`` the unsigned 16-bit
    turn counter as on the wire (the client reads it as two's complement);
    ``command`` the request byte the frame answers.
    """

    status: int
    single_turn: int
    multi_turn: int
    command: int = REQUEST_POSITION

    @property
    def alarm(self) -> int:
        """The alarm bits of the status byte (0: position valid)."""
        return self.status & ALARM_MASK


# ---------------------------------------------------------------- requests


def encode_request(cmd: int = REQUEST_POSITION) -> bytes:
    """The one-byte request frame for a request byte from REQUESTS."""
    if cmd not in REQUESTS:
        raise EncoderCodecError("command", f"unknown request byte {cmd!r}")
    return bytes((cmd,))


def decode_request(data: bytes) -> int:
    """The request byte of a one-byte request frame; rejects anything else."""
    if len(data) != 1:
        raise EncoderCodecError("length", f"request is 1 byte, got {len(data)}")
    cmd = data[0]
    if cmd not in REQUESTS:
        if (cmd & REQUEST_SYNC_MASK) != REQUEST_SYNC:
            raise EncoderCodecError("command", f"0x{cmd:02X}: bad sync bits")
        cid = (cmd >> 3) & 0x0F
        if (cmd >> 7) != (bin(cid).count("1") & 1):
            raise EncoderCodecError("command", f"0x{cmd:02X}: bad parity")
        raise EncoderCodecError("command", f"0x{cmd:02X}: unknown command id {cid}")
    return cmd


# ---------------------------------------------------------------- replies


def encode_reply(reply: EncoderReply, single_turn_bits: int = 17) -> bytes:
    """The reply frame of ``reply``; EncoderCodecError if a field is out of range."""
    lay = layout(single_turn_bits)
    if reply.command not in REQUESTS:
        raise EncoderCodecError("command", f"unknown request byte {reply.command!r}")
    if not 0 <= reply.status <= 0xFF or reply.status & STATUS_RESERVED:
        raise EncoderCodecError("status", f"0x{reply.status:X}: not a status byte")
    if not 0 <= reply.single_turn < (1 << single_turn_bits):
        raise EncoderCodecError(
            "single_turn", f"{reply.single_turn} does not fit {single_turn_bits} bits"
        )
    if not 0 <= reply.multi_turn < (1 << MULTI_TURN_BITS):
        raise EncoderCodecError("multi_turn", f"{reply.multi_turn} does not fit 16 bits")
    # One little-endian integer holds the whole body: echo, status, single-turn, multi-turn.
    mt_shift = 8 * (OFFSET_SINGLE_TURN + lay.single_turn_bytes)
    body = (
        reply.command
        | (reply.status << 8)
        | (reply.single_turn << 16)
        | (reply.multi_turn << mt_shift)
    ).to_bytes(lay.crc_offset, "little")
    return body + _ONE_BYTE[crc8(body)]


def decode_reply(data: bytes | bytearray, single_turn_bits: int = 17) -> EncoderReply:
    """Decode one reply frame. Checks, in order: length, CRC, echoed request byte,
    reserved status bit, single-turn range; each failure is an EncoderCodecError."""
    lay = layout(single_turn_bits)
    if len(data) != lay.length:
        raise EncoderCodecError("length", f"reply is {lay.length} bytes, got {len(data)}")
    crc = crc8(data[: lay.crc_offset])
    if crc != data[lay.crc_offset]:
        raise EncoderCodecError(
            "crc", f"received 0x{data[lay.crc_offset]:02X}, computed 0x{crc:02X}"
        )
    body = int.from_bytes(data[: lay.crc_offset], "little")
    cmd = body & 0xFF
    if cmd not in REQUESTS:
        raise EncoderCodecError("command", f"echo 0x{cmd:02X} is not a request byte")
    status = (body >> 8) & 0xFF
    if status & STATUS_RESERVED:
        raise EncoderCodecError("status", f"0x{status:02X}: reserved bit 7 set")
    st_bytes = lay.single_turn_bytes
    single_turn = (body >> 16) & ((1 << (8 * st_bytes)) - 1)
    if single_turn >> single_turn_bits:
        raise EncoderCodecError(
            "single_turn", f"{single_turn} does not fit {single_turn_bits} bits"
        )
    multi_turn = body >> (8 * (OFFSET_SINGLE_TURN + st_bytes))
    return EncoderReply(status, single_turn, multi_turn, cmd)
