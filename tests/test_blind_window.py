"""No blind supervision window, and the torque-off bound after a controller death.

Before: the drive objects were read back by SDO one every 20 ms, seven in turn: blind
for 140 ms. A write turning off 0x6007, 0x1400 sub 5 and 0x1016 followed by a
controller crash inside that window left -0.54 Nm on while the arm drifted to -4.8 rad.
Now the objects that scale the torque or make the drive's own reaction are each read
back within the drive's own deadline, checked at load; and the bound on the torque
after a controller death is stated and checked against the arm's travel.
"""

from __future__ import annotations

import pytest

from rt_ctrl.app import cia402_driver, run_config
from rt_ctrl.config import load_config
from rt_ctrl.config.checks import (
    SUPERVISED_BY_SDO,
    coast_travel_rad,
    protections,
    supervision_window_ms,
    torque_off_bound_ms,
)
from rt_ctrl.control.firmware import Fault
from rt_ctrl.errors import ConfigError
from rt_ctrl.sim_plant.can_stack import build_can_stack


def test_the_defaults_read_every_object_back_within_the_drives_deadline():
    cfg = load_config(None, ["driver.kind=sim_can"])
    assert supervision_window_ms(cfg) == 9.0 <= cfg.driver.rpdo_deadline_ms
    assert torque_off_bound_ms(cfg) == 11.0
    assert coast_travel_rad(cfg) == pytest.approx(38.05 * 0.011, rel=1e-3)
    p = protections(load_config("configs/hil.yaml"))
    assert p["supervision_window_ms"] == 9.0 and p["torque_off_after_death_ms"] == 21.0


def test_the_driver_reads_back_the_objects_the_check_counts():
    cfg = load_config(None, ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    drv.open()
    assert len(drv.supervision.supervised) == SUPERVISED_BY_SDO
    assert {(i, s) for i, s, _, _ in drv.supervision.supervised} == {
        (0x6076, 0), (0x6007, 0), (0x1400, 5), (0x1016, 1),
    }  # fmt: skip
    drv.close()


@pytest.mark.parametrize(
    "over,key,text",
    [
        (["driver.supervision_poll_ms=3"], "driver.supervision_poll_ms", "expected <= 2 ms"),
        (["driver.supervision_poll_ms=0"], "driver.supervision_poll_ms", "expected > 0"),
        (["driver.rpdo_deadline_ms=0"], "safety.coast_travel_max_rad", "within 51 ms"),
        (["driver.rpdo_deadline_ms=40"], "safety.coast_travel_max_rad", "1.56 rad"),
    ],
)
def test_configs_with_a_blind_window_or_a_long_coast_are_refused_at_load(over, key, text):
    with pytest.raises(ConfigError, match=key) as err:
        load_config(None, ["driver.kind=sim_can", *over])
    assert text in str(err.value)


def test_what_is_refused_can_be_accepted_knowingly():
    cfg = load_config(None, ["driver.kind=sim_can", "driver.rpdo_deadline_ms=0",
                             "safety.coast_travel_max_rad=2"])  # fmt: skip
    assert torque_off_bound_ms(cfg) == 51.0  # the heartbeat's 50 ms and a period
    cfg = load_config(None, ["driver.kind=sim_can", "driver.supervision_poll_ms=0",
                             "driver.allow_unsupervised=true"])  # fmt: skip
    assert supervision_window_ms(cfg) is None
    assert protections(cfg)["supervision_window_ms"] is None


@pytest.mark.parametrize("rate", [10, 40])
def test_a_slow_loop_reads_several_objects_a_tick(rate):
    period_ms = 1000 / rate
    cfg = load_config(
        None,
        ["driver.kind=sim_can", f"loop.rate_hz={rate}", "controller.max_speed_rad_s=2",
         f"driver.rpdo_deadline_ms={3 * period_ms:.0f}", "loop.duration_s=2",
         f"driver.consumer_heartbeat_ms={2 * period_ms:.0f}"],
    )  # fmt: skip
    assert supervision_window_ms(cfg) == 2 * period_ms  # all four in one tick, + a tick
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    res = run_config(cfg, drv)
    assert res.fault == Fault.NONE
    assert drv.polls_ok >= SUPERVISED_BY_SDO * (res.ticks - 1)


def _crash_run(faults: str, *over: str):
    cfg = load_config(
        None, ["driver.kind=sim_can", "loop.duration_s=1", f"inject.faults={faults}", *over]
    )
    stack = build_can_stack(cfg)
    res = run_config(cfg, cia402_driver(cfg, stack.controller_bus))
    stack.injector.run_on(0.2)  # the drive's own time goes on after the controller's end
    return res, stack, stack.injector.report()


def test_a_controller_death_takes_the_torque_off_within_the_stated_bound():
    res, stack, rep = _crash_run("ctrl_dies:start=300")
    bound = torque_off_bound_ms(load_config(None, ["driver.kind=sim_can"]))
    assert rep["zero_torque_since_t_s"] is not None and stack.rig.applied_nm == 0.0
    off_ms = (rep["zero_torque_since_t_s"] - rep["first_hit_t_s"]) * 1e3
    assert 0.0 < off_ms <= bound, off_ms
    assert res.fault != Fault.NONE  # the controller, alive in the test, lost its drive too


@pytest.mark.parametrize(
    "index,sub,size", [(0x6007, 0, 2), (0x1400, 5, 2), (0x1016, 1, 4), (0x6076, 0, 4)]
)
def test_an_object_changed_behind_the_bus_then_a_crash_leaves_no_torque(index, sub, size):
    """The change is found by the read-back within the blind window (9 ms), inside the
    drive's own deadline, so the controller has stopped the drive before it dies."""
    value = 0xFFFFFFFF if index == 0x6076 else 0
    res, stack, rep = _crash_run(
        f"obj_change:start=300,index={index:#x},sub={sub},value={value};ctrl_dies:start=310"
    )
    assert res.fault == Fault.DRIVER and "changed" in res.fault_reason, res.fault_reason
    assert res.ticks <= 300 + 9
    assert stack.rig.applied_nm == 0.0 and rep["zero_torque_since_t_s"] is not None


def test_a_change_and_a_crash_inside_the_window_is_the_stated_residual():
    """A crash in the very tick of a change nobody on the bus could see: nothing can stop
    the drive then but its own reaction, which the change turned off. The window is what
    bounds this exposure (docs/faults.md)."""
    _, stack, _ = _crash_run(
        "obj_change:start=300,index=0x6007,value=0;obj_change:start=300,index=0x1400,sub=5,"
        "value=0;obj_change:start=300,index=0x1016,sub=1,value=0;ctrl_dies:start=300",
        "driver.consumer_heartbeat_ms=50",
    )
    assert stack.rig.applied_nm != 0.0  # the residual: torque on, nobody left to see it
