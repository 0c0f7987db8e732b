"""The controller's driver for a CiA 402 drive in cyclic synchronous torque (mode 10).

The controller is NMT master, the one SYNC producer at the loop rate and heartbeat
producer; the drive consumes the heartbeat and reacts per 0x6007 if it stops.
Per tick (docs/protocol.md):

* ``read(t)``: take every frame already queued (they answer older SYNCs: a TPDO1
  among them is stale and never used), send SYNC and call ``on_sync(t)`` (a
  sensor beside the drive requests its sample there: drivers/composed.py), wait at
  most the read timeout for the TPDO1 that answers it (statusword, position
  actual 0x6064, torque actual 0x6077), then take what else is queued (TPDO2:
  mode display 0x6061, max torque 0x6072; a newer TPDO1 replaces the sample).
  The sample's counts are 0x6064;
* ``write(u)``: clamp u to ``max_torque_nm`` in newton-metres, send RPDO1
  (controlword 0x000F, target torque per mille of 0x6076); the drive applies it
  at the next SYNC. Every ``poll_ticks`` ticks one supervised object is read by
  SDO; the answer is taken in a later tick, never waited for.

Supervision (drivers/cia402_supervision.py): a drive that leaves OPERATION
ENABLED or mode 10, a torque actual beyond the limit, a supervised object that
changed, a boot-up message, another SYNC producer, NMT master, RPDO1 sender or SDO
writer on the bus latch a fault (DriverFaultError) that names the cause; the first
EMCY since enabling is kept.

Bring-up (``open``, drivers/cia402_bringup.py): NMT enter pre-operational, SDO
configuration (device type, torque scaling within the plausible range, mode 10,
max torque 0x6072, PDO mapping and transmission types, SYNC COB-ID and period,
heartbeat times, RPDO deadline, 0x6007), every write read back and compared, NMT
start. ``enable_step`` then walks the 402 state machine one step per tick (fault
reset on request), each step within ``step_timeout_s``. Every exit path
(``disable``) sends quick stop with zero torque, confirms on a SYNC that the drive
left OPERATION ENABLED, and falls back to an SDO write of "disable voltage".

One thread owns the bus: the heartbeat is produced from ``read`` at tick
times, so no background thread touches the link.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Final

import can

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import Driver, DriverState, Measurement
from rt_ctrl.drivers.can_frame import frame
from rt_ctrl.drivers.canopen_codec import CodecError, NmtCommand, NmtState
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.cia402_bringup import BringUpSettings, DriveBringUp, DriveSetup, send_frame
from rt_ctrl.drivers.cia402_freshness import SyncFreshness
from rt_ctrl.drivers.cia402_supervision import DriveSupervision
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED16 as U16
from rt_ctrl.errors import (
    DriverError,
    DriverFaultError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
)

log = logging.getLogger(__name__)
ACTIVE: Final = DriverState.ACTIVE
OPERATION_ENABLED: Final = State.OPERATION_ENABLED
CW_ENABLE_OPERATION: Final = ds.CW_ENABLE_OPERATION
# the codec functions the tick calls, bound once (a module attribute lookup less a call)

#: woken later than this share of the read timeout past its deadline, the driver was not
#: running (a timer wakes a waiting process within tens of microseconds): a stall
STALL_FRACTION: Final = 0.25
#: TPDO2 (mode display, max torque) missing this many ticks in a row: supervision is blind.
TPDO2_MAX_SILENT_TICKS: Final = 10


class Cia402Driver(Driver):
    """A CiA 402 CST drive on ``bus`` (any python-can bus, or a :class:`CanHub` endpoint).

    ``max_torque_nm`` is the command clamp and the drive's 0x6072 [Nm];
    ``rated_torque_range_nm`` the plausible (min, max) of 0x6076 [Nm];
    ``poll_ms`` the period of the round-robin SDO supervision read [ms] (0 = off), and
    ``polls_per_tick`` how many of them a round makes (each sent once the one before it
    is answered: a long tick reads several objects).
    ``allow_unsupervised`` must be True for a configuration that leaves torque on
    when the controller dies (0x6007 = none, or both deadlines 0).
    ``on_sync(t_s)``, if set, is called in ``read`` right after the SYNC is sent.
    ``require_sync_stepped``: bring-up refuses a drive whose arm is not stepped by SYNC
    (0x2011, the virtual rig's; a paced loop runs on simulated time and needs that).

    Composed of its bring-up (:class:`DriveBringUp`, used by ``open``), its
    supervision (``self.supervision``, a :class:`DriveSupervision`: every frame that is
    not the tick's answer, the latched alarm, the counters) and the freshness rules
    (``self.freshness``, a :class:`SyncFreshness`: which TPDO1 is this tick's sample).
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
        poll_ms: int = 2,
        allow_unsupervised: bool = False,
        torque_actual_margin_nm: float = 0.0,
        cycle_counter_index: int = 0,
        polls_per_tick: int = 1,
        require_sync_stepped: bool = False,
    ) -> None:
        super().__init__()
        self.require_sync_stepped = require_sync_stepped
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
        #: read-backs in one round: the next is sent when the one before is answered
        self.polls_per_tick = max(1, polls_per_tick)
        self.allow_unsupervised = allow_unsupervised
        self.torque_actual_margin_nm = torque_actual_margin_nm
        #: the drive's object with the counter of the SYNC a TPDO answers (0: none)
        self.cycle_counter_index = cycle_counter_index
        self.tagged = cycle_counter_index != 0
        self.supervision = DriveSupervision(
            bus,
            node_id,
            tagged=self.tagged,
            sdo_timeout_s=sdo_timeout_s,
            is_active=self._is_active,
            emit=self._emit,
        )
        self.sdo = SdoClient(bus, node_id, sdo_timeout_s, on_other=self.supervision.other_frame)
        self.freshness = SyncFreshness(
            self.supervision, node_id, cycle_counter_index, is_active=self._is_active
        )
        self.rated_torque_mnm = 1000
        self._nm_per_pm = 1e-3
        self.max_torque_pm = 2000  #: 0x6072 as written [per mille]
        #: |torque actual 0x6077| beyond this is a fault: the limit plus the margin [per mille]
        self.torque_alarm_pm = 2000
        self._tpdo_cob = co.FC_TPDO1 + node_id
        self._rpdo_cob = co.FC_RPDO1 + node_id
        sync_cob, sync_data = co.make_sync()
        # with the cycle counter: one SYNC message per counter value, made once (the tick
        # allocates nothing); index 0 is the plain SYNC (untagged, or the bring-up's checks)
        self._sync_msgs = [
            can.Message(arbitration_id=sync_cob, data=sync_data, is_extended_id=False)
        ] + [
            can.Message(arbitration_id=sync_cob, data=co.make_sync(c)[1], is_extended_id=False)
            for c in range(1, co.SYNC_COUNTER_MAX + 1)
        ]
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
        # ticks to the next supervision read (off: never in this universe's lifetime)
        self._poll_countdown = self.poll_ticks or 1 << 62
        self.tpdo_timeouts = 0
        #: reads whose wait this process overslept by more than the read timeout (it, and on
        #: one CPU the rig beside it, was not running): the answer waited for once more
        self.read_stalls = 0
        #: the clock of the read deadline [s] (monotonic; a test gives a fake one)
        self.deadline_clock: Callable[[], float] = time.perf_counter
        self.close_error: str | None = None  #: why releasing the link failed, if it did

    def _is_active(self) -> bool:
        return self.state is ACTIVE

    def _emit(self, kind: str, text: str) -> None:
        if self.on_event is not None:
            self.on_event(kind, text)

    # the supervision's counters and last readings, as the driver's (logs, reports, tests)
    @property
    def frames_bad(self) -> int:
        """Malformed TPDO/EMCY/SDO frames seen."""
        return self.supervision.frames_bad

    @property
    def tpdo_stale(self) -> int:
        """TPDO1s that answered an older SYNC (never used as a sample)."""
        return self.supervision.tpdo_stale

    @property
    def tpdo_late(self) -> int:
        """Tagged TPDO1s that carried another SYNC's counter (never used as a sample)."""
        return self.freshness.late

    @property
    def polls_ok(self) -> int:
        """Supervision reads answered and matching."""
        return self.supervision.polls_ok

    @property
    def mode_display(self) -> int | None:
        """0x6061 of the last TPDO2 (None: none yet)."""
        return self.supervision.mode_display

    @property
    def max_torque_reported_pm(self) -> int:
        """0x6072 of the last TPDO2 [per mille]."""
        return self.supervision.max_torque_reported_pm

    @property
    def last_emcy(self) -> co.Emergency | None:
        """The last EMCY seen."""
        return self.supervision.last_emcy

    # ------------------------------------------------------------------ bring-up

    def _settings(self) -> BringUpSettings:
        return BringUpSettings(
            node_id=self.node_id,
            master_node_id=self.master_node_id,
            period_s=self.period_s,
            max_torque_nm=self.max_torque_nm,
            torque_actual_margin_nm=self.torque_actual_margin_nm,
            rated_torque_range_nm=self.rated_torque_range_nm,
            drive_heartbeat_ms=self.drive_heartbeat_ms,
            consumer_heartbeat_ms=self.consumer_heartbeat_ms,
            rpdo_deadline_ms=self.rpdo_deadline_ms,
            lost_comm_action=self.lost_comm_action,
            allow_unsupervised=self.allow_unsupervised,
            cycle_counter_index=self.cycle_counter_index,
            require_sync_stepped=self.require_sync_stepped,
        )

    def _open(self) -> None:
        """Bring-up; a failed one releases the link (a caller whose open raised does not
        call close)."""
        bring_up = DriveBringUp(self.bus, self.sdo, self._settings(), self._drain)
        try:
            bring_up.check_supervised()
            self.supervision.alarm = None
            self._start(bring_up.configure())
        except can.CanError as exc:
            self._release()
            raise DriverInitError(f"CAN: {exc}") from exc
        except BaseException:
            self._release()
            raise

    def _start(self, setup: DriveSetup) -> None:
        """Take the configured scaling, supervise what was set up, NMT start the drive."""
        self.rated_torque_mnm = setup.rated_torque_mnm
        self._nm_per_pm = setup.rated_torque_mnm / 1e6  # per mille of [mNm] -> Nm
        self.max_torque_pm = setup.max_torque_pm
        self.torque_alarm_pm = setup.torque_alarm_pm
        self.supervision.watch(
            setup.supervised,
            rated_torque_mnm=setup.rated_torque_mnm,
            max_torque_pm=setup.max_torque_pm,
            max_torque_nm=self.max_torque_nm,
            margin_nm=self.torque_actual_margin_nm,
        )
        self.freshness.restart()
        send_frame(self.bus, *co.make_nmt(NmtCommand.START, self.node_id))
        self.bus.send(self._hb_msg)
        self._next_hb = 0.0
        self._cw = ds.CW_DISABLE_VOLTAGE
        self._step_state = None
        self._last_sw = -1

    def _release(self) -> None:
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

    def _drain(self) -> None:
        other = self.supervision.other_frame
        while (msg := self.bus.recv(0.0)) is not None:
            other(msg)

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
        tagged = self.tagged
        sup = self.supervision
        other = sup.other_frame
        fresh = self.freshness
        # Frames queued now answer older SYNCs: a TPDO1 among them is never used. It is
        # late (its SYNC got no answer in time), or a second answer to one SYNC: a fault.
        msg = recv(0.0)
        while msg is not None:
            if msg.arbitration_id == tpdo_cob:
                fresh.before_sync(msg)
            else:
                other(msg)
            msg = recv(0.0)
        # the supervision's own check, never `if sup.alarm is not None` in this function:
        # mypy narrows the attribute to None after a first such test and does not see
        # the calls in between latch it, and compiled (mypyc) the narrowed read of a str
        # is a TypeError where the fault should be
        sup.raise_alarm()
        sup.t_s = t_s
        if t_s >= self._next_hb:
            bus.send(self._hb_msg)
            self._next_hb = t_s + self.heartbeat_s
        c = fresh.next_sync()
        bus.send(self._sync_msgs[c])
        on_sync = self.on_sync
        if on_sync is not None:
            on_sync(t_s)
        clock = self.deadline_clock
        deadline = clock() + timeout_s
        waited_again = False
        sample = None
        msg = recv(timeout_s)
        # the first TPDO1 that answers this SYNC; with the counter also its TPDO2
        while True:
            if msg is not None:
                if msg.arbitration_id == tpdo_cob:
                    if sample is None:
                        sample = fresh.after_sync(msg, c)
                    else:
                        fresh.second(c, msg)
                else:
                    other(msg)
                sup.raise_alarm()
                if sample is not None and (not tagged or sup.tpdo2_counter == c):
                    break
            left = deadline - clock()
            if left <= 0.0:
                if sample is None and not waited_again and -left > STALL_FRACTION * timeout_s:
                    # Woken this far past the deadline, this process was not running: the
                    # drive's silence is not yet the drive's (a rig on the same CPU stalled
                    # with it). Its timeout once more, from now; the tick is late, and counted.
                    waited_again = True
                    self._read_stalled(-left)
                    deadline = clock() + timeout_s
                    msg = recv(timeout_s)
                    continue
                if sample is None:
                    self.tpdo_timeouts += 1
                    raise DriverTimeoutError(f"no TPDO from node {self.node_id} within deadline")
                break  # the TPDO2 of this SYNC is late: the supervision counts it
            msg = recv(left)
        # What else came with it: TPDO2, EMCY; a second TPDO1 answers no SYNC of ours.
        msg = recv(0.0)
        while msg is not None:
            if msg.arbitration_id == tpdo_cob:
                fresh.second(c, msg)
            else:
                other(msg)
            msg = recv(0.0)
        sup.raise_alarm()
        try:
            if tagged:
                sw, pos, _ = co.decode_tpdo_tagged(sample.data)
                tq = sup.torque_actual_pm  # this SYNC's, from its TPDO2
            else:
                sw, pos, tq = co.decode_tpdo(sample.data)
        except CodecError:
            sup.frames_bad += 1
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
                sup.left_enabled(self.drive_state)
            lim = self.torque_alarm_pm
            if tq > lim or tq < -lim:
                sup.over_limit(tq)
            sup.tpdo2_silent += 1
            if sup.tpdo2_silent > TPDO2_MAX_SILENT_TICKS:
                sup.tpdo2_missing()
        return m

    def _read_stalled(self, overslept_s: float) -> None:
        self.read_stalls += 1
        self._emit(
            "stall",
            f"woke {overslept_s * 1e3:.2f} ms after the TPDO deadline (this process was not "
            "running): the drive's answer is waited for once more",
        )

    @property
    def sample(self) -> Measurement:
        """The measurement of the last read (its t_s says which tick; NaN: none yet)."""
        return self._m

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
        pm = ds.torque_to_wire(torque_nm, self.rated_torque_mnm)
        lim_pm = self.max_torque_pm
        if pm > lim_pm:  # rounding half away from zero may pass the limit by one step
            pm = lim_pm
        elif pm < -lim_pm:
            pm = -lim_pm
        data = co.encode_rpdo(CW_ENABLE_OPERATION, pm)
        self.bus.send(frame(self._rpdo_cob, data))
        n = self._poll_countdown - 1
        if n == 0:
            n = self.poll_ticks
            sup = self.supervision
            sup.poll_budget = self.polls_per_tick
            sup.poll()
        self._poll_countdown = n

    def _enable_step(self, t_s: float) -> bool:
        state = self.drive_state
        if state is State.OPERATION_ENABLED and self._cw == ds.CW_ENABLE_OPERATION:
            # the first torque command follows: the drive must be in mode 10 with our limit
            sup = self.supervision
            if sup.mode_display is not None:
                sup.check_mode(sup.mode_display, sup.max_torque_reported_pm)
            sup.raise_alarm()
            # from here on the first EMCY is the cause of whatever stops the run
            sup.enabled()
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
        send_frame(self.bus, *co.make_rpdo(self.node_id, self._cw, 0))
        return False

    # ------------------------------------------------------------------ shutdown

    def _disable(self) -> None:
        """Quick stop at zero torque, confirmed on one SYNC; SDO 'disable voltage' otherwise."""
        self._cw = ds.CW_QUICK_STOP
        confirmed = False
        try:
            send_frame(self.bus, *co.make_rpdo(self.node_id, ds.CW_QUICK_STOP, 0))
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
        c = self.freshness.next_sync()  # tagged: the next counter, as the drive expects
        self.bus.send(self._sync_msgs[c])
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0.0:
            msg = self.bus.recv(left)
            if msg is None or msg.arbitration_id != self._tpdo_cob:
                continue
            try:
                if self.tagged:
                    sw, _, tag = co.decode_tpdo_tagged(msg.data)
                    if tag != c:
                        continue  # an older answer: this SYNC's is the one that tells
                else:
                    sw, _, self.torque_actual_pm = co.decode_tpdo(msg.data)
            except CodecError:
                self.supervision.frames_bad += 1
                continue
            self._last_sw = sw
            self.drive_state = ds.decode_statusword(sw)
            return sw
        raise DriverTimeoutError("no TPDO after quick stop")

    def _close(self) -> None:
        try:
            send_frame(self.bus, *co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, self.node_id))
        except (DriverError, can.CanError, OSError) as exc:
            log.warning("node %d: NMT pre-operational at close not sent: %s", self.node_id, exc)
        finally:
            self._release()

    def counters(self) -> dict[str, int]:
        """The link's counters, for logs and reports."""
        return {
            "tpdo_timeouts": self.tpdo_timeouts,
            "read_stalls": self.read_stalls,
            "tpdo_stale": self.tpdo_stale,
            "tpdo_late": self.tpdo_late,
            "frames_bad": self.frames_bad,
            "emcy_count": self.supervision.emcy_count,
            "polls_ok": self.polls_ok,
            "sdo_foreign": self.supervision.sdo_foreign,
        }
