"""Drive-side playback of a CAN capture: the recorded drive answers a live master.

A capture taken at the master (``rt-ctrl run --can-log``, or ``candump -l`` on the
lab bus) holds the master's frames (tx) and the drive's (rx) in bus order.
:class:`CapturePlayback` stands where the virtual drive stands (``on_frame(arb,
data)`` in, ``send(arb, data)`` out) and answers each frame the master sends with
the drive frames the capture has for it, so a capture of the real drive's bring-up
and cycle runs again at a desk.

Matching is by kind and content, not by the strict order of the capture: a
wall-clock capture interleaves frames of different kinds as the clocks fell (the
heartbeat before the SYNC in one tick, after it in the next), and a live master
does not repeat that. So the master's frames are matched per COB-ID, in order
within it (the n-th SYNC to the capture's n-th SYNC, the n-th SDO request to its
n-th); and each drive frame of the capture belongs to the master frame that caused
it: a TPDO to the SYNC before it, an SDO response to the SDO request before it on
that channel, anything else (heartbeat, EMCY) to the master frame just before it.
An SDO request is matched by its content as well: to the capture's first unused request
of the same bytes on that channel, so its answer is the captured answer to that object,
never another object's. A wall-clock master reads its drive's objects on its own clock (the
supervision's reads, every few ms), so a run slower or longer than the captured one sends
more of them than the capture holds; a request equal to one the capture answered before is
answered again as the capture answered it (counted in :attr:`repeated`, not a difference).
Where the master first differs from the capture is kept (:attr:`first_difference`):
a payload that differs (a different torque; the answer is sent all the same; an SDO
request the capture never had is not answered), or a frame of a kind the capture has no
more of (nothing is sent for it).
"""

from __future__ import annotations

from collections import deque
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
    expected: CapturedFrame | None  #: None: the capture had no more frames of that COB-ID
    got: CapturedFrame

    def __str__(self) -> str:
        def fmt(f: CapturedFrame | None) -> str:
            if f is None:
                return f"no more frames of 0x{self.got.arbitration_id:03X}"
            return f"0x{f.arbitration_id:03X} [{f.data.hex()}]"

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

    if str(path).lower().endswith(".mf4"):
        from rt_ctrl.drivers.capture import load_mf4

        load_mf4()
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


#: the drive's frames answering a SYNC: TPDO1..4 (0x180..0x57F)
_TPDO = range(0x180, 0x580)
_SDO_TX = range(0x580, 0x600)  #: SDO responses (0x580 + node), answering 0x600 + node


@dataclass
class _Exchange:
    """One master frame of the capture and the drive frames it caused."""

    frame: CapturedFrame
    answers: list[CapturedFrame]


class CapturePlayback:
    """Answers a master with the drive frames of ``frames``, matched by COB-ID and content."""

    def __init__(self, frames: Iterable[CapturedFrame], send: Send) -> None:
        self.frames = list(frames)
        self._send = send
        self.master_frames = 0  #: frames the live master sent
        self.matched = 0  #: of those, equal to the capture's frame of their kind and place
        #: SDO requests the capture had no more of, answered as it answered the same before
        self.repeated = 0
        self._answered: dict[tuple[int, bytes], list[CapturedFrame]] = {}
        self.first_difference: Difference | None = None
        self._leading: list[CapturedFrame] = []  # drive frames before any master frame
        self._queues: dict[int, deque[_Exchange]] = {}
        self._pending = 0  # exchanges not yet matched
        self._build()
        for f in self._leading:  # a capture may open with the drive's boot-up
            self._send(f.arbitration_id, f.data)

    def _build(self) -> None:
        last: _Exchange | None = None
        last_sync: _Exchange | None = None
        last_sdo: dict[int, _Exchange] = {}
        for f in self.frames:
            if f.from_master:
                ex = _Exchange(f, [])
                self._queues.setdefault(f.arbitration_id, deque()).append(ex)
                self._pending += 1
                last = ex
                if f.arbitration_id == 0x080:
                    last_sync = ex
                elif 0x600 <= f.arbitration_id < 0x680:
                    last_sdo[f.arbitration_id] = ex
                continue
            owner = last
            if f.arbitration_id in _TPDO and last_sync is not None:
                owner = last_sync
            elif f.arbitration_id in _SDO_TX:
                owner = last_sdo.get(f.arbitration_id + 0x80, last)
            if owner is None:
                self._leading.append(f)
            else:
                owner.answers.append(f)

    @property
    def stopped(self) -> bool:
        """Every master frame of the capture has been matched: nothing left to answer."""
        return self._pending == 0

    @property
    def finished(self) -> bool:
        """Every frame of the capture has been matched or sent."""
        return self._pending == 0

    def on_frame(self, arb: int, data: bytes) -> None:
        got = CapturedFrame(True, arb, bytes(data))
        index = self.master_frames
        self.master_frames += 1
        queue = self._queues.get(arb)
        if 0x600 <= arb < 0x680:
            self._on_sdo_request(index, got, queue)
            return
        if not queue:
            self._differ(index, None, got)
            return
        ex = queue.popleft()
        self._pending -= 1
        if ex.frame.data != got.data:
            self._differ(index, ex.frame, got)
        else:
            self.matched += 1
        for f in ex.answers:
            self._send(f.arbitration_id, f.data)

    def _on_sdo_request(
        self, index: int, got: CapturedFrame, queue: deque[_Exchange] | None
    ) -> None:
        """An SDO request: the capture's first unused request of the same bytes answers it;
        else the answer the capture gave the same request before; else it is a difference."""
        key = (got.arbitration_id, got.data)
        for i, ex in enumerate(queue or ()):
            if ex.frame.data == got.data:
                assert queue is not None
                del queue[i]
                self._pending -= 1
                self.matched += 1
                self._answered[key] = ex.answers
                break
        else:
            if key not in self._answered:
                self._differ(index, queue[0].frame if queue else None, got)
                return
            self.repeated += 1
        for f in self._answered[key]:
            self._send(f.arbitration_id, f.data)

    def _differ(self, index: int, expected: CapturedFrame | None, got: CapturedFrame) -> None:
        if self.first_difference is None:
            self.first_difference = Difference(index, expected, got)

    def report(self) -> str:
        """One paragraph: how far the playback got and where the master first differed."""
        total = sum(1 for f in self.frames if f.from_master)
        head = (
            f"playback: the master sent {self.master_frames} frames, {self.matched} equal to the "
            f"capture's {total} master frames (matched by COB-ID, in order within each)"
        )
        if self.repeated:
            head += (
                f"; {self.repeated} SDO request(s) the capture had no more of answered as it "
                "answered the same request before"
            )
        if self.first_difference is None:
            return head + "; no difference"
        return head + f"; first difference at {self.first_difference}"
