"""Which TPDO1 is a sample: the freshness rules of the CiA 402 driver's tick.

Only the first TPDO1 after this tick's SYNC is a sample (docs/protocol.md). A TPDO1
queued before the SYNC answers an older one and is never used; a second TPDO1 for one
SYNC (a replayed, duplicated or foreign frame) latches a fault. With the drive's cycle
counter (``driver.cycle_counter_object``: the counter of the SYNC a TPDO answers, in
TPDO1's last byte) a late answer is told from this tick's even when it arrives after
the SYNC; without one a TPDO1 one period late is undetectable, which the summary says.

The counter runs 1..240 (CiA 301's SYNC counter, 0x1019) and wraps; 0 is the plain
SYNC without a counter. Every verdict goes to the driver's supervision, the one place
that latches faults and counts stale frames.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import can

from rt_ctrl.drivers.canopen_codec import SYNC_COUNTER_MAX
from rt_ctrl.drivers.cia402_supervision import DriveSupervision
from rt_ctrl.errors import DriverInitError

#: bring-up: this many TPDO1s in a row with the counter of no SYNC just sent fail it
TAG_MISMATCH_MAX: Final = 50
#: TPDO1 with the cycle counter: statusword, position, counter (codec's tagged layout)
_TAGGED_DLC: Final = 7


class SyncFreshness:
    """The counter of the SYNC about to be sent, and the verdict on each TPDO1.

    ``tagged`` says the drive reports the counter of the SYNC each TPDO answers
    (object ``cycle_counter_index``); ``is_active()`` says the drive is enabled
    (before it, a drive whose counter never matches fails the bring-up).
    """

    def __init__(
        self,
        supervision: DriveSupervision,
        node_id: int,
        cycle_counter_index: int,
        is_active: Callable[[], bool],
    ) -> None:
        self.supervision = supervision
        self.node_id = node_id
        self.cycle_counter_index = cycle_counter_index
        self.tagged = cycle_counter_index != 0
        self._is_active = is_active
        self.counter = 0  #: the counter of the last SYNC sent (0: none yet, or untagged)
        #: per counter value: a TPDO1 answering that SYNC was seen (a second one is a fault)
        self._answered = bytearray(SYNC_COUNTER_MAX + 1)
        self._got_tpdo1 = False  # untagged: this cycle's TPDO1 was taken
        self._mismatch_streak = 0  # bring-up: TPDO1s in a row that answer no SYNC of ours
        self.late = 0  #: tagged TPDO1s that carried another SYNC's counter

    def restart(self) -> None:
        """The drive was (re)started: its first SYNC carries counter 1 again."""
        self.counter = 0
        self.supervision.counter = 0

    def next_sync(self) -> int:
        """The counter of the SYNC the caller sends now (0: untagged, the plain SYNC)."""
        if not self.tagged:
            self._got_tpdo1 = False
            return 0
        c = self.counter + 1
        if c > SYNC_COUNTER_MAX:
            c = 1
        self.counter = c
        self.supervision.counter = c
        self._answered[c] = 0
        return c

    def after_sync(self, msg: can.Message, c: int) -> can.Message | None:
        """The first TPDO1 since the SYNC with counter ``c``: the sample, unless its
        counter says it answers another SYNC (late: never used; or a replay: a fault)."""
        if not self.tagged:
            self._got_tpdo1 = True
            return msg
        data = msg.data
        if len(data) != _TAGGED_DLC:
            return msg  # the decode names the malformed frame
        tag = data[6]
        if tag == c:
            self._answered[c] = 1
            self._mismatch_streak = 0
            return msg
        self._late_tagged(tag)
        return None

    def before_sync(self, msg: can.Message) -> None:
        """A TPDO1 queued before this tick's SYNC: it answers an older one, never a sample."""
        if not self.tagged:
            if self._got_tpdo1:
                self.second(0, msg)
            else:
                self._got_tpdo1 = True
                self.supervision.stale("a TPDO1 that answers an older SYNC (late, or a backlog)")
            return
        data = msg.data
        if len(data) == _TAGGED_DLC:
            self._late_tagged(data[6])
        else:
            self.supervision.frames_bad += 1  # malformed, and never a sample

    def second(self, c: int, msg: can.Message) -> None:
        """A TPDO1 after this SYNC's answer: none may follow (the drive sends one a SYNC)."""
        tag = msg.data[6] if self.tagged and len(msg.data) == _TAGGED_DLC else None
        if tag is not None and tag != c:
            what = f"a TPDO1 of SYNC {tag} right after SYNC {c}'s answer"
        else:
            what = f"a second TPDO1 for one SYNC{f' ({c})' if c else ''}"
        self.supervision.latch(
            f"{what} (node {self.node_id}): a replayed, duplicated or foreign frame; only "
            "the first answer to a SYNC is ever used"
        )

    def _late_tagged(self, tag: int) -> None:
        """A tagged TPDO1 with another SYNC's counter: late (its SYNC had no answer yet),
        or a second answer to one SYNC (a replay, a foreign producer): a fault."""
        known = 0 < tag <= SYNC_COUNTER_MAX
        if known and self._answered[tag]:
            self.supervision.latch(
                f"a second TPDO1 answers SYNC {tag} (node {self.node_id}): a replayed or "
                "foreign frame, never a sample"
            )
            return
        if known:
            self._answered[tag] = 1
        self.late += 1
        self.supervision.stale(
            f"a TPDO1 of SYNC counter {tag}, not of this tick's SYNC: never used"
        )
        if not self._is_active():
            self._mismatch_streak += 1
            if self._mismatch_streak > TAG_MISMATCH_MAX:
                raise DriverInitError(
                    f"node {self.node_id}: {self._mismatch_streak} TPDO1s in a row carry a "
                    f"counter of no SYNC just sent (the last {tag}): object "
                    f"0x{self.cycle_counter_index:04X} does not follow the SYNC counter "
                    "(driver.cycle_counter_object; 0 for a drive without one)"
                )
