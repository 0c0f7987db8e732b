"""Drive-side playback: a capture of a run's CAN traffic answers the cia402 driver again."""

from __future__ import annotations

import can
import numpy as np
from rt_ctrl.drivers.can_hub import CanHub
from rt_ctrl.drivers.capture import CanCapture, CaptureBus, unpack_frames
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.playback import CapturedFrame, CapturePlayback

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import load_config
from rt_ctrl.firmware import Firmware
from rt_ctrl.loop import LockstepClock, run


def _captured_run(cfg):
    """A sim_can run whose controller bus is tapped; returns (result, frames in bus order)."""
    stack = build_can_stack(cfg)
    chunks: list[bytes] = []
    bus = CaptureBus(stack.controller_bus, CanCapture(lambda v: chunks.append(bytes(v))))
    res = run(cia402_driver(cfg, bus), Firmware.from_config(cfg), LockstepClock(1e3), 1.0)
    frames = [
        CapturedFrame(not m.is_rx, m.arbitration_id, bytes(m.data))
        for c in chunks
        for m in unpack_frames(c)
    ]
    return res, frames


def _played_back(cfg, frames):
    hub = CanHub()
    holder: list[CapturePlayback] = []
    dev = hub.attach(lambda m: holder[0].on_frame(m.arbitration_id, bytes(m.data)), "playback")
    holder.append(
        CapturePlayback(
            frames,
            lambda a, d: dev.send(can.Message(arbitration_id=a, data=d, is_extended_id=False)),
        )
    )
    res = run(cia402_driver(cfg, hub.bus()), Firmware.from_config(cfg), LockstepClock(1e3), 1.0)
    return res, holder[0]


def test_playback_of_a_capture_reproduces_the_run():
    cfg = load_config(None, ["driver.kind=sim_can", "loop.duration_s=1"])
    live, frames = _captured_run(cfg)
    assert sum(1 for f in frames if f.arbitration_id == 0x80) >= 1000  # a SYNC per tick
    again, pb = _played_back(cfg, frames)
    assert pb.first_difference is None, pb.report()
    assert pb.finished or pb.master_frames >= sum(f.from_master for f in frames) - 3
    a, b = live.log.rows, again.log.rows
    assert a.shape == b.shape and np.array_equal(a, b)  # samples and commands, bit for bit


def test_playback_reports_where_the_master_differs():
    cfg = load_config(None, ["driver.kind=sim_can", "loop.duration_s=1"])
    _, frames = _captured_run(cfg)
    changed = load_config(None, ["driver.kind=sim_can", "loop.duration_s=1", "controller.kp=0.3"])
    _, pb = _played_back(changed, frames)
    d = pb.first_difference
    assert d is not None and d.expected is not None
    assert d.got.arbitration_id == d.expected.arbitration_id == 0x201  # the first RPDO torque
    assert d.got.data != d.expected.data
    assert "first difference at master frame" in pb.report()
