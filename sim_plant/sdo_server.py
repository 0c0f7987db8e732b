"""SDO server (CiA 301): expedited and segmented upload and download; block transfer is refused.

Transport-free: ``handle(data) -> response bytes | None`` takes the 8 data bytes
of a request (COB-ID 0x600 + node) and returns those of the response (COB-ID
0x580 + node). Reads and writes go through two callables so the device decides
what a write does (and may refuse it with an SDO abort code).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.canopen_codec import CodecError
from rt_ctrl.drivers.sdo_codec import SdoAbort, SdoKind
from rt_ctrl.errors import DriverError

# the request kinds as module names (an enum member read through its class is a
# descriptor call in Python 3.11; a supervision read-back comes every other tick)
_ABORT: Final = SdoKind.ABORT
_BLOCK: Final = SdoKind.BLOCK
_INITIATE_UPLOAD: Final = SdoKind.INITIATE_UPLOAD
_INITIATE_DOWNLOAD: Final = SdoKind.INITIATE_DOWNLOAD
_UPLOAD_SEGMENT: Final = SdoKind.UPLOAD_SEGMENT

#: Largest segmented download the server buffers [bytes] (the largest object of
#: configs/drive.eds is 36 bytes); a longer one is aborted with 0x05040005 (out of memory).
MAX_DOWNLOAD_BYTES = 1024

Reader = Callable[[int, int], bytes]
Writer = Callable[[int, int, bytes], None]


class SdoServer:
    """One SDO server channel. ``read(index, sub) -> bytes`` and ``write(index, sub, data)``
    raise a :class:`~rt_ctrl.errors.DriverError` whose ``code`` is the abort code."""

    def __init__(
        self, read: Reader, write: Writer, max_download_bytes: int = MAX_DOWNLOAD_BYTES
    ) -> None:
        self.max_download_bytes = max_download_bytes
        self._read = read
        self._write = write
        self._mode: SdoKind | None = None  # transfer in progress, if any
        self._index = 0
        self._sub = 0
        self._buf = bytearray()
        self._pos = 0
        self._toggle = 0
        self._size: int | None = None
        self.aborts_sent = 0

    def _abort(self, index: int, sub: int, code: int) -> bytes:
        self._mode = None
        self.aborts_sent += 1
        return sdo_codec.sdo_abort(index, sub, code)

    def handle(self, data: bytes | bytearray) -> bytes | None:
        """Serve one request; None where CiA 301 sends nothing (an abort from the client)."""
        try:
            req = sdo_codec.decode_sdo_request(data)
        except CodecError as exc:
            if exc.field == "dlc":
                return None  # not an SDO frame we can answer
            return self._abort(0, 0, SdoAbort.INVALID_COMMAND)
        kind = req.kind
        if kind is _ABORT:
            self._mode = None
            return None
        if kind is _BLOCK:
            return self._abort(req.index, req.subindex, SdoAbort.INVALID_COMMAND)
        if kind is _INITIATE_UPLOAD:
            return self._initiate_upload(req.index, req.subindex)
        if kind is _INITIATE_DOWNLOAD:
            return self._initiate_download(req)
        if kind is _UPLOAD_SEGMENT:
            return self._upload_segment(req.toggle)
        return self._download_segment(req)

    def _initiate_upload(self, index: int, sub: int) -> bytes:
        self._mode = None
        try:
            value = self._read(index, sub)
        except DriverError as exc:
            return self._abort(index, sub, exc.code or SdoAbort.GENERAL)
        if 1 <= len(value) <= 4:
            return sdo_codec.sdo_upload_response(index, sub, value)
        self._mode = SdoKind.UPLOAD_SEGMENT
        self._index, self._sub = index, sub
        self._buf = bytearray(value)
        self._pos = 0
        self._toggle = 0
        return (
            sdo_codec.sdo_upload_response(index, sub, value) if value else self._empty(index, sub)
        )

    def _empty(self, index: int, sub: int) -> bytes:
        # a zero-length value: segmented initiate with size 0, then one empty last segment
        return sdo_codec._mux(0x41, index, sub, b"\x00\x00\x00\x00")

    def _upload_segment(self, toggle: int) -> bytes:
        if self._mode is not SdoKind.UPLOAD_SEGMENT:
            return self._abort(self._index, self._sub, SdoAbort.INVALID_COMMAND)
        if toggle != self._toggle:
            return self._abort(self._index, self._sub, SdoAbort.TOGGLE_BIT)
        chunk = bytes(self._buf[self._pos : self._pos + 7])
        self._pos += len(chunk)
        last = self._pos >= len(self._buf)
        out = sdo_codec.sdo_upload_segment(toggle, chunk, last)
        self._toggle ^= 1
        if last:
            self._mode = None
        return out

    def _initiate_download(self, req: sdo_codec.SdoFrame) -> bytes:
        self._mode = None
        index, sub = req.index, req.subindex
        if req.expedited:
            try:
                self._write(index, sub, req.data)
            except DriverError as exc:
                return self._abort(index, sub, exc.code or SdoAbort.GENERAL)
            return sdo_codec.sdo_download_response(index, sub)
        if req.size is not None and req.size > self.max_download_bytes:
            return self._abort(index, sub, SdoAbort.OUT_OF_MEMORY)
        self._mode = SdoKind.DOWNLOAD_SEGMENT
        self._index, self._sub = index, sub
        self._buf = bytearray()
        self._toggle = 0
        self._size = req.size
        return sdo_codec.sdo_download_response(index, sub)

    def _download_segment(self, req: sdo_codec.SdoFrame) -> bytes:
        if self._mode is not SdoKind.DOWNLOAD_SEGMENT:
            return self._abort(self._index, self._sub, SdoAbort.INVALID_COMMAND)
        if req.toggle != self._toggle:
            return self._abort(self._index, self._sub, SdoAbort.TOGGLE_BIT)
        limit = self.max_download_bytes if self._size is None else self._size
        if len(self._buf) + len(req.data) > limit:
            # more than indicated, or than the server holds: refuse, keep nothing
            code = SdoAbort.OUT_OF_MEMORY if self._size is None else SdoAbort.LENGTH_TOO_HIGH
            self._buf = bytearray()
            return self._abort(self._index, self._sub, code)
        self._buf += req.data
        out = sdo_codec.sdo_download_segment_response(self._toggle)
        self._toggle ^= 1
        if req.last:
            self._mode = None
            if self._size is not None and self._size != len(self._buf):
                return self._abort(self._index, self._sub, SdoAbort.LENGTH_MISMATCH)
            try:
                self._write(self._index, self._sub, bytes(self._buf))
            except DriverError as exc:
                return self._abort(self._index, self._sub, exc.code or SdoAbort.GENERAL)
        return out
