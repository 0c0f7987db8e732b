"""The CiA 402 driver over the in-process stack, for the drive-supervision tests: a closed-loop
session with a hook after every control tick, a driver enabled by hand, the objects' names.
"""

from __future__ import annotations

import can

from rt_ctrl.app import cia402_driver, stack_encoder_client
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.drivers.sdo_client import SdoClient
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import CanStack, build_can_stack

PERIOD_S = 1e-3
LIMIT_NM = 2.0  # controller.torque_limit_nm, the default


#: How the driver names the objects in its messages (drivers.cia402.object_name).
NAMES = {
    (0x6060, 0): "0x6060 (modes of operation)",
    (0x6072, 0): "0x6072 (max torque)",
    (0x6076, 0): "0x6076 (motor rated torque)",
    (0x6007, 0): "0x6007 (abort connection option code)",
    (0x1400, 5): "0x1400 sub 5 (RPDO1 communication parameter)",
    (0x1016, 1): "0x1016 sub 1 (consumer heartbeat time)",
    (0x1017, 0): "0x1017 (producer heartbeat time)",
}


def can_msg(arb: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


class Session:
    """A closed-loop run over the in-process stack with a hook after every control tick.

    ``hook(session, tick)`` runs after the controller's RPDO of each tick (outside the
    hub's delivery, so it may talk to the drive). ``tool`` is a second endpoint on the
    bus, as a second program on the lab bus would be. ``peak_nm`` is the largest
    torque the drive applied at any SYNC.
    """

    def __init__(self, *overrides: str, duration_s: float = 1.0) -> None:
        self.cfg = apply_overrides(
            load_config(), ["driver.kind=sim_can", f"loop.duration_s={duration_s}", *overrides]
        )
        self.duration_s = duration_s
        self.stack: CanStack = build_can_stack(self.cfg)
        self.tool = self.stack.hub.bus("tool")
        self.tool_sdo = SdoClient(self.tool, 1, timeout_s=0.01)
        self.tick = 0
        self.peak_nm = 0.0
        self.fault_tick: int | None = None
        self.hook = None
        bus = self.stack.controller_bus
        real_send = bus.send

        def send(msg: can.Message, timeout: float | None = None) -> None:
            real_send(msg, timeout)
            if msg.arbitration_id == 0x201 and msg.data[:2] == b"\x0f\x00":
                self.tick += 1
                if self.hook is not None:
                    self.hook(self, self.tick)

        bus.send = send  # type: ignore[method-assign]
        # the torque after every frame the drive takes in, a SYNC from anyone included (the
        # drive's receiving end, not its methods: compiled classes cannot be patched)
        rig, drive_bus = self.stack.rig, self.stack.drive_bus
        deliver = drive_bus.handler
        assert deliver is not None

        def on_frame(msg: can.Message) -> None:
            deliver(msg)
            self.peak_nm = max(self.peak_nm, abs(rig.applied_nm))

        drive_bus.set_handler(on_frame)
        self.driver = cia402_driver(self.cfg, bus, stack_encoder_client(self.cfg, self.stack))
        self.fw = Firmware.from_config(self.cfg)

    def run(self):
        self.result = run(
            self.driver, self.fw, LockstepClock(self.cfg.loop.rate_hz), self.duration_s
        )
        return self.result

    def assert_stopped(self) -> None:
        """The unsafe-finding end state: no torque, drive not enabled, arm where believed."""
        st = self.stack
        assert st.rig.applied_nm == 0.0 and st.rig.pending_nm == 0.0
        assert st.drive.state is not State.OPERATION_ENABLED
        assert abs(st.rig.plant.q - self.fw.q) < 0.01  # the arm is where the firmware thinks


def enabled_driver(*overrides: str):
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", *overrides])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    drv.open()
    for k in range(20):
        drv.read(k * PERIOD_S, 5e-4)
        if drv.enable_step(k * PERIOD_S):
            return stack, drv, k
    raise AssertionError("not enabled")
