"""The serial encoder client against the virtual encoder over an in-memory pair, in lockstep.

Every read uses timeout 0 (non-blocking): the virtual encoder is serviced before
the reply is read, so no test waits on the wall clock.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt_ctrl.drivers.encoder_codec import (
    ALARM_BATTERY,
    ALARM_COUNTING,
    ALARM_MULTI_TURN,
    REQUEST_ALARM_CLEAR,
    REQUEST_POSITION,
    WARNING_BATTERY_LOW,
    WARNING_REQUEST_ERROR,
    EncoderReply,
    encode_reply,
)
from rt_ctrl.drivers.serial_encoder import SerialEncoderClient, open_serial_encoder
from rt_ctrl.drivers.serial_link import InMemorySerial, LineFault, serial_pair
from rt_ctrl.errors import (
    DriverFaultError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
)
from rt_ctrl.sim_plant.virtual_encoder import VirtualSerialEncoder


class Rig:
    """Client and virtual encoder on one in-memory line; ``pos`` is the true position [counts]."""

    def __init__(self, counts_per_rev=131072, single_turn_bits=17, multi_turn_bits=16):
        self.pos = 0
        self.host, self.dev = serial_pair()
        self.up = LineFault()  # host -> encoder
        self.down = LineFault()  # encoder -> host
        self.host.tx_fault, self.dev.tx_fault = self.up, self.down
        self.client = SerialEncoderClient(
            self.host, counts_per_rev, single_turn_bits, multi_turn_bits
        )
        self.enc = VirtualSerialEncoder(
            self.dev, lambda: self.pos, counts_per_rev, single_turn_bits, multi_turn_bits
        )

    def tick(self) -> int:
        self.client.request()
        self.enc.service()
        return self.client.read_reply(0.0)


@pytest.fixture
def rig():
    return Rig()


# ---------------------------------------------------------------- the in-memory line


def test_pair_delivers_and_honours_nonblocking_timeout():
    a, b = serial_pair()
    assert a.write(b"abc") == 3
    assert b.in_waiting == 3
    assert b.read(2) == b"ab"
    assert b.read(5) == b"c"  # timeout 0: what is there, no wait
    assert b.read(1) == b""
    b.write(b"xy")
    a.reset_input_buffer()
    assert a.in_waiting == 0
    a.close()
    a.close()
    assert not a.is_open
    with pytest.raises(OSError):
        a.write(b"z")
    assert b.write(b"lost") == 4  # the peer is closed: bytes vanish, as on an open line


def test_line_fault_schedule():
    a, b = serial_pair()
    f = LineFault()
    a.tx_fault = f
    f.corrupt_next(1, 0xFF)
    a.write(b"\x00\x00\x00")
    assert b.read(3) == b"\x00\xff\x00"
    f.drop_next(2)
    a.write(b"\x01\x02\x03")
    assert b.read(3) == b"\x03"
    f.insert_next(b"\xaa")
    a.write(b"\x04")
    assert b.read(3) == b"\xaa\x04"
    f.mute = True
    a.write(b"\x05")
    assert b.in_waiting == 0
    assert (f.bytes_corrupted, f.bytes_dropped, f.bytes_inserted) == (1, 3, 1)


# ---------------------------------------------------------------- positions


@pytest.mark.parametrize(
    "pos",
    [0, 1, 131071, 131072, 131073, 5 * 131072 + 777, -1, -131072, -131073, -3 * 131072 + 5],
)
def test_positions_across_turns_and_negative(rig, pos):
    rig.pos = pos
    assert rig.tick() == pos


def test_multi_turn_wraps_like_a_16_bit_counter(rig):
    rig.pos = 32767 * 131072 + 9  # the last positive turn
    assert rig.tick() == rig.pos
    rig.pos = 32768 * 131072 + 9  # one more turn wraps to -32768
    assert rig.tick() == -32768 * 131072 + 9


@settings(max_examples=200)
@given(
    pos=st.integers(-(1 << 15) * 131072, (1 << 15) * 131072 - 1),
)
def test_any_position_in_range_round_trips(pos):
    r = Rig()
    r.pos = pos
    assert r.tick() == pos


@settings(max_examples=100)
@given(
    bits=st.integers(17, 32),
    mt_bits=st.integers(1, 16),
    data=st.data(),
)
def test_other_widths_round_trip(bits, mt_bits, data):
    cpr = data.draw(st.integers(1, 1 << bits))
    half = 1 << (mt_bits - 1)
    pos = data.draw(st.integers(-half * cpr, half * cpr - 1))
    r = Rig(cpr, bits, mt_bits)
    r.pos = pos
    assert r.tick() == pos


def test_counters_and_last_reply(rig):
    rig.pos = 10
    for _ in range(5):
        rig.tick()
    assert rig.client.frames_ok == 5
    assert rig.client.last_reply == EncoderReply(0, 10, 0, REQUEST_POSITION)
    assert rig.enc.requests == rig.enc.replies == 5


# ---------------------------------------------------------------- bad frames, timeouts, resync


@pytest.mark.parametrize("offset", range(8))
def test_corrupted_reply_gives_one_io_error_then_works(rig, offset):
    rig.pos = 123456
    rig.down.corrupt_next(offset, 0x10)
    with pytest.raises(DriverIOError):
        rig.tick()
    assert rig.client.frames_bad == 1
    assert rig.tick() == 123456
    assert rig.client.frames_ok == 1


def test_garbage_before_reply_is_an_io_error_and_resyncs(rig):
    rig.pos = 42
    rig.down.insert_next(b"\x55\x02")  # a stray byte, and one that looks like an echo
    with pytest.raises(DriverIOError):
        rig.tick()
    assert rig.client.bytes_dropped >= 2  # the tail of the shifted frame was flushed
    assert rig.tick() == 42


def test_late_reply_is_dropped_not_taken_for_the_next(rig):
    rig.pos = 1
    rig.client.request()
    with pytest.raises(DriverTimeoutError):
        rig.client.read_reply(0.0)  # the encoder has not been serviced yet
    rig.enc.service()  # the reply arrives after its tick
    rig.pos = 2
    assert rig.tick() == 2  # request() flushed the stale reply
    assert rig.client.bytes_dropped == 8


def test_silent_encoder_times_out(rig):
    rig.enc.silent = True
    for _ in range(3):
        with pytest.raises(DriverTimeoutError):
            rig.tick()
    assert rig.client.timeouts == 3
    rig.enc.silent = False
    assert rig.tick() == 0


def test_lost_request_times_out_partial_reply_times_out(rig):
    rig.up.drop_next(1)
    with pytest.raises(DriverTimeoutError):
        rig.tick()
    rig.down.drop_next(3)
    with pytest.raises(DriverTimeoutError, match="5 of 8 bytes"):
        rig.tick()
    assert rig.tick() == 0


def test_corrupted_request_is_flagged_by_the_encoder(rig):
    rig.up.corrupt_next(0, 0x01)  # 0x02 -> 0x03: bad sync bits, not answered
    with pytest.raises(DriverTimeoutError):
        rig.tick()
    assert rig.enc.garbage_bytes == 1
    rig.tick()
    assert rig.client.last_reply.status == WARNING_REQUEST_ERROR  # a warning, not a fault
    rig.tick()
    assert rig.client.last_reply.status == 0


def test_echo_mismatch_is_an_io_error(rig):
    rig.client.request()
    rig.dev.read(1)
    rig.dev.write(encode_reply(EncoderReply(0, 5, 0, 0xC2)))  # answers a different request
    with pytest.raises(DriverIOError, match="echo"):
        rig.client.read_reply(0.0)


def test_single_turn_beyond_counts_per_rev_is_an_io_error():
    r = Rig(counts_per_rev=100000)
    r.client.request()
    r.dev.read(1)
    r.dev.write(encode_reply(EncoderReply(0, 100000, 0)))
    with pytest.raises(DriverIOError, match="counts_per_rev"):
        r.client.read_reply(0.0)
    r.pos = 99999
    assert r.tick() == 99999


def test_multi_turn_beyond_its_width_is_an_io_error():
    r = Rig(multi_turn_bits=12)
    r.client.request()
    r.dev.read(1)
    r.dev.write(encode_reply(EncoderReply(0, 0, 1 << 12)))
    with pytest.raises(DriverIOError, match="multi_turn"):
        r.client.read_reply(0.0)


def test_read_without_request_is_an_io_error(rig):
    with pytest.raises(DriverIOError):
        rig.client.read_reply(0.0)


# ---------------------------------------------------------------- alarms


class AutoServiced:
    """The host end, with the encoder serviced right after each write: the helpers that
    request and read in one call then run in lockstep, with no thread and no wait."""

    def __init__(self, port: InMemorySerial) -> None:
        self._port = port
        self.encoder: VirtualSerialEncoder | None = None
        self.timeout = port.timeout

    def write(self, data: bytes) -> int:
        n = self._port.write(data)
        if self.encoder is not None:
            self.encoder.service()
        return n

    def read(self, size: int = 1) -> bytes:
        return self._port.read(size)

    @property
    def in_waiting(self) -> int:
        return self._port.in_waiting

    def reset_input_buffer(self) -> None:
        self._port.reset_input_buffer()

    def close(self) -> None:
        self._port.close()


def _auto_rig() -> tuple[SerialEncoderClient, VirtualSerialEncoder, list[int]]:
    host, dev = serial_pair()
    pos = [0]
    port = AutoServiced(host)
    client = SerialEncoderClient(port)
    enc = VirtualSerialEncoder(dev, lambda: pos[0])
    port.encoder = enc
    return client, enc, pos


def test_alarm_raises_fault_with_code_and_stays_latched(rig):
    rig.pos = 77
    rig.enc.alarm = ALARM_COUNTING
    with pytest.raises(DriverFaultError) as e:
        rig.tick()
    assert e.value.code == ALARM_COUNTING
    assert "counting error" in str(e.value)
    with pytest.raises(DriverFaultError):
        rig.tick()  # latched until cleared
    assert rig.client.alarms == 2
    assert rig.client.frames_ok == 0
    assert rig.client.last_reply.single_turn == 77  # the frame itself was well-formed


def test_clear_alarm_helper():
    client, enc, pos = _auto_rig()
    pos[0] = 77
    enc.alarm = ALARM_COUNTING | ALARM_BATTERY
    with pytest.raises(DriverFaultError) as e:
        client.read_position(0.0)
    assert e.value.code == ALARM_COUNTING | ALARM_BATTERY
    assert client.clear_alarm(0.0) == 77
    assert enc.alarm == 0
    assert client.last_reply.command == REQUEST_ALARM_CLEAR
    assert client.read_position(0.0) == 77


def test_alarm_whose_cause_persists_survives_a_clear():
    client, enc, _pos = _auto_rig()
    enc.persistent_alarm = ALARM_BATTERY
    with pytest.raises(DriverFaultError) as e:
        client.clear_alarm(0.0)
    assert e.value.code == ALARM_BATTERY
    assert client.last_reply.command == REQUEST_ALARM_CLEAR
    enc.persistent_alarm = 0  # the battery is replaced
    assert client.read_position(0.0) == 0


def test_multi_turn_reset_helper():
    client, enc, pos = _auto_rig()
    pos[0] = 3 * 131072 + 11
    enc.alarm = ALARM_MULTI_TURN
    assert client.reset_multi_turn(0.0) == 11  # turns zeroed at the current angle, alarm gone
    pos[0] -= 2 * 131072
    assert client.read_position(0.0) == -2 * 131072 + 11


def test_warning_bits_do_not_fault(rig):
    rig.enc.warnings = WARNING_BATTERY_LOW
    rig.pos = -5
    assert rig.tick() == -5
    assert rig.client.last_reply.status == WARNING_BATTERY_LOW


# ---------------------------------------------------------------- lifecycle


def test_close_twice_and_context_manager():
    a, _b = serial_pair()
    c = SerialEncoderClient(a)
    with c:
        pass
    c.close()
    assert not a.is_open and c.closed


def test_bad_parameters_rejected():
    a, _ = serial_pair()
    with pytest.raises(ValueError):
        SerialEncoderClient(a, single_turn_bits=16)
    with pytest.raises(ValueError):
        SerialEncoderClient(a, counts_per_rev=(1 << 17) + 1)
    with pytest.raises(ValueError):
        SerialEncoderClient(a, multi_turn_bits=17)


def test_open_serial_encoder_on_a_missing_port_is_an_init_error(tmp_path):
    with pytest.raises(DriverInitError):
        open_serial_encoder(str(tmp_path / "no-such-tty"), 115200)


def test_open_serial_encoder_configures_8n1_on_a_pty():
    master, slave = os.openpty()
    try:
        client = open_serial_encoder(os.ttyname(slave), 1_000_000)
        port = client.port
        assert (port.bytesize, port.parity, port.stopbits) == (8, "N", 1)
        assert port.baudrate == 1_000_000 and port.timeout == 0.0
        assert client.latency_timer_ms is None  # a pty is no usb-serial adapter
        client.close()
        client.close()
        assert not port.is_open
    finally:
        os.close(master)
        os.close(slave)


def test_in_memory_serial_is_pyserial_like():
    a, _ = serial_pair()
    assert isinstance(a, InMemorySerial)
    for name in ("write", "read", "in_waiting", "reset_input_buffer", "close", "is_open"):
        assert hasattr(a, name)
