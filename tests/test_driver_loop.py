"""Driver lifecycle and the fixed-rate loop: safe stops, clocks, link errors."""

from __future__ import annotations

import pytest
from rt_ctrl.drivers.base import Driver, DriverState, Measurement
from rt_ctrl.drivers.inprocess import InProcessDriver

from rt_ctrl.config import load_config
from rt_ctrl.errors import DriverFaultError, DriverStateError, DriverTimeoutError
from rt_ctrl.firmware import Fault, Firmware
from rt_ctrl.loop import LockstepClock, RealtimeClock, run


class FakeDevice:
    """A SyncDevice that records commands and can misbehave on chosen ticks."""

    def __init__(self, fail_ticks=(), fault_tick=None):
        self.commands: list[float] = []
        self.ticks = 0
        self.fail_ticks = set(fail_ticks)
        self.fault_tick = fault_tick

    def sync(self, t_s: float) -> int:
        k = self.ticks
        self.ticks += 1
        if k in self.fail_ticks:
            raise DriverTimeoutError(f"no sample at tick {k}")
        if k == self.fault_tick:
            raise DriverFaultError("drive fault", code=0x2310)
        return 1000

    def command(self, torque_nm: float) -> None:
        self.commands.append(torque_nm)


def fw(*overrides):
    return Firmware.from_config(load_config(None, overrides))


def test_write_refused_unless_active_and_close_is_safe_twice():
    dev = FakeDevice()
    d = InProcessDriver(dev)
    with pytest.raises(DriverStateError):
        d.read(0.0, 1e-3)
    d.open()
    assert d.state is DriverState.INACTIVE
    assert d.read(0.0, 1e-3).counts == 1000  # states readable while inactive
    with pytest.raises(DriverStateError):
        d.write(0.3)
    assert d.enable_step(0.0)
    d.write(0.3)
    d.close()
    d.close()
    assert d.state is DriverState.CLOSED
    assert dev.commands == [0.3, 0.0]  # close disabled: zero torque was the last command


def test_context_manager_disables_on_error():
    dev = FakeDevice()
    with pytest.raises(RuntimeError), InProcessDriver(dev) as d:
        d.enable_step(0.0)
        d.write(0.5)
        raise RuntimeError("operator code crashed")
    assert dev.commands[-1] == 0.0


def test_loop_runs_the_requested_ticks_in_order():
    dev = FakeDevice()
    res = run(InProcessDriver(dev), fw(), LockstepClock(1000.0), 0.05)
    assert res.ticks == 50
    t = res.log.column("t")
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.049)
    assert len(dev.commands) == 51 and dev.commands[-1] == 0.0  # 50 ticks + the safe stop


def test_transient_timeouts_are_tolerated_then_fault():
    dev = FakeDevice(fail_ticks={5, 6})
    res = run(InProcessDriver(dev), fw("controller.max_bad_samples=2"), LockstepClock(1000.0), 0.05)
    assert res.fault == Fault.NONE and res.bad_samples == 2 and res.ticks == 50
    dev = FakeDevice(fail_ticks={5, 6, 7})
    res = run(InProcessDriver(dev), fw("controller.max_bad_samples=2"), LockstepClock(1000.0), 0.05)
    assert res.fault == Fault.BAD_SAMPLES
    assert res.ticks == 8  # stopped at the tick that exceeded the tolerance
    assert dev.commands[-1] == 0.0


def test_device_fault_latches_and_drops_torque():
    dev = FakeDevice(fault_tick=10)
    res = run(InProcessDriver(dev), fw(), LockstepClock(1000.0), 0.05)
    assert res.fault == Fault.DRIVER
    assert "0x2310" in res.fault_reason
    assert dev.commands[-1] == 0.0


class NeverEnables(InProcessDriver):
    def _enable_step(self, t_s: float) -> bool:
        return False


def test_enable_timeout_is_a_device_error():
    dev = FakeDevice()
    res = run(NeverEnables(dev), fw(), LockstepClock(1000.0), 0.05, enable_timeout_s=0.01)
    assert res.fault == Fault.DRIVER
    assert "not enabled" in res.fault_reason
    assert res.ticks == 0 and dev.commands == [0.0]  # never enabled: only the safe stop


class BrokenRead(Driver):
    def _open(self): ...
    def _close(self): ...
    def _write(self, torque_nm): ...

    def _read(self, t_s, timeout_s) -> Measurement:
        raise OSError("adapter unplugged")


def test_lost_link_is_a_fault():
    res = run(BrokenRead(), fw(), LockstepClock(1000.0), 0.05)
    assert res.fault == Fault.DRIVER and "unplugged" in res.fault_reason


class FakeTime:
    """A monotonic clock that advances only when slept on or spun (one tick a read)."""

    def __init__(self, spin_step_s: float = 1e-6):
        self.now = 1000.0
        self.spin_step_s = spin_step_s

    def monotonic(self) -> float:
        self.now += self.spin_step_s
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


def test_realtime_clock_keeps_absolute_deadlines_without_drift():
    ft = FakeTime(spin_step_s=2e-5)
    clock = RealtimeClock(1000.0, spin_s=2e-4, monotonic=ft.monotonic, sleep=ft.sleep)
    clock.start()
    t0 = ft.now
    for k in range(100_000):  # 100 s of ticks; work inside each tick costs 0.3 ms
        kk, _t = clock.wait(k)
        assert kk == k
        ft.now += 3e-4
    assert ft.now - t0 == pytest.approx(100.0, abs=2e-3)  # no drift over 100 s
    assert clock.late_ticks == 0 and clock.missed_ticks == 0


def test_realtime_clock_counts_late_and_skips_missed_ticks():
    ft = FakeTime()
    clock = RealtimeClock(1000.0, late_threshold_s=1e-4, monotonic=ft.monotonic, sleep=ft.sleep)
    clock.start()
    clock.wait(0)
    ft.now += 0.0015  # tick 0's work overran into tick 1's slot by 0.5 ms
    k, _ = clock.wait(1)
    assert k == 1 and clock.late_ticks == 1
    assert clock.max_late_s == pytest.approx(5e-4, abs=1e-5)
    ft.now += 0.0042  # a long stall: now 5.7 ms after start, tick 2 was due at 2 ms
    k, t = clock.wait(2)
    assert (k, clock.missed_ticks) == (5, 3)  # ticks 2, 3, 4 skipped; tick 5 runs at once
    assert t == pytest.approx(5e-3)


def test_realtime_lateness_histogram_percentiles_and_bounded_memory():
    ft = FakeTime(spin_step_s=1e-6)
    clock = RealtimeClock(1000.0, late_threshold_s=1e-4, monotonic=ft.monotonic, sleep=ft.sleep)
    clock.start()
    for k in range(1000):
        clock.wait(k)
        # every 50th tick overruns by 0.3 ms, the rest finish in time
        ft.now += 1.3e-3 if k % 50 == 0 else 2e-4
    assert sum(clock.lateness_hist) == 1000 and len(clock.lateness_hist) == 1000
    assert clock.late_ticks == 20
    assert clock.lateness_percentile_s(50.0) <= 2e-5
    assert 2.9e-4 <= clock.lateness_percentile_s(99.0) <= 3.2e-4
