"""The controller's driver for a CiA 402 drive in cyclic synchronous torque (mode 10).

The controller is NMT master, SYNC producer at the loop rate and heartbeat
producer; the drive consumes the heartbeat and reacts per 0x6007 if it stops.
Per tick (docs/protocol.md):

* ``read(t)``: send SYNC (and the encoder request if position comes from the
  serial encoder), then wait, at most the read timeout, for TPDO1
  (statusword, position actual 0x6064, torque actual 0x6077);
* ``write(u)``: send RPDO1 (controlword 0x000F, target torque per mille of
  0x6076); the drive applies it at the next SYNC.

Bring-up (``open``): NMT enter pre-operational, SDO configuration (device type,
mode 10, max torque 0x6072, PDO mapping and transmission types, SYNC COB-ID and
period, heartbeat times, RPDO deadline, 0x6007), NMT start. ``enable_step``
then walks the 402 state machine one step per tick (fault reset on request),
each step within ``step_timeout_s``. Every exit path (``disable``) sends quick
stop with zero torque, confirms on a SYNC that the drive left OPERATION
ENABLED, and falls back to an SDO write of "disable voltage".

One thread owns the bus: the heartbeat is produced from ``read`` at tick
times, so no background thread touches the link.
"""

from __future__ import annotations

import struct
import time
from typing import Protocol

import can
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import Driver, DriverState, Measurement
from rt_ctrl.drivers.canopen_codec import CodecError, NmtCommand, NmtState
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.sdo_client import SdoClient

from rt_ctrl.errors import (
    DriverError,
    DriverFaultError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
)

U8, U16, U32, I8, I16 = 0x0005, 0x0006, 0x0007, 0x0002, 0x0003

PROFILE_402 = 0x0192  #: low 16 bits of 0x1000 for a CiA 402 device


class EncoderLink(Protocol):
    """The serial encoder client (drivers.serial_encoder.SerialEncoderClient)."""

    def request(self) -> None: ...

    def read_reply(self, timeout_s: float) -> int: ...

    def close(self) -> None: ...


