"""Bring-up of a CiA 402 drive: configuration over SDO, every write read back.

A component of :class:`rt_ctrl.drivers.cia402_driver.Cia402Driver`, kept apart
because it is one idea: putting the drive into a known, checked configuration before the
first tick (``open``). NMT enter pre-operational; the device type and cyclic
synchronous torque support; torque scaling (0x6076 rated torque within the
plausible range, 0x6072 max torque with enough wire steps); torque zero and the
power stage off; mode 10; PDO mapping and transmission types; SYNC COB-ID and
period; heartbeat times; RPDO deadline; 0x6007. Every write is read back and
compared. ``configure`` returns what it set up (:class:`DriveSetup`); the driver
starts the drive and hands that to its supervision.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.canopen_codec import NmtCommand
from rt_ctrl.drivers.cia402 import LostCommAction
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.drivers.sdo_codec import DT_INTEGER8 as I8
from rt_ctrl.drivers.sdo_codec import DT_INTEGER16 as I16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED8 as U8
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED16 as U16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED32 as U32
from rt_ctrl.errors import DriverError, DriverInitError

log = logging.getLogger("rt_ctrl.drivers.cia402_driver")

#: The torque limit must span at least this many wire steps (per mille of 0x6076):
#: fewer would quantise the command coarser than 1 % of the limit.
MIN_LIMIT_STEPS = 100


@dataclass(frozen=True)
class BringUpSettings:
    """What bring-up writes into the drive (units in the names; see Cia402Driver)."""

    node_id: int
    master_node_id: int
    period_s: float
    max_torque_nm: float
    torque_actual_margin_nm: float
    rated_torque_range_nm: tuple[float, float]
    drive_heartbeat_ms: int
    consumer_heartbeat_ms: int
    rpdo_deadline_ms: int
    lost_comm_action: LostCommAction
    allow_unsupervised: bool
    cycle_counter_index: int  #: 0: the drive has no cycle counter (untagged PDOs)
    #: refuse a drive whose arm is not stepped by SYNC (0x2011; loop.clock paced)
    require_sync_stepped: bool = False


@dataclass(frozen=True)
class DriveSetup:
    """What a bring-up configured and checked: the scaling and what to supervise."""

    rated_torque_mnm: int  #: 0x6076 as read [mNm]
    max_torque_pm: int  #: 0x6072 as written [per mille of 0x6076]
    torque_alarm_pm: int  #: |0x6077| beyond this is a fault: the limit plus the margin
    #: read back by SDO while running: (index, sub, data type, expected value)
    supervised: tuple[tuple[int, int, int, int], ...]


def send_frame(bus: can.BusABC, arb: int, data: bytes) -> None:
    """Send one standard frame; a failing bus is an OSError (a lost link)."""
    try:
        bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
    except can.CanError as exc:
        raise OSError(f"CAN: {exc}") from exc


class DriveBringUp:
    """Puts the drive into the configuration of ``settings``, every write read back.

    ``drain()`` takes the frames queued on the bus (the supervision's business) before
    the configuration starts. ``configure`` leaves the drive pre-operational and
    configured; the driver then starts it (NMT start) and supervises the result.
    """

    def __init__(
        self,
        bus: can.BusABC,
        sdo: SdoClient,
        settings: BringUpSettings,
        drain: Callable[[], None],
    ) -> None:
        self.bus = bus
        self.sdo = sdo
        self.s = settings
        self.node_id = settings.node_id
        self._drain = drain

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

    def check_supervised(self) -> None:
        """Refuse (or, if allowed, warn of) a drive that keeps torque when we die."""
        c = self.s
        unsupervised = c.lost_comm_action is LostCommAction.NONE or (
            c.rpdo_deadline_ms == 0 and c.consumer_heartbeat_ms == 0
        )
        if not unsupervised:
            return
        why = (
            "0x6007 = none"
            if c.lost_comm_action is LostCommAction.NONE
            else "both the RPDO deadline and the consumer heartbeat are 0"
        )
        if not c.allow_unsupervised:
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

    def _check_sync_stepped(self) -> None:
        """A paced loop (simulated time, a late tick run late) is right only for an arm that
        moves one period per SYNC: 0x2011 of the virtual drive says so; a real drive (no
        such object) or the rig in wall mode is refused."""
        why = "loop.clock paced runs on simulated time and needs an arm stepped by SYNC"
        fix = "start the rig as sim-plant serve --mode sync, or use loop.clock realtime"
        try:
            base = int(self.sdo.read(ds.OD_TIME_BASE, 0, U8))
        except DriverError as exc:
            raise DriverInitError(
                f"node {self.node_id} has no 0x2011 (not rt-ctrl's virtual drive: {exc}): "
                f"{why}; use loop.clock realtime with a real drive",
                exc.code,
            ) from exc
        if base != ds.TIME_BASE_SYNC:
            raise DriverInitError(
                f"node {self.node_id}: 0x2011 = {base}: its arm moves by the wall clock; "
                f"{why}: {fix}"
            )

    def _check_scaling(self, rated_mnm: int) -> int:
        """The 0x6072 value for ``max_torque_nm`` given 0x6076, or DriverInitError."""
        nid = self.node_id
        lo, hi = self.s.rated_torque_range_nm
        max_nm = self.s.max_torque_nm
        rated_nm = rated_mnm / 1e3
        if not lo <= rated_nm <= hi:
            raise DriverInitError(
                f"node {nid}: rated torque 0x6076 = {rated_mnm} mNm ({rated_nm:g} Nm) is outside "
                f"the plausible range {lo:g}..{hi:g} Nm (driver.rated_torque_min_nm/_max_nm)"
            )
        max_pm = ds.max_torque_to_wire(max_nm, rated_mnm)
        if max_pm > 32767:
            raise DriverInitError(
                f"node {nid}: the torque limit {max_nm:g} Nm is {max_pm} per mille "
                f"of 0x6076 = {rated_mnm} mNm: beyond the INT16 target torque"
            )
        if max_pm < MIN_LIMIT_STEPS:
            raise DriverInitError(
                f"node {nid}: the torque limit {max_nm:g} Nm is only {max_pm} per "
                f"mille of 0x6076 = {rated_mnm} mNm (at least {MIN_LIMIT_STEPS} steps needed)"
            )
        return max_pm

    def configure(self) -> DriveSetup:
        """Configure the drive, every write read back; it is left pre-operational."""
        c = self.s
        nid = self.node_id
        send_frame(self.bus, *co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, nid))
        self._drain()
        dev = self._r(ds.OD_DEVICE_TYPE, 0, U32)
        if dev & 0xFFFF != ds.PROFILE_402:
            raise DriverInitError(f"node {nid} is not a CiA 402 device (0x1000 = 0x{dev:08X})")
        if not self._r(ds.OD_SUPPORTED_MODES, 0, U32) & ds.SUPPORTED_MODE_CST_BIT:
            raise DriverInitError(f"node {nid} does not support cyclic synchronous torque")
        if c.require_sync_stepped:
            self._check_sync_stepped()
        rated = self._r(ds.OD_RATED_TORQUE, 0, U32)
        max_pm = self._check_scaling(rated)
        margin_pm = ds.max_torque_to_wire(c.torque_actual_margin_nm, rated)
        # Start from a known state: torque zero, power stage off.
        self._w(ds.OD_CONTROLWORD, 0, U16, ds.CW_DISABLE_VOLTAGE)
        self._w(ds.OD_TARGET_TORQUE, 0, I16, 0)
        self._w(ds.OD_MODES_OF_OPERATION, 0, I8, ds.MODE_CST)
        self._w(ds.OD_MAX_TORQUE, 0, U16, max_pm)
        rpdo_cob = co.FC_RPDO1 + nid
        self._map_pdo(ds.OD_RPDO1_COMM, ds.OD_RPDO1_MAP, rpdo_cob, co.RPDO1_LAYOUT, 1)
        self._w(ds.OD_RPDO1_COMM, 5, U16, c.rpdo_deadline_ms)
        self._map_tpdos()
        self._w(ds.OD_COB_ID_SYNC, 0, U32, co.COB_SYNC)
        self._w(ds.OD_COMM_CYCLE_PERIOD, 0, U32, round(c.period_s * 1e6))
        self._w(ds.OD_PRODUCER_HEARTBEAT, 0, U16, c.drive_heartbeat_ms)
        hb = (c.master_node_id << 16) | c.consumer_heartbeat_ms
        self._w(ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb)
        self._w(ds.OD_ABORT_CONNECTION, 0, I16, int(c.lost_comm_action))
        if self._r(ds.OD_MODES_DISPLAY, 0, I8) != ds.MODE_CST:
            raise DriverInitError(f"node {nid} did not enter mode {ds.MODE_CST}")
        # read back by SDO, one a poll: what scales the torque or makes the drive's own
        # reaction to a dead controller (rt_ctrl.config.checks.SUPERVISED_BY_SDO); the
        # mode (0x6061) and the torque limit (0x6072) come with TPDO2 on every SYNC
        supervised = (
            (ds.OD_RATED_TORQUE, 0, U32, rated),
            (ds.OD_ABORT_CONNECTION, 0, I16, int(c.lost_comm_action)),
            (ds.OD_RPDO1_COMM, 5, U16, c.rpdo_deadline_ms),
            (ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb),
        )
        log.info(
            "node %d configured: rated torque %d mNm, max torque %d per mille, RPDO deadline "
            "%d ms, heartbeat %d ms, 0x6007 %s",
            nid,
            rated,
            max_pm,
            c.rpdo_deadline_ms,
            c.consumer_heartbeat_ms,
            c.lost_comm_action.name.lower(),
        )
        return DriveSetup(
            rated_torque_mnm=rated,
            max_torque_pm=max_pm,
            torque_alarm_pm=min(max_pm + margin_pm, ds.TORQUE_PM_MAX),
            supervised=supervised,
        )

    def _map_tpdos(self) -> None:
        """TPDO1 and TPDO2, with the cycle counter where the drive has one: the SYNC then
        carries a counter (0x1019, set while 0x1006 is 0 as CiA 301 asks) and each TPDO
        the counter of the SYNC it answers (co.tagged_layouts)."""
        nid = self.node_id
        tpdo1, tpdo2 = co.FC_TPDO1 + nid, co.FC_TPDO2 + nid
        index = self.s.cycle_counter_index
        if not index:
            self._map_pdo(ds.OD_TPDO1_COMM, ds.OD_TPDO1_MAP, tpdo1, co.TPDO1_LAYOUT, 1)
            self._map_pdo(ds.OD_TPDO2_COMM, ds.OD_TPDO2_MAP, tpdo2, co.TPDO2_LAYOUT, 1)
            return
        t1, t2 = co.tagged_layouts(index)
        try:
            self._map_pdo(ds.OD_TPDO1_COMM, ds.OD_TPDO1_MAP, tpdo1, t1, 1)
            self._map_pdo(ds.OD_TPDO2_COMM, ds.OD_TPDO2_MAP, tpdo2, t2, 1)
            self._w(ds.OD_COMM_CYCLE_PERIOD, 0, U32, 0)
            self._w(ds.OD_SYNC_COUNTER_OVERFLOW, 0, U8, co.SYNC_COUNTER_MAX)
        except DriverInitError as exc:
            raise DriverInitError(
                f"node {nid}: the cycle counter (object 0x{index:04X}"
                f" in TPDO1 and TPDO2, SYNC counter 0x1019) is refused: {exc}; for a drive "
                "without one set safety.cycle_counter_object: 0 (a TPDO one period late is "
                "then undetectable)",
                exc.code,
            ) from exc

    def _map_pdo(self, comm: int, mapping: int, cob: int, lay: co.PdoLayout, ttype: int) -> None:
        """CiA 301 order: invalidate, clear, write entries, set count, set type, validate."""
        self._w(comm, 1, U32, cob | co.COB_ID_INVALID)
        self._w(mapping, 0, U8, 0)
        for i, e in enumerate(lay.entries, start=1):
            self._w(mapping, i, U32, e.mapping_value)
        self._w(mapping, 0, U8, len(lay.entries))
        self._w(comm, 2, U8, ttype)
        self._w(comm, 1, U32, cob)
