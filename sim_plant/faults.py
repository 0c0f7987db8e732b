"""The fault injector of the virtual rig: executes a :class:`~rt_ctrl.config.fault_plan.FaultPlan`.

It sits on the rig's side of every link, so the controller's code runs unchanged:

* CAN: every frame for the drive goes through :meth:`FaultInjector.to_drive`,
  every frame the drive sends through :meth:`FaultInjector.from_drive`; the
  injector passes them on (``deliver`` to the drive, ``send`` to the bus) lost,
  held back, duplicated or garbled as the plan says, and adds frames of its own
  (a second SYNC producer, a second tool's SDO write, an NMT reset);
* the encoder line: :meth:`FaultInjector.port` wraps the encoder's serial port,
  so requests it reads and replies it writes pass through the plan.

The same code serves the in-process stack (sim_plant.can_stack) and ``sim-plant
serve``. Ticks are counted from the controller's SYNCs (rt_ctrl.config.fault_plan);
every random draw comes from one ``random.Random`` per spec, seeded from the
plan's seed and the spec's index, so with the same frames in the same order the
same faults hit the same bytes, run after run.

The injector also watches the torque the drive applies (the virtual rig's
``applied_nm`` after every frame): the largest magnitude and since when it has
been zero, for the fault campaign (benchmarks/fault_campaign.py).
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Callable
from typing import Any

from rt_ctrl.config import Config
from rt_ctrl.config.fault_plan import (
    PARAMS,
    FaultKind,
    FaultPlan,
    FaultSpec,
    parse_plan,
    split_faults,
)
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.canopen_codec import NmtCommand
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.serial_link import PortProxy

Frame = Callable[[int, bytes], None]

_LINE_KINDS = (FaultKind.ENC_BIT, FaultKind.ENC_DROP)
_FRAME_KINDS = (
    FaultKind.CAN_LOSE,
    FaultKind.CAN_DELAY,
    FaultKind.CAN_DUP,
    FaultKind.CAN_GARBLE,
    FaultKind.CAN_REPLAY,
)
_TICK_KINDS = (
    FaultKind.EXTRA_SYNC,
    FaultKind.SDO_WRITE,
    FaultKind.DRIVE_RESTART,
    FaultKind.RIG_DIES,
    FaultKind.OBJ_CHANGE,
    FaultKind.CTRL_DIES,
)
_READING_KINDS = (FaultKind.ENC_STUCK, FaultKind.ENC_OFFSET, FaultKind.ENC_DRIFT)
MAX_LOG = 10000  #: hits kept in :attr:`FaultInjector.log` (the counts go on)


class _Armed:
    """One spec at run time: its random generator, its start tick, its hits."""

    __slots__ = ("dir", "history", "hits", "index", "rng", "spec", "start", "stop")

    def __init__(self, spec: FaultSpec, index: int, seed: int) -> None:
        self.spec = spec
        self.index = index
        # a string seed is hashed (sha512) by random: stable across runs and platforms
        self.rng = random.Random(f"rt-ctrl-fault:{seed}:{index}:{spec.kind.value}")
        self.hits = 0
        self.start = spec.start
        self.stop = 0
        self.dir = spec.param("dir") if "dir" in PARAMS[spec.kind] else "both"
        #: can_replay: (tick, data) of the spec's frames of the last ``age`` ticks
        self.history: deque[tuple[int, bytes]] = deque(
            maxlen=int(spec.param("age")) + 1 if spec.kind is FaultKind.CAN_REPLAY else 1
        )
        self._window()

    def _window(self) -> None:
        d = self.spec.duration
        self.stop = self.start + d if d else 1 << 62

    def resolve(self, period_s: float) -> None:
        """Turn start_s into a tick with the drive's communication cycle period [s]."""
        if self.spec.start_s is not None:
            self.start = max(1, round(self.spec.start_s / period_s))
            self._window()

    def fires(self, tick: int) -> bool:
        """Is this opportunity hit? Draws from the generator only inside the window."""
        if not self.start <= tick < self.stop:
            return False
        spec = self.spec
        if spec.count and self.hits >= spec.count:
            return False
        if spec.rate < 1.0 and self.rng.random() >= spec.rate:
            return False
        self.hits += 1
        return True


def plan_of(cfg: Config) -> FaultPlan:
    """The plan of a run configuration's ``inject`` section (validated on load)."""
    return parse_plan(split_faults(cfg.inject.faults), cfg.inject.seed)


