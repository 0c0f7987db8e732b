"""SLCAN codec (adapter side) against what python-can's slcan interface sends and parses."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.drivers.slcan_codec import LineSplitter, SlcanError, decode_line, encode_frame


def test_golden_frames() -> None:
    assert encode_frame(0x181, bytes.fromhex("3702feffffffe803")) == b"t18183702FEFFFFFFE803\r"
    assert encode_frame(0x080, b"") == b"t0800\r"
    assert encode_frame(0x1ABCDE, b"\x01", extended=True) == b"T001ABCDE101\r"
    f = decode_line(b"t20140F0006FF")
    assert (f.kind, f.arbitration_id, f.data, f.extended) == (
        "frame",
        0x201,
        b"\x0f\x00\x06\xff",
        False,
    )
    assert decode_line(b"r1232").remote


def test_python_can_open_sequence() -> None:
    # what slcanBus(bitrate=1000000) writes: close, S8, empty data-bitrate line, open
    kinds = [decode_line(x).kind for x in LineSplitter().feed(b"C\rS8\r\rO\rO\r")]
    assert kinds == ["C", "bitrate", "empty", "O", "O"]
    assert decode_line(b"S8").arg == "S8"


@pytest.mark.parametrize(
    ("line", "field"),
    [
        (b"t80000", "id"),
        (b"t0809", "dlc"),
        (b"t080200", "length"),
        (b"t0801GG", "data"),
        (b"t08", "length"),
        (b"?", "command"),
        (b"r0801AA", "length"),
    ],
)
def test_malformed_lines_are_rejected(line: bytes, field: str) -> None:
    with pytest.raises(SlcanError) as info:
        decode_line(line)
    assert info.value.field == field


def test_python_can_parses_what_we_encode() -> None:
    """The adapter-side encoder against python-can's own parser (its _recv_internal)."""
    from can.interfaces.slcan import slcanBus

    bus = slcanBus.__new__(slcanBus)  # no port: feed _recv_internal through its queue
    from queue import SimpleQueue

    bus._queue = SimpleQueue()
    bus._queue.put(encode_frame(0x181, b"\x01\x02\x03").decode())
    msg, _ = bus._recv_internal(0.0)
    assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id) == (
        0x181,
        b"\x01\x02\x03",
        False,
    )


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_round_trip(arb: int, data: bytes) -> None:
    (line,) = LineSplitter().feed(encode_frame(arb, data))
    f = decode_line(line)
    assert (f.arbitration_id, f.data) == (arb, data)


@given(st.binary(max_size=40))
def test_random_bytes_never_crash(data: bytes) -> None:
    for line in LineSplitter().feed(data):
        with contextlib.suppress(SlcanError):  # anything else fails the test
            decode_line(line)
