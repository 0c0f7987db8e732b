"""The CiA 402 driver under supervision mid-run: fresh samples only, one SYNC producer,
drive objects watched for the whole run, commands clamped in newton-metres.

Every unsafe case runs the real stack in lockstep (driver -> CAN hub -> virtual drive)
and asserts the end state in the virtual plant: the torque the drive applies and, where
the arm moves, its true position against what the firmware believes. Bring-up and
unsupervised torque: tests/test_drive_bringup.py; typed exits: tests/test_drive_exits.py.
"""

from __future__ import annotations

import pytest
from drive_session import LIMIT_NM, NAMES, PERIOD_S, Session, can_msg, enabled_driver

from rt_ctrl.config.checks import supervision_window_ms
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.sdo_codec import DT_INTEGER8 as I8
from rt_ctrl.drivers.sdo_codec import DT_INTEGER16 as I16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED16 as U16
from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED32 as U32
from rt_ctrl.errors import (
    DriverFaultError,
    DriverIOError,
    DriverTimeoutError,
)

# ----------------------------------------------------------------- the read deadline


class StallingBus:
    """The controller's end of the bus on a fake clock ``now[0]`` [s]: a wait that gets no
    frame moves the clock on by its timeout. Each entry of ``stalls`` [s] makes one wait
    a stall of the whole machine: the frames the drive sent stay unseen for that wait, and
    the process wakes that much after its timeout (as a VM's stalled vCPU wakes it)."""

    def __init__(self, inner, now: list[float]) -> None:
        self.inner, self.now = inner, now
        self.stalls: list[float] = []
        self.held: list = []

    def send(self, msg, timeout=None) -> None:
        self.inner.send(msg, timeout)

    def recv(self, timeout=None):
        if timeout and self.stalls:
            while (m := self.inner.recv(0.0)) is not None:
                self.held.append(m)
            self.now[0] += timeout + self.stalls.pop(0)
            return None
        if self.held:
            return self.held.pop(0)
        m = self.inner.recv(0.0)
        if m is None and timeout:
            self.now[0] += timeout
        return m


def _stalling_driver():
    _, drv, k = enabled_driver()
    now = [0.0]
    bus = StallingBus(drv.bus, now)
    drv.bus = bus
    drv.deadline_clock = lambda: now[0]
    return drv, bus, (k + 1) * PERIOD_S


def test_a_stall_of_the_controller_itself_waits_for_the_answer_once_more() -> None:
    """Woken 1.5 ms past a 0.5 ms deadline, the driver was not running: the drive's answer,
    sent meanwhile, is still this tick's sample; the stall is counted and said."""
    drv, bus, t = _stalling_driver()
    events = []
    drv.on_event = lambda kind, text: events.append((kind, text))
    bus.stalls = [1.5e-3]
    m = drv.read(t, 5e-4)
    assert m.t_s == t and m.counts == drv.sample.counts
    assert drv.read_stalls == 1 and drv.tpdo_timeouts == 0
    assert drv.counters()["read_stalls"] == 1
    assert [k for k, _ in events] == ["stall"] and "1.50 ms after" in events[0][1]


@pytest.mark.parametrize(
    "stalls", [[0.0], [1e-4], [1.5e-3, 1.5e-3]], ids=["silent", "timer_slack", "twice"]
)
def test_a_drive_silent_for_its_timeout_is_a_missing_sample_stalled_or_not(stalls) -> None:
    """No stall: a drive silent for the read timeout is a timeout, as before, also when the
    wake-up is a little late (0.1 ms of a 0.5 ms timeout: below STALL_FRACTION). A stall
    buys the drive one more timeout per tick, never two."""
    drv, bus, t = _stalling_driver()
    bus.stalls = list(stalls)
    with pytest.raises(DriverTimeoutError):
        drv.read(t, 5e-4)
    assert drv.tpdo_timeouts == 1 and drv.read_stalls == len(stalls) - 1


# ----------------------------------------------------------------- freshness


