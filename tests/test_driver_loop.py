"""Driver lifecycle and the fixed-rate loop: safe stops, clocks, link errors."""

from __future__ import annotations

import pytest

from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.base import Driver, DriverState, Measurement
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import DriverFaultError, DriverInitError, DriverStateError, DriverTimeoutError
from rt_ctrl.runtime.loop import LockstepClock, PacedClock, RealtimeClock, run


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
        d.read(0.0, 1e-3)  # enable_step decides from this tick's sample
        d.enable_step(0.0)
        d.write(0.5)
        raise RuntimeError("operator code crashed")
    assert dev.commands[-1] == 0.0


def test_loop_runs_the_requested_ticks_in_order():
    dev = FakeDevice()
    res = run(InProcessDriver(dev), fw(), LockstepClock(1000.0), 0.05)
    assert res.ticks == 50
    t = res.log.column("t_s")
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


def test_paced_clock_runs_a_late_tick_late_and_skips_none():
    ft = FakeTime()
    clock = PacedClock(1000.0, late_threshold_s=1e-4, monotonic=ft.monotonic, sleep=ft.sleep)
    clock.start()
    t0 = ft.now
    assert clock.wait(0) == (0, 0.0)
    ft.now += 0.0257  # a 25.7 ms stall in tick 0: ticks 1..25 are all due already
    got = [clock.wait(k) for k in range(1, 40)]
    # every tick runs, in order, on simulated time; none is skipped
    assert [k for k, _ in got] == list(range(1, 40))
    assert [t for _, t in got] == [k * 1e-3 for k in range(1, 40)]
    assert clock.missed_ticks == 0
    assert clock.max_late_s == pytest.approx(0.0247, abs=1e-5)  # tick 1, behind by 24.7 ms
    assert clock.late_ticks == 25  # ticks 1..25 ran behind their deadlines
    # the run caught up: tick 39 waited for its own deadline
    assert ft.now - t0 == pytest.approx(0.039, abs=1e-5)
    # the 100 us bins reach 100 ms: a 24.7 ms lateness is in the histogram, not its edge
    assert 0.0247 <= clock.lateness_percentile_s(100.0) <= 0.0249


def test_a_percentile_in_the_overflow_bin_is_the_worst_lateness_not_the_bins_edge():
    ft = FakeTime()
    clock = RealtimeClock(10.0, monotonic=ft.monotonic, sleep=ft.sleep)
    clock.start()
    ft.now += 0.0473  # tick 0 starts 47.3 ms late, inside its period of 100 ms: not skipped
    clock.wait(0)
    assert clock.lateness_percentile_s(99.0) == pytest.approx(0.0473, abs=1e-5)


# ---------------------------------------------------------------- one safe way out


class Misbehaving(InProcessDriver):
    """An in-process driver whose chosen method raises what a real library may raise."""

    def __init__(self, dev, *, on_open=None, on_close=None, on_disable=None):
        super().__init__(dev)
        self.on_open, self.on_close, self.on_disable = on_open, on_close, on_disable

    def _open(self):
        if self.on_open is not None:
            raise self.on_open

    def _disable(self):
        super()._disable()  # the zero torque goes out first
        if self.on_disable is not None:
            raise self.on_disable

    def _close(self):
        if self.on_close is not None:
            raise self.on_close


class RaisingDevice(FakeDevice):
    """A device whose sync raises ``exc`` at tick ``at`` (as python-can's ValueError on a
    garbled SLCAN line)."""

    def __init__(self, exc, at):
        super().__init__()
        self.exc, self.at = exc, at

    def sync(self, t_s):
        if self.ticks == self.at:
            self.ticks += 1
            raise self.exc
        return super().sync(t_s)


def test_transient_is_decided_by_the_error_class_alone():
    from rt_ctrl.errors import DriverError, DriverInitError, DriverIOError

    assert DriverTimeoutError.transient and DriverIOError.transient
    assert not DriverError.transient and not DriverFaultError.transient
    assert not DriverInitError.transient and not DriverStateError.transient

    class StickyFrameError(DriverIOError):  # a malformed frame that must not be retried
        transient = False

    dev = RaisingDevice(StickyFrameError("frame from a second master"), at=10)
    drv = InProcessDriver(dev)
    res = run(drv, fw(), LockstepClock(1000.0), 0.05)
    # base.py and loop.py both read the attribute: a fault at once, not a bad sample
    assert res.fault == Fault.DRIVER and res.bad_samples == 0
    assert "second master" in res.fault_reason and drv.state is DriverState.CLOSED
    assert dev.commands[-1] == 0.0


def test_unexpected_exception_in_read_is_a_typed_driver_fault():
    dev = RaisingDevice(ValueError("could not parse SLCAN line 't12'"), at=10)
    res = run(InProcessDriver(dev), fw(), LockstepClock(1000.0), 0.05)  # main: ValueError
    assert res.fault == Fault.DRIVER
    assert "unexpected ValueError" in res.fault_reason and "t12" in res.fault_reason
    assert res.ticks == 10 and res.log.n == 10 and dev.commands[-1] == 0.0


def test_failed_open_is_a_latched_fault_with_a_result():
    dev = FakeDevice()
    drv = Misbehaving(dev, on_open=RuntimeError("no such adapter"))
    res = run(drv, fw(), LockstepClock(1000.0), 0.05)  # main: RuntimeError out of run()
    assert res.fault == Fault.DRIVER and not res.enabled
    assert "open" in res.fault_reason and "no such adapter" in res.fault_reason
    assert isinstance(drv.last_error, DriverInitError)
    assert res.ticks == 0 and dev.commands == []  # never armed: nothing was commanded


