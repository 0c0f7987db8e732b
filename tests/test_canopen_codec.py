"""The CANopen codec: golden bytes from CiA 301, round trips, and random input."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.canopen_codec import CodecError, NmtCommand, NmtState
from rt_ctrl.drivers.sdo_codec import SdoKind
from rt_ctrl.errors import DriverIOError

# ----------------------------------------------------------------- golden bytes


def test_nmt_sync_heartbeat_emcy_golden() -> None:
    assert co.make_nmt(NmtCommand.START, 1) == (0x000, b"\x01\x01")
    assert co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 0) == (0x000, b"\x80\x00")
    assert co.make_nmt(NmtCommand.RESET_COMMUNICATION, 5) == (0x000, b"\x82\x05")
    assert co.make_sync() == (0x080, b"")
    assert co.make_sync(7) == (0x080, b"\x07")
    assert co.make_heartbeat(0x7F, NmtState.OPERATIONAL) == (0x77F, b"\x05")
    assert co.make_heartbeat(1, NmtState.BOOTUP) == (0x701, b"\x00")
    frame = co.make_emcy(1, co.Emergency(0x8130, 0x11))
    assert frame == (0x081, bytes.fromhex("3081110000000000"))


def test_pdo_golden() -> None:
    # controlword 0x000F, target torque -250 per mille
    assert co.make_rpdo(1, 0x000F, -250) == (0x201, bytes.fromhex("0f0006ff"))
    # statusword 0x0237, position -2 counts, torque actual 1000 per mille
    frame = co.make_tpdo(1, 0x0237, -2, 1000)
    assert frame == (0x181, bytes.fromhex("3702feffffffe803"))
    assert co.decode_tpdo(frame[1]) == (0x0237, -2, 1000)
    assert co.decode_rpdo(bytes.fromhex("0f0006ff")) == (0x000F, -250)


def test_sdo_golden() -> None:
    # expedited download of 0x6060 = 10 (1 byte): 0x2F
    assert sdo_codec.sdo_initiate_download(0x6060, 0, b"\x0a") == bytes.fromhex("2f6060000a000000")
    # 2-byte download of 0x6040 = 0x0006: 0x2B; 4 bytes: 0x23
    assert sdo_codec.sdo_initiate_download(0x6040, 0, b"\x06\x00") == bytes.fromhex(
        "2b40600006000000"
    )
    assert sdo_codec.sdo_initiate_download(
        0x1006, 0, (1000).to_bytes(4, "little")
    ) == bytes.fromhex("23061000e8030000")
    # segmented download initiate with size 9
    assert sdo_codec.sdo_initiate_download(0x1008, 0, b"123456789") == bytes.fromhex(
        "2108100009000000"
    )
    assert sdo_codec.sdo_initiate_upload(0x1000, 0) == bytes.fromhex("4000100000000000")
    assert sdo_codec.sdo_upload_response(0x1000, 0, bytes.fromhex("92010200")) == bytes.fromhex(
        "4300100092010200"
    )
    assert sdo_codec.sdo_download_response(0x6040, 0) == bytes.fromhex("6040600000000000")
    assert sdo_codec.sdo_abort(0x6041, 0, 0x06010002) == bytes.fromhex("8041600002000106")
    # segments: toggle 1, 3 bytes, last -> 0x10 | (4 << 1) | 1 = 0x19
    assert sdo_codec.sdo_upload_segment(1, b"abc", True) == b"\x19abc\x00\x00\x00\x00"
    assert sdo_codec.sdo_upload_segment_request(1) == bytes.fromhex("7000000000000000")
    assert sdo_codec.sdo_download_segment(0, b"1234567", False) == b"\x001234567"
    assert sdo_codec.sdo_download_segment_response(1) == bytes.fromhex("3000000000000000")


def test_sdo_decoders() -> None:
    r = sdo_codec.decode_sdo_request(bytes.fromhex("2b40600006000000"))
    assert (r.kind, r.index, r.subindex, r.data, r.expedited) == (
        SdoKind.INITIATE_DOWNLOAD,
        0x6040,
        0,
        b"\x06\x00",
        True,
    )
    r = sdo_codec.decode_sdo_response(bytes.fromhex("4108100024000000"))
    assert (r.kind, r.size, r.expedited) == (SdoKind.INITIATE_UPLOAD, 0x24, False)
    r = sdo_codec.decode_sdo_response(bytes.fromhex("8041600002000106"))
    assert r.kind is SdoKind.ABORT and r.abort_code == 0x06010002
    r = sdo_codec.decode_sdo_response(b"\x19abc\x00\x00\x00\x00")
    assert (r.kind, r.toggle, r.last, r.data) == (SdoKind.UPLOAD_SEGMENT, 1, True, b"abc")


# ----------------------------------------------------------------- rejection


@pytest.mark.parametrize(
    ("fn", "data", "field"),
    [
        (co.decode_tpdo, b"\x00" * 7, "dlc"),
        (co.decode_rpdo, b"\x00" * 5, "dlc"),
        (co.decode_sync, b"\x00", "sync_counter"),
        (co.decode_sync, b"\x01\x02", "dlc"),
        (co.decode_nmt, b"\x03\x01", "nmt_command"),
        (co.decode_nmt, b"\x01\x80", "node_id"),
        (co.decode_heartbeat, b"\x06", "nmt_state"),
        (co.decode_emcy, b"\x00" * 7, "dlc"),
        (sdo_codec.decode_sdo_request, b"\x40" * 7, "dlc"),
        (sdo_codec.decode_sdo_request, b"\xe0" + b"\x00" * 7, "ccs"),
        (sdo_codec.decode_sdo_response, b"\xa0" + b"\x00" * 7, "scs"),
    ],
)
def test_decoders_reject_with_the_field(fn, data: bytes, field: str) -> None:
    with pytest.raises(CodecError) as info:
        fn(data)
    assert info.value.field == field
    assert isinstance(info.value, DriverIOError)


def test_encoders_reject_out_of_range() -> None:
    with pytest.raises(CodecError):
        co.make_rpdo(1, 0x10000, 0)
    with pytest.raises(CodecError):
        co.make_rpdo(1, 0, 40000)
    with pytest.raises(CodecError):
        co.make_heartbeat(0, NmtState.OPERATIONAL)
    with pytest.raises(CodecError):
        co.make_sync(241)
    with pytest.raises(CodecError):
        sdo_codec.decode_value(0x0006, b"\x00")
    with pytest.raises(CodecError):
        sdo_codec.encode_value(0x0005, 256)


def test_pdo_layout_from_mapping_values() -> None:
    lay = co.PdoLayout.from_mapping_values([0x60410010, 0x60640020, 0x60770010], {0x6064: True})
    assert lay.entries == (*co.TPDO1_LAYOUT.entries[:2], co.PdoEntry(0x6077, 0, 16, False))
    assert lay.length == 8
    with pytest.raises(CodecError):
        co.PdoLayout.from_mapping_values([0x60640020, 0x60640020, 0x60640020], {})
    with pytest.raises(CodecError):
        co.PdoLayout.from_mapping_values([0x60640018], {})


# ----------------------------------------------------------------- properties

DECODERS = [
    co.decode_tpdo,
    co.decode_rpdo,
    co.decode_sync,
    co.decode_nmt,
    co.decode_heartbeat,
    co.decode_emcy,
    sdo_codec.decode_sdo_request,
    sdo_codec.decode_sdo_response,
]


@given(st.sampled_from(DECODERS), st.binary(max_size=9))
def test_random_bytes_never_crash_a_decoder(fn, data: bytes) -> None:
    with contextlib.suppress(CodecError):  # anything else fails the test
        fn(data)


@given(st.integers(0, 0xFFFF), st.integers(-32768, 32767))
def test_rpdo_round_trip(cw: int, torque: int) -> None:
    arb, data = co.make_rpdo(3, cw, torque)
    assert arb == 0x203 and co.decode_rpdo(data) == (cw, torque)


@given(st.integers(0, 0xFFFF), st.integers(-(2**31), 2**31 - 1), st.integers(-32768, 32767))
def test_tpdo_round_trip(sw: int, pos: int, tq: int) -> None:
    _, data = co.make_tpdo(1, sw, pos, tq)
    assert co.decode_tpdo(data) == (sw, pos, tq)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.binary(min_size=1, max_size=4))
def test_sdo_expedited_round_trip(index: int, sub: int, payload: bytes) -> None:
    r = sdo_codec.decode_sdo_request(sdo_codec.sdo_initiate_download(index, sub, payload))
    assert (r.index, r.subindex, r.data, r.expedited) == (index, sub, payload, True)
    u = sdo_codec.decode_sdo_response(sdo_codec.sdo_upload_response(index, sub, payload))
    assert (u.kind, u.index, u.subindex, u.data) == (SdoKind.INITIATE_UPLOAD, index, sub, payload)


@given(st.integers(0, 1), st.binary(max_size=7), st.booleans())
def test_sdo_segment_round_trip(toggle: int, chunk: bytes, last: bool) -> None:
    r = sdo_codec.decode_sdo_response(sdo_codec.sdo_upload_segment(toggle, chunk, last))
    assert (r.toggle, r.data, r.last) == (toggle, chunk, last)
    r = sdo_codec.decode_sdo_request(sdo_codec.sdo_download_segment(toggle, chunk, last))
    assert (r.kind, r.toggle, r.data, r.last) == (SdoKind.DOWNLOAD_SEGMENT, toggle, chunk, last)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.integers(0, 0xFFFFFFFF))
def test_abort_round_trip(index: int, sub: int, code: int) -> None:
    r = sdo_codec.decode_sdo_request(sdo_codec.sdo_abort(index, sub, code))
    assert (r.kind, r.index, r.subindex, r.abort_code) == (SdoKind.ABORT, index, sub, code)


@given(st.sampled_from(list(NmtCommand)), st.integers(0, 127))
def test_nmt_round_trip(cmd: NmtCommand, node: int) -> None:
    assert co.decode_nmt(co.make_nmt(cmd, node)[1]) == (cmd, node)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.binary(min_size=5, max_size=5))
def test_emcy_round_trip(code: int, reg: int, vendor: bytes) -> None:
    e = co.Emergency(code, reg, vendor)
    assert co.decode_emcy(co.make_emcy(9, e)[1]) == e