class Cia402Driver(Driver):
    """A CiA 402 CST drive on ``bus`` (any python-can bus, or a :class:`CanHub` endpoint)."""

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
        encoder: EncoderLink | None = None,
        sdo_timeout_s: float = 0.1,
        step_timeout_s: float = 0.05,
        fault_reset: bool = True,
        owns_bus: bool = True,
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
        self.encoder = encoder
        self.step_timeout_s = step_timeout_s
        self.fault_reset = fault_reset
        self.owns_bus = owns_bus
        self.sdo = SdoClient(bus, node_id, sdo_timeout_s, on_other=self._other_frame)
        self.rated_torque_mnm = 1000
        self._pm_per_nm = 1.0
        self._tpdo_cob = co.FC_TPDO1 + node_id
        self._rpdo_cob = co.FC_RPDO1 + node_id
        self._emcy_cob = co.FC_EMCY + node_id
        self._tpdo = co.TPDO1_LAYOUT.struct
        self._rpdo = co.RPDO1_LAYOUT.struct
        self._sync_msg = can.Message(arbitration_id=co.COB_SYNC, data=b"", is_extended_id=False)
        self._hb_msg = can.Message(
            arbitration_id=co.FC_HEARTBEAT + master_node_id,
            data=bytes((NmtState.OPERATIONAL,)),
            is_extended_id=False,
        )
        self._m = Measurement()
        self._next_hb = 0.0
        self._stale = False
        self._last_sw = -1
        self.drive_state = State.NOT_READY_TO_SWITCH_ON
        self.torque_actual_pm = 0
        self._cw = 0
        self._step_state: State | None = None
        self._step_t0 = 0.0
        self.last_emcy: co.Emergency | None = None
        self.frames_bad = 0  #: malformed TPDO/EMCY frames seen
        self.tpdo_timeouts = 0

    # ------------------------------------------------------------------ bring-up

    def _send(self, arb: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise OSError(f"CAN: {exc}") from exc

    def _other_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._emcy_cob:
            try:
                self.last_emcy = co.decode_emcy(bytes(msg.data))
            except CodecError:
                self.frames_bad += 1

    def _w(self, index: int, sub: int, dt: int, value: int) -> None:
        try:
            self.sdo.write(index, sub, dt, value)
        except DriverError as exc:
            raise DriverInitError(f"configuring 0x{index:04X} sub {sub}: {exc}", exc.code) from exc

    def _r(self, index: int, sub: int, dt: int) -> int:
        try:
            return int(self.sdo.read(index, sub, dt))
        except DriverError as exc:
            raise DriverInitError(f"reading 0x{index:04X} sub {sub}: {exc}", exc.code) from exc

    def _open(self) -> None:
        try:
            self._configure()
        except can.CanError as exc:
            self._release()
            raise DriverInitError(f"CAN: {exc}") from exc
        except BaseException:
            self._release()
            raise

    def _release(self) -> None:
        # after a failed bring-up (driver in FAULT, never enabled: no torque) release
        # the link here: a caller whose open() raised does not call close()
        if self.owns_bus:
            self.bus.shutdown()
        if self.encoder is not None:
            self.encoder.close()

    def _configure(self) -> None:
        nid = self.node_id
        self._send(*co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, nid))
        self._drain()
        dev = self._r(ds.OD_DEVICE_TYPE, 0, U32)
        if dev & 0xFFFF != PROFILE_402:
            raise DriverInitError(f"node {nid} is not a CiA 402 device (0x1000 = 0x{dev:08X})")
        if not self._r(ds.OD_SUPPORTED_MODES, 0, U32) & ds.SUPPORTED_MODE_CST_BIT:
            raise DriverInitError(f"node {nid} does not support cyclic synchronous torque")
        self.rated_torque_mnm = self._r(ds.OD_RATED_TORQUE, 0, U32)
        if self.rated_torque_mnm <= 0:
            raise DriverInitError(f"node {nid}: rated torque 0x6076 is 0")
        self._pm_per_nm = 1.0e6 / self.rated_torque_mnm
        # Start from a known state: torque zero, power stage off.
        self._w(ds.OD_CONTROLWORD, 0, U16, ds.CW_DISABLE_VOLTAGE)
        self._w(ds.OD_TARGET_TORQUE, 0, I16, 0)
        self._w(ds.OD_MODES_OF_OPERATION, 0, I8, ds.MODE_CST)
        max_pm = round(self.max_torque_nm * 1e6 / self.rated_torque_mnm)
        self._w(ds.OD_MAX_TORQUE, 0, U16, min(max(max_pm, 0), 0xFFFF))
        self._map_pdo(ds.OD_RPDO1_COMM, ds.OD_RPDO1_MAP, self._rpdo_cob, co.RPDO1_LAYOUT, 1)
        self._w(ds.OD_RPDO1_COMM, 5, U16, self.rpdo_deadline_ms)
        self._map_pdo(ds.OD_TPDO1_COMM, ds.OD_TPDO1_MAP, self._tpdo_cob, co.TPDO1_LAYOUT, 1)
        self._w(ds.OD_COB_ID_SYNC, 0, U32, co.COB_SYNC)
        self._w(ds.OD_COMM_CYCLE_PERIOD, 0, U32, round(self.period_s * 1e6))
        self._w(ds.OD_PRODUCER_HEARTBEAT, 0, U16, self.drive_heartbeat_ms)
        hb = (self.master_node_id << 16) | self.consumer_heartbeat_ms
        self._w(ds.OD_CONSUMER_HEARTBEAT, 1, U32, hb)
        self._w(ds.OD_ABORT_CONNECTION, 0, I16, int(self.lost_comm_action))
        if self._r(ds.OD_MODES_DISPLAY, 0, I8) != ds.MODE_CST:
            raise DriverInitError(f"node {nid} did not enter mode {ds.MODE_CST}")
        self._send(*co.make_nmt(NmtCommand.START, nid))
        self.bus.send(self._hb_msg)
        self._next_hb = 0.0
        self._cw = ds.CW_DISABLE_VOLTAGE
        self._step_state = None
        self._last_sw = -1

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

    def _cycle(self, t_s: float, timeout_s: float) -> Measurement:
        bus = self.bus
        if self._stale:
            self._drain()  # a TPDO that came after its deadline must not pass as this tick's
            self._stale = False
        if t_s >= self._next_hb:
            bus.send(self._hb_msg)
            self._next_hb = t_s + self.heartbeat_s
        bus.send(self._sync_msg)
        enc = self.encoder
        if enc is not None:
            enc.request()
        deadline = time.perf_counter() + timeout_s
        tpdo_cob = self._tpdo_cob
        msg = bus.recv(timeout_s)
        while msg is None or msg.arbitration_id != tpdo_cob:
            if msg is not None:
                self._other_frame(msg)
            left = deadline - time.perf_counter()
            if left <= 0.0:
                self._stale = True
                self.tpdo_timeouts += 1
                raise DriverTimeoutError(f"no TPDO from node {self.node_id} within deadline")
            msg = bus.recv(left)
        data = msg.data
        if len(data) != 8:
            self.frames_bad += 1
            raise CodecError("dlc", f"TPDO1: expected DLC 8, got {len(data)}")
        sw, pos, tq = self._tpdo.unpack(data)
        if sw != self._last_sw:
            self._last_sw = sw
            self.drive_state = ds.decode_statusword(sw)
        self.torque_actual_pm = tq
        m = self._m
        m.status = sw
        m.t_s = t_s
        if self.state is DriverState.ACTIVE and self.drive_state is not State.OPERATION_ENABLED:
            code = self.last_emcy.error_code if self.last_emcy is not None else None
            raise DriverFaultError(f"drive left OPERATION ENABLED: {self.drive_state.name}", code)
        # The encoder reply gets the whole read timeout, not what is left of it: a timeout
        # that changes every tick makes pyserial reconfigure the tty (tcsetattr) every tick.
        m.counts = enc.read_reply(timeout_s) if enc is not None else pos
        return m

    def _write(self, torque_nm: float) -> None:
        try:
            self._send_command(torque_nm)
        except can.CanError as exc:
            raise OSError(f"CAN: {exc}") from exc

    def _send_command(self, torque_nm: float) -> None:
        # cia402.torque_to_wire, inlined: the same arithmetic, bit for bit
        x = torque_nm * self._pm_per_nm
        if x >= 0.0:
            pm = 32767 if x >= 32767.0 else int(x + 0.5)
        elif x <= -32768.0:
            pm = -32768
        elif x == x:
            pm = -int(0.5 - x)
        else:
            raise DriverIOError("torque command is NaN")
        self.bus.send(
            can.Message(
                arbitration_id=self._rpdo_cob,
                data=self._rpdo.pack(ds.CW_ENABLE_OPERATION, pm),
                is_extended_id=False,
            )
        )

    def _enable_step(self, t_s: float) -> bool:
        state = self.drive_state
        if state is State.OPERATION_ENABLED and self._cw == ds.CW_ENABLE_OPERATION:
            return True
        if state is not self._step_state:
            self._step_state = state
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
        self._send(self._rpdo_cob, self._rpdo.pack(self._cw, 0))
        return False

    # ------------------------------------------------------------------ shutdown

    def _disable(self) -> None:
        """Quick stop at zero torque, confirmed on one SYNC; SDO 'disable voltage' otherwise."""
        self._cw = ds.CW_QUICK_STOP
        self._send(self._rpdo_cob, self._rpdo.pack(ds.CW_QUICK_STOP, 0))
        confirmed = False
        try:
            self._read_status(0.05)
            confirmed = self.drive_state not in ds.TORQUE_STATES
        except (DriverError, OSError, struct.error):
            confirmed = False
        if not confirmed:
            self.sdo.write(ds.OD_CONTROLWORD, 0, U16, ds.CW_DISABLE_VOLTAGE)

    def _read_status(self, timeout_s: float) -> int:
        self._drain()
        self.bus.send(self._sync_msg)
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0.0:
            msg = self.bus.recv(left)
            if msg is not None and msg.arbitration_id == self._tpdo_cob and len(msg.data) == 8:
                sw, _, tq = self._tpdo.unpack(msg.data)
                self.torque_actual_pm = tq
                self._last_sw = sw
                self.drive_state = ds.decode_statusword(sw)
                return sw
        raise DriverTimeoutError("no TPDO after quick stop")

    def _close(self) -> None:
        try:
            self._send(*co.make_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, self.node_id))
        except (DriverIOError, can.CanError, OSError):
            pass
        finally:
            if self.encoder is not None:
                self.encoder.close()
            if self.owns_bus:
                self.bus.shutdown()
