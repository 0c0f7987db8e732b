"""A blocking SDO client (CiA 301, expedited and segmented) on a python-can bus.

Used only at bring-up and shutdown, never in the tick. Frames that are not the
awaited SDO response (PDOs, heartbeats, EMCY, and an initiate or abort answer
for another object: a late answer to the driver's non-blocking supervision
read) are handed to ``on_other`` so the owner of the link does not lose them.
Every failure is a typed :class:`~rt_ctrl.errors.DriverError`: a python-can
error or a garbled adapter line (python-can's slcan raises ValueError) becomes
:class:`~rt_ctrl.errors.DriverIOError`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.canopen_codec import CodecError
from rt_ctrl.drivers.sdo_codec import SdoKind
from rt_ctrl.errors import DriverIOError, DriverTimeoutError


class SdoAbortedError(DriverIOError):
    """The server aborted the transfer; ``code`` is the SDO abort code."""


class SdoClient:
    """SDO client channel to node ``node_id`` on ``bus``; every wait is at most ``timeout_s``."""

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        timeout_s: float = 0.1,
        on_other: Callable[[can.Message], None] | None = None,
    ) -> None:
        self.bus = bus
        self.node_id = node_id
        self.timeout_s = timeout_s
        self._on_other = on_other
        self._rx = co.FC_SDO_TX + node_id
        self._tx = co.FC_SDO_RX + node_id

    def _request(self, data: bytes, mux: tuple[int, int] | None = None) -> sdo_codec.SdoFrame:
        """Send one request, return its answer. ``mux`` (index, sub): an initiate or
        abort answer for another object is not this one's and is passed on."""
        try:
            return self._exchange(data, mux)
        except can.CanError as exc:
            raise DriverIOError(f"SDO: CAN: {exc}") from exc
        except ValueError as exc:
            raise DriverIOError(f"SDO: malformed frame from the adapter: {exc}") from exc

    def _exchange(self, data: bytes, mux: tuple[int, int] | None) -> sdo_codec.SdoFrame:
        self.bus.send(can.Message(arbitration_id=self._tx, data=data, is_extended_id=False))
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            msg = self.bus.recv(max(left, 0.0))
            if msg is None:
                if left <= 0.0:
                    raise DriverTimeoutError(f"SDO: node {self.node_id} did not answer")
                continue
            if msg.arbitration_id != self._rx or msg.is_extended_id:
                if self._on_other is not None:
                    self._on_other(msg)
                continue
            resp = sdo_codec.decode_sdo_response(bytes(msg.data))
            if (
                mux is not None
                and resp.kind in (SdoKind.ABORT, SdoKind.INITIATE_UPLOAD, SdoKind.INITIATE_DOWNLOAD)
                and (resp.index, resp.subindex) != mux
            ):
                if self._on_other is not None:
                    self._on_other(msg)
                continue
            if resp.kind is SdoKind.ABORT:
                raise SdoAbortedError(
                    f"SDO abort on 0x{resp.index:04X} sub {resp.subindex}", code=resp.abort_code
                )
            return resp

    def _expect(self, resp: sdo_codec.SdoFrame, kind: SdoKind, index: int, sub: int) -> None:
        if resp.kind is not kind or resp.index != index or resp.subindex != sub:
            raise CodecError("sdo", f"unexpected response {resp!r} to 0x{index:04X} sub {sub}")

    def upload(self, index: int, sub: int) -> bytes:
        """Read an object's bytes (expedited or segmented)."""
        resp = self._request(sdo_codec.sdo_initiate_upload(index, sub), (index, sub))
        self._expect(resp, SdoKind.INITIATE_UPLOAD, index, sub)
        if resp.expedited:
            return resp.data
        out = bytearray()
        toggle = 0
        while True:
            seg = self._request(sdo_codec.sdo_upload_segment_request(toggle))
            if seg.kind is not SdoKind.UPLOAD_SEGMENT or seg.toggle != toggle:
                self._abort(index, sub, sdo_codec.SdoAbort.TOGGLE_BIT)
            out += seg.data
            if seg.last:
                break
            toggle ^= 1
        if resp.size is not None and resp.size != len(out):
            raise CodecError("sdo_size", f"indicated {resp.size} bytes, got {len(out)}")
        return bytes(out)

    def download(self, index: int, sub: int, data: bytes) -> None:
        """Write an object's bytes (expedited up to 4 bytes, segmented beyond)."""
        resp = self._request(sdo_codec.sdo_initiate_download(index, sub, data), (index, sub))
        self._expect(resp, SdoKind.INITIATE_DOWNLOAD, index, sub)
        if len(data) <= 4:
            return
        toggle = 0
        for pos in range(0, len(data), 7):
            chunk = data[pos : pos + 7]
            last = pos + 7 >= len(data)
            seg = self._request(sdo_codec.sdo_download_segment(toggle, chunk, last))
            if seg.kind is not SdoKind.DOWNLOAD_SEGMENT or seg.toggle != toggle:
                self._abort(index, sub, sdo_codec.SdoAbort.TOGGLE_BIT)
            toggle ^= 1

    def _abort(self, index: int, sub: int, code: int) -> None:
        try:
            self.bus.send(
                can.Message(
                    arbitration_id=self._tx,
                    data=sdo_codec.sdo_abort(index, sub, code),
                    is_extended_id=False,
                )
            )
        except can.CanError as exc:
            raise DriverIOError(f"SDO: CAN: {exc}") from exc
        raise CodecError("sdo", f"transfer of 0x{index:04X} sub {sub} aborted", code=code)

    def read(self, index: int, sub: int, data_type: int) -> int | str | bytes:
        return sdo_codec.decode_value(data_type, self.upload(index, sub))

    def write(self, index: int, sub: int, data_type: int, value: int | str | bytes) -> None:
        self.download(index, sub, sdo_codec.encode_value(data_type, value))
