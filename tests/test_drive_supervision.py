"""The CiA 402 driver under supervision: fresh samples
only, one SYNC producer, drive objects watched for the whole run, commands clamped in
newton-metres, unsupervised torque only on request, every exit typed.

Every unsafe case runs the real stack in lockstep (driver -> CAN hub -> virtual drive)
and asserts the end state in the virtual plant: the torque the drive applies and, where
the arm moves, its true position against what the firmware believes.
"""

from __future__ import annotations

import logging
import re

import can
import pytest

from rt_ctrl.app import cia402_driver, stack_encoder_client
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.config.checks import supervision_window_ms
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.cia402_driver import Cia402Driver
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.drivers.sdo_codec import DT_INTEGER8 as I8
from rt_ctrl.drivers.sdo_codec import DT_INTEGER16 as I16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED16 as U16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED32 as U32
from rt_ctrl.errors import (
    ConfigError,
    DriverFaultError,
    DriverInitError,
    DriverIOError,
    DriverTimeoutError,
)
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import CanStack, build_can_stack

PERIOD_S = 1e-3
LIMIT_NM = 2.0  # controller.torque_limit_nm, the default


#: How the driver names the objects in its messages (drivers.cia402.object_name).
NAMES = {
    (0x6060, 0): "0x6060 (modes of operation)",
    (0x6072, 0): "0x6072 (max torque)",
    (0x6076, 0): "0x6076 (motor rated torque)",
    (0x6007, 0): "0x6007 (abort connection option code)",
    (0x1400, 5): "0x1400 sub 5 (RPDO1 communication parameter)",
    (0x1016, 1): "0x1016 sub 1 (consumer heartbeat time)",
    (0x1017, 0): "0x1017 (producer heartbeat time)",
}


