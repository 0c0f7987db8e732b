"""The serial encoder codec: golden bytes, rejection of malformed frames, property tests."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.drivers.encoder_codec import (
    ALARM_BATTERY,
    ALARM_OVERSPEED,
    CRC8_CHECK,
    REQUEST_ALARM_CLEAR,
    REQUEST_MULTI_TURN_RESET,
    REQUEST_POSITION,
    REQUESTS,
    WARNING_BATTERY_LOW,
    EncoderCodecError,
    EncoderReply,
    crc8,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
    reply_length,
    status_text,
)
from rt_ctrl.errors import DriverIOError


def _crc8_bitwise(data: bytes) -> int:
    """Reference CRC-8 (poly 0x07, init 0, MSB first), bit by bit, independent of the table."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


# ---------------------------------------------------------------- golden values


def test_crc8_check_value():
    assert crc8(b"123456789") == 0xF4 == CRC8_CHECK
    assert crc8(b"") == 0x00
    assert crc8(b"\x00") == 0x00
    assert crc8(b"\x01") == 0x07
    assert crc8(b"\xff") == 0xF3


@given(st.binary(max_size=64))
def test_crc8_table_matches_bitwise(data):
    assert crc8(data) == _crc8_bitwise(data)


def test_request_bytes_golden():
    # sync 0b010 in bits 0-2, id in bits 3-6, even parity of the id in bit 7
    assert REQUEST_POSITION == 0x02
    assert REQUEST_ALARM_CLEAR == 0xC2
    assert REQUEST_MULTI_TURN_RESET == 0x62
    assert encode_request() == b"\x02"
    assert encode_request(REQUEST_ALARM_CLEAR) == b"\xc2"
    assert decode_request(b"\x62") == REQUEST_MULTI_TURN_RESET


def test_reply_lengths():
    assert reply_length() == 8
    assert [reply_length(b) for b in (17, 20, 24, 25, 32)] == [8, 8, 8, 9, 9]
    for bad in (16, 33, 0, -1):
        with pytest.raises(ValueError):
            reply_length(bad)


# The worked example of docs/protocol_encoder.md.
GOLDEN_17 = [
    (EncoderReply(0x00, 0x12345, 3), "02 00 45 23 01 03 00 3c"),
    (EncoderReply(0x00, 100000, 0xFFFF), "02 00 a0 86 01 ff ff 40"),
]


@pytest.mark.parametrize("reply,hexframe", GOLDEN_17)
def test_reply_golden_17_bit(reply, hexframe):
    frame = bytes.fromhex(hexframe)
    assert encode_reply(reply) == frame
    assert decode_reply(frame) == reply
    assert frame[-1] == _crc8_bitwise(frame[:-1])


def test_reply_golden_32_bit():
    reply = EncoderReply(WARNING_BATTERY_LOW, 0x89ABCDEF, 0x1234, REQUEST_ALARM_CLEAR)
    frame = bytes.fromhex("c2 20 ef cd ab 89 34 12 e9")
    assert encode_reply(reply, 32) == frame
    assert decode_reply(frame, 32) == reply


def test_alarm_property_and_text():
    r = EncoderReply(ALARM_OVERSPEED | ALARM_BATTERY | WARNING_BATTERY_LOW, 0, 0)
    assert r.alarm == ALARM_OVERSPEED | ALARM_BATTERY
    assert status_text(r.status) == "overspeed, battery error, battery low"
    assert status_text(0) == "ok"


# ---------------------------------------------------------------- rejection


def _field(exc_info) -> str:
    return exc_info.value.field


def test_decode_reply_rejects_each_malformation():
    good = encode_reply(EncoderReply(0, 1234, 5))
    with pytest.raises(EncoderCodecError) as e:
        decode_reply(good[:-1])
    assert _field(e) == "length"
    with pytest.raises(EncoderCodecError) as e:
        decode_reply(good + b"\x00")
    assert _field(e) == "length"
    bad_crc = good[:-1] + bytes((good[-1] ^ 0x01,))
    with pytest.raises(EncoderCodecError) as e:
        decode_reply(bad_crc)
    assert _field(e) == "crc"
    # a single bit flip anywhere is caught by the CRC
    for i in range(len(good)):
        for bit in range(8):
            flipped = bytearray(good)
            flipped[i] ^= 1 << bit
            with pytest.raises(EncoderCodecError):
                decode_reply(bytes(flipped))


