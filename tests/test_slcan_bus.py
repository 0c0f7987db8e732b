"""The ``rtslcan`` python-can bus on pyserial's ``loop://`` port (no hardware, no pty):
lines parsed by drivers/slcan_codec.py, garbled lines and BEL typed, a second client
on one port refused."""

from __future__ import annotations

import os

import can
import pytest

from rt_ctrl.drivers.slcan_bus import MAX_LINE, RtSlcanBus
from rt_ctrl.drivers.slcan_codec import SlcanError, encode_frame
from rt_ctrl.errors import DriverIOError


@pytest.fixture
def bus():
    b = RtSlcanBus(channel="loop://", bitrate=1000000, sleep_after_open=0)
    while b.recv(0.0) is not None:  # the loop echoes python-can's C, S8, O: not frames
        pass
    yield b
    b.shutdown()


def test_the_plugin_name_selects_this_bus() -> None:
    b = can.Bus(interface="rtslcan", channel="loop://", bitrate=1000000, sleep_after_open=0)
    try:
        assert isinstance(b, RtSlcanBus)
    finally:
        b.shutdown()


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF, data=b"\x01\x02", is_extended_id=True),
        can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False),
    ],
)
def test_frames_round_trip_through_the_port(bus, msg) -> None:
    bus.send(msg)
    got = bus.recv(0.05)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id, got.is_remote_frame) == (
        msg.arbitration_id,
        bytes(msg.data),
        msg.is_extended_id,
        msg.is_remote_frame,
    )
    assert got.dlc == msg.dlc


def test_an_adapter_line_parses_like_the_rig_writes_it(bus) -> None:
    bus.serialPortOrig.write(encode_frame(0x181, bytes.fromhex("3702FEFFFFFFE803")))
    got = bus.recv(0.05)
    assert got.arbitration_id == 0x181 and bytes(got.data) == bytes.fromhex("3702FEFFFFFFE803")


@pytest.mark.parametrize(
    "line",
    [b"t18Z2AABB\r", b"t1812AAB\r", b"t18192AABB\r", b"tFFF0\r", b"\xff\xfe\r", b"x\r"],
)
def test_a_garbled_line_is_a_typed_error_then_the_next_line_reads(bus, line) -> None:
    bus.serialPortOrig.write(line + b"t0800\r")
    with pytest.raises(SlcanError) as exc:
        bus.recv(0.05)
    assert isinstance(exc.value, DriverIOError)  # transient: one bad sample
    assert bus.lines_bad == 1
    assert bus.recv(0.05).arbitration_id == 0x080


def test_bel_and_runaway_garbage_are_typed(bus) -> None:
    bus.serialPortOrig.write(b"\x07")
    with pytest.raises(SlcanError, match="BEL"):
        bus.recv(0.05)
    assert bus.adapter_errors == 1
    bus.serialPortOrig.write(b"t" * (MAX_LINE + 10))
    with pytest.raises(SlcanError, match="without a line terminator"):
        bus.recv(0.05)
    bus.serialPortOrig.write(b"t0800\r")
    assert bus.recv(0.05).arbitration_id == 0x080


def test_a_silent_port_times_out_with_none(bus) -> None:
    assert bus.recv(0.002) is None


def test_a_second_client_on_one_port_is_refused_with_a_clear_message() -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    first = RtSlcanBus(channel=path, bitrate=1000000, sleep_after_open=0)
    try:
        with pytest.raises(can.CanInitializationError, match="another program has this SLCAN"):
            RtSlcanBus(channel=path, bitrate=1000000, sleep_after_open=0)
        sent = os.read(master, 4096)
        assert sent.count(b"C\r") == 1  # the refused client sent nothing (python-can: C first)
    finally:
        first.shutdown()
        os.close(master)
        os.close(slave)