def _msg(arb: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


class Session:
    """A closed-loop run over the in-process stack with a hook after every control tick.

    ``hook(session, tick)`` runs after the controller's RPDO of each tick (outside the
    hub's delivery, so it may talk to the drive). ``tool`` is a second endpoint on the
    bus, as a second program on the lab bus would be. ``peak_nm`` is the largest
    torque the drive applied at any SYNC.
    """

    def __init__(self, *overrides: str, duration_s: float = 1.0) -> None:
        self.cfg = apply_overrides(
            load_config(), ["driver.kind=sim_can", f"loop.duration_s={duration_s}", *overrides]
        )
        self.duration_s = duration_s
        self.stack: CanStack = build_can_stack(self.cfg)
        self.tool = self.stack.hub.bus("tool")
        self.tool_sdo = SdoClient(self.tool, 1, timeout_s=0.01)
        self.tick = 0
        self.peak_nm = 0.0
        self.fault_tick: int | None = None
        self.hook = None
        bus = self.stack.controller_bus
        real_send = bus.send

        def send(msg: can.Message, timeout: float | None = None) -> None:
            real_send(msg, timeout)
            if msg.arbitration_id == 0x201 and msg.data[:2] == b"\x0f\x00":
                self.tick += 1
                if self.hook is not None:
                    self.hook(self, self.tick)

        bus.send = send  # type: ignore[method-assign]
        rig = self.stack.rig
        real_sync = rig.sync

        def sync(t_s: float) -> int:
            raw = real_sync(t_s)
            self.peak_nm = max(self.peak_nm, abs(rig.applied_nm))
            return raw

        rig.sync = sync  # type: ignore[method-assign]
        self.driver = cia402_driver(self.cfg, bus, stack_encoder_client(self.cfg, self.stack))
        self.fw = Firmware.from_config(self.cfg)

    def run(self):
        self.result = run(
            self.driver, self.fw, LockstepClock(self.cfg.loop.rate_hz), self.duration_s
        )
        return self.result

    def assert_stopped(self) -> None:
        """The unsafe-finding end state: no torque, drive not enabled, arm where believed."""
        st = self.stack
        assert st.rig.applied_nm == 0.0 and st.rig.pending_nm == 0.0
        assert st.drive.state is not State.OPERATION_ENABLED
        assert abs(st.rig.plant.q - self.fw.q) < 0.01  # the arm is where the firmware thinks


def _enabled_driver(*overrides: str):
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", *overrides])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    drv.open()
    for k in range(20):
        drv.read(k * PERIOD_S, 5e-4)
        if drv.enable_step(k * PERIOD_S):
            return stack, drv, k
    raise AssertionError("not enabled")


# ----------------------------------------------------------------- freshness


def test_frames_queued_before_the_sync_are_never_the_sample() -> None:
    """A backlog must not become the sample: with the cycle counter (the default) a TPDO1
    of a SYNC that had no answer yet is late (counted, never used); one of a SYNC already
    answered is a second answer to it: a replay or a foreign producer, a fault."""
    stack, drv, k = _enabled_driver()
    tool = stack.hub.bus("tool")
    drive = stack.drive
    assert drv.tagged
    for i in range(1, 21):
        late = (drv.freshness.counter + 100) % co.SYNC_COUNTER_MAX + 1  # a SYNC that got no answer
        tool.send(_msg(0x181, co.encode_tpdo_tagged(0x0237, drive.position + 5000, late)))
        m = drv.read((k + i) * PERIOD_S, 5e-4)
        assert m.counts == drive.position  # sampled at this SYNC, not an older one
        drv.state = DriverState.ACTIVE
        drv.write(0.1)
    assert drv.tpdo_late == 20 and drv.counters()["tpdo_late"] == 20
    # the answer of the last SYNC once more: a second TPDO1 for it
    tool.send(_msg(0x181, co.encode_tpdo_tagged(0x0237, drive.position, drv.freshness.counter)))
    with pytest.raises(DriverFaultError, match=r"second TPDO1 answers SYNC \d+"):
        drv.read((k + 21) * PERIOD_S, 5e-4)


@pytest.mark.parametrize("counter", [True, False])
def test_a_duplicate_after_the_answer_is_a_fault_never_the_sample(counter) -> None:
    """Two TPDO1s for one SYNC: only the first is an answer; the second (a duplicate, a
    replay, a foreign producer) latches a fault, with the cycle counter or without."""
    stack, drv, k = _enabled_driver(*([] if counter else ["safety.cycle_counter_object=0"]))
    drive = stack.drive
    real_send = drive._send

    def twice(arb: int, data: bytes) -> None:
        real_send(arb, data)
        if arb == 0x181:
            real_send(arb, data)

    drive._send = twice  # type: ignore[method-assign]
    with pytest.raises(DriverFaultError, match="second TPDO1"):
        drv.read((k + 1) * PERIOD_S, 5e-4)


def test_without_the_counter_a_late_answer_is_stale_and_a_second_one_a_fault() -> None:
    stack, drv, k = _enabled_driver("safety.cycle_counter_object=0")
    tool = stack.hub.bus("tool")
    drive = stack.drive
    drive.tpdo_valid = False  # this SYNC gets no answer in time
    with pytest.raises(DriverTimeoutError):
        drv.read((k + 1) * PERIOD_S, 5e-4)
    drive.tpdo_valid = True
    tool.send(_msg(0x181, co.make_tpdo(1, 0x0237, drive.position, 0)[1]))  # its late answer
    m = drv.read((k + 2) * PERIOD_S, 5e-4)
    assert m.counts == drive.position and drv.tpdo_stale == 1
    tool.send(_msg(0x181, co.make_tpdo(1, 0x0237, drive.position, 0)[1]))  # answered already
    with pytest.raises(DriverFaultError, match="second TPDO1"):
        drv.read((k + 3) * PERIOD_S, 5e-4)


def test_a_second_sync_producer_faults_at_once_and_stops_the_drive() -> None:
    """CiA 301 allows one SYNC producer; the drive latches RPDOs on every SYNC it sees."""
    s = Session(duration_s=2.0)

    def extra_sync(sess: Session, tick: int) -> None:
        if tick in (500, 501, 502):  # another master starts producing SYNC
            sess.tool.send(_msg(0x080, b""))

    s.hook = extra_sync
    res = s.run()
    assert res.fault == Fault.DRIVER and "SYNC producer" in res.fault_reason
    assert res.ticks <= 501  # detected on the tick after the first foreign SYNC
    s.assert_stopped()


# ----------------------------------------------------------------- bring-up


def test_bring_up_reads_back_every_object_it_writes() -> None:
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    real_write = stack.drive._sdo._write

    def stubborn(index: int, sub: int, data: bytes) -> None:
        real_write(index, sub, data)
        if index == ds.OD_MAX_TORQUE:  # a drive that keeps its own limit
            stack.drive.od.values[(index, sub)] = 1500
            stack.drive._load_params()

    stack.drive._sdo._write = stubborn
    drv = cia402_driver(cfg, stack.controller_bus)
    with pytest.raises(
        DriverInitError, match=r"0x6072 \(max torque\) written 2000.*read back 1500"
    ):
        drv.open()
    assert stack.drive.state is State.SWITCH_ON_DISABLED and stack.rig.applied_nm == 0.0


@pytest.mark.parametrize(
    ("rated_mnm", "overrides", "match"),
    [
        (0xFFFFFFFF, [], "0x6076 = 4294967295 mNm .* outside the plausible range"),
        (5, [], "outside the plausible range 0.01..100 Nm"),
        (200000, ["driver.rated_torque_max_nm=1000"], "only 10 per mille"),
        (50, [], "beyond the INT16 target torque"),
    ],
)
def test_implausible_torque_scaling_is_refused_at_bring_up(rated_mnm, overrides, match) -> None:
    """Before: 0x6076 = 0xFFFFFFFF made the controller write 0x6072 = 0 and run a whole
    session at zero torque with exit 0."""
    s = Session(*overrides)
    s.stack.drive.od.values[(ds.OD_RATED_TORQUE, 0)] = rated_mnm
    s.stack.drive._load_params()
    res = s.run()  # the loop never raises: a failed bring-up latches DRIVER with the reason
    assert res.fault == Fault.DRIVER and not res.enabled
    assert re.search(match, res.fault_reason), res.fault_reason
    assert s.tick == 0 and s.peak_nm == 0.0
    assert s.stack.drive.state is State.SWITCH_ON_DISABLED
    assert s.driver.state is DriverState.CLOSED and s.stack.controller_bus._is_shutdown


# ----------------------------------------------------------------- mid-run

_WRITES = {
    "mode 0": [(ds.OD_MODES_OF_OPERATION, 0, I8, 0)],
    "max torque 0": [(ds.OD_MAX_TORQUE, 0, U16, 0)],
    "max torque 65535, target 32767": [
        (ds.OD_MAX_TORQUE, 0, U16, 65535),
        (ds.OD_TARGET_TORQUE, 0, I16, 32767),
    ],
    "rated torque 0xFFFFFFFF": [(ds.OD_RATED_TORQUE, 0, U32, 0xFFFFFFFF)],
    "0x6007 none": [(ds.OD_ABORT_CONNECTION, 0, I16, 0)],
    "no RPDO deadline": [(ds.OD_RPDO1_COMM, 5, U16, 0)],
}


@pytest.mark.parametrize("case", list(_WRITES))
def test_another_tool_writing_drive_objects_mid_run_faults_at_once(case: str) -> None:
    """Before: 0x6060 = 0 or 0x6072 = 0 gave silent zero torque and exit 0; 0x6076 =
    0xFFFFFFFF made the drive apply 4.1e6 Nm."""
    writes = _WRITES[case]
    s = Session()

    def tool_writes(sess: Session, tick: int) -> None:
        if tick == 300:
            for index, sub, dt, value in writes:
                sess.tool_sdo.write(index, sub, dt, value)

    s.hook = tool_writes
    res = s.run()
    index, sub = writes[0][0], writes[0][1]
    assert res.fault == Fault.DRIVER, res.fault_reason
    assert f"another SDO client writes {NAMES[(index, sub)]}" in res.fault_reason
    assert res.ticks <= 300
    assert s.peak_nm <= LIMIT_NM
    s.assert_stopped()


_BEHIND_THE_BUS = {
    "rated torque": (ds.OD_RATED_TORQUE, 0, 0xFFFFFFFF),
    "0x6007": (ds.OD_ABORT_CONNECTION, 0, 0),
    "RPDO deadline": (ds.OD_RPDO1_COMM, 5, 0),
    "consumer heartbeat": (ds.OD_CONSUMER_HEARTBEAT, 1, 0),
    "max torque": (ds.OD_MAX_TORQUE, 0, 0),
}


@pytest.mark.parametrize("case", list(_BEHIND_THE_BUS))
def test_objects_changed_behind_the_bus_are_found_by_supervision(case: str) -> None:
    """A change through the drive's service port: no SDO frame on the bus to see. TPDO2
    (0x6061, 0x6072) shows it on the next tick; the round-robin SDO read (one object
    every 2 ms, 4 objects) within the blind window of 9 ms, inside the drive's own 10 ms
    deadline: a controller that dies after that has already stopped the drive. (Before:
    one object every 20 ms, 7 objects, a window of 140 ms.)"""
    index, sub, value = _BEHIND_THE_BUS[case]
    s = Session()

    def service_port(sess: Session, tick: int) -> None:
        if tick == 300:
            sess.stack.drive.od.values[(index, sub)] = value
            sess.stack.drive._load_params()

    s.hook = service_port
    res = s.run()
    assert res.fault == Fault.DRIVER, res.fault_reason
    assert f"drive object {NAMES[(index, sub)]} changed" in res.fault_reason
    window_ticks = round(supervision_window_ms(s.cfg))  # at 1 kHz
    assert window_ticks == 9 <= s.cfg.driver.rpdo_deadline_ms
    limit = 1 if index == ds.OD_MAX_TORQUE else window_ticks
    assert 299 <= res.ticks <= 300 + limit
    s.assert_stopped()


def test_drive_leaving_mode_10_faults_on_the_next_tick() -> None:
    s = Session()

    def mode_zero(sess: Session, tick: int) -> None:
        if tick == 300:
            sess.stack.drive.mode = 0  # behind the bus: silent zero torque before

    s.hook = mode_zero
    res = s.run()
    assert res.fault == Fault.DRIVER and "0x6061 mode display = 0" in res.fault_reason
    assert res.ticks <= 301
    s.assert_stopped()


def test_torque_actual_beyond_the_limit_faults() -> None:
    s = Session()

    def runaway(sess: Session, tick: int) -> None:
        if tick == 300:  # a drive that applies 5 Nm whatever its limit while enabled
            d = sess.stack.drive
            d._effective_torque_pm = lambda: 5000 if d._torque_on else 0  # type: ignore[method-assign]

    s.hook = runaway
    res = s.run()
    assert res.fault == Fault.DRIVER and "torque actual 0x6077 = 5000" in res.fault_reason
    assert res.ticks <= 301
    assert s.stack.rig.applied_nm == 0.0 and s.stack.drive.state is not State.OPERATION_ENABLED


def test_commands_are_clamped_in_newton_metres_before_scaling() -> None:
    stack, drv, _ = _enabled_driver("controller.torque_limit_nm=1.2345")
    tool = stack.hub.bus("tool")
    drv.state = DriverState.ACTIVE
    assert drv.max_torque_pm == 1234 and stack.drive.max_torque_pm == 1234
    sent = []
    for u in (100.0, -1e9, float("inf"), 1.2345, -1.2345, 0.5):
        drv.write(u)
        sent += [co.decode_rpdo(m.data)[1] for m in iter(lambda: tool.recv(0.0), None)
                 if m.arbitration_id == 0x201]  # fmt: skip
    assert sent == [1234, -1234, 1234, 1234, -1234, 500]
    with pytest.raises(DriverIOError, match="NaN"):
        drv.write(float("nan"))


def test_drive_restart_mid_run_is_a_fault_with_a_clear_message() -> None:
    """Before: the missing TPDOs ran out the bad-sample budget ('bad samples')."""
    s = Session()

    def power_glitch(sess: Session, tick: int) -> None:
        if tick == 300:
            sess.stack.drive._on_nmt(co.NmtCommand.RESET_NODE, 1)  # boots, sends 0x701 [00]

    s.hook = power_glitch
    res = s.run()
    assert res.fault == Fault.DRIVER and "restarted (boot-up message)" in res.fault_reason
    assert res.ticks <= 301
    s.assert_stopped()


@pytest.mark.parametrize(
    ("arb", "data", "match"),
    [
        (0x201, co.make_rpdo(1, 0x000F, 1000)[1], "another node sends RPDO1"),
        (0x000, bytes((0x81, 1)), "another NMT master sent RESET_NODE"),
    ],
)
def test_a_second_commander_on_the_bus_faults(arb: int, data: bytes, match: str) -> None:
    s = Session()

    def intruder(sess: Session, tick: int) -> None:
        if tick == 300:
            sess.tool.send(_msg(arb, data))

    s.hook = intruder
    res = s.run()
    assert res.fault == Fault.DRIVER and match in res.fault_reason
    assert res.ticks <= 300
    assert s.peak_nm <= LIMIT_NM  # the intruder's RPDO was never applied over ours
    s.assert_stopped()


def test_the_first_emcy_since_enabling_is_the_reported_cause() -> None:
    stack, drv, k = _enabled_driver()
    drv.state = DriverState.ACTIVE
    drv.write(0.2)
    stack.drive.fault(0x2310, "overcurrent")  # the cause
    stack.drive._emcy(co.EMCY_HEARTBEAT_LOST, 0x10)  # a consequence, sent later
    with pytest.raises(DriverFaultError, match="first EMCY 0x2310 of 2") as exc:
        drv.read((k + 1) * PERIOD_S, 5e-4)
    assert exc.value.code == 0x2310
    assert drv.last_emcy.error_code == co.EMCY_HEARTBEAT_LOST


def test_supervision_reads_run_without_blocking_and_match() -> None:
    s = Session()
    res = s.run()
    assert res.fault == Fault.NONE
    assert s.driver.polls_ok >= 45  # one read every 20 ticks over 1000 ticks
    assert s.driver.tpdo_stale == 0 and s.driver.tpdo_timeouts == 0


def test_an_unanswered_supervision_read_faults_after_the_sdo_timeout() -> None:
    s = Session("driver.sdo_timeout_s=0.02")

    def mute(sess: Session, tick: int) -> None:
        if tick == 300:  # the drive's SDO server stops answering
            sess.stack.drive._sdo.handle = lambda data: None  # type: ignore[method-assign]

    s.hook = mute
    res = s.run()
    assert res.fault == Fault.DRIVER and "did not answer the supervision read" in res.fault_reason
    assert res.ticks <= 300 + 20 + 20 + 1
    s.assert_stopped()


# ----------------------------------------------------------------- unsupervised


@pytest.mark.parametrize(
    "overrides",
    [
        ["driver.lost_comm_action=none"],
        ["driver.rpdo_deadline_ms=0", "driver.consumer_heartbeat_ms=0"],
    ],
)
def test_unsupervised_torque_needs_an_explicit_yes(overrides: list[str]) -> None:
    with pytest.raises(ConfigError, match="allow_unsupervised"):
        apply_overrides(load_config(), overrides)
    cfg = apply_overrides(load_config(), ["driver.allow_unsupervised=true", *overrides])
    assert cfg.driver.allow_unsupervised


def test_one_deadline_is_enough_supervision() -> None:
    cfg = apply_overrides(load_config(), ["driver.rpdo_deadline_ms=0"])
    assert cfg.driver.consumer_heartbeat_ms == 50


def test_the_driver_refuses_unsupervised_torque_and_warns_when_allowed(caplog) -> None:
    stack = build_can_stack(apply_overrides(load_config(), ["driver.kind=sim_can"]))
    drv = Cia402Driver(stack.controller_bus, lost_comm_action=LostCommAction.NONE)
    with pytest.raises(DriverInitError, match="allow_unsupervised"):
        drv.open()
    assert stack.drive.nmt is co.NmtState.PRE_OPERATIONAL  # nothing was configured
    stack = build_can_stack(apply_overrides(load_config(), ["driver.kind=sim_can"]))
    drv = Cia402Driver(
        stack.controller_bus, rpdo_deadline_ms=0, consumer_heartbeat_ms=0, allow_unsupervised=True
    )
    with caplog.at_level(logging.WARNING, logger="rt_ctrl.drivers.cia402_driver"):
        drv.open()
    assert any("keeps the last torque" in r.getMessage() for r in caplog.records)
    drv.close()


def test_rated_torque_range_must_be_a_range() -> None:
    with pytest.raises(ConfigError, match=r"driver\.rated_torque_min_nm"):
        apply_overrides(load_config(), ["driver.rated_torque_min_nm=200"])


# ----------------------------------------------------------------- typed exits


class DyingBus(can.BusABC):
    """A bus whose far end dies after ``after`` sends: send raises, and so does shutdown."""

    def __init__(self, inner: can.BusABC, after: int) -> None:
        self.inner = inner
        self.after = after
        self.sent = 0
        super().__init__(channel="dying")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1
        if self.sent > self.after:
            raise can.CanOperationError("Could not write to serial device")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        raise can.CanOperationError("Could not close serial socket")


def test_the_rig_dying_mid_run_ends_in_a_summary_not_a_traceback() -> None:
    """Before: the controller latched, then bus.shutdown() raised CanOperationError."""
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "loop.duration_s=1"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, DyingBus(stack.controller_bus, after=400))
    res = run(drv, Firmware.from_config(cfg), LockstepClock(1e3), 1.0)  # must not raise
    assert res.fault == Fault.DRIVER and "Could not write" in res.fault_reason
    assert drv.state is DriverState.CLOSED and "Could not close" in (drv.close_error or "")


