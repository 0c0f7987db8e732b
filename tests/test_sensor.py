"""The position sensor as its own device beside the torque drive (drivers/sensor.py, sensed.py).

Combinations: a CAN drive with the serial encoder (requested right after each
SYNC), a CAN drive with its own 0x6064 as a sensor (bit for bit the bare drive),
the in-process rig's torque input with a serial encoder and no CAN drive (bit for
bit the plain rig). Lifecycle: typed errors, a sensor fault stops the actuator
at zero torque, open failures release the sensor, close is safe twice.
"""

from __future__ import annotations

import numpy as np
import pytest

from rt_ctrl.app import (
    cia402_actuator,
    cia402_driver,
    encoder_client,
    run_config,
    stack_encoder_client,
)
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers.base import DriverState, Measurement
from rt_ctrl.drivers.composed import SensedDriver, compose
from rt_ctrl.drivers.encoder_codec import ALARM_MULTI_TURN
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.drivers.sensor import (
    DrivePositionSensor,
    PositionSensor,
    SensorState,
    SerialEncoderSensor,
)
from rt_ctrl.errors import (
    DriverFaultError,
    DriverInitError,
    DriverStateError,
    DriverTimeoutError,
)
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import build_can_stack, encoder_line
from rt_ctrl.sim_plant.rig import build_rig

PERIOD_S = 1e-3


class HookedClock(LockstepClock):
    """Lockstep, with ``hook(k)`` called before tick k starts."""

    def __init__(self, rate_hz: float, hook) -> None:
        super().__init__(rate_hz)
        self.hook = hook

    def wait(self, k):
        self.hook(k)
        return super().wait(k)


def _rig_with_encoder(*overrides: str):
    """The in-process rig's torque input, its position from a serial encoder on it."""
    cfg = load_config(None, ["driver.position_source=encoder", *overrides])
    rig = build_rig(cfg)
    # the arm's position as the rig's encoder model gives it (noise 0: no draw)
    encoder, port = encoder_line(cfg, lambda: rig.encoder.counts(rig.plant.q))
    client = encoder_client(cfg, port)
    return cfg, rig, encoder, SensedDriver(InProcessDriver(rig), SerialEncoderSensor(client))


# ----------------------------------------------------------------- combinations


def test_the_encoder_is_requested_right_after_the_sync_before_the_drive_answers() -> None:
    cfg = load_config(None, ["driver.kind=sim_can", "driver.position_source=encoder"])
    stack = build_can_stack(cfg)
    bus = stack.controller_bus
    client = stack_encoder_client(cfg, stack)
    drv = cia402_driver(cfg, bus, client)
    assert isinstance(drv, SensedDriver)
    order: list[str] = []
    tpdo1 = co.FC_TPDO1 + cfg.driver.node_id
    real_send, real_recv, real_request = bus.send, bus.recv, client.request

    def send(msg, timeout=None):
        if msg.arbitration_id == co.COB_SYNC:
            order.append("sync")
        real_send(msg, timeout)

    def recv(timeout=None):
        msg = real_recv(timeout)
        if msg is not None and msg.arbitration_id == tpdo1:
            order.append("tpdo1")
        return msg

    def request(*args):
        # the drive has taken this SYNC's sample (its TPDO1 waits, unread): same instant
        waiting = any(m.arbitration_id == tpdo1 for m in bus._queue)
        order.append(f"request(syncs={stack.drive.syncs}, tpdo1 waiting={waiting})")
        real_request(*args)

    bus.send, bus.recv = send, recv  # type: ignore[method-assign]
    client.request = request  # type: ignore[method-assign]
    drv.open()
    order.clear()
    for k in range(3):
        drv.read(k * PERIOD_S, 5e-4)
    syncs0 = stack.drive.syncs - 3
    assert order == [
        x
        for k in range(3)
        for x in ("sync", f"request(syncs={syncs0 + k + 1}, tpdo1 waiting=True)", "tpdo1")
    ]


