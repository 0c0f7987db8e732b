"""The CiA 402 driver's typed exits: a rig that dies, a garbled adapter, a drive that stops
sending TPDO2, the TPDO2 mapping and the torque-actual margin, each a summary or a typed
fault, never a traceback.
"""

from __future__ import annotations

import can
import pytest
from drive_session import PERIOD_S, Session, enabled_driver

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import build_can_stack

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
    stack, drv, k = enabled_driver(*([] if counter else ["safety.cycle_counter_object=0"]))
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
            d.runaway_pm = d.max_torque_pm + round(over_nm * 1e6 / d.rated_mnm)
        elif tick == 310:
            d.runaway_pm = None  # a sound drive again

    s.hook = ripple
    res = s.run()
    if faults:
        assert res.fault == Fault.DRIVER and "beyond the limit" in res.fault_reason
        assert ("torque_actual_margin_nm" in res.fault_reason) == bool(margin_nm)
        assert res.ticks <= 301
        s.assert_stopped()
    else:
        assert res.fault == Fault.NONE and res.ticks == 1000
