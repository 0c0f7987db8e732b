"""Bring-up of a CiA 402 drive: configuration over SDO, every write read back.

A mixin of :class:`rt_ctrl.drivers.cia402_driver.Cia402Driver`, kept apart because
it is one idea: putting the drive into a known, checked configuration before the
first tick (``open``). NMT enter pre-operational; the device type and cyclic
synchronous torque support; torque scaling (0x6076 rated torque within the
plausible range, 0x6072 max torque with enough wire steps); torque zero and the
power stage off; mode 10; PDO mapping and transmission types; SYNC COB-ID and
period; heartbeat times; RPDO deadline; 0x6007. Every write is read back and
compared. A failed bring-up releases the link: a caller whose ``open`` raised does
not call ``close``.
"""

from __future__ import annotations

import logging

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.canopen_codec import DT_INTEGER8 as I8
from rt_ctrl.drivers.canopen_codec import DT_INTEGER16 as I16
from rt_ctrl.drivers.canopen_codec import DT_UNSIGNED8 as U8
from rt_ctrl.drivers.canopen_codec import DT_UNSIGNED16 as U16
from rt_ctrl.drivers.canopen_codec import DT_UNSIGNED32 as U32
from rt_ctrl.drivers.canopen_codec import NmtCommand
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.errors import DriverError, DriverInitError

log = logging.getLogger("rt_ctrl.drivers.cia402_driver")

#: The torque limit must span at least this many wire steps (per mille of 0x6076):
#: fewer would quantise the command coarser than 1 % of the limit.
MIN_LIMIT_STEPS = 100


class DriveBringUp:
    """The bring-up half of Cia402Driver (its state is set in Cia402Driver.__init__)."""

    # the driver's settings and state this mixin reads and sets (for the type checker)
    bus: can.BusABC
    sdo: SdoClient
    node_id: int
    master_node_id: int
    period_s: float
    owns_bus: bool
    max_torque_nm: float
    max_torque_pm: int
    torque_actual_margin_nm: float
    torque_alarm_pm: int
    rated_torque_mnm: int
    rated_torque_range_nm: tuple[float, float]
    drive_heartbeat_ms: int
    consumer_heartbeat_ms: int
    rpdo_deadline_ms: int
    lost_comm_action: LostCommAction
    allow_unsupervised: bool
    close_error: str | None
    _nm_per_pm: float
    _alarm: str | None
    _cw: int
    _hb_msg: can.Message
    _last_sw: int
    _next_hb: float
    _step_state: State | None
    _tpdo_cob: int
    _tpdo2_cob: int
    _tpdo2_silent: int
    _rpdo_cob: int
    tagged: bool
    cycle_counter_index: int
    _counter: int
    _sdo_rx_cob: int
    _supervised: list[tuple[int, int, int, int]]
    _poll_msgs: list[can.Message]
    _poll_i: int
    _poll_wait: int | None

    def _other_frame(self, msg: can.Message) -> None: ...  # DriveSupervision's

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
        if dev & 0xFFFF != ds.PROFILE_402:
            raise DriverInitError(f"node {nid} is not a CiA 402 device (0x1000 = 0x{dev:08X})")
        if not self._r(ds.OD_SUPPORTED_MODES, 0, U32) & ds.SUPPORTED_MODE_CST_BIT:
            raise DriverInitError(f"node {nid} does not support cyclic synchronous torque")
        rated = self._r(ds.OD_RATED_TORQUE, 0, U32)
        max_pm = self._check_scaling(rated)
        self.rated_torque_mnm = rated
        self._nm_per_pm = rated / 1e6  # per mille of rated torque [mNm] -> Nm
        self.max_torque_pm = max_pm
        margin_pm = ds.max_torque_to_wire(self.torque_actual_margin_nm, rated)
        self.torque_alarm_pm = min(max_pm + margin_pm, ds.TORQUE_PM_MAX)
        # Start from a known state: torque zero, power stage off.
        self._w(ds.OD_CONTROLWORD, 0, U16, ds.CW_DISABLE_VOLTAGE)
        self._w(ds.OD_TARGET_TORQUE, 0, I16, 0)
        self._w(ds.OD_MODES_OF_OPERATION, 0, I8, ds.MODE_CST)
        self._w(ds.OD_MAX_TORQUE, 0, U16, max_pm)
        self._map_pdo(ds.OD_RPDO1_COMM, ds.OD_RPDO1_MAP, self._rpdo_cob, co.RPDO1_LAYOUT, 1)
        self._w(ds.OD_RPDO1_COMM, 5, U16, self.rpdo_deadline_ms)
        self._map_tpdos()
        self._w(ds.OD_COB_ID_SYNC, 0, U32, co.COB_SYNC)
        self._w(ds.OD_COMM_CYCLE_PERIOD, 0, U32, round(self.period_s * 1e6))
        self._w(ds.OD_PRODUCER_HEARTBEAT, 0, U16, self.drive_heartbeat_ms)
        hb = (self.master_node_id << 16) | self.consumer_heartbeat_ms
        self._w(ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb)
        self._w(ds.OD_ABORT_CONNECTION, 0, I16, int(self.lost_comm_action))
        if self._r(ds.OD_MODES_DISPLAY, 0, I8) != ds.MODE_CST:
            raise DriverInitError(f"node {nid} did not enter mode {ds.MODE_CST}")
        # read back by SDO, one a poll: what scales the torque or makes the drive's own
        # reaction to a dead controller (rt_ctrl.config.checks.SUPERVISED_BY_SDO); the
        # mode (0x6061) and the torque limit (0x6072) come with TPDO2 on every SYNC
        self._supervised = [
            (ds.OD_RATED_TORQUE, 0, U32, rated),
            (ds.OD_ABORT_CONNECTION, 0, I16, int(self.lost_comm_action)),
            (ds.OD_RPDO1_COMM, 5, U16, self.rpdo_deadline_ms),
            (ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb),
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

    def _map_tpdos(self) -> None:
        """TPDO1 and TPDO2, with the cycle counter where the drive has one: the SYNC then
        carries a counter (0x1019, set while 0x1006 is 0 as CiA 301 asks) and each TPDO
        the counter of the SYNC it answers (co.tagged_layouts)."""
        if not self.tagged:
            self._map_pdo(ds.OD_TPDO1_COMM, ds.OD_TPDO1_MAP, self._tpdo_cob, co.TPDO1_LAYOUT, 1)
            self._map_pdo(ds.OD_TPDO2_COMM, ds.OD_TPDO2_MAP, self._tpdo2_cob, co.TPDO2_LAYOUT, 1)
            return
        t1, t2 = co.tagged_layouts(self.cycle_counter_index)
        try:
            self._map_pdo(ds.OD_TPDO1_COMM, ds.OD_TPDO1_MAP, self._tpdo_cob, t1, 1)
            self._map_pdo(ds.OD_TPDO2_COMM, ds.OD_TPDO2_MAP, self._tpdo2_cob, t2, 1)
            self._w(ds.OD_COMM_CYCLE_PERIOD, 0, U32, 0)
            self._w(ds.OD_SYNC_COUNTER_OVERFLOW, 0, U8, co.SYNC_COUNTER_MAX)
        except DriverInitError as exc:
            raise DriverInitError(
                f"node {self.node_id}: the cycle counter (object 0x{self.cycle_counter_index:04X}"
                f" in TPDO1 and TPDO2, SYNC counter 0x1019) is refused: {exc}; for a drive "
                "without one set safety.cycle_counter_object: 0 (a TPDO one period late is "
                "then undetectable)",
                exc.code,
            ) from exc
        self._counter = 0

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
