"""The rig's own I/O under abuse: a bounded SDO download,
a pty writer that never cuts a line, a clear message for a second client on the CAN pty,
and an encoder whose request byte was corrupted into a multi-turn reset."""

from __future__ import annotations

import os

import pytest

from rt_ctrl.config import load_config
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.encoder_codec import REQUEST_MULTI_TURN_RESET, REQUEST_POSITION
from rt_ctrl.drivers.sdo_codec import SdoAbort
from rt_ctrl.drivers.serial_encoder import SerialEncoderClient
from rt_ctrl.drivers.serial_link import LineFault, serial_pair
from rt_ctrl.drivers.slcan_codec import encode_frame
from rt_ctrl.errors import DriverFaultError
from rt_ctrl.sim_plant.sdo_server import MAX_DOWNLOAD_BYTES, SdoServer
from rt_ctrl.sim_plant.serve import OUT_LIMIT, PtyEnd, RigServer
from rt_ctrl.sim_plant.virtual_encoder import VirtualSerialEncoder

# ----------------------------------------------------------------- SDO server


def _server():
    written: list[tuple[int, int, bytes]] = []
    srv = SdoServer(lambda i, s: b"\x00", lambda i, s, d: written.append((i, s, d)))
    return srv, written


def _abort_code(resp: bytes) -> int:
    frame = sdo_codec.decode_sdo_response(resp)
    assert frame.kind is sdo_codec.SdoKind.ABORT
    return frame.abort_code


def test_a_segmented_download_larger_than_the_server_holds_is_aborted_at_once() -> None:
    srv, written = _server()
    resp = srv.handle(
        sdo_codec._mux(0x21, 0x2000, 0, (MAX_DOWNLOAD_BYTES + 1).to_bytes(4, "little"))
    )
    assert _abort_code(resp) == SdoAbort.OUT_OF_MEMORY
    assert written == []


def test_an_unsized_download_stops_at_the_bound_and_keeps_nothing() -> None:
    srv, written = _server()
    srv.handle(
        sdo_codec._mux(0x20, 0x2000, 0, b"\x00\x00\x00\x00")
    )  # segmented, size not indicated
    toggle, sent = 0, 0
    while True:  # a client that never sets the last bit
        resp = srv.handle(sdo_codec.sdo_download_segment(toggle, b"\xaa" * 7, False))
        sent += 7
        if sdo_codec.decode_sdo_response(resp).kind is sdo_codec.SdoKind.ABORT:
            break
        toggle ^= 1
        assert sent <= MAX_DOWNLOAD_BYTES
    assert _abort_code(resp) == SdoAbort.OUT_OF_MEMORY
    assert len(srv._buf) == 0 and written == []


def test_more_segments_than_the_indicated_size_are_aborted() -> None:
    srv, written = _server()
    srv.handle(sdo_codec._mux(0x21, 0x2000, 0, (10).to_bytes(4, "little")))
    srv.handle(sdo_codec.sdo_download_segment(0, b"\x01" * 7, False))
    resp = srv.handle(sdo_codec.sdo_download_segment(1, b"\x02" * 7, False))
    assert _abort_code(resp) == SdoAbort.LENGTH_TOO_HIGH
    assert written == []


def test_a_download_within_the_bound_still_works() -> None:
    srv, written = _server()
    data = bytes(range(20))
    srv.handle(sdo_codec.sdo_initiate_download(0x2000, 1, data))
    toggle = 0
    for pos in range(0, len(data), 7):
        srv.handle(
            sdo_codec.sdo_download_segment(toggle, data[pos : pos + 7], pos + 7 >= len(data))
        )
        toggle ^= 1
    assert written == [(0x2000, 1, data)]


# ----------------------------------------------------------------- the pty writer


def _drain(fd: int) -> bytes:
    os.set_blocking(fd, False)
    out = bytearray()
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return bytes(out)
        if not chunk:
            return bytes(out)
        out += chunk


def test_the_pty_writer_never_cuts_a_line_and_counts_what_it_drops() -> None:
    """Before: a partial os.write lost the rest of the line without a count."""
    end = PtyEnd()
    client = os.open(end.path, os.O_RDWR | os.O_NOCTTY)
    try:
        line = encode_frame(0x181, bytes.fromhex("3702FEFFFFFFE803"))  # 22 bytes
        n = (OUT_LIMIT + 200000) // len(line)  # more than the pty and the backlog hold
        for _ in range(n):  # nobody reads meanwhile
            end.write(line)
        got = _drain(client)
        for _ in range(1000):  # the reader catches up: the backlog follows in order
            if hasattr(end, "flush_out"):
                end.flush_out()
            more = _drain(client)
            if not more and not getattr(end, "pending_out", 0):
                break
            got += more
        assert got == line * (len(got) // len(line))  # whole lines only, none cut
        assert len(got) + end.dropped == n * len(line)  # every byte delivered or counted
        assert end.dropped > 0 and end.dropped % len(line) == 0
        assert end.dropped_writes == end.dropped // len(line)
    finally:
        os.close(client)
        end.close()


# ----------------------------------------------------------------- a second client


def test_a_second_client_opening_the_can_pty_is_reported(tmp_path) -> None:
    events: list[dict] = []
    server = RigServer(load_config(), "sync", echo=False)
    server.emit = events.append  # type: ignore[method-assign]
    try:
        server._on_can_bytes(b"C\rS8\r\rO\rO\r")  # the controller opens
        server._on_can_bytes(encode_frame(0x000, bytes((0x01, 1))))  # NMT start
        server._on_can_bytes(encode_frame(0x080, b""))  # SYNC: running
        assert events == [] and server.second_client_events == 0
        server._on_can_bytes(b"C\rS8\r\rO\rO\r")  # a second program opens the same pty
        assert server.second_client_events == 1
        assert "second program on the CAN pty" in events[-1]["message"]
        server._on_can_bytes(encode_frame(0x000, bytes((0x80, 1))))  # the controller leaves
        server._on_can_bytes(b"C\r")  # and closes: a clean exit is not reported
        server._on_can_bytes(b"C\rS8\r\rO\rO\r")  # the next run
        assert server.second_client_events == 1
    finally:
        server.close()


# ----------------------------------------------------------------- the encoder line


def test_a_request_corrupted_into_a_multi_turn_reset_is_a_fault_not_a_bad_sample() -> None:
    """One 2-bit error makes the routine 0x02 request a 0x62 (multi-turn reset); the
    encoder executes it and its count jumps by whole turns: the echo mismatch must be a
    fault, since the next sample would jump."""
    host, dev = serial_pair()
    up = LineFault()
    host.tx_fault = up
    pos = [2 * 131072 + 5]
    client = SerialEncoderClient(host)
    enc = VirtualSerialEncoder(dev, lambda: pos[0], 131072, 17, 16)

    def tick() -> int:
        client.request()
        enc.service()
        return client.read_reply(0.0)

    assert tick() == pos[0]
    up.corrupt_next(0, REQUEST_POSITION ^ REQUEST_MULTI_TURN_RESET)
    with pytest.raises(DriverFaultError, match="multi-turn reset") as exc:
        tick()
    assert exc.value.code == REQUEST_MULTI_TURN_RESET
