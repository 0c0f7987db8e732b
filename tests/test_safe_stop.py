"""One safe way out over the protocol stack and the CLI.

The rig dies mid-run and the bus then refuses even its shutdown; a garbled line
raises an exception python-can does not type; a drive that never comes up. Each
must end in a latched fault with a result, a summary and the error kept, never a
traceback.
"""

from __future__ import annotations

import json

import can

from rt_ctrl.app import cia402_driver
from rt_ctrl.cli import main
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.runtime.summary import summarize
from rt_ctrl.sim_plant.can_stack import build_can_stack


def _stack(duration_s: float = 1.0):
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", f"loop.duration_s={duration_s}"])
    stack = build_can_stack(cfg)
    return cfg, stack


def test_rig_dies_and_bus_shutdown_raises_yet_the_run_has_a_result(caplog):
    cfg, stack = _stack()
    bus = stack.controller_bus
    real_send, real_shutdown = bus.send, bus.shutdown
    sent = [0]

    def dying_send(msg, timeout=None):
        sent[0] += 1
        if sent[0] > 400:  # after bring-up: the rig process is gone
            raise can.CanOperationError("rig died: write to pty failed")
        real_send(msg, timeout)

    def failing_shutdown():
        real_shutdown()
        raise can.CanOperationError("shutdown: pty already closed")

    bus.send = dying_send  # type: ignore[method-assign]
    bus.shutdown = failing_shutdown  # type: ignore[method-assign]
    drv = cia402_driver(cfg, bus)
    with caplog.at_level("WARNING"):
        res = run(drv, Firmware.from_config(cfg), LockstepClock(1e3), 1.0)  # main: raised
    assert res.fault == Fault.DRIVER and "rig died" in res.fault_reason
    assert 0 < res.ticks < 1000 and res.log.n == res.ticks
    # the driver logs what failed in releasing the link and keeps it (never raised)
    assert any("pty already closed" in r.getMessage() for r in caplog.records)
    assert "pty already closed" in str(drv.close_error)
    assert drv.state is DriverState.CLOSED
    assert summarize(res, 131072)["fault"] == "DRIVER"


def test_untyped_exception_from_the_bus_is_a_bad_sample_not_a_crash():
    cfg, stack = _stack()
    bus = stack.controller_bus
    real_recv = bus.recv
    calls = [0]

    def garbled_recv(timeout=None):
        calls[0] += 1
        if calls[0] == 300:  # python-can's slcan parser on a cut line: a bare ValueError
            raise ValueError("invalid literal for int() with base 16: 'T1'")
        return real_recv(timeout)

    bus.recv = garbled_recv  # type: ignore[method-assign]
    res = run(cia402_driver(cfg, bus), Firmware.from_config(cfg), LockstepClock(1e3), 1.0)
    # python-can's bare ValueError on a garbled line is a malformed frame: a transient
    # DriverIOError, counted as one bad sample; the run goes on and ends normally
    assert res.fault == Fault.NONE and res.bad_samples == 1 and res.ticks == 1000
    assert "invalid literal" in res.driver_errors[0]
    assert stack.rig.applied_nm == 0.0 and stack.rig.pending_nm == 0.0  # stopped at the end
    assert res.shutdown_errors == []


def test_a_drive_that_never_comes_up_gives_a_summary_and_exit_3(capsys):
    # python-can's virtual bus with nobody on it: every bring-up SDO times out
    args = [
        "run",
        "--json",
        "--set",
        "driver.kind=cia402",
        "--set",
        "driver.can.interface=virtual",
        "--set",
        "driver.can.channel=h2-nobody-here",
        "--set",
        "driver.sdo_timeout_s=0.01",
    ]
    assert main(args) == 3
    s = json.loads(capsys.readouterr().out)  # main: no summary, only the error line
    assert s["fault"] == "DRIVER" and "0x1000" in s["fault_reason"] and s["ticks"] == 0
