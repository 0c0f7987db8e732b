"""Fuzzing of every decoder the driver work touches, on both ends of the wires (hypothesis,
a few thousand inputs here; benchmarks/fuzz_decoders.py runs >= 10^5 each): nothing but
the project's typed errors (rt_ctrl.errors.RtCtrlError) ever escapes, and the stateful
receivers (the driver's frame handler, the virtual drive, the SDO server, the rig's
SLCAN side) never raise at all: a bad frame is counted, not fatal."""

from __future__ import annotations

import contextlib

import can
import pytest
from fuzz_targets import (
    COB_IDS,
    PURE,
    enabled_driver,
    feed_rtslcan,
    loop_rtslcan_bus,
    quiet_rig_server,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt_ctrl.config import load_config
from rt_ctrl.drivers import sdo_codec, slcan_codec
from rt_ctrl.errors import RtCtrlError
from rt_ctrl.sim_plant.can_stack import build_can_stack

FUZZ = settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
frames = st.binary(min_size=0, max_size=9)
#: identifiers the two ends act on, and some they must ignore
cob_ids = st.one_of(st.sampled_from(COB_IDS), st.integers(0, 0x7FF))
DECODERS = [fn for _, fn, _ in PURE]


@FUZZ
@given(data=st.binary(max_size=40), i=st.integers(0, len(DECODERS) - 1))
def test_pure_decoders_raise_only_typed_errors(data: bytes, i: int) -> None:
    with contextlib.suppress(RtCtrlError):
        DECODERS[i](data)


@FUZZ
@given(dt=st.sampled_from(sorted(sdo_codec.DATA_TYPES)), raw=st.binary(max_size=6))
def test_typed_values_decode_or_raise_typed(dt: int, raw: bytes) -> None:
    with contextlib.suppress(RtCtrlError):
        sdo_codec.decode_value(dt, raw)


@pytest.fixture(scope="module")
def enabled():
    return enabled_driver()


@FUZZ
@given(arb=cob_ids, data=frames)
def test_the_drivers_frame_handler_never_raises(enabled, arb: int, data: bytes) -> None:
    enabled.supervision.alarm = None  # a latched fault is the right answer to some frames; reset it
    enabled.supervision.poll_wait = 0 if arb == 0x581 else enabled.supervision.poll_wait
    frame = can.Message(arbitration_id=arb, data=data, is_extended_id=False)
    enabled.supervision.other_frame(frame)


@FUZZ
@given(data=frames)
def test_a_random_tpdo1_is_a_sample_or_a_typed_error(enabled, data: bytes) -> None:
    drv = enabled
    drv.supervision.alarm = None
    stack_bus = drv.bus
    # the TPDO1 the drive sends is replaced by the random one
    tool = stack_bus.hub.bus("fuzz")
    try:
        real = drv.bus.send

        def send(msg, timeout=None):
            if msg.arbitration_id == 0x080:
                tool.send(can.Message(arbitration_id=0x181, data=data, is_extended_id=False))
            else:
                real(msg, timeout)

        drv.bus.send = send
        with contextlib.suppress(RtCtrlError):
            drv.read(0.0, 1e-4)
    finally:
        del drv.bus.send
        tool.shutdown()


@pytest.fixture(scope="module")
def drive():
    # one drive for all examples: its state wanders through whatever the frames do to it
    return build_can_stack(load_config()).drive


@FUZZ
@given(seq=st.lists(st.tuples(cob_ids, frames), max_size=12))
def test_the_virtual_drive_takes_any_frames(drive, seq) -> None:
    for arb, data in seq:
        drive.on_frame(arb, data)  # never raises
        drive.on_message(can.Message(arbitration_id=arb, data=data, is_extended_id=False))


@FUZZ
@given(seq=st.lists(st.binary(min_size=8, max_size=8), max_size=20))
def test_the_sdo_server_answers_or_ignores_any_request(drive, seq) -> None:
    for data in seq:
        resp = drive._sdo.handle(data)
        assert resp is None or len(resp) == 8


@pytest.fixture(scope="module")
def rig_server():
    server = quiet_rig_server()
    yield server
    server.close()


@FUZZ
@given(data=st.binary(max_size=80))
def test_the_rigs_slcan_side_takes_any_bytes(rig_server, data: bytes) -> None:
    rig_server._on_can_bytes(data)  # never raises; BEL answers garbage


@pytest.fixture(scope="module")
def loop_bus():
    b = loop_rtslcan_bus()
    yield b
    b.shutdown()


@FUZZ
@given(data=st.binary(max_size=60))
def test_the_rtslcan_bus_reads_any_bytes_as_frames_or_typed_errors(loop_bus, data) -> None:
    feed_rtslcan(loop_bus, data)


@FUZZ
@given(
    line=st.one_of(
        st.binary(max_size=24),
        st.builds(
            lambda a, d: slcan_codec.encode_frame(a, d)[:-1],
            st.integers(0, 0x7FF),
            st.binary(max_size=8),
        ),
        st.from_regex(rb"\At[0-9A-Fa-fxX]{3}[0-9]([0-9A-Fa-f]{2}){0,9}\Z"),
    )
)
def test_the_slcan_fast_path_agrees_with_the_checked_path(line: bytes) -> None:
    def outcome(fn):
        try:
            return fn(line)
        except slcan_codec.SlcanError:
            return "error"

    assert outcome(slcan_codec.decode_line) == outcome(slcan_codec.decode_line_checked)
