"""The closed loop over the in-process protocol stack (driver -> CAN hub -> virtual drive).

The reference is the foundation's in-process driver on the same configuration
and seed. The only thing the wire adds on purpose is the torque quantisation of
0x6071 (INT16 per mille of the rated torque), so the reference rig quantises
its command the same way; then every tick's sample and every torque command
must be identical, bit for bit (the loop's control time is k * T from enabling,
so the three bring-up ticks of the CAN drive leave no rounding trace).
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from rt_ctrl.app import cia402_driver, run_config, stack_encoder_client
from rt_ctrl.config import Config, apply_overrides, load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import DriverFaultError, DriverInitError, DriverTimeoutError
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.rig import build_rig

RATED_MNM = 1000  # configs/drive.eds 0x6076
BRING_UP_TICKS = 3  # SYNCs before OPERATION ENABLED: SOD -> RTSO -> SO -> OE


class QuantisingRig:
    """The reference rig, commanded through the same torque quantisation as 0x6071."""

    def __init__(self, cfg: Config, bring_up_samples: int = 0) -> None:
        self.rig = build_rig(cfg)
        for _ in range(bring_up_samples):
            # the CAN drive samples its encoder on each SYNC of the bring-up, before the
            # first control tick: draw the same noise samples so both runs see one sequence
            self.rig.sync(0.0)

    def sync(self, t_s: float) -> int:
        return self.rig.sync(t_s)

    def command(self, torque_nm: float) -> None:
        self.rig.command(ds.quantize_torque(torque_nm, RATED_MNM))


def _pair(overrides: list[str], duration_s: float = 3.0):
    cfg = apply_overrides(load_config(), [f"loop.duration_s={duration_s}", *overrides])
    ref = run(
        InProcessDriver(QuantisingRig(cfg, BRING_UP_TICKS)),
        Firmware.from_config(cfg),
        LockstepClock(cfg.loop.rate_hz),
        duration_s,
    )
    can_run = run_config(apply_overrides(cfg, ["driver.kind=sim_can"]))
    return ref, can_run


@pytest.mark.parametrize(
    "overrides",
    [
        [],  # the seed case: from q0 = 0.5 rad to 0 with exact compensation
        ["reference.kind=sine", "reference.amplitude_rad=0.3", "reference.frequency_hz=0.5"],
        ["plant.noise_counts=2.0", "plant.seed=7", "controller.r=1.2"],
        ["driver.position_source=encoder"],
    ],
)
def test_same_torque_commands_tick_by_tick(overrides: list[str]) -> None:
    ref, got = _pair(overrides)
    assert got.fault == Fault.NONE and ref.fault == Fault.NONE
    assert got.ticks == ref.ticks
    np.testing.assert_array_equal(got.log.column("counts"), ref.log.column("counts"))
    u_ref, u_got = ref.log.column("u_nm"), got.log.column("u_nm")
    np.testing.assert_array_equal(u_got, u_ref)  # bit for bit
    assert np.max(np.abs(u_ref)) > 0.1  # the comparison is not between two idle runs


def test_without_quantising_the_reference_the_runs_differ() -> None:
    """The check above can fail: the plain in-process rig does not quantise."""
    cfg = apply_overrides(load_config(), ["loop.duration_s=2"])
    plain = run_config(cfg)
    got = run_config(apply_overrides(cfg, ["driver.kind=sim_can"]))
    assert np.max(np.abs(plain.log.column("u_nm") - got.log.column("u_nm"))) > 1e-6


def _stack_driver(overrides: list[str] = ()):
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", *overrides])
    stack = build_can_stack(cfg)
    return cfg, stack, cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))


def _enable(driver, period_s: float = 1e-3, max_ticks: int = 20) -> int:
    for k in range(max_ticks):
        driver.read(k * period_s, 5e-4)
        if driver.enable_step(k * period_s):
            return k
    raise AssertionError("not enabled")


def test_bring_up_configures_the_drive_over_sdo() -> None:
    _, stack, drv = _stack_driver(
        [
            "driver.rpdo_deadline_ms=7",
            "driver.lost_comm_action=quick_stop",
            "driver.supervision_poll_ms=1",
        ]
    )
    drv.open()
    d = stack.drive
    assert d.mode == ds.MODE_CST
    assert d.nmt is co.NmtState.OPERATIONAL
    assert d.rpdo_deadline_s == pytest.approx(0.007)
    assert d.lost_action is ds.LostCommAction.QUICK_STOP
    assert d.hb_consumer_node == 127 and d.hb_consumer_s == pytest.approx(0.05)
    assert d.max_torque_pm == 2000 and d.period_s == pytest.approx(1e-3)
    assert d.rpdo_layout.entries == co.RPDO1_LAYOUT.entries
    k = _enable(drv)
    assert k == 3  # SOD -> RTSO -> SO -> OE, one step per tick
    assert d.state is State.OPERATION_ENABLED


def test_fault_at_bring_up_is_reset_on_request() -> None:
    _, stack, drv = _stack_driver()
    drv.open()
    stack.drive.fault(0x5530, "test fault before enable")
    _enable(drv)
    assert stack.drive.state is State.OPERATION_ENABLED
    _, stack, drv = _stack_driver(["driver.fault_reset=false"])
    drv.open()
    stack.drive.fault(0x5530, "test fault before enable")
    with pytest.raises(DriverFaultError):
        _enable(drv)


def test_stuck_step_times_out() -> None:
    _, stack, drv = _stack_driver(["driver.step_timeout_s=0.005"])
    drv.open()
    stack.drive.mode = 0
    stack.drive.od.values[(0x6060, 0)] = 0

    on_message = stack.drive.on_message

    def deaf(msg: can.Message) -> None:  # a drive that never sees its controlword (RPDO1)
        if msg.arbitration_id != 0x201:
            on_message(msg)

    stack.drive_bus.set_handler(deaf)
    with pytest.raises(DriverInitError, match="stuck in SWITCH_ON_DISABLED"):
        _enable(drv)


def test_drive_fault_while_active_latches_the_firmware() -> None:
    _, stack, drv = _stack_driver()
    drv.open()
    k = _enable(drv)
    drv.state = DriverState.ACTIVE
    drv.write(0.3)
    stack.drive.fault(0x2310, "overcurrent")
    with pytest.raises(DriverFaultError):
        drv.read((k + 1) * 1e-3, 5e-4)
    assert drv.state is DriverState.FAULT


def test_missing_tpdo_is_a_timeout_and_the_late_one_is_dropped() -> None:
    _, stack, drv = _stack_driver()
    drv.open()
    k = _enable(drv)
    stack.drive.tpdo_valid = False
    with pytest.raises(DriverTimeoutError):
        drv.read((k + 1) * 1e-3, 1e-4)
    stack.drive.tpdo_valid = True
    m = drv.read((k + 2) * 1e-3, 5e-4)
    assert ds.decode_statusword(m.status) is State.OPERATION_ENABLED


def test_every_exit_leaves_the_drive_at_zero_torque() -> None:
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "loop.duration_s=0.5"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    res = run(drv, Firmware.from_config(cfg), LockstepClock(1000.0), 0.5)
    assert res.fault == Fault.NONE
    assert stack.drive.state is not State.OPERATION_ENABLED
    assert stack.rig.applied_nm == 0.0 and stack.rig.pending_nm == 0.0
    assert drv.state is DriverState.CLOSED


def test_firmware_fault_mid_run_stops_the_drive() -> None:
    cfg = apply_overrides(
        load_config(), ["driver.kind=sim_can", "loop.duration_s=2", "controller.soft_limit_rad=0.3"]
    )
    stack = build_can_stack(cfg)
    res = run(
        cia402_driver(cfg, stack.controller_bus), Firmware.from_config(cfg), LockstepClock(1e3), 2.0
    )
    assert res.fault == Fault.SOFT_LIMIT
    assert stack.rig.applied_nm == 0.0
    assert stack.drive.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)


def test_bring_up_fails_typed_on_a_silent_bus_or_a_wrong_device() -> None:
    from rt_ctrl.drivers.can_hub import CanHub

    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "driver.sdo_timeout_s=0.001"])
    lonely = cia402_driver(cfg, CanHub().bus())
    with pytest.raises(DriverInitError, match="0x1000"):
        lonely.open()
    assert lonely.state is DriverState.FAULT and lonely.bus._is_shutdown  # link released
    _, stack, drv = _stack_driver()
    stack.drive.od.values[(0x1000, 0)] = 0x00020191  # not a CiA 402 profile
    with pytest.raises(DriverInitError, match="not a CiA 402 device"):
        drv.open()


def test_adapter_failure_mid_run_is_a_driver_fault_not_a_crash() -> None:
    import can

    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "loop.duration_s=1"])
    stack = build_can_stack(cfg)
    bus = stack.controller_bus
    real_send = bus.send
    sent = [0]

    def failing_send(msg, timeout=None):
        sent[0] += 1
        if sent[0] > 400:  # well after bring-up: the adapter goes away
            raise can.CanOperationError("adapter unplugged")
        real_send(msg, timeout)

    bus.send = failing_send  # type: ignore[method-assign]
    res = run(cia402_driver(cfg, bus), Firmware.from_config(cfg), LockstepClock(1e3), 1.0)
    assert res.fault == Fault.DRIVER and "adapter unplugged" in res.fault_reason
    # the drive itself notices: no more RPDOs or heartbeats reach it
    assert 0 < res.ticks < 1000


@pytest.mark.parametrize("desk", ["hil", "bus"])
def test_the_desk_and_rig_configs_differ_only_in_transport_and_preflight(desk: str) -> None:
    import dataclasses
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "configs"
    hil, rig = load_config(root / f"{desk}.yaml"), load_config(root / "rig.yaml")
    # the desk profiles measure this PC first; the lab's rig.yaml stays strict as it is
    assert hil.loop.preflight_s == 0.5 and rig.loop.preflight_s == 0.0
    hil = dataclasses.replace(hil, loop=dataclasses.replace(hil.loop, preflight_s=0.0))
    assert rig.driver.can.interface == "socketcan" and rig.driver.can.channel == "can0"
    assert rig.driver.encoder.port == "/dev/ttyUSB0"
    same_transport = dataclasses.replace(
        rig,
        driver=dataclasses.replace(
            rig.driver,
            can=dataclasses.replace(
                rig.driver.can, interface=hil.driver.can.interface, channel=hil.driver.can.channel
            ),
            encoder=dataclasses.replace(rig.driver.encoder, port=hil.driver.encoder.port),
        ),
    )
    assert same_transport == hil


# ------------------------------------------------------------------ the tick's frames


@pytest.mark.parametrize(
    "arb, data",
    [(0x201, b"\x0f\x00\x10\x00"), (0x181, bytearray(8)), (0x080, b""), (0x601, bytes(range(8)))],
)
def test_a_frame_is_the_message_the_constructor_builds_slot_for_slot(arb, data):
    import can

    from rt_ctrl.drivers.can_frame import SLOTS, frame

    # python-can's Message gaining a slot must fail here, not leave one unset
    assert set(can.Message.__slots__) - {"__weakref__"} == set(SLOTS)
    got, want = frame(arb, data), can.Message(arbitration_id=arb, data=data, is_extended_id=False)
    for s in SLOTS:
        assert getattr(got, s) == getattr(want, s), s
        assert type(getattr(got, s)) is type(getattr(want, s)), s
    assert got.equals(want)


def test_the_drive_endpoint_calls_the_drive_itself():
    stack = build_can_stack(load_config(None, ["driver.kind=sim_can"]))
    assert stack.drive_bus.handler == stack.drive.on_message
    with pytest.raises(ValueError, match="queued endpoint"):
        stack.controller_bus.set_handler(print)