def test_close_error_is_logged_and_kept_never_raised(caplog):
    import can

    dev = FakeDevice()
    drv = Misbehaving(dev, on_close=can.CanOperationError("bus.shutdown(): rig is gone"))
    with caplog.at_level("ERROR", logger="rt_ctrl.drivers.base"):
        res = run(drv, fw(), LockstepClock(1000.0), 0.05)  # main: CanOperationError
    assert res.ticks == 50 and res.enabled
    assert dev.commands[-1] == 0.0  # disabled before the close failed
    assert drv.state is DriverState.CLOSED
    assert len(res.shutdown_errors) == 1 and "rig is gone" in res.shutdown_errors[0]
    assert res.fault == Fault.DRIVER and res.fault_reason.startswith("shutdown: ")
    assert any("rig is gone" in r.getMessage() for r in caplog.records)
    drv.close()  # a second close does nothing, raises nothing


def test_disable_error_is_kept_and_does_not_pass_as_success(caplog):
    dev = FakeDevice()
    drv = Misbehaving(dev, on_disable=OSError("quick stop not confirmed"))
    with caplog.at_level("ERROR", logger="rt_ctrl.drivers.base"):
        res = run(drv, fw(), LockstepClock(1000.0), 0.05)
    # main: swallowed into driver.last_error, the run reported no fault
    assert res.fault == Fault.DRIVER and "quick stop not confirmed" in res.fault_reason
    assert res.shutdown_errors and "link lost" in res.shutdown_errors[0]
    assert any("disable failed" in r.getMessage() for r in caplog.records)


def test_the_first_fault_is_kept_when_the_stop_also_fails():
    dev = FakeDevice(fault_tick=10)
    drv = Misbehaving(dev, on_close=OSError("port vanished"))
    res = run(drv, fw(), LockstepClock(1000.0), 0.05)
    assert res.fault == Fault.DRIVER and "0x2310" in res.fault_reason  # the cause, not the echo
    assert "port vanished" in res.shutdown_errors[0]


def test_a_bug_in_the_tick_stops_the_drive_and_keeps_the_summary(caplog):
    from rt_ctrl.runtime.summary import summarize

    dev = FakeDevice()
    law = fw().law

    class Buggy:  # the default law with a bug at t = 20 ms (a law's, not a method patched)
        signals = type(law).signals

        def __getattr__(self, name):
            return getattr(law, name)

        def update(self, q_rad, q_ref_rad, t_s, dt_s):
            if t_s >= 0.0195:
                raise TypeError("unsupported operand type(s)")
            return law.update(q_rad, q_ref_rad, t_s, dt_s)

    firmware = Firmware.from_config(load_config(None, []), law=Buggy())
    with caplog.at_level("ERROR", logger="rt_ctrl.runtime.loop"):
        res = run(InProcessDriver(dev), firmware, LockstepClock(1000.0), 0.05)  # main: raises
    assert res.fault == Fault.INTERNAL
    assert "unexpected TypeError: unsupported operand" in res.fault_reason
    assert isinstance(res.exception, TypeError)
    assert dev.commands[-1] == 0.0 and res.ticks == 20 and res.log.n == 20
    assert any(r.exc_info for r in caplog.records)  # the traceback is logged
    s = summarize(res, 131072)
    assert s["fault"] == "INTERNAL" and s["ticks"] == 20


def test_stop_request_ends_the_tick_then_stops_the_drive():
    from rt_ctrl.runtime.stop import StopRequest

    stop = StopRequest()

    class StopAt(FakeDevice):
        def sync(self, t_s):
            if self.ticks == 20:
                stop.request("stopped by SIGTERM", 15)
                stop.request("stopped by SIGINT (Ctrl-C)", 2)  # a second one: kept out
            return super().sync(t_s)

    dev = StopAt()
    res = run(InProcessDriver(dev), fw(), LockstepClock(1000.0), 1.0, stop=stop)
    assert res.fault == Fault.STOPPED and res.fault_reason == "stopped by SIGTERM"
    assert res.ticks == 21 and res.log.n == 21  # the tick that saw the request is complete
    assert dev.commands[-1] == 0.0 and len(dev.commands) == 22
    assert stop.deferred == 1 and stop.exit_status(0) == 143


def test_stop_requested_before_the_run_never_enables():
    from rt_ctrl.runtime.stop import StopRequest

    stop = StopRequest()
    stop.request("stopped by SIGHUP", 1)
    dev = FakeDevice()
    res = run(InProcessDriver(dev), fw(), LockstepClock(1000.0), 1.0, stop=stop)
    assert res.fault == Fault.STOPPED and not res.enabled and res.ticks == 0
    assert dev.commands == [] and dev.ticks == 0


def test_a_driver_breaking_the_never_raises_contract_still_leaves_a_result():
    class RaisingClose(InProcessDriver):
        def close(self):  # overrides the template method itself
            super().close()
            raise RuntimeError("custom close")

    dev = FakeDevice()
    res = run(RaisingClose(dev), fw(), LockstepClock(1000.0), 0.01)
    assert res.fault == Fault.DRIVER and "custom close" in res.shutdown_errors[0]
    assert dev.commands[-1] == 0.0
