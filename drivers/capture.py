"""A CAN capture tap: every frame the master sends and receives, packed off the hot path.

:class:`CaptureBus` wraps any python-can bus (a socketcan or SLCAN bus, a
:class:`~rt_ctrl.drivers.can_hub.HubBus` endpoint) and packs each frame it sends
or receives into a preallocated buffer (``struct.pack_into``, no allocation);
whole buffers go to ``put(rows)`` (the record's sink: the writer process turns
them into a python-can log file, BLF/ASC/candump/...). Nothing here formats,
writes a file or takes a lock. Frames are timestamped with the wall clock at the
tap (``time.time``: log formats want absolute time).

Why not a second reader on the adapter: a pseudo-terminal has one reading end, so
a second program reading it steals bytes from the driver; on socketcan ``candump
-l can0`` is a real second reader and works (docs/protocol.md).
"""

from __future__ import annotations

import importlib.util
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
from can.io.logger import MESSAGE_WRITERS

#: one captured frame: time [s since the epoch], arbitration id, flags, dlc, 8 data bytes
CAN_FRAME = struct.Struct("<dIBB8s")
FLAG_RX, FLAG_EXTENDED, FLAG_ERROR, FLAG_REMOTE = 1, 2, 4, 8


#: log formats whose python-can writer needs a package python-can does not bring
_FORMAT_NEEDS = {".mf4": ("asammdf", "pip install 'rt-ctrl[mf4]'")}
#: python-can formats a capture is refused in, and why: it must keep every frame and
#: read back (the writer checks that at the end: frames written = frames seen)
_REFUSED = {
    ".txt": "python-can writes it (a printout) but cannot read it back",
    ".db": "python-can's SQLite writer drops the frames its thread has not stored yet when "
    "it stops (501 of 8475 kept in a test)",
}
#: the capture formats: python-can writes and reads them back, keeping every frame
CAPTURE_FORMATS = tuple(sorted(set(MESSAGE_WRITERS) - set(_REFUSED)))


def load_mf4() -> bool:
    """Make python-can's MF4 reader and writer usable; False without asammdf.

    The CLIs keep asammdf from being imported with python-can (it brings pandas: 0.3 s
    and 48 MB a command, rt_ctrl/cli/__init__.py); a command that writes or reads MF4
    asks for it here, and python-can's mf4 module is loaded again with it."""
    if "asammdf" in sys.modules and sys.modules["asammdf"] is None:
        del sys.modules["asammdf"]
    if importlib.util.find_spec("asammdf") is None:
        return False
    import can.io.mf4 as mf4

    if mf4.asammdf is None:
        importlib.reload(mf4)  # its classes read these module globals when they start
    return mf4.asammdf is not None


def can_log_problem(path: str | Path) -> str | None:
    """Why a capture cannot be written to ``path`` (its extension), or None.

    Asked before a run, so that a capture the writer process could not open, or one
    that would lose frames or not read back, is a refusal at the start instead of a
    run that records less than it saw."""
    suffix = Path(path).suffix.lower()
    if suffix in _REFUSED:
        return f"expected one of {', '.join(CAPTURE_FORMATS)}, got {suffix}: {_REFUSED[suffix]}"
    if suffix not in MESSAGE_WRITERS:
        known = ", ".join(CAPTURE_FORMATS)
        got = repr(Path(path).suffix) if suffix else "no extension"
        return f"expected a file ending in one of {known} (python-can's log formats), got {got}"
    need = _FORMAT_NEEDS.get(suffix)
    if need is not None and not load_mf4():
        return f"{suffix} logs need the {need[0]} package ({need[1]}), which is not installed"
    return None


def unpack_frames(payload: bytes) -> list[can.Message]:
    """The frames of a capture buffer as python-can messages (for the log writers)."""
    out = []
    for t, arb, flags, dlc, data in CAN_FRAME.iter_unpack(payload):
        out.append(
            can.Message(
                timestamp=t,
                arbitration_id=arb,
                is_extended_id=bool(flags & FLAG_EXTENDED),
                is_error_frame=bool(flags & FLAG_ERROR),
                is_remote_frame=bool(flags & FLAG_REMOTE),
                is_rx=bool(flags & FLAG_RX),
                dlc=dlc,
                data=data[:dlc],
                channel="rt-ctrl",
            )
        )
    return out


class CanCapture:
    """The capture buffer: ``frames`` frames preallocated, handed to ``put`` when full."""

    def __init__(self, put: Callable[[memoryview], None], frames: int = 512) -> None:
        self._put = put
        self._size = CAN_FRAME.size
        self._buf = bytearray(frames * self._size)
        self._view = memoryview(self._buf)
        self._cap = frames
        self._n = 0
        self._pack = CAN_FRAME.pack_into
        self._clock = time.time
        self.frames = 0  #: frames captured so far

    def add(self, msg: can.Message, rx: bool) -> None:
        flags = (
            (FLAG_RX if rx else 0)
            | (FLAG_EXTENDED if msg.is_extended_id else 0)
            | (FLAG_ERROR if msg.is_error_frame else 0)
            | (FLAG_REMOTE if msg.is_remote_frame else 0)
        )
        n = self._n
        data = msg.data
        self._pack(
            self._buf, n * self._size, self._clock(), msg.arbitration_id, flags,
            len(data), bytes(data),
        )  # fmt: skip
        n += 1
        self.frames += 1
        if n == self._cap:
            self._put(self._view)
            n = 0
        self._n = n

    def flush(self) -> None:
        if self._n:
            self._put(self._view[: self._n * self._size])
            self._n = 0


class CaptureBus(can.BusABC):
    """``bus`` with every frame sent and received copied into ``capture``."""

    def __init__(self, bus: can.BusABC, capture: CanCapture) -> None:
        self.inner = bus
        self.capture = capture
        self.channel_info = f"capture of {getattr(bus, 'channel_info', bus)}"
        super().__init__(channel=getattr(bus, "channel", None) or "capture")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self.capture.add(msg, rx=False)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.capture.add(msg, rx=True)
        return msg, True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        # BusABC.recv applies software filters and timeouts around _recv_internal; the
        # inner bus does both already, so one call through is exact and cheaper
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.capture.add(msg, rx=True)
        return msg

    def shutdown(self) -> None:
        try:
            self.capture.flush()
        finally:
            super().shutdown()
            self.inner.shutdown()
