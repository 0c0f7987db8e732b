"""The CiA 402 driver's bring-up: every object written is read back, implausible scaling
is refused, and torque without supervision only on an explicit request.
"""

from __future__ import annotations

import logging
import re

import pytest
from drive_session import Session

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers import canopen_codec as co
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.cia402 import LostCommAction, State
from rt_ctrl.drivers.cia402_driver import Cia402Driver
from rt_ctrl.errors import (
    ConfigError,
    DriverInitError,
)
from rt_ctrl.sim_plant.can_stack import build_can_stack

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