class GarblingBus(can.BusABC):
    """python-can's slcan parses a garbled line with int(): a bare ValueError from recv,
    here once after each SYNC number in ``at``."""

    def __init__(self, inner: can.BusABC, at: set[int]) -> None:
        self.inner = inner
        self.at = set(at)
        self.syncs = 0
        super().__init__(channel="garbling")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == 0x080:
            self.syncs += 1
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        if self.syncs in self.at:
            self.at.discard(self.syncs)
            raise ValueError("invalid literal for int() with base 16: 'x1'")
        return self.inner.recv(timeout), False


def test_a_garbled_adapter_line_is_a_bad_sample_not_a_crash() -> None:
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "loop.duration_s=1"])
    stack = build_can_stack(cfg)
    bus = GarblingBus(stack.controller_bus, at={500, 700})
    res = run(cia402_driver(cfg, bus), Firmware.from_config(cfg), LockstepClock(1e3), 1.0)
    assert res.fault == Fault.NONE and res.ticks == 1000
    assert res.bad_samples == 2
    assert any("malformed frame from the adapter" in e for e in res.driver_errors)


def test_a_drive_that_stops_sending_tpdo2_is_not_supervised_any_more() -> None:
    s = Session()

    def no_tpdo2(sess: Session, tick: int) -> None:
        if tick == 300:
            sess.stack.drive.tpdo2_valid = False  # TPDO1 still comes, every tick

    s.hook = no_tpdo2
    res = s.run()
    assert res.fault == Fault.DRIVER and "no TPDO2" in res.fault_reason
    assert 300 + 8 <= res.ticks <= 300 + 11
    assert res.bad_samples == 0
    s.assert_stopped()


