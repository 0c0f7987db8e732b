"""The driver contract: ``enable_step(t)`` decides from the sample of ``read(t)`` of its tick.

Without a successful read at the same instant (none yet, the last tick's, or a read
that failed) the step is refused with DriverStateError and nothing is commanded:
a bring-up step from a stale statusword would walk the drive's state machine blind.
"""

from __future__ import annotations

import pytest

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import load_config
from rt_ctrl.drivers.base import DriverState
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import DriverStateError, DriverTimeoutError
from rt_ctrl.sim_plant.can_stack import build_can_stack


class _Device:
    def __init__(self) -> None:
        self.commands: list[float] = []

    def sync(self, t_s: float) -> int:
        return 0

    def command(self, torque_nm: float) -> None:
        self.commands.append(torque_nm)


class _Counting(InProcessDriver):
    def __init__(self, device) -> None:
        super().__init__(device)
        self.steps = 0

    def _enable_step(self, t_s: float) -> bool:
        self.steps += 1
        return self.steps >= 2


def test_enable_step_without_a_read_of_its_tick_is_refused_and_does_nothing() -> None:
    d = _Counting(_Device())
    d.open()
    with pytest.raises(DriverStateError, match="without a read"):
        d.enable_step(0.0)  # nothing read yet
    assert d.steps == 0 and d.state is DriverState.INACTIVE
    d.read(0.0, 1e-3)
    assert not d.enable_step(0.0)
    with pytest.raises(DriverStateError, match="without a read"):
        d.enable_step(1e-3)  # the sample is the last tick's
    assert d.steps == 1
    d.read(1e-3, 1e-3)
    assert d.enable_step(1e-3) and d.state is DriverState.ACTIVE


def test_enable_step_after_a_failed_read_sends_no_controlword() -> None:
    cfg = load_config(None, ["driver.kind=sim_can"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)  # the drive alone, position 0x6064
    sniff = stack.hub.bus("sniffer")
    drv.open()
    drv.read(0.0, 5e-4)
    assert not drv.enable_step(0.0)
    stack.drive_bus.shutdown()  # the drive is gone: no TPDO1 answers
    with pytest.raises(DriverTimeoutError):
        drv.read(1e-3, 5e-4)
    while sniff.recv(0.0) is not None:
        pass
    with pytest.raises(DriverStateError):
        drv.enable_step(1e-3)
    assert sniff.recv(0.0) is None  # no RPDO1 from a stale statusword
