"""The CiA 402 state machine: tables, every transition, faults, fault reset, quick stop,
and the 0x6007 reaction to heartbeat and RPDO loss on the virtual drive."""

from __future__ import annotations

import contextlib

import pytest
from conftest import DriveOnHub
from hypothesis import given
from hypothesis import strategies as st

from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers import sdo_codec
from rt_ctrl.drivers.cia402 import Command, State
from rt_ctrl.errors import DriverIOError

# ----------------------------------------------------------------- pure tables


@pytest.mark.parametrize(("state", "sw"), list(ds.STATUSWORD_OF.items()))
def test_statusword_of_every_state_decodes_back(state: State, sw: int) -> None:
    assert ds.decode_statusword(sw) is state
    assert ds.decode_statusword(sw | ds.SW_WARNING | ds.SW_INTERNAL_LIMIT) is state


def test_issue_masks() -> None:
    assert ds.decode_statusword(0x0000) is State.NOT_READY_TO_SWITCH_ON
    assert ds.decode_statusword(0x0060) is State.SWITCH_ON_DISABLED  # bit 5 is don't care
    assert ds.decode_statusword(0x0021) is State.READY_TO_SWITCH_ON
    assert ds.decode_statusword(0x0023) is State.SWITCHED_ON
    assert ds.decode_statusword(0x0027) is State.OPERATION_ENABLED
    assert ds.decode_statusword(0x0007) is State.QUICK_STOP_ACTIVE
    assert ds.decode_statusword(0x000F) is State.FAULT_REACTION_ACTIVE
    assert ds.decode_statusword(0x0008) is State.FAULT
    assert ds.decode_statusword(0x0028) is State.FAULT


@given(st.integers(0, 0xFFFF))
def test_any_statusword_decodes_or_raises_typed(sw: int) -> None:
    with contextlib.suppress(DriverIOError):  # anything else fails the test
        ds.decode_statusword(sw)


def test_undefined_statusword_is_rejected() -> None:
    with pytest.raises(DriverIOError):
        ds.decode_statusword(0x0001)
    with pytest.raises(DriverIOError):
        ds.decode_statusword(0x10000)


@pytest.mark.parametrize(
    ("cw", "last", "cmd"),
    [
        (0x0006, 0, Command.SHUTDOWN),
        (0x0007, 0, Command.SWITCH_ON),
        (0x000F, 0, Command.ENABLE_OPERATION),
        (0x0000, 0, Command.DISABLE_VOLTAGE),
        (0x0004, 0, Command.DISABLE_VOLTAGE),
        (0x0002, 0, Command.QUICK_STOP),
        (0x000B, 0, Command.QUICK_STOP),
        (0x0080, 0x0000, Command.FAULT_RESET),
        (0x0080, 0x0080, Command.NONE),  # no rising edge
        (0x008F, 0x000F, Command.FAULT_RESET),
    ],
)
def test_decode_command(cw: int, last: int, cmd: Command) -> None:
    assert ds.decode_command(cw, last) is cmd


S = State
C = Command
ALL_TRANSITIONS = [
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON, S.SWITCHED_ON, 3),
    (S.SWITCHED_ON, C.ENABLE_OPERATION, S.OPERATION_ENABLED, 4),
    (S.OPERATION_ENABLED, C.SWITCH_ON, S.SWITCHED_ON, 5),
    (S.SWITCHED_ON, C.SHUTDOWN, S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, C.QUICK_STOP, S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED, 12),
    (S.FAULT, C.FAULT_RESET, S.SWITCH_ON_DISABLED, 15),
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, S.OPERATION_ENABLED, 16),
]


@pytest.mark.parametrize(("frm", "cmd", "to", "n"), ALL_TRANSITIONS)
def test_next_state_every_commanded_transition(frm: State, cmd: Command, to: State, n: int) -> None:
    assert ds.next_state(frm, cmd) == (to, n)


def test_commands_without_a_transition_keep_the_state() -> None:
    assert ds.next_state(S.FAULT, C.ENABLE_OPERATION) == (S.FAULT, 0)
    assert ds.next_state(S.SWITCH_ON_DISABLED, C.ENABLE_OPERATION) == (S.SWITCH_ON_DISABLED, 0)
    assert ds.next_state(S.OPERATION_ENABLED, C.ENABLE_OPERATION) == (S.OPERATION_ENABLED, 0)


def test_controller_walk_reaches_enabled_from_every_state() -> None:
    """Following TOWARD_ENABLED on the drive-side table reaches OPERATION_ENABLED."""
    for start in State:
        state, cw, steps = start, 0, 0
        while state is not State.OPERATION_ENABLED:
            if state is State.FAULT_REACTION_ACTIVE:
                state = State.FAULT  # transition 14, automatic
            elif state is State.NOT_READY_TO_SWITCH_ON:
                state = State.SWITCH_ON_DISABLED  # transition 1, automatic
            else:
                new_cw = ds.controlword_toward_enabled(state, cw)
                state, _ = ds.next_state(state, ds.decode_command(new_cw, cw))
                cw = new_cw
            steps += 1
            assert steps < 10, start


