"""Supervision of a running CiA 402 drive: every frame that is not this tick's answer.

A component of :class:`rt_ctrl.drivers.cia402_driver.Cia402Driver`, kept apart
because it is one idea: what the driver watches on the bus while it runs. Frames
other than the tick's TPDO1 come here (``other_frame``): TPDO2 (mode display, max
torque), EMCY, the drive's heartbeat (a boot-up means it restarted), another
master's SYNC, NMT, RPDO1 or SDO writes, and the answers to the round-robin SDO
readback (``poll``: one supervised object every ``poll_ticks`` ticks, its answer
taken in a later tick). Whatever is wrong latches one alarm (``latch``) that the
driver's ``read`` raises as a DriverFaultError naming the cause; the first EMCY
since enabling is kept.

The driver owns this object and tells it what it cannot see from the frames: the
tick's time (``t_s``), the counter of the SYNC just sent (``counter``), whether the
drive is enabled (``is_active``) and, after bring-up, what was configured
(``watch``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Final

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.canopen_codec import CodecError, NmtState
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.emcy_codes import describe
from rt_ctrl.drivers.sdo_codec import SdoKind
from rt_ctrl.errors import DriverFaultError

# the answers' kinds as module names (an enum member read through its class is a
# descriptor call in Python 3.11; a read-back is answered every other tick)
_ABORT: Final = SdoKind.ABORT
_INITIATE_UPLOAD: Final = SdoKind.INITIATE_UPLOAD

log = logging.getLogger("rt_ctrl.drivers.cia402_driver")


class DriveSupervision:
    """The drive's supervision: one latched alarm, the counters, the SDO read-back.

    ``is_active()`` says whether the drive is enabled (a mode or NMT change counts
    only then); ``emit(kind, text)`` reports an event (the driver's ``on_event``).
    """

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        *,
        tagged: bool,
        sdo_timeout_s: float,
        is_active: Callable[[], bool],
        emit: Callable[[str, str], None],
    ) -> None:
        self.bus = bus
        self.node_id = node_id
        self.tagged = tagged
        self.sdo_timeout_s = sdo_timeout_s
        self._is_active = is_active
        self._emit = emit
        self._tpdo2_cob = co.FC_TPDO2 + node_id
        self._emcy_cob = co.FC_EMCY + node_id
        self._hb_cob = co.FC_HEARTBEAT + node_id
        self._rpdo_cob = co.FC_RPDO1 + node_id
        self._sdo_tx_cob = co.FC_SDO_TX + node_id
        self._sdo_rx_cob = co.FC_SDO_RX + node_id
        self.alarm: str | None = None  #: the latched fault, raised by the driver's read
        self.alarm_code: int | None = None
        self.t_s = 0.0  #: the tick's time [s], set by the driver before it sends SYNC
        self.counter = 0  #: the counter of the SYNC just sent (0: none, or untagged)
        # what bring-up configured (watch); the defaults hold until then
        self.max_torque_nm = 0.0
        self.max_torque_pm = 0
        self.rated_torque_mnm = 1000
        self.torque_actual_margin_nm = 0.0
        # round-robin SDO read-back: (index, sub, data type, expected value)
        self.supervised: list[tuple[int, int, int, int]] = []
        self._poll_msgs: list[can.Message] = []
        self._poll_i = 0
        self.poll_wait: int | None = None  #: index into ``supervised`` of the read in flight
        self._poll_sent_t = 0.0
        self.poll_budget = 0  #: read-backs left in this round
        self.tpdo2_silent = 0  #: ticks since the last TPDO2
        self.tpdo2_counter = -1  #: the counter of the last tagged TPDO2
        self.torque_actual_pm = 0  #: 0x6077 of the last tagged TPDO2 [per mille]
        self.mode_display: int | None = None  #: 0x6061 of the last TPDO2
        self.max_torque_reported_pm = 0  #: 0x6072 of the last TPDO2 [per mille]
        self.last_emcy: co.Emergency | None = None
        self.first_emcy: co.Emergency | None = None  #: first EMCY since enabling
        self.emcy_count = 0  #: EMCYs with a non-zero code since enabling
        self.frames_bad = 0  #: malformed TPDO/EMCY/SDO frames seen
        self.tpdo_stale = 0  #: TPDO1s that answered an older SYNC (never used as a sample)
        self.polls_ok = 0  #: supervision reads answered and matching
        self.sdo_foreign = 0  #: SDO frames of another client seen (reads; a write faults)

    def watch(
        self,
        supervised: tuple[tuple[int, int, int, int], ...],
        *,
        rated_torque_mnm: int,
        max_torque_pm: int,
        max_torque_nm: float,
        margin_nm: float,
    ) -> None:
        """Supervise what bring-up configured, from the first poll on: the objects read
        back by SDO, (index, sub, data type, expected value), and the torque scaling."""
        self.max_torque_nm = max_torque_nm
        self.torque_actual_margin_nm = margin_nm
        self.max_torque_pm = max_torque_pm
        self.rated_torque_mnm = rated_torque_mnm
        self.supervised = list(supervised)
        self._poll_msgs = [
            can.Message(
                arbitration_id=self._sdo_rx_cob,
                data=sdo_codec.sdo_initiate_upload(index, sub),
                is_extended_id=False,
            )
            for index, sub, _, _ in self.supervised
        ]
        self._poll_i = 0
        self.poll_wait = None
        self.tpdo2_silent = 0

    def enabled(self) -> None:
        """The drive is enabled: from here on the first EMCY is the cause of a stop."""
        self.first_emcy = None
        self.emcy_count = 0
        self.tpdo2_silent = 0

    def raise_alarm(self) -> None:
        """Raise the latched fault, if there is one."""
        if self.alarm is not None:
            raise DriverFaultError(self.alarm, self.alarm_code)

    def latch(self, message: str, code: int | None = None) -> None:
        """Keep the first supervision fault; ``read`` raises it from now on."""
        if self.alarm is None:
            self.alarm = message
            self.alarm_code = code
            log.error("node %d: %s", self.node_id, message)
            self._emit("supervision", message)

    def stale(self, what: str) -> None:
        """Count a TPDO1 that is not this tick's answer; report the first and every 1000th.

        Not a fault: the sample used is still this SYNC's. Reported, because stale or
        doubled answers mean a late drive, a backlog or a bus that repeats frames."""
        self.tpdo_stale += 1
        n = self.tpdo_stale
        if n == 1 or n % 1000 == 0:
            log.warning("node %d: %s (%d so far)", self.node_id, what, n)
            self._emit("stale_frame", f"node {self.node_id}: {what} ({n} so far)")

    def other_frame(self, msg: can.Message) -> None:
        """Every frame that is not this tick's TPDO1: supervision, EMCY, SDO answers."""
        arb = msg.arbitration_id
        if arb == self._tpdo2_cob:
            self._on_tpdo2(msg.data)
        elif arb == self._emcy_cob:
            self._on_emcy(msg.data)
        elif arb == self._hb_cob:
            self._on_heartbeat(msg.data)
        elif arb == self._sdo_tx_cob:
            self._on_sdo_response(msg.data)
        elif arb == co.COB_SYNC:
            # CiA 301 allows one SYNC producer; the drive applies RPDOs and samples on
            # every SYNC it sees, so another one takes the timing out of our hands
            self.latch("another SYNC producer on the bus (COB-ID 0x080 not sent by this master)")
        elif arb == self._rpdo_cob:
            self.latch(f"another node sends RPDO1 (0x{arb:03X}): two controllers on one drive")
        elif arb == co.COB_NMT:
            self._on_foreign_nmt(msg.data)
        elif arb == self._sdo_rx_cob:
            self._on_foreign_sdo(msg.data)

    def _on_tpdo2(self, data: bytes | bytearray) -> None:
        try:
            if self.tagged:
                mode, max_pm, tq, tag = co.decode_tpdo2_tagged(data)
            else:
                mode, max_pm = co.decode_tpdo2(data)
        except CodecError:
            self.frames_bad += 1
            return
        if self.tagged:
            if tag != self.counter:
                return  # another SYNC's: what it says is not the drive's state now
            self.tpdo2_counter = tag
            self.torque_actual_pm = tq
        self.tpdo2_silent = 0
        self.mode_display = mode
        self.max_torque_reported_pm = max_pm
        if self._is_active():
            self.check_mode(mode, max_pm)

    def check_mode(self, mode: int, max_pm: int) -> None:
        if mode != ds.MODE_CST:
            self.latch(
                f"drive left cyclic synchronous torque: 0x6061 mode display = {mode}, "
                f"expected {ds.MODE_CST}"
            )
        elif max_pm != self.max_torque_pm:
            self.latch(
                f"drive object {ds.object_name(ds.OD_MAX_TORQUE)} changed: written "
                f"{self.max_torque_pm}, now {max_pm} per mille"
            )

    def _on_emcy(self, data: bytes | bytearray) -> None:
        try:
            e = co.decode_emcy(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        self.last_emcy = e
        if e.error_code != co.EMCY_ERROR_RESET:
            self.emcy_count += 1
            if self.first_emcy is None:
                self.first_emcy = e
        # an error reset (0x0000) is the drive saying it is well again: not a warning
        kind = "emcy" if e.error_code != co.EMCY_ERROR_RESET else "emcy_reset"
        self._emit(
            kind,
            f"node {self.node_id}: EMCY 0x{e.error_code:04X} {describe(e.error_code)} "
            f"(error register 0x{e.error_register:02X})",
        )

    def _on_heartbeat(self, data: bytes | bytearray) -> None:
        try:
            nmt = co.decode_heartbeat(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        if nmt is NmtState.BOOTUP:
            self.latch(
                f"drive node {self.node_id} restarted (boot-up message): the configuration "
                "written at bring-up is lost"
            )
        elif self._is_active() and nmt is not NmtState.OPERATIONAL:
            self.latch(f"drive left NMT operational: its heartbeat says {nmt.name}")

    def _on_foreign_nmt(self, data: bytes | bytearray) -> None:
        try:
            cmd, target = co.decode_nmt(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        if target in (0, self.node_id):
            self.latch(f"another NMT master sent {cmd.name} to node {target}")

    def _on_foreign_sdo(self, data: bytes | bytearray) -> None:
        self.sdo_foreign += 1
        try:
            req = sdo_codec.decode_sdo_request(bytes(data))
        except CodecError:
            return
        if req.kind is SdoKind.INITIATE_DOWNLOAD:
            self.latch(
                f"another SDO client writes {ds.object_name(req.index, req.subindex)} "
                f"of node {self.node_id}"
            )
        elif req.kind is SdoKind.DOWNLOAD_SEGMENT:
            self.latch(f"another SDO client writes to node {self.node_id} (segmented)")

    def _on_sdo_response(self, data: bytes | bytearray) -> None:
        i = self.poll_wait
        if i is None:
            return  # an answer to another client (counted on its request) or a late one
        index, sub, dt, expected = self.supervised[i]
        try:
            resp = sdo_codec.decode_sdo_response(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        if resp.index != index or resp.subindex != sub:
            return
        self.poll_wait = None
        # (the object's name is built only for a fault's reason: not on the tick's path)
        if resp.kind is _ABORT:
            self.latch(
                f"drive refused the supervision read of {ds.object_name(index, sub)}",
                resp.abort_code,
            )
            return
        if resp.kind is not _INITIATE_UPLOAD or not resp.expedited:
            self.latch(
                f"unexpected SDO answer to the supervision read of {ds.object_name(index, sub)}"
            )
            return
        try:
            value = sdo_codec.decode_value(dt, resp.data)
        except CodecError as exc:
            self.latch(f"supervision read of {ds.object_name(index, sub)}: {exc}")
            return
        if value != expected:
            self.latch(
                f"drive object {ds.object_name(index, sub)} changed: written {expected}, "
                f"now {value!r}"
            )
        else:
            self.polls_ok += 1
            if self.poll_budget > 0:
                self.poll()  # the next of this round's read-backs

    def poll(self) -> None:
        """Send the next supervision read, or fault on one unanswered for sdo_timeout_s."""
        if self.poll_wait is not None:
            if self.t_s - self._poll_sent_t > self.sdo_timeout_s:
                index, sub, _, _ = self.supervised[self.poll_wait]
                self.latch(
                    f"drive did not answer the supervision read of {ds.object_name(index, sub)}"
                    f" within {self.sdo_timeout_s * 1e3:.0f} ms"
                )
            return
        self.poll_budget -= 1
        i = self._poll_i
        self.bus.send(self._poll_msgs[i])
        self.poll_wait = i
        self._poll_sent_t = self.t_s
        self._poll_i = (i + 1) % len(self._poll_msgs)

    def left_enabled(self, drive_state: State) -> None:
        """Raise: the drive left OPERATION ENABLED (in ``drive_state``), with the first EMCY."""
        e = self.first_emcy
        cause = (
            f" (first EMCY 0x{e.error_code:04X} of {self.emcy_count} since enabling: "
            f"{describe(e.error_code)})"
            if e is not None
            else ""
        )
        raise DriverFaultError(
            f"drive left OPERATION ENABLED: {drive_state.name}{cause}",
            e.error_code if e is not None else None,
        )

    def over_limit(self, tq: int) -> None:
        """Latch and raise: torque actual ``tq`` [per mille] beyond the limit."""
        lim = self.max_torque_pm
        margin = (
            f" plus driver.torque_actual_margin_nm {self.torque_actual_margin_nm:g} Nm"
            if self.torque_actual_margin_nm
            else ""
        )
        self.latch(
            f"torque actual 0x6077 = {tq} per mille "
            f"({ds.torque_from_wire(tq, self.rated_torque_mnm):.3f} Nm) beyond the limit "
            f"{lim} per mille ({self.max_torque_nm:g} Nm){margin}"
        )
        raise DriverFaultError(self.alarm or "", self.alarm_code)

    def tpdo2_missing(self) -> None:
        """Latch and raise: TPDO2 silent too long."""
        # counted on ticks whose TPDO1 came: a drive silent altogether is the bad-sample
        # budget's business (a missing TPDO1 is a bad sample), not a supervision fault
        self.latch(
            f"no TPDO2 (mode display, max torque) for {self.tpdo2_silent - 1} ticks: "
            "the drive is not supervised"
        )
        raise DriverFaultError(self.alarm or "", self.alarm_code)