def _with_crc(body: bytes) -> bytes:
    return body + bytes((crc8(body),))


def test_decode_reply_rejects_fields_behind_a_good_crc():
    with pytest.raises(EncoderCodecError) as e:
        decode_reply(_with_crc(b"\x03\x00\x00\x00\x00\x00\x00"))  # echo is not a request
    assert _field(e) == "command"
    with pytest.raises(EncoderCodecError) as e:
        decode_reply(_with_crc(b"\x02\x80\x00\x00\x00\x00\x00"))  # reserved status bit
    assert _field(e) == "status"
    with pytest.raises(EncoderCodecError) as e:
        decode_reply(_with_crc(b"\x02\x00\x00\x00\x02\x00\x00"))  # bit 17 set: > 17 bits
    assert _field(e) == "single_turn"
    # the same bytes are in range for a 24-bit encoder
    assert decode_reply(_with_crc(b"\x02\x00\x00\x00\x02\x00\x00"), 24).single_turn == 1 << 17


def test_decode_request_rejects():
    for data, field in [
        (b"", "length"),
        (b"\x02\x02", "length"),
        (b"\x00", "command"),  # bad sync bits
        (b"\x82", "command"),  # id 0 with parity 1
        (b"\x0a", "command"),  # id 1, parity bit missing
        (b"\x8a", "command"),  # id 1: well-formed, not a command we answer
    ]:
        with pytest.raises(EncoderCodecError) as e:
            decode_request(data)
        assert _field(e) == field, data


def test_encode_rejects_out_of_range():
    for reply, field in [
        (EncoderReply(0, 1 << 17, 0), "single_turn"),
        (EncoderReply(0, -1, 0), "single_turn"),
        (EncoderReply(0, 0, 1 << 16), "multi_turn"),
        (EncoderReply(0, 0, -1), "multi_turn"),
        (EncoderReply(0x80, 0, 0), "status"),
        (EncoderReply(0x100, 0, 0), "status"),
        (EncoderReply(0, 0, 0, 0x8A), "command"),
    ]:
        with pytest.raises(EncoderCodecError) as e:
            encode_reply(reply)
        assert _field(e) == field
    with pytest.raises(EncoderCodecError):
        encode_request(0x00)


def test_codec_error_is_a_driver_io_error():
    assert issubclass(EncoderCodecError, DriverIOError)


# ---------------------------------------------------------------- properties

bits_st = st.integers(17, 32)


@st.composite
def replies(draw):
    bits = draw(bits_st)
    reply = EncoderReply(
        status=draw(st.integers(0, 0x7F)),
        single_turn=draw(st.integers(0, (1 << bits) - 1)),
        multi_turn=draw(st.integers(0, 0xFFFF)),
        command=draw(st.sampled_from(sorted(REQUESTS))),
    )
    return bits, reply


@given(replies())
def test_reply_round_trip(case):
    bits, reply = case
    frame = encode_reply(reply, bits)
    assert len(frame) == reply_length(bits)
    assert decode_reply(frame, bits) == reply


@given(st.binary(max_size=12), bits_st)
def test_random_bytes_never_crash_decode_reply(data, bits):
    try:
        reply = decode_reply(data, bits)
    except EncoderCodecError as exc:
        assert exc.field in {"length", "crc", "command", "status", "single_turn"}
    else:
        assert encode_reply(reply, bits) == data  # what decodes is a valid frame, exactly


@given(st.binary(min_size=7, max_size=8), bits_st)
def test_random_frames_with_valid_crc(body, bits):
    # Past the CRC check, the field checks still must not crash on arbitrary content.
    data = _with_crc(body)
    try:
        reply = decode_reply(data, bits)
    except EncoderCodecError:
        return
    assert encode_reply(reply, bits) == data


@given(st.binary(max_size=3))
def test_random_bytes_never_crash_decode_request(data):
    try:
        cmd = decode_request(data)
    except EncoderCodecError:
        return
    assert cmd in REQUESTS and encode_request(cmd) == data


@given(st.integers(0, 255))
def test_every_request_byte_classified(b):
    try:
        cmd = decode_request(bytes((b,)))
    except EncoderCodecError as exc:
        assert exc.field == "command"
        assert b not in REQUESTS
    else:
        assert cmd == b in REQUESTS