def test_fault_reset_needs_an_edge() -> None:
    assert ds.controlword_toward_enabled(State.FAULT, 0x0000) == ds.CW_FAULT_RESET
    assert ds.controlword_toward_enabled(State.FAULT, 0x0080) == ds.CW_DISABLE_VOLTAGE


@given(st.floats(-40.0, 40.0, allow_nan=False), st.sampled_from([500, 1000, 2000, 7300]))
def test_torque_scaling_round_trip_within_half_a_step(torque: float, rated: int) -> None:
    wire = ds.torque_to_wire(torque, rated)
    back = ds.torque_from_wire(wire, rated)
    step = rated * 1e-6
    if -32768 < wire < 32767:
        assert abs(back - torque) <= 0.5 * step + 1e-12


def test_torque_scaling_golden() -> None:
    assert ds.torque_to_wire(0.25, 1000) == 250
    assert ds.torque_to_wire(-0.0005, 1000) == -1  # half away from zero
    assert ds.torque_to_wire(1e9, 1000) == 32767
    with pytest.raises(DriverIOError):
        ds.torque_to_wire(float("nan"), 1000)


# ----------------------------------------------------------------- the virtual drive's machine


class Bench(DriveOnHub):
    """A virtual drive on a hub, driven frame by frame from a plain endpoint, NMT started."""

    def __init__(self) -> None:
        super().__init__()
        self.tx(*co.make_nmt(co.NmtCommand.START, 1))

    def cycle(self, cw: int, torque_pm: int = 0) -> tuple[State, int]:
        """RPDO then SYNC: the state and torque actual reported in the TPDO."""
        self.tx(*co.make_rpdo(1, cw, torque_pm))
        self.tx(*co.SYNC_FRAME)
        tpdos = [m for m in self.frames() if m.arbitration_id == 0x181]
        sw, _, tq = co.decode_tpdo(bytes(tpdos[-1].data))
        return ds.decode_statusword(sw), tq

    def enable(self) -> None:
        for cw in (ds.CW_SHUTDOWN, ds.CW_SWITCH_ON, ds.CW_ENABLE_OPERATION):
            self.cycle(cw)
        assert self.drive.state is State.OPERATION_ENABLED

    def sdo_write(self, index: int, sub: int, data: bytes) -> bytes:
        self.tx(0x601, sdo_codec.sdo_initiate_download(index, sub, data))
        return bytes([m for m in self.frames() if m.arbitration_id == 0x581][-1].data)


@pytest.fixture
def bench() -> Bench:
    b = Bench()
    assert b.sdo_write(0x6060, 0, b"\x0a")[0] == 0x60
    return b


def test_drive_walks_every_commanded_transition_over_the_bus(bench: Bench) -> None:
    d = bench.drive
    for frm, cmd, to, n in ALL_TRANSITIONS:
        # put the drive in ``frm`` by the shortest commanded route, then command
        _bring_to(bench, frm)
        cw = {
            C.SHUTDOWN: 0x06,
            C.SWITCH_ON: 0x07,
            C.ENABLE_OPERATION: 0x0F,
            C.DISABLE_VOLTAGE: 0x00,
            C.QUICK_STOP: 0x02,
            C.FAULT_RESET: 0x80,
        }[cmd]
        if cmd is C.FAULT_RESET:
            bench.cycle(0x00)
        d.qs_option = 6 if frm is S.QUICK_STOP_ACTIVE else 2  # 6: stay in quick stop
        state, _ = bench.cycle(cw)
        assert state is to, (frm, cmd)
        assert d.events[-1]["transition"] == n


def _bring_to(bench: Bench, target: State) -> None:
    d = bench.drive
    d.qs_option = 6
    bench.cycle(0x00)  # -> SWITCH ON DISABLED (from anything but FAULT)
    if d.state is State.FAULT:
        bench.cycle(0x80)
        bench.cycle(0x00)
    route = {
        S.SWITCH_ON_DISABLED: [],
        S.READY_TO_SWITCH_ON: [0x06],
        S.SWITCHED_ON: [0x06, 0x07],
        S.OPERATION_ENABLED: [0x06, 0x07, 0x0F],
        S.QUICK_STOP_ACTIVE: [0x06, 0x07, 0x0F, 0x02],
    }
    if target is S.FAULT:
        for cw in route[S.OPERATION_ENABLED]:
            bench.cycle(cw)
        d.fault(0x1000, "test")
        bench.cycle(0x0F)
        assert d.state is S.FAULT
        return
    for cw in route[target]:
        bench.cycle(cw)
    assert d.state is target


def test_torque_only_in_operation_enabled_and_limited(bench: Bench) -> None:
    assert bench.cycle(0x06, 300) == (State.READY_TO_SWITCH_ON, 0)
    assert bench.cycle(0x07, 300) == (State.SWITCHED_ON, 0)
    assert bench.cycle(0x0F, 300) == (State.OPERATION_ENABLED, 300)
    bench.drive.max_torque_pm = 200
    state, tq = bench.cycle(0x0F, -900)
    assert (state, tq) == (State.OPERATION_ENABLED, -200)
    assert bench.drive.statusword & ds.SW_INTERNAL_LIMIT