@pytest.mark.parametrize("counter", [True, False])
def test_bring_up_maps_tpdo2_and_the_drive_sends_it_on_every_sync(counter) -> None:
    stack, drv, k = _enabled_driver(*([] if counter else ["safety.cycle_counter_object=0"]))
    d = stack.drive
    assert d.tpdo2_valid and d.tpdo2_cob == 0x281 and d.tpdo2_type == 1
    tool = stack.hub.bus("tool")
    drv.read((k + 1) * PERIOD_S, 5e-4)
    seen = [(m.arbitration_id, bytes(m.data)) for m in iter(lambda: tool.recv(0.0), None)]
    if counter:  # mode, max torque, torque actual and the SYNC's counter; SYNC with it
        assert [d.od.values[(0x1A01, i)] for i in range(5)] == [
            4, 0x60610008, 0x60720010, 0x60770010, 0x20100008,
        ]  # fmt: skip
        assert [d.od.values[(0x1A00, i)] for i in range(4)] == [
            3, 0x60410010, 0x60640020, 0x20100008,
        ]  # fmt: skip
        assert d.od.values[(0x1019, 0)] == 240
        c = drv.freshness.counter
        assert (0x080, bytes([c])) in seen
        assert (0x281, bytes.fromhex("0AD0070000") + bytes([c])) in seen  # golden
    else:
        assert d.od.values[(0x1A01, 0)] == 2
        assert (d.od.values[(0x1A01, 1)], d.od.values[(0x1A01, 2)]) == (0x60610008, 0x60720010)
        assert (0x080, b"") in seen
        assert (0x281, bytes.fromhex("0AD007")) in seen  # golden: mode 10, max torque 2000
    assert drv.mode_display == 10 and drv.max_torque_reported_pm == 2000


