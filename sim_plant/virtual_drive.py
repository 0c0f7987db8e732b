"""The virtual CiA 402 drive: cyclic synchronous torque on top of the virtual rig.

What it speaks (docs/protocol.md): NMT slave, SDO server (expedited and
segmented), heartbeat producer (0x1017) and consumer (0x1016), EMCY, SYNC
consumer, TPDO1 and TPDO2 (when mapped: the controller maps mode display
0x6061 and max torque 0x6072 into it) sent on SYNC and RPDO1 applied at the next SYNC, the full
CiA 402 state machine (drivers.cia402), the torque limit 0x6072 and the
0x6007 reaction when the controller's heartbeat or RPDOs stop. Its object
dictionary is loaded from configs/drive.eds.

On each SYNC, in this order (the timing of :class:`sim_plant.rig.VirtualRig`):

1. the RPDO data received since the last SYNC is latched (controlword ->
   state machine, target torque);
2. the plant is integrated up to the SYNC instant with the torque applied so
   far, then the new torque takes over (zero unless OPERATION ENABLED and mode 10);
3. position is sampled and TPDO1 (statusword, 0x6064, 0x6077) is sent, then TPDO2.

The frames are built and parsed by the same codec functions as the controller's
(drivers.canopen_codec: encode_tpdo, decode_rpdo; drivers.cia402: torque_from_wire).

Time: without a clock (lockstep) the n-th SYNC is at n * 0x1006, so the run is
deterministic; with ``clock`` (a monotonic time source [s]) SYNC and
:meth:`poll` read it. ``supervision_clock`` (default: the same as the plant's
time) times heartbeats and the RPDO deadline, so a SYNC-stepped plant can
still notice a controller that died and sends no more SYNC.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from rt_ctrl import configs
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.canopen_codec import CodecError, NmtCommand, NmtState
from rt_ctrl.drivers.cia402 import Command, LostCommAction, State
from rt_ctrl.sim_plant.drive_objects import OD_SYNC_COUNTER_RECEIVED, DriveObjects
from rt_ctrl.sim_plant.object_dictionary import ObjectDictionary
from rt_ctrl.sim_plant.rig import VirtualRig
from rt_ctrl.sim_plant.sdo_server import SdoServer

#: The drive's object dictionary, shipped as package data (configs/drive.eds).
DEFAULT_EDS = Path(str(configs.path("drive.eds")))
Send = Callable[[int, bytes], None]

_QS_TO_DISABLED: Final = frozenset({0, 1, 2, 3, 4})  # 0x605A codes that end quick stop in SOD
_AUTO_STATES: Final = frozenset({State.FAULT_REACTION_ACTIVE, State.QUICK_STOP_ACTIVE})
# the NMT states every frame is checked against, as module names (an enum member read
# through its class is a descriptor call in Python 3.11, about 0.15-0.3 us)
_OPERATIONAL: Final = NmtState.OPERATIONAL
_STOPPED: Final = NmtState.STOPPED


class VirtualDrive(DriveObjects):
    """A CiA 402 CST drive; feed it frames with :meth:`on_frame`, it answers through ``send``."""

    def __init__(
        self,
        rig: VirtualRig,
        send: Send,
        *,
        node_id: int = 1,
        eds_path: str | Path = DEFAULT_EDS,
        clock: Callable[[], float] | None = None,
        supervision_clock: Callable[[], float] | None = None,
        on_event: Callable[[dict[str, Any]], None] | None = None,
        sync_stepped: bool | None = None,
    ) -> None:
        self.rig = rig
        #: what 0x2011 reports: the arm advances per SYNC (default: without a wall
        #: ``clock``; an injector's SYNC-derived clock passes True)
        self.sync_stepped = clock is None if sync_stepped is None else sync_stepped
        self.node_id = node_id
        self._send = send
        self._eds_path = eds_path
        self._clock = clock
        self._sup_clock = supervision_clock
        self._on_event = on_event
        self.events: list[dict[str, Any]] = []
        self.rx_errors = 0  #: malformed frames received (and ignored)
        # A broken drive, for the supervision's tests (attributes, not patched methods:
        # the virtual drive may be compiled, rt_ctrl.native):
        #: applied and reported while torque is on, whatever target and limit [per mille]
        #: (None: the drive obeys its target within 0x6072)
        self.runaway_pm: int | None = None
        #: True: the SDO server answers nothing (a hung drive firmware)
        self.sdo_silent = False
        self.syncs = 0
        self.sync_counter = 0  #: the counter of the last SYNC (0: it carried none)
        self._boot(send_bootup=False)

    # ------------------------------------------------------------------ lifecycle

    def _boot(self, send_bootup: bool = True, comm_only: bool = False) -> None:
        fresh = ObjectDictionary.from_eds(self._eds_path, self.node_id)
        if comm_only:
            for key in fresh.entries:
                if 0x1000 <= key[0] <= 0x1FFF:
                    self.od.values[key] = fresh.values[key]
        else:
            self.od = fresh
            self.state = State.SWITCH_ON_DISABLED  # transitions 0 and 1 are automatic
            self._cache_state()
            self._cw_state: State | None = None
            self.cw = 0
            self.mode = 0
            self.target_pm = 0
            self.torque_pm = 0  #: torque actual 0x6077 [per mille]
            self.error_code = 0
            self.limit_active = False
            self.position = 0
        self.nmt = NmtState.PRE_OPERATIONAL
        self._sdo = SdoServer(self._sdo_read, self._sdo_write)
        self._pending: tuple[int, ...] | None = None
        self._sync_n = 0
        self._t_base = self.rig.t
        self._t_sync = self.rig.t
        self._last_hb: float | None = None
        self._last_rpdo: float | None = None
        self._sync_count_tpdo = 0
        self._sync_count_tpdo2 = 0
        self._load_params()
        self._next_hb = self._sup_now()
        if send_bootup:
            self._send(*co.make_heartbeat(self.node_id, NmtState.BOOTUP))

    def _load_params(self) -> None:
        """Cache the communication and drive parameters from the object dictionary."""
        v = self.od.values
        self.sync_cob = int(v[(0x1005, 0)]) & co.COB_ID_MASK_11BIT
        period_us = int(v[(0x1006, 0)])
        new_period = period_us / 1e6 if period_us > 0 else 1e-3
        if getattr(self, "period_s", None) != new_period:
            self._t_base = self._t_sync
            self._sync_n = 0
        self.period_s = new_period
        self.hb_producer_s = int(v[(0x1017, 0)]) / 1e3
        hb = int(v[(0x1016, 1)])
        self.hb_consumer_node = (hb >> 16) & 0x7F
        self.hb_consumer_s = (hb & 0xFFFF) / 1e3
        r_cob = int(v[(0x1400, 1)])
        self.rpdo_valid = not r_cob & co.COB_ID_INVALID
        self.rpdo_cob = r_cob & co.COB_ID_MASK_11BIT
        self.rpdo_type = int(v[(0x1400, 2)])
        self.rpdo_deadline_s = int(v[(0x1400, 5)]) / 1e3
        t_cob = int(v[(0x1800, 1)])
        self.tpdo_valid = not t_cob & co.COB_ID_INVALID
        self.tpdo_cob = t_cob & co.COB_ID_MASK_11BIT
        self.tpdo_type = max(1, int(v[(0x1800, 2)]))  # type 0 (acyclic sync): every SYNC
        t2_cob = int(v[(0x1801, 1)])
        self.tpdo2_valid = not t2_cob & co.COB_ID_INVALID
        self.tpdo2_cob = t2_cob & co.COB_ID_MASK_11BIT
        self.tpdo2_type = max(1, int(v[(0x1801, 2)]))
        self.lost_action = LostCommAction(int(v[(0x6007, 0)]))
        self.qs_option = int(v[(0x605A, 0)])
        self.max_torque_pm = int(v[(0x6072, 0)])
        self.rated_mnm = int(v[(0x6076, 0)])
        self.rpdo_layout = self._layout(0x1600)
        self.tpdo_layout = self._layout(0x1A00)
        self.tpdo2_layout = self._layout(0x1A01)
        self._rpdo_index = tuple(e.index for e in self.rpdo_layout.entries)
        # the default mappings take a fast path in the per-SYNC work
        self._rpdo_default = self.rpdo_layout.entries == co.RPDO1_LAYOUT.entries
        self._tpdo_default = self.tpdo_layout.entries == co.TPDO1_LAYOUT.entries
        self._tpdo2_default = self.tpdo2_layout.entries == co.TPDO2_LAYOUT.entries
        tagged1, tagged2 = co.tagged_layouts(OD_SYNC_COUNTER_RECEIVED)
        self._tpdo_tagged = self.tpdo_layout.entries == tagged1.entries
        self._tpdo2_tagged = self.tpdo2_layout.entries == tagged2.entries

    def _layout(self, map_index: int) -> co.PdoLayout:
        v = self.od.values
        n = int(v[(map_index, 0)])
        values = [int(v[(map_index, i)]) for i in range(1, n + 1)]
        signed = {e.index: e.signed for e in self.od.entries.values()}
        return co.PdoLayout.from_mapping_values(values, signed)

    # ------------------------------------------------------------------ time

    def _now(self) -> float:
        return self._clock() if self._clock is not None else self._t_sync

    def _sup_now(self) -> float:
        return self._sup_clock() if self._sup_clock is not None else self._now()

    # ------------------------------------------------------------------ frames in

    def on_message(self, msg: Any) -> None:
        """Handle a python-can :class:`can.Message` (for a :class:`CanHub` attachment)."""
        arb = msg.arbitration_id
        data = msg.data
        # the two frames of every tick first, without the generic dispatch
        if arb == self.sync_cob and len(data) <= 1 and self.nmt is not _STOPPED:
            self._on_sync(data[0] if data else 0)
        elif (
            arb == self.rpdo_cob
            and self._rpdo_default
            and len(data) == 4
            and self.rpdo_valid
            and self.nmt is _OPERATIONAL
            and self.rpdo_type <= 240
        ):
            self._pending = co.decode_rpdo(data)
            self._last_rpdo = self._sup_now()
        else:
            self.on_frame(arb, data)

    def on_frame(self, arbitration_id: int, data: bytes | bytearray) -> None:
        """Handle one received frame; malformed ones are counted and dropped."""
        try:
            if arbitration_id == self.sync_cob:
                counter = co.decode_sync(data)
                if self.nmt is not _STOPPED:
                    self._on_sync(counter or 0)
            elif arbitration_id == self.rpdo_cob and self.rpdo_valid:
                if self.nmt is _OPERATIONAL:
                    self._on_rpdo(data)
            elif arbitration_id == co.FC_SDO_RX + self.node_id:
                if self.nmt is not _STOPPED and not self.sdo_silent:
                    reply = self._sdo.handle(bytes(data))
                    if reply is not None:
                        self._send(co.FC_SDO_TX + self.node_id, reply)
            elif arbitration_id == co.COB_NMT:
                self._on_nmt(*co.decode_nmt(data))
            elif arbitration_id == co.FC_HEARTBEAT + self.hb_consumer_node:
                co.decode_heartbeat(data)
                self._last_hb = self._sup_now()
        except CodecError:
            self.rx_errors += 1

    def _on_nmt(self, cmd: NmtCommand, target: int) -> None:
        if target not in (0, self.node_id):
            return
        if cmd is NmtCommand.START:
            self.nmt = NmtState.OPERATIONAL
        elif cmd is NmtCommand.STOP:
            self._leave_operational("NMT stop")
            self.nmt = NmtState.STOPPED
        elif cmd is NmtCommand.ENTER_PRE_OPERATIONAL:
            self._leave_operational("NMT pre-operational")
            self.nmt = NmtState.PRE_OPERATIONAL
        elif cmd is NmtCommand.RESET_NODE:
            self._zero_torque()
            self._boot()
        else:
            self._leave_operational("NMT reset communication")
            self._boot(comm_only=True)

    def _leave_operational(self, why: str) -> None:
        if self.nmt is NmtState.OPERATIONAL and self.state in ds.TORQUE_STATES:
            self._lost_comm(why, co.EMCY_GENERIC)

    def _on_rpdo(self, data: bytes | bytearray) -> None:
        values = self.rpdo_layout.unpack(data)
        self._last_rpdo = self._sup_now()
        if self.rpdo_type <= 240:
            self._pending = values  # synchronous: applied at the next SYNC
        else:
            self._apply_rpdo(values)

    def _apply_rpdo(self, values: tuple[int, ...]) -> None:
        if self._rpdo_default:
            cw, self.target_pm = values
            if cw != self.cw or self.state is not self._cw_state:
                self._controlword(cw)
            return
        for index, value in zip(self._rpdo_index, values, strict=True):
            if index == ds.OD_CONTROLWORD:
                self._controlword(value)
            elif index == ds.OD_TARGET_TORQUE:
                self.target_pm = value
            elif index == ds.OD_MODES_OF_OPERATION:
                self.mode = value if value in (0, ds.MODE_CST) else self.mode
            else:
                self.od.values[(index, 0)] = value

    # ------------------------------------------------------------------ the SYNC

    def _on_sync(self, counter: int = 0) -> None:
        self.syncs += 1
        self.sync_counter = counter  # 0x2010: what every TPDO of this SYNC carries
        if self._clock is None:
            # lockstep: the n-th SYNC since boot (or a period change) is n periods on
            if self.syncs > 1:
                self._sync_n += 1
            self._t_sync = self._t_base + self._sync_n * self.period_s
        else:
            self._t_sync = self._clock()
        if self._auto:
            self._auto_transitions()  # a reaction begun before this SYNC completes now
        if self._pending is not None:
            values, self._pending = self._pending, None
            self._apply_rpdo(values)
        sup = self._sup_clock() if self._sup_clock is not None else self._t_sync
        self._supervise(sup)
        self._advance(self._t_sync)
        if self.nmt is _OPERATIONAL:
            if self.tpdo_valid:
                self._sync_count_tpdo += 1
                if self._sync_count_tpdo >= self.tpdo_type:
                    self._sync_count_tpdo = 0
                    sw = self._sw | ds.SW_INTERNAL_LIMIT if self.limit_active else self._sw
                    if self._tpdo_default:
                        self._send(self.tpdo_cob, co.encode_tpdo(sw, self.position, self.torque_pm))
                    elif self._tpdo_tagged:
                        self._send(self.tpdo_cob, co.encode_tpdo_tagged(sw, self.position, counter))
                    else:
                        self._send_tpdo()
            if self.tpdo2_valid:
                self._sync_count_tpdo2 += 1
                if self._sync_count_tpdo2 >= self.tpdo2_type:
                    self._sync_count_tpdo2 = 0
                    if self._tpdo2_default:
                        self._send(self.tpdo2_cob, co.encode_tpdo2(self.mode, self.max_torque_pm))
                    elif self._tpdo2_tagged:
                        data = co.encode_tpdo2_tagged(
                            self.mode, self.max_torque_pm, self.torque_pm, counter
                        )
                        self._send(self.tpdo2_cob, data)
                    else:
                        self._send_pdo(self.tpdo2_cob, self.tpdo2_layout)
        if sup >= self._next_hb:
            self._heartbeat(sup)

    def _effective_torque_pm(self) -> int:
        runaway = self.runaway_pm
        if runaway is not None:
            return runaway if self._torque_on else 0
        if not self._torque_on or self.mode != ds.MODE_CST:
            self.limit_active = False
            return 0
        t, lim = self.target_pm, self.max_torque_pm
        self.limit_active = t > lim or t < -lim
        return lim if t > lim else (-lim if t < -lim else t)

    def _advance(self, t_s: float) -> None:
        """Integrate to t_s with the torque applied so far, then apply the new one and sample."""
        pm = self._effective_torque_pm()
        rig = self.rig
        rig.pending_nm = ds.torque_from_wire(pm, self.rated_mnm)
        raw = rig.sync(t_s) & 0xFFFFFFFF
        self.position = raw - 0x100000000 if raw & 0x80000000 else raw
        self.torque_pm = pm

    def _send_tpdo(self) -> None:
        if self._tpdo_default:
            self._send(
                self.tpdo_cob, co.encode_tpdo(self.statusword, self.position, self.torque_pm)
            )
            return
        self._send_pdo(self.tpdo_cob, self.tpdo_layout)

    def _send_pdo(self, cob: int, lay: co.PdoLayout) -> None:
        """A TPDO of any mapping: the live values of its mapped objects."""
        values = (int(self._live(e.index, e.subindex)) for e in lay.entries)  # PDO: numbers
        self._send(cob, lay.pack(*values))

    @property
    def statusword(self) -> int:
        sw = self._sw
        if self.limit_active:
            sw |= ds.SW_INTERNAL_LIMIT
        return sw

    # ------------------------------------------------------------------ state machine

    def _controlword(self, cw: int) -> None:
        cmd = ds.decode_command(cw, self.cw)
        self.cw = cw
        self._cw_state = self.state  # the same word in the same state does nothing new
        if cmd is Command.NONE:
            return
        new, transition = ds.next_state(self.state, cmd)
        if transition == 0:
            return
        if transition == 15:
            self.error_code = 0
            self._emcy(co.EMCY_ERROR_RESET, 0)
        self._set_state(new, transition)

    def _cache_state(self) -> None:
        # enum members hash in Python code: the per-SYNC path reads these plain values
        self._sw = ds.STATUSWORD_OF[self.state]
        self._torque_on = self.state in ds.TORQUE_STATES
        self._auto = self.state in _AUTO_STATES

    def _set_state(self, new: State, transition: int) -> None:
        old = self.state
        self.state = new
        self._cache_state()
        if new not in ds.TORQUE_STATES:
            if new is not State.QUICK_STOP_ACTIVE and old in ds.TORQUE_STATES | {
                State.QUICK_STOP_ACTIVE
            }:
                # the power stage is off from now: no torque, whether a SYNC comes or not
                # (a disable-voltage SDO write after lost SYNCs must not leave torque on)
                self._zero_torque()
            else:
                self.target_pm = 0 if new is not State.QUICK_STOP_ACTIVE else self.target_pm
        self._event("state", old=old.name, new=new.name, transition=transition)

    def _auto_transitions(self) -> None:
        if self.state is State.FAULT_REACTION_ACTIVE:
            self._set_state(State.FAULT, 14)
        elif self.state is State.QUICK_STOP_ACTIVE and self.qs_option in _QS_TO_DISABLED:
            self._set_state(State.SWITCH_ON_DISABLED, 12)

    def fault(self, error_code: int, reason: str, at: float | None = None) -> None:
        """Enter FAULT REACTION ACTIVE (torque off at once, or from ``at``:
        :meth:`_zero_torque`), send EMCY; FAULT follows."""
        self._zero_torque(at)
        self.error_code = error_code
        if self.state is not State.FAULT:
            self._set_state(State.FAULT_REACTION_ACTIVE, 13)
        self._emcy(error_code, co.ERROR_REGISTER_GENERIC | co.ERROR_REGISTER_COMMUNICATION)
        self._event("fault", code=error_code, reason=reason)

    def _zero_torque(self, at: float | None = None) -> None:
        """Torque off now, or at ``at`` [s, the supervision clock] if that is earlier:
        integrate to then with the old torque, then apply zero.

        ``at`` is when the drive's own timer expired (a heartbeat or RPDO deadline): a
        real drive reacts then, whenever this process got the CPU to notice. Where the
        plant runs on the supervision clock (wall mode) the arm sees the torque end at
        that instant; a SYNC-stepped plant does not move between SYNCs anyway."""
        now = self._now()
        if at is not None and self._sup_clock in (None, self._clock):
            now = min(now, max(at, self.rig.t))
        self.target_pm = 0
        self.rig.command(0.0)
        if now > self.rig.t:
            self.rig.sync(now)
        self.rig.applied_nm = 0.0
        self.torque_pm = 0

    def _emcy(self, code: int, register: int) -> None:
        self._send(*co.make_emcy(self.node_id, co.Emergency(code, register)))

    # ------------------------------------------------------------------ supervision

    def position_now(self) -> int:
        """Position actual 0x6064 as it is now [counts]: with a clock, the plant is first
        advanced to now with the torque applied (an encoder sampled between SYNCs)."""
        if self._clock is not None:
            t = self._clock()
            if t > self.rig.t:
                self._advance(t)
        return self.position

    def poll(self) -> None:
        """Time-driven work between frames: supervision, heartbeat, wall-clock plant."""
        now = self._sup_now()
        if self.state in _AUTO_STATES:
            self._auto_transitions()  # also without SYNC: the stop completes regardless
        self._supervise(now)
        self._heartbeat(now)
        if self._clock is not None:
            t = self._clock()
            if t > self.rig.t:
                self._advance(t)

    def _heartbeat(self, now: float) -> None:
        if self.hb_producer_s > 0.0 and now >= self._next_hb:
            self._send(*co.make_heartbeat(self.node_id, self.nmt))
            self._next_hb = now + self.hb_producer_s

    def _supervise(self, now: float) -> None:
        hb = self._last_hb
        if hb is not None and self.hb_consumer_s > 0.0 and now - hb > self.hb_consumer_s:
            self._last_hb = None  # re-armed by the next heartbeat
            self._emcy(co.EMCY_HEARTBEAT_LOST, co.ERROR_REGISTER_COMMUNICATION)
            self._lost_comm("heartbeat", co.EMCY_HEARTBEAT_LOST, now, hb, hb + self.hb_consumer_s)
        rp = self._last_rpdo
        # PDOs exist only in NMT OPERATIONAL: after a stop or pre-operational (a clean
        # controller exit) a missing RPDO is no loss of communication
        if (
            rp is not None
            and self.rpdo_deadline_s > 0.0
            and now - rp > self.rpdo_deadline_s
            and self.nmt is _OPERATIONAL
        ):
            self._last_rpdo = None
            self._lost_comm("rpdo", co.EMCY_RPDO_TIMEOUT, now, rp, rp + self.rpdo_deadline_s)

    def _lost_comm(
        self,
        reason: str,
        code: int,
        now: float | None = None,
        last: float | None = None,
        at: float | None = None,
    ) -> None:
        """The 0x6007 reaction; every reaction but 'none' leaves the drive at zero torque.

        ``at``: when the deadline expired [s, supervision clock]; the torque ends then
        (``t_react_s`` of the event), ``now`` is when this process noticed (``t_detect_s``)."""
        was = self.state
        action = self.lost_action
        reacts = was in ds.TORQUE_STATES or was is State.QUICK_STOP_ACTIVE
        if reacts:
            if action is LostCommAction.FAULT:
                self.fault(code, f"communication lost ({reason})", at)
            elif action is LostCommAction.DISABLE_VOLTAGE:
                self._zero_torque(at)
                self._set_state(State.SWITCH_ON_DISABLED, 9)
            elif action is LostCommAction.QUICK_STOP:
                self._zero_torque(at)
                if was is not State.QUICK_STOP_ACTIVE:
                    self._set_state(State.QUICK_STOP_ACTIVE, 11)
        self._event(
            "comm_lost",
            reason=reason,
            action=action.name.lower() if reacts else "none (torque already off)",
            state_before=was.name,
            state_after=self.state.name,
            t_detect_s=now,
            t_last_s=last,
            t_react_s=at if reacts else None,
            torque_nm=self.rig.applied_nm,
        )

    def _event(self, kind: str, **info: Any) -> None:
        ev = {"event": kind, "t_s": self._now(), **info}
        self.events.append(ev)
        if self._on_event is not None:
            self._on_event(ev)
