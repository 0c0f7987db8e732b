"""Drive-side playback: a capture of a run's CAN traffic answers the cia402 driver again."""

from __future__ import annotations

import can
import numpy as np

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.drivers.can_hub import CanHub
from rt_ctrl.drivers.capture import CanCapture, CaptureBus, unpack_frames
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.sim_plant.can_stack import build_can_stack
from rt_ctrl.sim_plant.playback import CapturedFrame, CapturePlayback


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
    a, b = live.log.ticks, again.log.ticks
    for name in ("t_s", "counts", "q_rad", "qhat_rad_s", "u_c_nm", "u_fc_nm", "u_nm", "fault"):
        assert np.array_equal(a[name], b[name]), name  # samples and commands, bit for bit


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


def test_a_can_log_file_reads_back_and_plays_back_the_run(tmp_path):
    """rt-ctrl run --can-log: python-can's LogReader reads it (one SYNC per tick, the PDOs),
    and the drive side of the file brings the cia402 driver up again, sample for sample."""
    from rt_ctrl.cli import main
    from rt_ctrl.record.reader import read_record
    from rt_ctrl.sim_plant.playback import load_capture

    cap, rec_path = tmp_path / "run.log", tmp_path / "run.mcap"
    args = ["run", "--set", "driver.kind=sim_can", "--duration", "1", "--json"]
    assert main([*args, "--can-log", str(cap), "--record", str(rec_path)]) == 0
    rec = read_record(rec_path)
    bring_up = next(e for e in rec.events if e["text"].startswith("drive enabled after"))
    n_bring_up = int(bring_up["text"].split()[3])
    msgs = list(can.LogReader(str(cap)))
    syncs = [m for m in msgs if m.arbitration_id == 0x080]
    tpdo1 = [m for m in msgs if m.arbitration_id == 0x181]
    rpdo1 = [m for m in msgs if m.arbitration_id == 0x201 and not m.is_rx]
    # one SYNC a tick: the bring-up ticks (the last one's sample is control tick 0), the
    # 999 other control ticks, and the one SYNC that confirms the quick stop
    assert len(syncs) == n_bring_up + 999 + 1
    assert len(tpdo1) == len(syncs) and all(m.is_rx for m in tpdo1)
    assert len(rpdo1) >= 1000 and not any(m.is_rx for m in syncs)
    # the drive's side of the file answers the driver again
    cfg = load_config(None, ["driver.kind=sim_can", "loop.duration_s=1"])
    again, pb = _played_back(cfg, load_capture(cap))
    assert pb.first_difference is None, pb.report()
    t = again.log.ticks
    assert np.array_equal(t["raw_counts"], rec.ticks["raw_counts"])
    assert np.array_equal(t["u_nm"], rec.ticks["u_nm"])


def _swap_heartbeats_and_syncs(frames: list[CapturedFrame]) -> tuple[list[CapturedFrame], int]:
    """The capture as a wall-clock run may give it: each master heartbeat moved from before
    its tick's SYNC to after that SYNC's TPDOs (the order the two clocks fell in)."""
    out = list(frames)
    swapped = 0
    i = 0
    while i < len(out) - 1:
        f = out[i]
        if f.from_master and f.arbitration_id == 0x77F and out[i + 1].arbitration_id == 0x080:
            j = i + 2
            while j < len(out) and not out[j].from_master:
                j += 1
            out[i:j] = [*out[i + 1 : j], f]
            swapped += 1
            i = j
        i += 1
    return out, swapped


def test_a_capture_in_another_order_of_kinds_plays_back_without_a_difference():
    """The finding: at master frame 108 of a wall-clock capture the heartbeat and the SYNC
    came in another order than the live master sends them; matched per COB-ID, the
    playback does not care, and the run is the same, sample for sample."""
    cfg = load_config(None, ["driver.kind=sim_can", "loop.duration_s=1"])
    live, frames = _captured_run(cfg)
    reordered, swapped = _swap_heartbeats_and_syncs(frames)
    assert swapped >= 40 and reordered != frames
    again, pb = _played_back(cfg, reordered)
    assert pb.first_difference is None, pb.report()
    assert np.array_equal(live.log.ticks["u_nm"], again.log.ticks["u_nm"])
    assert np.array_equal(live.log.ticks["counts"], again.log.ticks["counts"])


def test_a_frame_the_capture_has_no_more_of_is_the_first_difference():
    frames = [CapturedFrame(True, 0x080, b""), CapturedFrame(False, 0x181, b"\x37\x02" + bytes(6))]
    sent: list[tuple[int, bytes]] = []
    pb = CapturePlayback(frames, lambda a, d: sent.append((a, d)))
    pb.on_frame(0x080, b"")
    assert sent == [(0x181, b"\x37\x02" + bytes(6))] and pb.finished
    pb.on_frame(0x080, b"")  # a second SYNC: the capture has none left
    pb.on_frame(0x601, b"\x40\x00\x10\x00" + bytes(4))  # an SDO it never had
    d = pb.first_difference
    assert d is not None and d.index == 1 and d.expected is None
    assert "master frame 1: capture has no more frames of 0x080" in pb.report()
    assert len(sent) == 1  # nothing answered for either


def _sdo(cs: int, index: int, sub: int, value: bytes = b"") -> bytes:
    return bytes([cs]) + index.to_bytes(2, "little") + bytes([sub]) + value.ljust(4, b"\0")


def test_sdo_requests_are_answered_by_content_and_a_repeated_read_as_before():
    """A wall-clock master reads its drive's objects on its own clock: in another order
    than the capture, and more often where it ran longer. Each request gets the capture's
    answer to that object, never another's; a request the capture answered before and
    has no more of is answered the same again (counted, not a difference); a request the
    capture never had is the first difference and is not answered."""
    read_6076, read_6007 = _sdo(0x40, 0x6076, 0), _sdo(0x40, 0x6007, 0)
    ans_6076, ans_6007 = _sdo(0x43, 0x6076, 0, b"\x10\x27"), _sdo(0x4B, 0x6007, 0, b"\x02")
    frames = [
        CapturedFrame(True, 0x601, read_6076), CapturedFrame(False, 0x581, ans_6076),
        CapturedFrame(True, 0x601, read_6007), CapturedFrame(False, 0x581, ans_6007),
    ]  # fmt: skip
    sent: list[tuple[int, bytes]] = []
    pb = CapturePlayback(frames, lambda a, d: sent.append((a, d)))
    pb.on_frame(0x601, read_6007)  # the capture's second request first
    pb.on_frame(0x601, read_6076)
    assert sent == [(0x581, ans_6007), (0x581, ans_6076)]
    assert pb.first_difference is None and pb.matched == 2 and pb.finished
    pb.on_frame(0x601, read_6076)  # once more than the capture holds
    assert sent[-1] == (0x581, ans_6076) and pb.repeated == 1
    assert pb.first_difference is None and "1 SDO request(s)" in pb.report()
    never = _sdo(0x40, 0x1000, 0)
    pb.on_frame(0x601, never)
    assert len(sent) == 3  # not answered
    d = pb.first_difference
    assert d is not None and d.index == 3 and d.expected is None and d.got.data == never