def test_a_drive_with_its_own_position_as_a_sensor_is_the_bare_drive_bit_for_bit() -> None:
    cfg = load_config(None, ["driver.kind=sim_can", "loop.duration_s=2"])
    bare = run_config(cfg)
    stack = build_can_stack(cfg)
    drive = cia402_actuator(cfg, stack.controller_bus)
    res = run_config(cfg, compose(drive, DrivePositionSensor(drive)))
    assert res.fault == Fault.NONE and res.ticks == bare.ticks
    np.testing.assert_array_equal(res.log.column("counts"), bare.log.column("counts"))
    np.testing.assert_array_equal(res.log.column("u_nm"), bare.log.column("u_nm"))
    np.testing.assert_array_equal(res.log.column("statusword"), bare.log.column("statusword"))


@pytest.mark.parametrize(
    "overrides",
    [[], ["plant.q0_rad=-0.5", "reference.offset_rad=-0.3"]],  # below zero: turns -1
)
def test_an_encoder_without_a_can_drive_is_the_plain_rig_bit_for_bit(overrides) -> None:
    cfg, _rig, encoder, drv = _rig_with_encoder("loop.duration_s=2", *overrides)
    res = run_config(cfg, drv)
    plain = run_config(cfg)
    assert res.fault == Fault.NONE and plain.fault == Fault.NONE
    assert encoder.replies == res.ticks  # one transaction per tick (enabled on tick 0)
    np.testing.assert_array_equal(res.log.column("u_nm"), plain.log.column("u_nm"))
    assert np.max(np.abs(res.log.column("u_nm"))) > 0.1  # not two idle runs


def test_a_sensor_fault_stops_the_actuator_at_zero_torque() -> None:
    cfg, rig, encoder, drv = _rig_with_encoder("loop.duration_s=1")

    def hook(k):
        if k == 300:
            encoder.alarm = ALARM_MULTI_TURN

    res = run(drv, Firmware.from_config(cfg), HookedClock(1e3, hook), 1.0)
    assert res.fault == Fault.DRIVER and "encoder alarm" in res.fault_reason
    assert res.ticks == 300  # ticks 0..299; the read of tick 300 raised
    assert rig.pending_nm == 0.0  # the actuator was disabled: zero torque last
    assert drv.state is DriverState.CLOSED and drv.actuator.state is DriverState.CLOSED
    assert drv.sensor.state is SensorState.CLOSED


def test_a_silent_encoder_is_a_bad_sample_not_a_fault() -> None:
    cfg, _rig, encoder, drv = _rig_with_encoder("loop.duration_s=1")

    def hook(k):
        encoder.silent = 400 <= k < 402

    res = run(drv, Firmware.from_config(cfg), HookedClock(1e3, hook), 1.0)
    assert res.fault == Fault.NONE and res.bad_samples == 2
    assert any("encoder: no reply" in e for e in res.driver_errors)
    assert drv.sensor.client.timeouts == 2


# ----------------------------------------------------------------- lifecycle


class _Client:
    """An encoder client that counts and misbehaves on request."""

    def __init__(self) -> None:
        self.closed = 0
        self.request_error: Exception | None = None
        self.reply: object = 1234

    def request(self) -> None:
        if self.request_error is not None:
            raise self.request_error

    def read_reply(self, timeout_s: float) -> int:
        if isinstance(self.reply, Exception):
            raise self.reply
        return self.reply  # type: ignore[return-value]

    def close(self) -> None:
        self.closed += 1


def test_sensor_lifecycle_typed_errors_and_close_twice() -> None:
    client = _Client()
    s = SerialEncoderSensor(client)
    with pytest.raises(DriverStateError):
        s.read(0.0, 1e-3)  # closed
    s.open()
    s.request(0.0)
    assert s.read(0.0, 1e-3) == 1234
    client.reply = DriverTimeoutError("encoder: no reply")
    s.request(1e-3)
    with pytest.raises(DriverTimeoutError):
        s.read(1e-3, 1e-3)
    assert s.state is SensorState.OPEN  # transient: one bad sample
    # a request that could not be sent never raises there; the read after it does, typed
    client.request_error = OSError(5, "Input/output error")
    s.request(2e-3)
    with pytest.raises(DriverFaultError, match="SerialEncoderSensor: link lost"):
        s.read(2e-3, 1e-3)
    assert s.state is SensorState.FAULT
    s.close()
    s.close()
    assert client.closed == 1 and s.state is SensorState.CLOSED


