"""The whole protocol stack in one process: virtual drive and encoder behind a CAN hub.

Everything the cross-process rig does, without a process boundary or a clock:
the controller's :class:`~drivers.cia402_driver.Cia402Driver` talks to the
:class:`~sim_plant.virtual_drive.VirtualDrive` through a :class:`~drivers.can_hub.CanHub`
(the drive answers inside the SYNC's ``send``) and, for position_source
"encoder", the sensor beside it (drivers/sensor.py) to the
:class:`~sim_plant.virtual_encoder.VirtualSerialEncoder` through an in-memory
serial pair (answered inside the request's ``write``: :func:`encoder_line`).
Lockstep and deterministic: the drive's time is its SYNC count times 0x1006.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from rt_ctrl.config import Config
from rt_ctrl.config.fault_plan import FaultPlan
from rt_ctrl.drivers.can_frame import frame
from rt_ctrl.drivers.can_hub import CanHub, HubBus
from rt_ctrl.drivers.serial_link import InMemorySerial, PortProxy, SerialPort, serial_pair
from rt_ctrl.sim_plant.faults import FaultInjector, plan_of
from rt_ctrl.sim_plant.rig import VirtualRig, build_rig
from rt_ctrl.sim_plant.virtual_drive import VirtualDrive
from rt_ctrl.sim_plant.virtual_encoder import VirtualSerialEncoder


class _AnsweringPort(PortProxy):
    """The controller's end of the in-memory encoder line; the encoder answers each write."""

    def __init__(self, port: InMemorySerial, encoder: VirtualSerialEncoder) -> None:
        super().__init__(port)
        self._encoder = encoder

    def write(self, data: bytes) -> int | None:
        n = self._port.write(data)
        self._encoder.service()
        return n


@dataclass
class CanStack:
    """The parts of an in-process protocol stack, for tests and benchmarks to inspect."""

    hub: CanHub
    rig: VirtualRig
    drive: VirtualDrive
    drive_bus: HubBus
    controller_bus: HubBus
    encoder: VirtualSerialEncoder | None = None
    #: the controller's end of the encoder line, for a serial encoder client
    encoder_port: SerialPort | None = None
    injector: FaultInjector | None = None  #: the faults of ``inject`` (None: no plan)


def _injector(plan: FaultPlan, holder: list[VirtualDrive]) -> FaultInjector:
    # its send is the drive endpoint's, set once that exists
    return FaultInjector(plan, lambda arb, data: holder[0].on_frame(arb, data), lambda a, d: None)


def build_can_stack(cfg: Config, plan: FaultPlan | None = None) -> CanStack:
    """The virtual rig of ``cfg`` as a CAN drive (+ serial encoder) on a fresh hub.

    ``plan`` (default: the config's ``inject`` section) puts a
    :class:`~sim_plant.faults.FaultInjector` between the drive and the hub and
    on the encoder's end of its line; without faults the path is untouched.
    """
    hub = CanHub()
    rig = build_rig(cfg)
    holder: list[VirtualDrive] = []
    plan = plan_of(cfg) if plan is None else plan
    inj = _injector(plan, holder) if plan else None
    drive_bus = hub.attach(
        (lambda msg: holder[0].on_message(msg)) if inj is None else inj.on_message,
        "virtual-drive",
    )
    bus_send = drive_bus.send

    def send(arb: int, data: bytes) -> None:
        bus_send(frame(arb, data))

    if inj is None:
        drive = VirtualDrive(rig, send, node_id=cfg.driver.node_id)
        drive_bus.set_handler(drive.on_message)  # (no forwarding call each frame)
    else:
        inj.send = send
        drive = VirtualDrive(
            rig, inj.from_drive, node_id=cfg.driver.node_id, clock=inj.sync_time, sync_stepped=True
        )
        inj.drive = drive
    holder.append(drive)
    stack = CanStack(hub, rig, drive, drive_bus, hub.bus("controller"), injector=inj)
    if cfg.driver.position_source == "encoder":
        wrap = None if inj is None else inj.port
        position = (
            (lambda: drive.position)
            if inj is None
            else (lambda: inj.encoder_counts(drive.position))
        )
        stack.encoder, stack.encoder_port = encoder_line(cfg, position, wrap)
    return stack


def encoder_line(
    cfg: Config,
    position_counts: Callable[[], int],
    wrap_port: Callable[[InMemorySerial], SerialPort] | None = None,
) -> tuple[VirtualSerialEncoder, SerialPort]:
    """A virtual serial encoder reading ``position_counts()`` and the controller's end
    of its in-memory line (the encoder answers inside the request's write).

    ``wrap_port`` wraps the encoder's end (a fault injector's port). A serial encoder
    client on the controller's end (:func:`rt_ctrl.app.encoder_client`) is a sensor's
    link (drivers/sensor.py): beside a CAN drive or any other actuator.
    """
    e = cfg.driver.encoder
    ctrl_end, dev_end = serial_pair(timeout=0.0, names=("controller", "virtual-encoder"))
    encoder = VirtualSerialEncoder(
        dev_end if wrap_port is None else wrap_port(dev_end),
        position_counts,
        cfg.encoder.counts_per_rev,
        e.single_turn_bits,
        e.multi_turn_bits,
    )
    return encoder, _AnsweringPort(ctrl_end, encoder)