class FaultInjector:
    """Runs ``plan`` on the links of one virtual drive (and its encoder).

    ``deliver(arb, data)`` hands a frame to the drive, ``send(arb, data)`` puts a
    frame on the bus as the drive would; ``drive`` is the
    :class:`~sim_plant.virtual_drive.VirtualDrive` (read only: its state, period
    and the rig's applied torque). ``now`` is the time for the torque record [s]
    (default: ticks times the drive's period). ``on_die(how)`` is called when a
    ``rig_dies`` fault with how exit or kill fires (``sim-plant serve`` exits or
    kills itself); without it the rig only stops answering. ``on_event(dict)``
    gets one event per spec at its first hit, and the report when the rig dies.
    """

    def __init__(
        self,
        plan: FaultPlan,
        deliver: Frame,
        send: Frame,
        *,
        now: Callable[[], float] | None = None,
        on_die: Callable[[str], None] | None = None,
        on_event: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.plan = plan
        self.deliver = deliver
        self.send = send
        self.drive: Any = None  #: set once the drive exists (it needs from_drive first)
        self._now = now
        self.on_die = on_die
        self.on_event = on_event
        armed = [_Armed(s, i, plan.seed) for i, s in enumerate(plan.faults)]
        self._line = [a for a in armed if a.spec.kind in _LINE_KINDS]
        self._frame = [a for a in armed if a.spec.kind in _FRAME_KINDS]
        self._tick = [a for a in armed if a.spec.kind in _TICK_KINDS]
        reading = [a for a in armed if a.spec.kind in _READING_KINDS]
        self._reading = [a for a in reading if a.spec.param("sensor") == "encoder"]
        self._drive_reading = [a for a in reading if a.spec.param("sensor") == "drive"]
        self._stuck_at: dict[str, int] = {}  # enc_stuck: the reading it repeats, by sensor
        self.armed = armed
        #: ctrl_dies fired: nothing the controller sends reaches the drive any more
        self.ctrl_dead = False
        self.tick = -1  #: controller SYNCs since the drive was first enabled (-1: not yet)
        self.syncs = 0  #: controller SYNCs seen
        self.dead = False  #: a rig_dies fault fired: nothing is answered any more
        self._held: list[tuple[int, bool, int, bytes]] = []  # (release tick, to drive?, ...)
        self.log: list[tuple[int, str, str]] = []  #: (tick, fault, what was done)
        self.counts: dict[str, int] = {}  #: what was done, by action
        self.first_hit_tick: int | None = None
        self.first_hit_t: float | None = None
        self.max_torque_nm = 0.0  #: largest |torque| the drive applied, whole run [Nm]
        self.max_torque_after_hit_nm = 0.0
        self.zero_since_t: float | None = 0.0  #: torque 0 since then [s]; None: not 0 now
        #: (tick, the arm's true position [rad]) at the last few controller SYNCs
        self.q_at_ticks: deque[tuple[int, float]] = deque(maxlen=16)

    # ------------------------------------------------------------------ CAN

    def to_drive(self, arb: int, data: bytes) -> None:
        """A frame from the bus for the drive."""
        if arb == co.COB_SYNC and len(data) <= 1:
            self._controller_sync()
        if self.ctrl_dead:
            # the controller crashed, as far as the drive can tell: its frames never come;
            # its SYNCs still count the time, and the drive goes on by itself
            self._count("controller frames dropped (controller dead)")
            if self.drive is not None and not self.dead:
                self.drive.poll()
        elif self.dead:
            self._count("frames dropped (rig dead)")
        else:
            for a, d in self._frames(arb, data, True):
                self.deliver(a, d)
            if self.tick < 0 and arb == co.COB_SYNC and self._enabled():
                self.tick = 0
                for x in self.armed:
                    x.resolve(self.drive.period_s)
        if arb == co.COB_SYNC and len(data) <= 1 and self.tick >= 0:
            # a record, not an answer: kept when the rig is dead too (the arm goes on)
            self.q_at_ticks.append((self.tick, self.drive.rig.plant.q))
        self.watch()

    def sync_time(self) -> float:
        """The controller's time at its last SYNC [s]: (SYNCs - 1) times the drive's period.

        The in-process drive's clock under a plan: as lockstep (the n-th SYNC at n
        periods), except that frames the injector adds (a second SYNC producer) or
        holds back do not move the arm's time.
        """
        d = self.drive
        return 0.0 if d is None or self.syncs == 0 else (self.syncs - 1) * d.period_s

    def _enabled(self) -> bool:
        return self.drive is not None and self.drive.state is State.OPERATION_ENABLED

    def on_message(self, msg: Any) -> None:
        """:meth:`to_drive` for a python-can message (a CanHub handler)."""
        self.to_drive(msg.arbitration_id, bytes(msg.data))

    def from_drive(self, arb: int, data: bytes) -> None:
        """A frame the drive sends."""
        if self.dead:
            self._count("frames dropped (rig dead)")
            return
        for a, d in self._frames(arb, data, False):
            self.send(a, d)
        self.watch()

    def _frames(self, arb: int, data: bytes, to_drive: bool) -> list[tuple[int, bytes]]:
        if self._drive_reading and not to_drive and arb == self._tpdo1_cob() and len(data) >= 6:
            # the drive's own 0x6064 (bytes 2..5 of TPDO1, with or without a counter)
            pos = int.from_bytes(data[2:6], "little", signed=True)
            new = self._readings(self._drive_reading, pos, "drive")
            data = data[:2] + (new & 0xFFFFFFFF).to_bytes(4, "little") + data[6:]
        out = [(arb, data)]
        if not self._frame:
            return out
        tick = self.tick
        want = "to_drive" if to_drive else "from_drive"
        for a in self._frame:
            cob = a.spec.param("cob")
            if (cob != -1 and cob != arb) or a.dir not in (want, "both"):
                continue
            kind = a.spec.kind
            if kind is FaultKind.CAN_REPLAY:
                out = self._replay(a, arb, out, tick, want)
                continue
            if not out or not a.fires(tick):
                continue
            if kind is FaultKind.CAN_LOSE:
                self._hit(a, f"lost 0x{arb:03X} {want}")
                out = []
            elif kind is FaultKind.CAN_DELAY:
                periods = int(a.spec.param("periods"))
                self._held.extend((tick + periods, to_drive, x, d) for x, d in out)
                self._hit(a, f"held 0x{arb:03X} {want} for {periods} ticks")
                out = []
            elif kind is FaultKind.CAN_DUP:
                copies = int(a.spec.param("copies"))
                out = out * (1 + copies)
                self._hit(a, f"0x{arb:03X} {want} sent {1 + copies} times")
            else:
                out = [(x, self._garble(a, d)) for x, d in out]
                self._hit(a, f"garbled 0x{arb:03X} {want}: {data.hex()} -> {out[0][1].hex()}")
        return out

    def _replay(
        self, a: _Armed, arb: int, out: list[tuple[int, bytes]], tick: int, want: str
    ) -> list[tuple[int, bytes]]:
        """The fresh frame, then the one of ``age`` ticks ago (a recording tool replaying)."""
        if not out or tick < 0:
            return out
        fresh = out[0][1]
        age = int(a.spec.param("age"))
        old = a.history[0] if a.history and a.history[0][0] <= tick - age else None
        a.history.append((tick, fresh))
        if old is None or not a.fires(tick):
            return out
        self._hit(a, f"0x{arb:03X} {want} of tick {old[0]} sent again after tick {tick}'s")
        return [*out, (arb, old[1])]

    @staticmethod
    def _garble(a: _Armed, data: bytes) -> bytes:
        buf = bytearray(data)
        dlc = int(a.spec.param("dlc"))
        if dlc >= 0:
            buf = buf[:dlc] + bytearray(max(0, dlc - len(buf)))
        nbits = len(buf) * 8
        for bit in a.rng.sample(range(nbits), min(int(a.spec.param("bits")), nbits)):
            buf[bit >> 3] ^= 1 << (bit & 7)
        return bytes(buf)

    # ------------------------------------------------------------------ per tick

    def _controller_sync(self) -> None:
        self.syncs += 1
        if self.tick < 0:
            return
        self.tick += 1
        tick = self.tick
        if self._held:
            due = [h for h in self._held if h[0] <= tick]
            self._held = [h for h in self._held if h[0] > tick]
            for _, to_drive, arb, data in due:
                if self.dead:
                    break
                (self.deliver if to_drive else self.send)(arb, data)
        for a in self._tick:
            if not self.dead and a.fires(tick):
                self._tick_fault(a)

    def _both(self, arb: int, data: bytes) -> None:
        """A frame from another node: every node sees it, the drive included."""
        self.send(arb, data)
        self.deliver(arb, data)

    def _tick_fault(self, a: _Armed) -> None:
        spec, kind = a.spec, a.spec.kind
        node = self.drive.node_id if self.drive is not None else 1
        if kind is FaultKind.EXTRA_SYNC:
            n = int(spec.param("n"))
            for _ in range(n):
                self._both(co.COB_SYNC, b"")
            self._hit(a, f"{n} extra SYNC")
        elif kind is FaultKind.SDO_WRITE:
            index, sub = int(spec.param("index")), int(spec.param("sub"))
            size, value = int(spec.param("size")), int(spec.param("value"))
            raw = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
            target = int(spec.param("node")) or node
            self._hit(a, f"SDO write 0x{index:04X} sub {sub} = {value} ({size} bytes)")
            self._both(co.FC_SDO_RX + target, sdo_codec.sdo_initiate_download(index, sub, raw))
        elif kind is FaultKind.DRIVE_RESTART:
            how = spec.param("how")
            self._hit(a, f"drive restart ({how})")
            if how == "power":
                self.deliver(*co.make_nmt(NmtCommand.RESET_NODE, node))  # the drive alone
            else:
                reset = how == "reset_node"
                cmd = NmtCommand.RESET_NODE if reset else NmtCommand.RESET_COMMUNICATION
                self._both(*co.make_nmt(cmd, node))
        elif kind is FaultKind.OBJ_CHANGE:
            index, sub, value = (int(spec.param(k)) for k in ("index", "sub", "value"))
            self._hit(a, f"object 0x{index:04X} sub {sub} = {value} behind the bus")
            d = self.drive
            if d is not None:
                d.od.values[(index, sub)] = value
                d._load_params()
        elif kind is FaultKind.CTRL_DIES:
            if not self.ctrl_dead:
                self._hit(a, "the controller dies (its frames stop reaching the drive)")
                self.ctrl_dead = True
        else:
            how = str(spec.param("how"))
            self._hit(a, f"rig dies ({how})")
            self.watch()
            self.dead = True
            if self.on_event is not None:
                self.on_event({"event": "inject_report", **self.report()})
            if how != "hang" and self.on_die is not None:
                self.on_die(how)

    def run_on(self, duration_s: float) -> None:
        """In process: the drive's own time goes on for ``duration_s`` [s] after the
        controller stopped sending (its SYNCs were the drive's clock), a period at a time:
        the drive's supervision acts and the arm moves, as on a rig whose controller died.
        Across processes the drive has the wall clock and needs none of this."""
        d = self.drive
        if d is None or self.dead:
            return
        for _ in range(max(0, round(duration_s / d.period_s))):
            self.syncs += 1
            if self.tick >= 0:
                self.tick += 1
                self.q_at_ticks.append((self.tick, d.rig.plant.q))
            d.poll()
            self.watch()

    # ------------------------------------------------------------------ encoder readings

    def _tpdo1_cob(self) -> int:
        return co.FC_TPDO1 + (self.drive.node_id if self.drive is not None else 1)

    def encoder_counts(self, counts: int) -> int:
        """The position the encoder reports for the arm's ``counts`` under the plan: stuck
        at one reading, stepped by ``counts``, or drifting ``counts_per_tick`` a tick (a
        valid reply either way: the encoder's own CRC and framing are intact)."""
        if not self._reading:
            return counts
        return self._readings(self._reading, counts, "encoder")

    def _readings(self, specs: list[_Armed], counts: int, sensor: str) -> int:
        tick = self.tick
        for a in specs:
            if not a.fires(tick):
                continue
            kind = a.spec.kind
            if kind is FaultKind.ENC_STUCK:
                if sensor not in self._stuck_at:
                    self._stuck_at[sensor] = counts
                    self._hit(a, f"{sensor} reading stuck at {counts} counts")
                counts = self._stuck_at[sensor]
            elif kind is FaultKind.ENC_OFFSET:
                step = int(a.spec.param("counts"))
                if a.hits == 1:
                    self._hit(a, f"{sensor} reading stepped by {step:+d} counts")
                counts += step
            else:
                rate = int(a.spec.param("counts_per_tick"))
                if a.hits == 1:
                    self._hit(a, f"{sensor} reading drifts {rate:+d} counts a tick")
                counts += rate * (tick - a.start + 1)
        return counts

    # ------------------------------------------------------------------ encoder line

    def port(self, port: Any) -> FaultyPort:
        """``port`` (the encoder's end of its serial line) with this plan on both directions."""
        return FaultyPort(port, self)

    def line(self, data: bytes, request: bool) -> bytes:
        """What arrives of ``data`` sent on the encoder line (request: host -> encoder)."""
        if self.dead:
            if data:
                self._count("encoder bytes dropped (rig dead)", len(data))
            return b""
        if not self._line or not data:
            return data
        want = "request" if request else "reply"
        tick = self.tick
        for a in self._line:
            if a.dir not in (want, "both") or not data or not a.fires(tick):
                continue
            buf = bytearray(data)
            offset = int(a.spec.param("offset"))
            if offset < 0:
                offset = a.rng.randrange(len(buf))
            if offset >= len(buf):
                a.hits -= 1  # nothing there to hit
                continue
            if a.spec.kind is FaultKind.ENC_DROP:
                n = int(a.spec.param("n"))
                del buf[offset : offset + n]
            else:
                mask = int(a.spec.param("mask"))
                if mask:
                    buf[offset] ^= mask
                else:
                    nbits = len(buf) * 8
                    for bit in a.rng.sample(range(nbits), min(int(a.spec.param("bits")), nbits)):
                        buf[bit >> 3] ^= 1 << (bit & 7)
            self._hit(a, f"{want} {data.hex()} -> {bytes(buf).hex()}")
            data = bytes(buf)
        return data

    # ------------------------------------------------------------------ records

    def _hit(self, a: _Armed, what: str) -> None:
        if self.first_hit_tick is None:
            self.first_hit_tick = self.tick
            self.first_hit_t = self._time()
            self.max_torque_after_hit_nm = abs(self._applied())
        if len(self.log) < MAX_LOG:
            self.log.append((self.tick, a.spec.kind.value, what))
        if a.hits == 1 and self.on_event is not None:
            ev = {"event": "inject", "tick": self.tick, "fault": a.spec.text(), "what": what}
            self.on_event(ev)

    def _count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n

    def _applied(self) -> float:
        return self.drive.rig.applied_nm if self.drive is not None else 0.0

    def _time(self) -> float:
        if self._now is not None:
            return self._now()
        period = self.drive.period_s if self.drive is not None else 1e-3
        return max(self.tick, 0) * period

    def watch(self) -> None:
        """Record the torque the drive applies now (call after anything that may change it)."""
        a = abs(self._applied())
        if a > self.max_torque_nm:
            self.max_torque_nm = a
        if self.first_hit_tick is not None and a > self.max_torque_after_hit_nm:
            self.max_torque_after_hit_nm = a
        if a == 0.0:
            if self.zero_since_t is None:
                self.zero_since_t = self._time()
        else:
            self.zero_since_t = None

    def report(self) -> dict[str, Any]:
        """What was injected and what the drive applied (JSON-ready)."""
        self.watch()
        return {
            "faults": [a.spec.text() for a in self.armed],
            "seed": self.plan.seed,
            "hits": [a.hits for a in self.armed],
            "counts": dict(self.counts),
            "tick": self.tick,
            "first_hit_tick": self.first_hit_tick,
            "first_hit_t_s": self.first_hit_t,
            "t_s": self._time(),
            "zero_torque_since_t_s": self.zero_since_t,
            "max_torque_nm": self.max_torque_nm,
            "max_torque_after_hit_nm": self.max_torque_after_hit_nm,
            "q_rad": self.drive.rig.plant.q if self.drive is not None else None,
            "q_at_ticks": [list(x) for x in self.q_at_ticks],
            "dead": self.dead,
        }


class FaultyPort(PortProxy):
    """A serial port (pyserial-like) whose reads are requests and writes replies under a plan."""

    def __init__(self, port: Any, injector: FaultInjector) -> None:
        super().__init__(port)
        self._inj = injector

    def read(self, size: int = 1) -> bytes:
        return self._inj.line(self._port.read(size), request=True)

    def write(self, data: bytes) -> int:
        out = self._inj.line(bytes(data), request=False)
        if out:
            self._port.write(out)
        return len(data)
