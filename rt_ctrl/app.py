"""Wiring a run from a configuration: driver, firmware, clock, loop.

This is the one place that knows both the firmware and the virtual rig; the
firmware itself never imports ``sim_plant``.
"""

from __future__ import annotations

import can

from rt_ctrl.config import Config
from rt_ctrl.drivers.base import Driver
from rt_ctrl.drivers.cia402 import LOST_COMM_ACTION_NAMES
from rt_ctrl.drivers.cia402_driver import Cia402Driver
from rt_ctrl.drivers.inprocess import InProcessDriver
from rt_ctrl.errors import DriverInitError
from rt_ctrl.firmware import Firmware
from rt_ctrl.loop import Clock, LockstepClock, RealtimeClock, RunResult, run
from rt_ctrl.sim_plant.rig import build_rig


def make_clock(cfg: Config) -> Clock:
    """The loop's clock: lockstep (simulated time) or realtime (monotonic deadlines)."""
    lp = cfg.loop
    if lp.clock == "realtime":
        return RealtimeClock(lp.rate_hz, spin_s=lp.spin_s, late_threshold_s=lp.late_threshold_s)
    return LockstepClock(lp.rate_hz)


def make_driver(cfg: Config) -> Driver:
    """The driver named by ``driver.kind``."""
    if cfg.driver.kind == "sim":
        return InProcessDriver(build_rig(cfg))
    if cfg.driver.kind == "sim_can":
        from rt_ctrl.sim_plant.can_stack import build_can_stack

        stack = build_can_stack(cfg)
        return cia402_driver(cfg, stack.controller_bus, stack.encoder_client)
    if cfg.driver.kind == "cia402":
        return cia402_driver(cfg, open_can_bus(cfg), open_encoder(cfg))
    raise ValueError(f"unknown driver kind {cfg.driver.kind!r}")  # config validation prevents this


def open_can_bus(cfg: Config) -> can.BusABC:
    """The python-can bus of ``driver.can`` (interface, channel, bitrate)."""
    c = cfg.driver.can
    extra: dict[str, object] = {}
    if c.interface in ("slcan", "rtslcan"):
        extra = {"tty_baudrate": c.tty_baudrate, "sleep_after_open": c.sleep_after_open_s}
    try:
        return can.Bus(interface=c.interface, channel=c.channel, bitrate=c.bitrate, **extra)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        hint = ""
        if c.interface in ("slcan", "rtslcan") and c.channel.startswith("/tmp/"):
            hint = " (is the virtual rig running? sim-plant serve --config <this config>)"
        raise DriverInitError(f"CAN {c.interface} {c.channel!r}: {exc}{hint}") from exc


def open_encoder(cfg: Config):
    """The serial encoder client if position comes from the encoder, else None."""
    if cfg.driver.position_source != "encoder":
        return None
    from rt_ctrl.drivers.serial_encoder import open_serial_encoder

    e = cfg.driver.encoder
    return open_serial_encoder(
        e.port, e.baudrate, cfg.encoder.counts_per_rev, e.single_turn_bits, e.multi_turn_bits
    )


def cia402_driver(cfg: Config, bus: can.BusABC, encoder=None) -> Cia402Driver:
    """The CiA 402 driver of ``cfg`` on ``bus`` (it shuts the bus down on close)."""
    d = cfg.driver
    return Cia402Driver(
        bus,
        node_id=d.node_id,
        period_s=1.0 / cfg.loop.rate_hz,
        max_torque_nm=cfg.controller.torque_limit_nm,
        master_node_id=d.master_node_id,
        heartbeat_ms=d.heartbeat_ms,
        drive_heartbeat_ms=d.drive_heartbeat_ms,
        consumer_heartbeat_ms=d.consumer_heartbeat_ms,
        rpdo_deadline_ms=d.rpdo_deadline_ms,
        lost_comm_action=LOST_COMM_ACTION_NAMES[d.lost_comm_action],
        encoder=encoder,
        sdo_timeout_s=d.sdo_timeout_s,
        step_timeout_s=d.step_timeout_s,
        fault_reset=d.fault_reset,
        rated_torque_range_nm=(d.rated_torque_min_nm, d.rated_torque_max_nm),
        poll_ms=d.supervision_poll_ms,
        allow_unsupervised=d.allow_unsupervised,
    )


def run_config(cfg: Config, driver: Driver | None = None) -> RunResult:
    """Run the closed loop described by ``cfg`` (against ``driver`` if given)."""
    fw = Firmware.from_config(cfg)
    return run(
        driver if driver is not None else make_driver(cfg),
        fw,
        make_clock(cfg),
        cfg.loop.duration_s,
        read_timeout_s=cfg.loop.read_timeout_s,
        enable_timeout_s=cfg.loop.enable_timeout_s,
    )