@pytest.mark.parametrize(
    ("over_nm", "margin_nm", "faults"),
    [(0.03, 0.0, True), (0.03, 0.05, False), (0.06, 0.05, True)],
)
def test_torque_actual_may_read_the_margin_beyond_the_limit(over_nm, margin_nm, faults) -> None:
    """A real drive's torque actual ripples past its own limit: driver.torque_actual_margin_nm
    says how far before that is a fault (0 by default)."""
    s = Session(f"driver.torque_actual_margin_nm={margin_nm}")

    def ripple(sess: Session, tick: int) -> None:
        d = sess.stack.drive
        if tick == 300:  # for 10 ticks the drive reports (and applies) over_nm past its limit
            pm = d.max_torque_pm + round(over_nm * 1e6 / d.rated_mnm)
            d._effective_torque_pm = lambda: pm if d._torque_on else 0  # type: ignore[method-assign]
        elif tick == 310:
            del d._effective_torque_pm  # the class's own again

    s.hook = ripple
    res = s.run()
    if faults:
        assert res.fault == Fault.DRIVER and "beyond the limit" in res.fault_reason
        assert ("torque_actual_margin_nm" in res.fault_reason) == bool(margin_nm)
        assert res.ticks <= 301
        s.assert_stopped()
    else:
        assert res.fault == Fault.NONE and res.ticks == 1000