def test_a_failed_request_whose_read_never_came_is_not_raised_on_the_next_tick() -> None:
    client = _Client()
    s = SerialEncoderSensor(client)
    s.open()
    client.request_error = DriverTimeoutError("line busy")
    s.request(0.0)  # and the drive's read failed: this tick's sensor read never came
    client.request_error = None
    s.request(1e-3)
    assert s.read(1e-3, 1e-3) == 1234


def test_an_unexpected_sensor_exception_is_a_named_fault() -> None:
    client = _Client()
    client.reply = KeyError("x")
    with SerialEncoderSensor(client) as s:
        s.request(0.0)
        with pytest.raises(DriverFaultError, match=r"Sensor.read: unexpected KeyError"):
            s.read(0.0, 1e-3)
    assert client.closed == 1


class _FailingOpen(InProcessDriver):
    def _open(self) -> None:
        raise DriverInitError("no drive on the bus")


def test_an_actuator_that_fails_to_open_releases_the_sensor() -> None:
    client = _Client()
    cfg = load_config()
    drv = SensedDriver(_FailingOpen(build_rig(cfg)), SerialEncoderSensor(client))
    res = run(drv, Firmware.from_config(cfg), LockstepClock(1e3), 0.1)
    assert res.fault == Fault.DRIVER and "no drive on the bus" in res.fault_reason
    assert client.closed == 1


class _StopFails(InProcessDriver):
    def _disable(self) -> None:
        raise OSError("adapter unplugged")


def test_shutdown_errors_of_the_actuator_reach_the_run_result() -> None:
    cfg = load_config(None, ["loop.duration_s=0.05"])
    client = encoder_client(cfg, encoder_line(cfg, lambda: 0)[1])
    drv = SensedDriver(_StopFails(build_rig(cfg)), SerialEncoderSensor(client))
    res = run(drv, Firmware.from_config(cfg), LockstepClock(1e3), 0.05)
    assert res.shutdown_errors and "adapter unplugged" in res.shutdown_errors[0]
    assert res.fault == Fault.DRIVER


def test_drive_position_refuses_a_sample_of_another_tick() -> None:
    class Drive:
        sample = Measurement(counts=7, t_s=0.001)

    s = DrivePositionSensor(Drive())
    s.open()
    assert s.read(0.001, 1e-3) == 7
    with pytest.raises(DriverStateError, match="not this tick's"):
        s.read(0.002, 1e-3)
    assert s.state is SensorState.FAULT


def test_compose_without_a_sensor_is_the_actuator_itself_and_one_hook_per_drive() -> None:
    cfg = load_config(None, ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    drive = cia402_actuator(cfg, stack.controller_bus)
    assert compose(drive) is drive
    SensedDriver(drive, DrivePositionSensor(drive))
    with pytest.raises(ValueError, match="already triggers"):
        SensedDriver(drive, DrivePositionSensor(drive))


def test_events_of_the_actuator_go_where_the_loop_points_the_composite() -> None:
    cfg = load_config(None, ["driver.kind=sim_can", "driver.position_source=encoder"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    seen: list[tuple[str, str]] = []
    drv.on_event = lambda kind, text: seen.append((kind, text))
    drv.open()
    for k in range(5):
        drv.read(k * PERIOD_S, 5e-4)
        if drv.enable_step(k * PERIOD_S):
            break
    assert any(kind == "bring_up" for kind, _ in seen)
    drv.close()


class _Device:
    def sync(self, t_s: float) -> int:
        return 0

    def command(self, torque_nm: float) -> None:
        pass


class _NoHook(PositionSensor):
    def _read(self, t_s: float, timeout_s: float) -> int:
        return 42


def test_a_sensor_beside_an_actuator_without_a_hook_is_requested_after_its_read() -> None:
    dev = _Device()
    order: list[str] = []
    real_sync = dev.sync

    def sync(t_s):
        order.append("sync")
        return real_sync(t_s)

    dev.sync = sync  # type: ignore[method-assign]

    class Sensor(_NoHook):
        def _request(self, t_s):
            order.append("request")

    drv = SensedDriver(InProcessDriver(dev), Sensor())
    drv.open()
    assert drv.read(0.0, 1e-3).counts == 42
    assert order == ["sync", "request"]
    drv.close()
    drv.close()