def test_rpdo_applies_at_the_next_sync(bench: Bench) -> None:
    bench.enable()
    bench.tx(*co.make_rpdo(1, 0x0F, 500))
    assert bench.drive.torque_pm == 0 and bench.rig.applied_nm == 0.0  # not before SYNC
    bench.tx(*co.SYNC_FRAME)
    assert bench.drive.torque_pm == 500 and bench.rig.applied_nm == pytest.approx(0.5)


def test_quick_stop_zeroes_torque_then_switch_on_disabled(bench: Bench) -> None:
    bench.enable()
    bench.cycle(0x0F, 400)
    state, tq = bench.cycle(0x02, 400)
    assert (state, tq) == (State.QUICK_STOP_ACTIVE, 0)
    assert bench.rig.applied_nm == 0.0
    state, _ = bench.cycle(0x02)
    assert state is State.SWITCH_ON_DISABLED  # 0x605A = 2: transition 12 when stopped


def test_fault_sends_emcy_and_reset_clears_it(bench: Bench) -> None:
    bench.enable()
    bench.cycle(0x0F, 400)
    bench.drive.fault(0x2310, "overcurrent")
    emcy = [m for m in bench.frames() if m.arbitration_id == 0x081]
    assert co.decode_emcy(bytes(emcy[-1].data)).error_code == 0x2310
    assert bench.rig.applied_nm == 0.0
    assert bench.cycle(0x0F, 400) == (State.FAULT, 0)
    bench.tx(*co.make_rpdo(1, 0x80, 0))
    bench.tx(*co.SYNC_FRAME)
    emcy = [co.decode_emcy(bytes(m.data)) for m in bench.frames() if m.arbitration_id == 0x081]
    assert emcy[-1].error_code == co.EMCY_ERROR_RESET
    assert bench.drive.state is State.SWITCH_ON_DISABLED
    assert any(e["event"] == "state" and e["transition"] == 15 for e in bench.drive.events)


def _configure_loss(bench: Bench, action: int) -> None:
    bench.sdo_write(0x1016, 1, ((0x7F << 16) | 5).to_bytes(4, "little"))  # 5 ms
    bench.sdo_write(0x6007, 0, action.to_bytes(2, "little", signed=True))
    bench.tx(*co.make_heartbeat(0x7F, co.NmtState.OPERATIONAL))


@pytest.mark.parametrize(
    ("action", "after"),
    [
        (1, State.FAULT_REACTION_ACTIVE),
        (2, State.SWITCH_ON_DISABLED),
        (3, State.QUICK_STOP_ACTIVE),
        (0, State.OPERATION_ENABLED),
    ],
)
def test_heartbeat_loss_reaction(bench: Bench, action: int, after: State) -> None:
    _configure_loss(bench, action)
    bench.enable()
    for _ in range(3):
        bench.cycle(0x0F, 500)  # 3 ms of SYNC time with no heartbeat: still fine
    assert bench.drive.torque_pm == 500
    for _ in range(4):
        bench.cycle(0x0F, 500)  # past 5 ms
    ev = [e for e in bench.drive.events if e["event"] == "comm_lost"]
    assert len(ev) == 1 and ev[0]["reason"] == "heartbeat"
    assert ev[0]["t_detect_s"] - ev[0]["t_last_s"] <= 0.005 + 0.001  # within one SYNC period
    assert ev[0]["state_after"] == after.name
    if action:
        assert ev[0]["torque_nm"] == 0.0 and bench.rig.applied_nm == 0.0
    else:
        assert bench.rig.applied_nm == pytest.approx(0.5)


def test_rpdo_deadline_reaction(bench: Bench) -> None:
    bench.sdo_write(0x1400, 5, (3).to_bytes(2, "little"))  # 3 ms
    bench.enable()
    bench.cycle(0x0F, 500)
    for _ in range(5):
        bench.tx(*co.SYNC_FRAME)  # SYNC keeps coming, RPDOs stopped
    ev = [e for e in bench.drive.events if e["event"] == "comm_lost"]
    assert ev and ev[0]["reason"] == "rpdo" and ev[0]["torque_nm"] == 0.0
    assert bench.drive.state in (State.FAULT, State.FAULT_REACTION_ACTIVE)


def test_no_rpdo_supervision_after_a_clean_exit(bench: Bench) -> None:
    """A controller that quick-stops and sends NMT pre-operational has left on purpose."""
    bench.sdo_write(0x1400, 5, (3).to_bytes(2, "little"))  # 3 ms
    bench.enable()
    bench.cycle(0x0F, 500)
    bench.cycle(ds.CW_QUICK_STOP, 0)
    bench.tx(*co.make_nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL, 1))
    for _ in range(10):
        bench.tx(*co.SYNC_FRAME)  # time passes, no RPDO: PDOs do not exist in pre-op
    assert not [e for e in bench.drive.events if e["event"] == "comm_lost"]
    assert bench.rig.applied_nm == 0.0
