"""Supervision of a running CiA 402 drive: every frame that is not this tick's answer.

A mixin of :class:`rt_ctrl.drivers.cia402_driver.Cia402Driver`, kept apart because
it is one idea: what the driver watches on the bus while it runs. Frames other than
the tick's TPDO1 come here (``_other_frame``): TPDO2 (mode display, max torque),
EMCY, the drive's heartbeat (a boot-up means it restarted), another master's SYNC,
NMT, RPDO1 or SDO writes, and the answers to the round-robin SDO readback
(``_poll``: one supervised object every ``poll_ticks`` ticks, its answer taken in a
later tick). Whatever is wrong latches one alarm (``_latch``) that ``read`` raises
as a DriverFaultError naming the cause; the first EMCY since enabling is kept.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.canopen_codec import CodecError, NmtState, SdoKind
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.errors import DriverFaultError

log = logging.getLogger("rt_ctrl.drivers.cia402_driver")


class DriveSupervision:
    """The supervision half of Cia402Driver (its state is set in Cia402Driver.__init__)."""

    # the driver's state this mixin reads and keeps (declared for the type checker)
    bus: can.BusABC
    node_id: int
    state: DriverState
    drive_state: State
    on_event: Callable[[str, str], None] | None
    max_torque_nm: float
    max_torque_pm: int
    torque_actual_margin_nm: float
    rated_torque_mnm: int
    sdo_timeout_s: float
    _alarm: str | None
    _alarm_code: int | None
    _t: float
    _tpdo2_cob: int
    _tpdo2_silent: int
    _emcy_cob: int
    _hb_cob: int
    _rpdo_cob: int
    _sdo_tx_cob: int
    _sdo_rx_cob: int
    _supervised: list[tuple[int, int, int, int]]
    _poll_msgs: list[can.Message]
    _poll_i: int
    _poll_wait: int | None
    _poll_sent_t: float
    _poll_budget: int
    mode_display: int | None
    max_torque_reported_pm: int
    last_emcy: co.Emergency | None
    first_emcy: co.Emergency | None
    emcy_count: int
    frames_bad: int
    tpdo_stale: int
    polls_ok: int
    tagged: bool
    _counter: int
    _tpdo2_counter: int
    torque_actual_pm: int
    sdo_foreign: int

    def _latch(self, message: str, code: int | None = None) -> None:
        """Keep the first supervision fault; ``read`` raises it from now on."""
        if self._alarm is None:
            self._alarm = message
            self._alarm_code = code
            log.error("node %d: %s", self.node_id, message)
            if self.on_event is not None:
                self.on_event("supervision", message)

    def _stale(self, what: str) -> None:
        """Count a TPDO1 that is not this tick's answer; report the first and every 1000th.

        Not a fault: the sample used is still this SYNC's. Reported, because stale or
        doubled answers mean a late drive, a backlog or a bus that repeats frames."""
        self.tpdo_stale += 1
        n = self.tpdo_stale
        if n == 1 or n % 1000 == 0:
            log.warning("node %d: %s (%d so far)", self.node_id, what, n)
            if self.on_event is not None:
                self.on_event("stale_frame", f"node {self.node_id}: {what} ({n} so far)")

    def _other_frame(self, msg: can.Message) -> None:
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
            self._latch("another SYNC producer on the bus (COB-ID 0x080 not sent by this master)")
        elif arb == self._rpdo_cob:
            self._latch(f"another node sends RPDO1 (0x{arb:03X}): two controllers on one drive")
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
            if tag != self._counter:
                return  # another SYNC's: what it says is not the drive's state now
            self._tpdo2_counter = tag
            self.torque_actual_pm = tq
        self._tpdo2_silent = 0
        self.mode_display = mode
        self.max_torque_reported_pm = max_pm
        if self.state is DriverState.ACTIVE:
            self._check_mode(mode, max_pm)

    def _check_mode(self, mode: int, max_pm: int) -> None:
        if mode != ds.MODE_CST:
            self._latch(
                f"drive left cyclic synchronous torque: 0x6061 mode display = {mode}, "
                f"expected {ds.MODE_CST}"
            )
        elif max_pm != self.max_torque_pm:
            self._latch(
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
        if self.on_event is not None:
            self.on_event("emcy", f"node {self.node_id}: EMCY 0x{e.error_code:04X}")

    def _on_heartbeat(self, data: bytes | bytearray) -> None:
        try:
            nmt = co.decode_heartbeat(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        if nmt is NmtState.BOOTUP:
            self._latch(
                f"drive node {self.node_id} restarted (boot-up message): the configuration "
                "written at bring-up is lost"
            )
        elif self.state is DriverState.ACTIVE and nmt is not NmtState.OPERATIONAL:
            self._latch(f"drive left NMT operational: its heartbeat says {nmt.name}")

    def _on_foreign_nmt(self, data: bytes | bytearray) -> None:
        try:
            cmd, target = co.decode_nmt(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        if target in (0, self.node_id):
            self._latch(f"another NMT master sent {cmd.name} to node {target}")

    def _on_foreign_sdo(self, data: bytes | bytearray) -> None:
        self.sdo_foreign += 1
        try:
            req = co.decode_sdo_request(bytes(data))
        except CodecError:
            return
        if req.kind is SdoKind.INITIATE_DOWNLOAD:
            self._latch(
                f"another SDO client writes {ds.object_name(req.index, req.subindex)} "
                f"of node {self.node_id}"
            )
        elif req.kind is SdoKind.DOWNLOAD_SEGMENT:
            self._latch(f"another SDO client writes to node {self.node_id} (segmented)")

    def _on_sdo_response(self, data: bytes | bytearray) -> None:
        i = self._poll_wait
        if i is None:
            return  # an answer to another client (counted on its request) or a late one
        index, sub, dt, expected = self._supervised[i]
        try:
            resp = co.decode_sdo_response(bytes(data))
        except CodecError:
            self.frames_bad += 1
            return
        if resp.index != index or resp.subindex != sub:
            return
        self._poll_wait = None
        name = ds.object_name(index, sub)
        if resp.kind is SdoKind.ABORT:
            self._latch(f"drive refused the supervision read of {name}", resp.abort_code)
            return
        if resp.kind is not SdoKind.INITIATE_UPLOAD or not resp.expedited:
            self._latch(f"unexpected SDO answer to the supervision read of {name}")
            return
        try:
            value = co.decode_value(dt, resp.data)
        except CodecError as exc:
            self._latch(f"supervision read of {name}: {exc}")
            return
        if value != expected:
            self._latch(f"drive object {name} changed: written {expected}, now {value!r}")
        else:
            self.polls_ok += 1
            if self._poll_budget > 0:
                self._poll()  # the next of this round's read-backs

    def _poll(self) -> None:
        """Send the next supervision read, or fault on one unanswered for sdo_timeout_s."""
        if self._poll_wait is not None:
            if self._t - self._poll_sent_t > self.sdo_timeout_s:
                index, sub, _, _ = self._supervised[self._poll_wait]
                self._latch(
                    f"drive did not answer the supervision read of {ds.object_name(index, sub)}"
                    f" within {self.sdo_timeout_s * 1e3:.0f} ms"
                )
            return
        self._poll_budget -= 1
        i = self._poll_i
        self.bus.send(self._poll_msgs[i])
        self._poll_wait = i
        self._poll_sent_t = self._t
        self._poll_i = (i + 1) % len(self._poll_msgs)

    def _left_enabled(self) -> None:
        e = self.first_emcy
        cause = (
            f" (first EMCY 0x{e.error_code:04X} of {self.emcy_count} since enabling)"
            if e is not None
            else ""
        )
        raise DriverFaultError(
            f"drive left OPERATION ENABLED: {self.drive_state.name}{cause}",
            e.error_code if e is not None else None,
        )

    def _over_limit(self, tq: int) -> None:
        lim = self.max_torque_pm
        margin = (
            f" plus driver.torque_actual_margin_nm {self.torque_actual_margin_nm:g} Nm"
            if self.torque_actual_margin_nm
            else ""
        )
        self._latch(
            f"torque actual 0x6077 = {tq} per mille "
            f"({ds.torque_from_wire(tq, self.rated_torque_mnm):.3f} Nm) beyond the limit "
            f"{lim} per mille ({self.max_torque_nm:g} Nm){margin}"
        )
        raise DriverFaultError(self._alarm or "", self._alarm_code)

    def _tpdo2_missing(self) -> None:
        # counted on ticks whose TPDO1 came: a drive silent altogether is the bad-sample
        # budget's business (a missing TPDO1 is a bad sample), not a supervision fault
        self._latch(
            f"no TPDO2 (mode display, max torque) for {self._tpdo2_silent - 1} ticks: "
            "the drive is not supervised"
        )
        raise DriverFaultError(self._alarm or "", self._alarm_code)