def test_frames_queued_before_the_sync_are_never_the_sample() -> None:
    """A backlog must not become the sample: with the cycle counter (the default) a TPDO1
    of a SYNC that had no answer yet is late (counted, never used); one of a SYNC already
    answered is a second answer to it: a replay or a foreign producer, a fault."""
    stack, drv, k = enabled_driver()
    tool = stack.hub.bus("tool")
    drive = stack.drive
    assert drv.tagged
    for i in range(1, 21):
        late = (drv.freshness.counter + 100) % co.SYNC_COUNTER_MAX + 1  # a SYNC that got no answer
        tool.send(can_msg(0x181, co.encode_tpdo_tagged(0x0237, drive.position + 5000, late)))
        m = drv.read((k + i) * PERIOD_S, 5e-4)
        assert m.counts == drive.position  # sampled at this SYNC, not an older one
        drv.state = DriverState.ACTIVE
        drv.write(0.1)
    assert drv.tpdo_late == 20 and drv.counters()["tpdo_late"] == 20
    # the answer of the last SYNC once more: a second TPDO1 for it
    tool.send(can_msg(0x181, co.encode_tpdo_tagged(0x0237, drive.position, drv.freshness.counter)))
    with pytest.raises(DriverFaultError, match=r"second TPDO1 answers SYNC \d+"):
        drv.read((k + 21) * PERIOD_S, 5e-4)


@pytest.mark.parametrize("counter", [True, False])
def test_a_duplicate_after_the_answer_is_a_fault_never_the_sample(counter) -> None:
    """Two TPDO1s for one SYNC: only the first is an answer; the second (a duplicate, a
    replay, a foreign producer) latches a fault, with the cycle counter or without."""
    stack, drv, k = enabled_driver(*([] if counter else ["safety.cycle_counter_object=0"]))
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
    stack, drv, k = enabled_driver("safety.cycle_counter_object=0")
    tool = stack.hub.bus("tool")
    drive = stack.drive
    drive.tpdo_valid = False  # this SYNC gets no answer in time
    with pytest.raises(DriverTimeoutError):
        drv.read((k + 1) * PERIOD_S, 5e-4)
    drive.tpdo_valid = True
    tool.send(can_msg(0x181, co.make_tpdo(1, 0x0237, drive.position, 0)[1]))  # its late answer
    m = drv.read((k + 2) * PERIOD_S, 5e-4)
    assert m.counts == drive.position and drv.tpdo_stale == 1
    tool.send(can_msg(0x181, co.make_tpdo(1, 0x0237, drive.position, 0)[1]))  # answered already
    with pytest.raises(DriverFaultError, match="second TPDO1"):
        drv.read((k + 3) * PERIOD_S, 5e-4)


def test_a_second_sync_producer_faults_at_once_and_stops_the_drive() -> None:
    """CiA 301 allows one SYNC producer; the drive latches RPDOs on every SYNC it sees."""
    s = Session(duration_s=2.0)

    def extra_sync(sess: Session, tick: int) -> None:
        if tick in (500, 501, 502):  # another master starts producing SYNC
            sess.tool.send(can_msg(0x080, b""))

    s.hook = extra_sync
    res = s.run()
    assert res.fault == Fault.DRIVER and "SYNC producer" in res.fault_reason
    assert res.ticks <= 501  # detected on the tick after the first foreign SYNC
    s.assert_stopped()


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
            d.runaway_pm = 5000

    s.hook = runaway
    res = s.run()
    assert res.fault == Fault.DRIVER and "torque actual 0x6077 = 5000" in res.fault_reason
    assert res.ticks <= 301
    assert s.stack.rig.applied_nm == 0.0 and s.stack.drive.state is not State.OPERATION_ENABLED


def test_commands_are_clamped_in_newton_metres_before_scaling() -> None:
    stack, drv, _ = enabled_driver("controller.torque_limit_nm=1.2345")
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
            sess.tool.send(can_msg(arb, data))

    s.hook = intruder
    res = s.run()
    assert res.fault == Fault.DRIVER and match in res.fault_reason
    assert res.ticks <= 300
    assert s.peak_nm <= LIMIT_NM  # the intruder's RPDO was never applied over ours
    s.assert_stopped()


def test_the_first_emcy_since_enabling_is_the_reported_cause() -> None:
    stack, drv, k = enabled_driver()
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
            sess.stack.drive.sdo_silent = True

    s.hook = mute
    res = s.run()
    assert res.fault == Fault.DRIVER and "did not answer the supervision read" in res.fault_reason
    assert res.ticks <= 300 + 20 + 20 + 1
    s.assert_stopped()
