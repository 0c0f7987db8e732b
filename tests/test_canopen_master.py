"""An independent CiA 402 master drives the virtual drive: the canopen package's
RemoteNode with its 402 profile (BaseNode402), over a CAN hub.

canopen brings its own threads (notifier, SYNC producer, periodic RPDO) and its
own wall-clock timeouts, so this test runs on the wall clock, with a 5 ms SYNC;
it asserts states and positions, never durations.
"""

from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.wallclock  # canopen's threads and timeouts run on the wall clock

canopen = pytest.importorskip("canopen")
from canopen.profiles.p402 import BaseNode402  # noqa: E402

from rt_ctrl.config import apply_overrides, load_config  # noqa: E402
from rt_ctrl.drivers.cia402 import State  # noqa: E402
from rt_ctrl.sim_plant.can_stack import build_can_stack  # noqa: E402
from rt_ctrl.sim_plant.virtual_drive import DEFAULT_EDS  # noqa: E402

PERIOD_S = 0.005


def _wait(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(PERIOD_S)
    return False


@pytest.fixture
def master():
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "plant.q0_rad=0.0"])
    stack = build_can_stack(cfg)
    network = canopen.Network(stack.controller_bus)
    network.NOTIFIER_CYCLE = 0.05  # its receive thread's poll: a quick teardown
    network.connect()
    node = BaseNode402(1, str(DEFAULT_EDS))
    network.add_node(node)
    try:
        yield network, node, stack
    finally:
        node.rpdo[1].stop()
        network.sync.stop()
        network.disconnect()


def test_canopen_402_master_enables_the_drive_and_moves_the_arm(master) -> None:
    network, node, stack = master
    drive = stack.drive
    node.nmt.state = "PRE-OPERATIONAL"  # NMT command 0x80
    assert drive.nmt.name == "PRE_OPERATIONAL"
    # Object dictionary over SDO: expedited and (0x1008 is 36 bytes) segmented upload.
    assert node.sdo[0x1000].raw == 0x00020192
    assert node.sdo[0x1008].raw == "rt-ctrl virtual CiA 402 torque drive"
    node.sdo[0x6060].raw = 10
    assert node.sdo[0x6061].raw == 10
    node.sdo[0x1006].raw = int(PERIOD_S * 1e6)
    node.setup_402_state_machine(read_pdos=True)  # uploads the PDO configuration over SDO
    assert [v.index for v in node.tpdo[1]] == [0x6041, 0x6064, 0x6077]
    assert [v.index for v in node.rpdo[1]] == [0x6040, 0x6071]

    node.nmt.state = "OPERATIONAL"
    assert _wait(lambda: drive.nmt.name == "OPERATIONAL")
    node.rpdo[1]["Target torque"].raw = 0
    node.rpdo[1].start(PERIOD_S)
    network.sync.start(PERIOD_S)
    node.state = "OPERATION ENABLED"  # the profile walks 2-3-4 with its own timeouts
    assert drive.state is State.OPERATION_ENABLED
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"

    q0 = stack.rig.plant.q
    node.rpdo[1]["Target torque"].raw = 800  # 0.8 Nm: above the breakaway friction
    assert _wait(lambda: stack.rig.plant.q > q0 + 0.01)
    assert node.tpdo_values[0x6077] == 800  # torque actual reported back in the TPDO
    assert node.tpdo_values[0x6064] > 0

    node.state = "SWITCH ON DISABLED"
    assert drive.state is State.SWITCH_ON_DISABLED
    assert _wait(lambda: stack.rig.applied_nm == 0.0)
