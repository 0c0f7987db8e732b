"""Drive-side playback of a CAN capture: the recorded drive answers a live master.

A capture taken at the master (``rt-ctrl run --can-log``, or ``candump -l`` on the
lab bus) holds the master's frames (tx) and the drive's (rx) in bus order.
:class:`CapturePlayback` stands where the virtual drive stands (``on_frame(arb,
data)`` in, ``send(arb, data)`` out): each frame the master sends is matched to the
next master frame of the capture, and the drive frames that followed it in the
capture are sent back. So a capture of the real drive's bring-up and cycle can be
replayed against the cia402 driver at a desk. Where the master's frames first
differ from the capture is kept (:attr:`first_difference`); playback goes on after
a difference in payload (same COB-ID: a different torque, say) and stops answering
at a difference in COB-ID, where the two conversations no longer line up.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

Send = Callable[[int, bytes], None]


@dataclass(frozen=True)
class CapturedFrame:
    """One frame of a capture: who sent it (``from_master``), COB-ID and payload."""

    from_master: bool
    arbitration_id: int
    data: bytes


@dataclass(frozen=True)
class Difference:
    """Where the live master first differed from the capture."""

    index: int  #: index of the master frame (0 = the master's first frame)
    expected: CapturedFrame | None  #: None: the capture had no more master frames
    got: CapturedFrame

    def __str__(self) -> str:
        def fmt(f: CapturedFrame | None) -> str:
            return "end of capture" if f is None else f"0x{f.arbitration_id:03X} [{f.data.hex()}]"

        return f"master frame {self.index}: capture has {fmt(self.expected)}, got {fmt(self.got)}"


def load_capture(path: str | Path, master_is_rx: bool = False) -> list[CapturedFrame]:
    """A capture file (any format python-can reads) as frames in bus order.

    A capture taken by the master marks the drive's frames as received (``is_rx``).
    A capture taken by a passive reader (candump) marks every frame as received: then
    the master is told apart by COB-ID, ``master_is_rx=True``: NMT (0x000), SYNC
    (0x080), RPDOs (0x200-0x5FF), SDO requests (0x600-0x67F) and heartbeats of
    nodes other than the drive are the master's. Error frames are skipped.
    """
    import can

    out = []
    for msg in can.LogReader(str(path)):
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        arb = msg.arbitration_id
        if master_is_rx:
            from_master = arb in (0x000, 0x080) or 0x200 <= arb < 0x580 or 0x600 <= arb < 0x680
        else:
            from_master = not msg.is_rx
        out.append(CapturedFrame(from_master, arb, bytes(msg.data)))
    return out


class CapturePlayback:
    """Answers a master with the drive frames of ``frames``, matched to the master's in order."""

    def __init__(self, frames: Iterable[CapturedFrame], send: Send) -> None:
        self.frames = list(frames)
        self._send = send
        self._i = 0  # next frame of the capture to match or send
        self.master_frames = 0  #: frames the live master sent
        self.matched = 0  #: of those, equal to the capture in COB-ID and payload
        self.first_difference: Difference | None = None
        self.stopped = False  #: the conversations no longer line up: no more answers
        self._send_drive_frames()  # a capture may open with the drive's boot-up

    @property
    def finished(self) -> bool:
        """Every frame of the capture has been matched or sent."""
        return self._i >= len(self.frames)

    def on_frame(self, arb: int, data: bytes) -> None:
        got = CapturedFrame(True, arb, bytes(data))
        index = self.master_frames
        self.master_frames += 1
        if self.stopped:
            return
        expected = self.frames[self._i] if self._i < len(self.frames) else None
        if expected is None or expected.arbitration_id != arb:
            self._differ(index, expected, got)
            self.stopped = True
            return
        if expected.data != got.data:
            self._differ(index, expected, got)
        else:
            self.matched += 1
        self._i += 1
        self._send_drive_frames()

    def _differ(self, index: int, expected: CapturedFrame | None, got: CapturedFrame) -> None:
        if self.first_difference is None:
            self.first_difference = Difference(index, expected, got)

    def _send_drive_frames(self) -> None:
        frames, i = self.frames, self._i
        while i < len(frames) and not frames[i].from_master:
            f = frames[i]
            i += 1
            self._i = i  # a frame sent back may make the master send at once (the hub)
            self._send(f.arbitration_id, f.data)
        self._i = i

    def report(self) -> str:
        """One paragraph: how far the playback got and where the master first differed."""
        total = sum(1 for f in self.frames if f.from_master)
        head = (
            f"playback: the master sent {self.master_frames} frames, {self.matched} equal to the "
            f"capture's {total} master frames"
        )
        if self.first_difference is None:
            return head + "; no difference"
        return head + f"; first difference at {self.first_difference}"
