"""The controller's driver for a CiA 402 drive in cyclic synchronous torque (mode 10).

The controller is NMT master, the one SYNC producer at the loop rate and heartbeat
producer; the drive consumes the heartbeat and reacts per 0x6007 if it stops.
Per tick (docs/protocol.md):

* ``read(t)``: take every frame already queued (they answer older SYNCs: a TPDO1
  among them is stale and never used), send SYNC and call ``on_sync(t)`` (a
  sensor beside the drive requests its sample there: drivers/sensed.py), wait at
  most the read timeout for the TPDO1 that answers it (statusword, position
  actual 0x6064, torque actual 0x6077), then take what else is queued (TPDO2:
  mode display 0x6061, max torque 0x6072; a newer TPDO1 replaces the sample).
  The sample's counts are 0x6064;
* ``write(u)``: clamp u to ``max_torque_nm`` in newton-metres, send RPDO1
  (controlword 0x000F, target torque per mille of 0x6076); the drive applies it
  at the next SYNC. Every ``poll_ticks`` ticks one supervised object is read by
  SDO; the answer is taken in a later tick, never waited for.

Supervision: a drive that leaves OPERATION ENABLED or mode 10, a torque actual
beyond the limit, a supervised object that changed, a boot-up message, another
SYNC producer, NMT master, RPDO1 sender or SDO writer on the bus latch a fault
(DriverFaultError) that names the cause; the first EMCY since enabling is kept.

Bring-up (``open``): NMT enter pre-operational, SDO configuration (device type,
torque scaling within the plausible range, mode 10, max torque 0x6072, PDO
mapping and transmission types, SYNC COB-ID and period, heartbeat times, RPDO
deadline, 0x6007), every write read back and compared, NMT start. ``enable_step``
then walks the 402 state machine one step per tick (fault reset on request),
each step within ``step_timeout_s``. Every exit path (``disable``) sends quick
stop with zero torque, confirms on a SYNC that the drive left OPERATION
ENABLED, and falls back to an SDO write of "disable voltage".

One thread owns the bus: the heartbeat is produced from ``read`` at tick
times, so no background thread touches the link.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import Driver, DriverState, Measurement
from rt_ctrl.drivers.canopen_codec import CodecError, NmtCommand, NmtState, SdoKind
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.errors import (
    DriverError,
    DriverFaultError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
)

log = logging.getLogger(__name__)
ACTIVE = DriverState.ACTIVE
OPERATION_ENABLED = State.OPERATION_ENABLED
CW_ENABLE_OPERATION = ds.CW_ENABLE_OPERATION
Message = can.Message
# the codec functions the tick calls, bound once (a module attribute lookup less a call)
_decode_tpdo = co.decode_tpdo
_encode_rpdo = co.encode_rpdo
_torque_to_wire = ds.torque_to_wire

U8, U16, U32, I8, I16 = 0x0005, 0x0006, 0x0007, 0x0002, 0x0003

PROFILE_402 = 0x0192  #: low 16 bits of 0x1000 for a CiA 402 device
#: The torque limit must span at least this many wire steps (per mille of 0x6076):
#: fewer would quantise the command coarser than 1 % of the limit.
MIN_LIMIT_STEPS = 100
#: TPDO2 (mode display, max torque) missing this many ticks in a row: supervision is blind.
TPDO2_MAX_SILENT_TICKS = 10


class Cia402Driver(Driver):
    """A CiA 402 CST drive on ``bus`` (any python-can bus, or a :class:`CanHub` endpoint).

    ``max_torque_nm`` is the command clamp and the drive's 0x6072 [Nm];
    ``rated_torque_range_nm`` the plausible (min, max) of 0x6076 [Nm];
    ``poll_ms`` the period of the round-robin SDO supervision read [ms] (0 = off).
    ``allow_unsupervised`` must be True for a configuration that leaves torque on
    when the controller dies (0x6007 = none, or both deadlines 0).
    ``on_sync(t_s)``, if set, is called in ``read`` right after the SYNC is sent.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        node_id: int = 1,
        period_s: float = 1e-3,
        max_torque_nm: float = 2.0,
        master_node_id: int = 0x7F,
        heartbeat_ms: int = 20,
        drive_heartbeat_ms: int = 100,
        consumer_heartbeat_ms: int = 50,
        rpdo_deadline_ms: int = 10,
        lost_comm_action: LostCommAction = LostCommAction.FAULT,
        sdo_timeout_s: float = 0.1,
        step_timeout_s: float = 0.05,
        fault_reset: bool = True,
        owns_bus: bool = True,
        rated_torque_range_nm: tuple[float, float] = (0.01, 100.0),
        poll_ms: int = 20,
        allow_unsupervised: bool = False,
    ) -> None:
        super().__init__()
        self.bus = bus
        self.node_id = node_id
        self.period_s = period_s
        self.max_torque_nm = max_torque_nm
        self.master_node_id = master_node_id
        self.heartbeat_s = heartbeat_ms / 1e3
        self.drive_heartbeat_ms = drive_heartbeat_ms
        self.consumer_heartbeat_ms = consumer_heartbeat_ms
        self.rpdo_deadline_ms = rpdo_deadline_ms
        self.lost_comm_action = lost_comm_action
        #: called with t_s right after this tick's SYNC is sent (a sensor's request)
        self.on_sync: Callable[[float], None] | None = None
        self.sdo_timeout_s = sdo_timeout_s
        self.step_timeout_s = step_timeout_s
        self.fault_reset = fault_reset
        self.owns_bus = owns_bus
        self.rated_torque_range_nm = rated_torque_range_nm
        self.poll_ticks = max(1, round(poll_ms * 1e-3 / period_s)) if poll_ms > 0 else 0
        self.allow_unsupervised = allow_unsupervised
        self.sdo = SdoClient(bus, node_id, sdo_timeout_s, on_other=self._other_frame)
        self.rated_torque_mnm = 1000
        self._nm_per_pm = 1e-3
        self.max_torque_pm = 2000  #: 0x6072 as written [per mille]
        self._tpdo_cob = co.FC_TPDO1 + node_id
        self._tpdo2_cob = co.FC_TPDO2 + node_id
        self._rpdo_cob = co.FC_RPDO1 + node_id
        self._emcy_cob = co.FC_EMCY + node_id
        self._hb_cob = co.FC_HEARTBEAT + node_id
        self._sdo_tx_cob = co.FC_SDO_TX + node_id
        self._sdo_rx_cob = co.FC_SDO_RX + node_id
        sync_cob, sync_data = co.make_sync()
        self._sync_msg = can.Message(arbitration_id=sync_cob, data=sync_data, is_extended_id=False)
        hb_cob, hb_data = co.make_heartbeat(master_node_id, NmtState.OPERATIONAL)
        self._hb_msg = can.Message(arbitration_id=hb_cob, data=hb_data, is_extended_id=False)
        self._m = Measurement(t_s=math.nan)  # no sample yet
        self._next_hb = 0.0
        self._last_sw = -1
        self.drive_state = State.NOT_READY_TO_SWITCH_ON
        self.torque_actual_pm = 0
        self._cw = 0
        self._step_state: State | None = None
        self._step_t0 = 0.0
        self._alarm: str | None = None  # a latched supervision fault, raised by read()
        self._alarm_code: int | None = None
        # round-robin SDO supervision: (index, sub, data type, expected value)
        self._supervised: list[tuple[int, int, int, int]] = []
        self._poll_msgs: list[can.Message] = []
        self._poll_i = 0
        self._poll_wait: int | None = None  # index into _supervised of the read in flight
        self._poll_sent_t = 0.0
        # ticks to the next supervision read (off: never in this universe's lifetime)
        self._poll_countdown = self.poll_ticks or 1 << 62
        self._t = 0.0
        self._tpdo2_silent = 0
        self.mode_display: int | None = None  #: 0x6061 of the last TPDO2
        self.max_torque_reported_pm = 0  #: 0x6072 of the last TPDO2 [per mille]
        self.last_emcy: co.Emergency | None = None
        self.first_emcy: co.Emergency | None = None  #: first EMCY since enabling
        self.emcy_count = 0  #: EMCYs with a non-zero code since enabling
        self.frames_bad = 0  #: malformed TPDO/EMCY/SDO frames seen
        self.tpdo_timeouts = 0
        self.tpdo_stale = 0  #: TPDO1s that answered an older SYNC (never used as a sample)
        self.polls_ok = 0  #: supervision reads answered and matching
        self.sdo_foreign = 0  #: SDO frames of another client seen (reads; a write faults)
        self.close_error: str | None = None  #: why releasing the link failed, if it did

    # ------------------------------------------------------------------ supervision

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
            mode, max_pm = co.decode_tpdo2(data)
        except CodecError:
            self.frames_bad += 1
            return
        self._tpdo2_silent = 0
        self.mode_display = mode
        self.max_torque_reported_pm = max_pm
        if self.state is ACTIVE:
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
        i = self._poll_i
        self.bus.send(self._poll_msgs[i])
        self._poll_wait = i
        self._poll_sent_t = self._t
        self._poll_i = (i + 1) % len(self._poll_msgs)

    # ------------------------------------------------------------------ bring-up

    def _send(self, arb: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise OSError(f"CAN: {exc}") from exc

    def _w(self, index: int, sub: int, dt: int, value: int) -> None:
        """Write an object and read it back: a drive that keeps another value is refused."""
        try:
            self.sdo.write(index, sub, dt, value)
        except DriverError as exc:
            raise DriverInitError(
                f"configuring {ds.object_name(index, sub)} = {value}: {exc}", exc.code
            ) from exc
        got = self._r(index, sub, dt)
        if got != value:
            raise DriverInitError(
                f"node {self.node_id}: {ds.object_name(index, sub)} written {value} "
                f"(0x{value & 0xFFFFFFFF:X}), read back {got} (0x{got & 0xFFFFFFFF:X})"
            )

    def _r(self, index: int, sub: int, dt: int) -> int:
        try:
            return int(self.sdo.read(index, sub, dt))
        except DriverError as exc:
            raise DriverInitError(f"reading {ds.object_name(index, sub)}: {exc}", exc.code) from exc

    def _open(self) -> None:
        try:
            self._check_supervised()
            self._configure()
        except can.CanError as exc:
            self._release()
            raise DriverInitError(f"CAN: {exc}") from exc
        except BaseException:
            self._release()
            raise

    def _check_supervised(self) -> None:
        unsupervised = self.lost_comm_action is LostCommAction.NONE or (
            self.rpdo_deadline_ms == 0 and self.consumer_heartbeat_ms == 0
        )
        if not unsupervised:
            return
        why = (
            "0x6007 = none"
            if self.lost_comm_action is LostCommAction.NONE
            else "both the RPDO deadline and the consumer heartbeat are 0"
        )
        if not self.allow_unsupervised:
            raise DriverInitError(
                f"node {self.node_id}: {why}: the drive would keep the last torque if the "
                "controller dies; set driver.allow_unsupervised: true to accept that"
            )
        log.warning(
            "node %d: %s: the drive keeps the last torque if the controller dies "
            "(driver.allow_unsupervised is true)",
            self.node_id,
            why,
        )

    def _release(self) -> None:
        # after a failed bring-up (driver in FAULT, never enabled: no torque) release
        # the link here: a caller whose open() raised does not call close()
        if self.owns_bus:
            self._shutdown_bus()

    def _shutdown_bus(self) -> None:
        try:
            self.bus.shutdown()
        except (can.CanError, OSError, ValueError) as exc:
            # a rig that died or an adapter unplugged: nothing left to release, and the
            # run's summary matters more than this message
            self.close_error = str(exc)
            log.warning("CAN: releasing the bus failed: %s", exc)

    def _check_scaling(self, rated_mnm: int) -> int:
        """The 0x6072 value for ``max_torque_nm`` given 0x6076, or DriverInitError."""
        nid = self.node_id
        lo, hi = self.rated_torque_range_nm
        rated_nm = rated_mnm / 1e3
        if not lo <= rated_nm <= hi:
            raise DriverInitError(
                f"node {nid}: rated torque 0x6076 = {rated_mnm} mNm ({rated_nm:g} Nm) is outside "
                f"the plausible range {lo:g}..{hi:g} Nm (driver.rated_torque_min_nm/_max_nm)"
            )
        max_pm = ds.max_torque_to_wire(self.max_torque_nm, rated_mnm)
        if max_pm > 32767:
            raise DriverInitError(
                f"node {nid}: the torque limit {self.max_torque_nm:g} Nm is {max_pm} per mille "
                f"of 0x6076 = {rated_mnm} mNm: beyond the INT16 target torque"
            )
        if max_pm < MIN_LIMIT_STEPS:
            raise DriverInitError(
                f"node {nid}: the torque limit {self.max_torque_nm:g} Nm is only {max_pm} per "
                f"mille of 0x6076 = {rated_mnm} mNm (at least {MIN_LIMIT_STEPS} steps needed)"
            )
        return max_pm

    def _configure(self) -> None:
        nid = self.node_id
        self._alarm = None
        self._send(*co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, nid))
        self._drain()
        dev = self._r(ds.OD_DEVICE_TYPE, 0, U32)
        if dev & 0xFFFF != PROFILE_402:
            raise DriverInitError(f"node {nid} is not a CiA 402 device (0x1000 = 0x{dev:08X})")
        if not self._r(ds.OD_SUPPORTED_MODES, 0, U32) & ds.SUPPORTED_MODE_CST_BIT:
            raise DriverInitError(f"node {nid} does not support cyclic synchronous torque")
        rated = self._r(ds.OD_RATED_TORQUE, 0, U32)
        max_pm = self._check_scaling(rated)
        self.rated_torque_mnm = rated
        self._nm_per_pm = rated / 1e6  # per mille of rated torque [mNm] -> Nm
        self.max_torque_pm = max_pm
        # Start from a known state: torque zero, power stage off.
        self._w(ds.OD_CONTROLWORD, 0, U16, ds.CW_DISABLE_VOLTAGE)
        self._w(ds.OD_TARGET_TORQUE, 0, I16, 0)
        self._w(ds.OD_MODES_OF_OPERATION, 0, I8, ds.MODE_CST)
        self._w(ds.OD_MAX_TORQUE, 0, U16, max_pm)
        self._map_pdo(ds.OD_RPDO1_COMM, ds.OD_RPDO1_MAP, self._rpdo_cob, co.RPDO1_LAYOUT, 1)
        self._w(ds.OD_RPDO1_COMM, 5, U16, self.rpdo_deadline_ms)
        self._map_pdo(ds.OD_TPDO1_COMM, ds.OD_TPDO1_MAP, self._tpdo_cob, co.TPDO1_LAYOUT, 1)
        self._map_pdo(ds.OD_TPDO2_COMM, ds.OD_TPDO2_MAP, self._tpdo2_cob, co.TPDO2_LAYOUT, 1)
        self._w(ds.OD_COB_ID_SYNC, 0, U32, co.COB_SYNC)
        self._w(ds.OD_COMM_CYCLE_PERIOD, 0, U32, round(self.period_s * 1e6))
        self._w(ds.OD_PRODUCER_HEARTBEAT, 0, U16, self.drive_heartbeat_ms)
        hb = (self.master_node_id << 16) | self.consumer_heartbeat_ms
        self._w(ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb)
        self._w(ds.OD_ABORT_CONNECTION, 0, I16, int(self.lost_comm_action))
        if self._r(ds.OD_MODES_DISPLAY, 0, I8) != ds.MODE_CST:
            raise DriverInitError(f"node {nid} did not enter mode {ds.MODE_CST}")
        self._supervised = [
            (ds.OD_MODES_OF_OPERATION, 0, I8, ds.MODE_CST),
            (ds.OD_MAX_TORQUE, 0, U16, max_pm),
            (ds.OD_RATED_TORQUE, 0, U32, rated),
            (ds.OD_ABORT_CONNECTION, 0, I16, int(self.lost_comm_action)),
            (ds.OD_RPDO1_COMM, 5, U16, self.rpdo_deadline_ms),
            (ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb),
            (ds.OD_PRODUCER_HEARTBEAT, 0, U16, self.drive_heartbeat_ms),
        ]
        self._poll_msgs = [
            can.Message(
                arbitration_id=self._sdo_rx_cob,
                data=co.sdo_initiate_upload(index, sub),
                is_extended_id=False,
            )
            for index, sub, _, _ in self._supervised
        ]
        self._poll_i = 0
        self._poll_wait = None
        self._send(*co.make_nmt(NmtCommand.START, nid))
        self.bus.send(self._hb_msg)
        self._next_hb = 0.0
        self._cw = ds.CW_DISABLE_VOLTAGE
        self._step_state = None
        self._last_sw = -1
        self._tpdo2_silent = 0
        log.info(
            "node %d configured: rated torque %d mNm, max torque %d per mille, RPDO deadline "
            "%d ms, heartbeat %d ms, 0x6007 %s",
            nid,
            rated,
            max_pm,
            self.rpdo_deadline_ms,
            self.consumer_heartbeat_ms,
            self.lost_comm_action.name.lower(),
        )

    def _map_pdo(self, comm: int, mapping: int, cob: int, lay: co.PdoLayout, ttype: int) -> None:
        """CiA 301 order: invalidate, clear, write entries, set count, set type, validate."""
        self._w(comm, 1, U32, cob | co.COB_ID_INVALID)
        self._w(mapping, 0, U8, 0)
        for i, e in enumerate(lay.entries, start=1):
            self._w(mapping, i, U32, e.mapping_value)
        self._w(mapping, 0, U8, len(lay.entries))
        self._w(comm, 2, U8, ttype)
        self._w(comm, 1, U32, cob)

    def _drain(self) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            self._other_frame(msg)

    # ------------------------------------------------------------------ the tick

    def _read(self, t_s: float, timeout_s: float) -> Measurement:
        try:
            return self._cycle(t_s, timeout_s)
        except can.CanError as exc:  # the adapter or its port failed: a lost link
            raise OSError(f"CAN: {exc}") from exc
        except ValueError as exc:  # python-can's slcan parses a garbled line with int()
            raise DriverIOError(f"CAN: malformed frame from the adapter: {exc}") from exc

    def _cycle(self, t_s: float, timeout_s: float) -> Measurement:
        bus = self.bus
        recv = bus.recv
        tpdo_cob = self._tpdo_cob
        # Frames queued now answer older SYNCs: a TPDO1 among them is stale.
        msg = recv(0.0)
        while msg is not None:
            if msg.arbitration_id == tpdo_cob:
                self._stale("a TPDO1 that answers an older SYNC (late, or a backlog)")
            else:
                self._other_frame(msg)
            msg = recv(0.0)
        if self._alarm is not None:
            raise DriverFaultError(self._alarm, self._alarm_code)
        self._t = t_s
        if t_s >= self._next_hb:
            bus.send(self._hb_msg)
            self._next_hb = t_s + self.heartbeat_s
        bus.send(self._sync_msg)
        on_sync = self.on_sync
        if on_sync is not None:
            on_sync(t_s)
        deadline = time.perf_counter() + timeout_s
        msg = recv(timeout_s)
        while msg is None or msg.arbitration_id != tpdo_cob:
            if msg is not None:
                self._other_frame(msg)
            left = deadline - time.perf_counter()
            if left <= 0.0:
                self.tpdo_timeouts += 1
                raise DriverTimeoutError(f"no TPDO from node {self.node_id} within deadline")
            msg = recv(left)
        sample = msg
        # What else came with it: TPDO2, EMCY; a second TPDO1 (a duplicate) is newer.
        msg = recv(0.0)
        while msg is not None:
            if msg.arbitration_id == tpdo_cob:
                self._stale("two TPDO1 for one SYNC (a duplicate frame): the newer is used")
                sample = msg
            else:
                self._other_frame(msg)
            msg = recv(0.0)
        if self._alarm is not None:
            raise DriverFaultError(self._alarm, self._alarm_code)
        try:
            sw, pos, tq = _decode_tpdo(sample.data)
        except CodecError:
            self.frames_bad += 1
            raise
        if sw != self._last_sw:
            self._last_sw = sw
            self.drive_state = ds.decode_statusword(sw)
        self.torque_actual_pm = tq
        m = self._m
        m.counts = pos
        m.status = sw
        m.t_s = t_s
        m.torque_nm = tq * self._nm_per_pm
        if self.state is ACTIVE:
            # once enabled: OPERATION ENABLED, within the torque limit, TPDO2 coming
            if self.drive_state is not OPERATION_ENABLED:
                self._left_enabled()
            lim = self.max_torque_pm
            if tq > lim or tq < -lim:
                self._over_limit(tq)
            self._tpdo2_silent += 1
            if self._tpdo2_silent > TPDO2_MAX_SILENT_TICKS:
                self._tpdo2_missing()
        return m

    @property
    def sample(self) -> Measurement:
        """The measurement of the last read (its t_s says which tick; NaN: none yet)."""
        return self._m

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
        self._latch(
            f"torque actual 0x6077 = {tq} per mille "
            f"({ds.torque_from_wire(tq, self.rated_torque_mnm):.3f} Nm) beyond the limit "
            f"{lim} per mille ({self.max_torque_nm:g} Nm)"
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

    def _write(self, torque_nm: float) -> None:
        try:
            self._send_command(torque_nm)
        except can.CanError as exc:
            raise OSError(f"CAN: {exc}") from exc

    def _send_command(self, torque_nm: float) -> None:
        # clamp in newton-metres first, then scale: no wire value beyond max_torque_nm
        lim = self.max_torque_nm
        if torque_nm != torque_nm:
            raise DriverIOError("torque command is NaN")
        if torque_nm > lim:
            torque_nm = lim
        elif torque_nm < -lim:
            torque_nm = -lim
        pm = _torque_to_wire(torque_nm, self.rated_torque_mnm)
        lim_pm = self.max_torque_pm
        if pm > lim_pm:  # rounding half away from zero may pass the limit by one step
            pm = lim_pm
        elif pm < -lim_pm:
            pm = -lim_pm
        data = _encode_rpdo(CW_ENABLE_OPERATION, pm)
        self.bus.send(Message(arbitration_id=self._rpdo_cob, data=data, is_extended_id=False))
        n = self._poll_countdown - 1
        if n == 0:
            n = self.poll_ticks
            self._poll()
        self._poll_countdown = n

    def _enable_step(self, t_s: float) -> bool:
        state = self.drive_state
        if state is State.OPERATION_ENABLED and self._cw == ds.CW_ENABLE_OPERATION:
            # the first torque command follows: the drive must be in mode 10 with our limit
            if self.mode_display is not None:
                self._check_mode(self.mode_display, self.max_torque_reported_pm)
            if self._alarm is not None:
                raise DriverFaultError(self._alarm, self._alarm_code)
            # from here on the first EMCY is the cause of whatever stops the run
            self.first_emcy = None
            self.emcy_count = 0
            self._tpdo2_silent = 0
            return True
        if state is not self._step_state:
            self._step_state = state
            if self.on_event is not None:
                self.on_event("bring_up", f"node {self.node_id}: drive {state.name}")
            self._step_t0 = t_s
        elif t_s - self._step_t0 > self.step_timeout_s:
            raise DriverInitError(
                f"drive stuck in {state.name} for {self.step_timeout_s * 1e3:.0f} ms "
                f"(statusword 0x{self._last_sw:04X})"
            )
        if state in (State.FAULT, State.FAULT_REACTION_ACTIVE) and not self.fault_reset:
            code = self.last_emcy.error_code if self.last_emcy is not None else None
            raise DriverFaultError(f"drive in {state.name}; fault reset not requested", code)
        self._cw = ds.controlword_toward_enabled(state, self._cw)
        self._send(*co.make_rpdo(self.node_id, self._cw, 0))
        return False

    # ------------------------------------------------------------------ shutdown

    def _disable(self) -> None:
        """Quick stop at zero torque, confirmed on one SYNC; SDO 'disable voltage' otherwise."""
        self._cw = ds.CW_QUICK_STOP
        confirmed = False
        try:
            self._send(*co.make_rpdo(self.node_id, ds.CW_QUICK_STOP, 0))
            self._read_status(0.05)
            confirmed = self.drive_state not in ds.TORQUE_STATES
        except (DriverError, OSError, ValueError) as exc:
            log.warning("node %d: quick stop not confirmed: %s", self.node_id, exc)
        if not confirmed:
            try:
                self.sdo.write(ds.OD_CONTROLWORD, 0, U16, ds.CW_DISABLE_VOLTAGE)
            except (DriverError, can.CanError, OSError) as exc:
                # the drive's own deadlines (0x1400 sub 5, 0x1016) stop it without us
                log.error("node %d: disable voltage by SDO failed: %s", self.node_id, exc)
                raise

    def _read_status(self, timeout_s: float) -> int:
        self._drain()
        self.bus.send(self._sync_msg)
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0.0:
            msg = self.bus.recv(left)
            if msg is None or msg.arbitration_id != self._tpdo_cob:
                continue
            try:
                sw, _, tq = co.decode_tpdo(msg.data)
            except CodecError:
                self.frames_bad += 1
                continue
            self.torque_actual_pm = tq
            self._last_sw = sw
            self.drive_state = ds.decode_statusword(sw)
            return sw
        raise DriverTimeoutError("no TPDO after quick stop")

    def _close(self) -> None:
        try:
            self._send(*co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, self.node_id))
        except (DriverError, can.CanError, OSError) as exc:
            log.warning("node %d: NMT pre-operational at close not sent: %s", self.node_id, exc)
        finally:
            self._release()

    def counters(self) -> dict[str, int]:
        """The link's counters, for logs and reports."""
        return {
            "tpdo_timeouts": self.tpdo_timeouts,
            "tpdo_stale": self.tpdo_stale,
            "frames_bad": self.frames_bad,
            "emcy_count": self.emcy_count,
            "polls_ok": self.polls_ok,
            "sdo_foreign": self.sdo_foreign,
        }
