"""`sim-plant serve --playback CAPTURE` across processes, on captures a run of the rig wrote.

A wall-clock capture interleaves the master's heartbeats and SYNCs as its two clocks fell,
and a live master reads its drive's objects on its own clock: matched by kind and content
(COB-ID, in order within each; an SDO request by its bytes), neither stops the playback.
Marked ``wallclock``: the rig is another process.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from rt_ctrl.sim_plant.serve import spawn

ROOT = Path(__file__).resolve().parent.parent
HIL = ROOT / "configs" / "hil.yaml"
pytestmark = [
    pytest.mark.wallclock,
    pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals"),
]
HEARTBEAT, SYNC = 0x77F, 0x080  # the master's heartbeat (node 127) and the SYNC

#: lockstep across processes (tests/test_crossprocess.py): deterministic frames
LOCKSTEP = (
    "--set", "loop.clock=lockstep", "--set", "loop.read_timeout_s=1.0",
    "--set", "driver.rpdo_deadline_ms=10000", "--set", "driver.consumer_heartbeat_ms=20000",
    "--set", "safety.coast_travel_max_rad=400",
)  # fmt: skip
#: the wall clock on a shared machine: stalls counted, not faulted on
STALL_TOLERANT = (
    "--set", "loop.overrun=skip", "--set", "controller.max_bad_samples=100",
    "--set", "driver.rpdo_deadline_ms=200", "--set", "driver.consumer_heartbeat_ms=400",
    "--set", "safety.coast_travel_max_rad=10",
)  # fmt: skip


def _run(workdir: Path, mode: str, serve_args: tuple[str, ...], *ctl_args: str):
    """One rig (``mode``, ``serve_args``) and one controller run on the shared bus; returns
    (the controller's CompletedProcess, the rig's status events)."""
    workdir.mkdir()
    status = workdir / "status.jsonl"
    proc, info = spawn(HIL, workdir, mode, status_file=status, extra_args=serve_args)
    try:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "rt_ctrl",
                "run",
                "--config",
                str(HIL),
                "--set",
                "driver.can.interface=rtbus",
                "--set",
                f"driver.can.channel={info['bus']}",
                "--set",
                "loop.preflight_s=0",
                "--duration",
                "1",
                "--json",
                *ctl_args,
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        proc.terminate()
        proc.wait(10)
    events = [json.loads(ln) for ln in status.read_text().splitlines() if ln.strip()]
    return out, events


def _playback_event(events: list[dict]) -> dict:
    (pb,) = [e for e in events if e.get("event") == "playback"]
    return pb


def _heartbeats_after_their_sync(src: Path, dst: Path) -> int:
    """``src`` with every master heartbeat that came just before a SYNC moved behind that
    SYNC and the drive's answers to it (the other order a wall clock gives); the count."""
    msgs = list(can.LogReader(str(src)))
    out: list[can.Message] = []
    moved, i = 0, 0
    while i < len(msgs):
        m = msgs[i]
        nxt = msgs[i + 1] if i + 1 < len(msgs) else None
        master_hb = m.arbitration_id == HEARTBEAT and not m.is_rx
        if master_hb and nxt is not None and nxt.arbitration_id == SYNC and not nxt.is_rx:
            j = i + 2
            while j < len(msgs) and msgs[j].is_rx:
                j += 1
            out += [*msgs[i + 1 : j], m]
            moved += 1
            i = j
            continue
        out.append(m)
        i += 1
    with can.Logger(str(dst)) as writer:
        for m in out:
            writer.on_message_received(m)
    return moved


def test_a_capture_with_heartbeats_in_the_other_order_plays_back_bit_for_bit(tmp_path) -> None:
    """A deterministic capture (lockstep, the rig advancing a period per SYNC) with every
    master heartbeat moved behind its tick's SYNC: `sim-plant serve --playback` answers the
    controller to the end without a difference, and the run is the captured one, sample for
    sample and command for command."""
    cap, log_a, log_b = tmp_path / "cap.log", tmp_path / "a.csv", tmp_path / "b.csv"
    out, _ = _run(
        tmp_path / "live", "sync", (), *LOCKSTEP, "--can-log", str(cap), "--log", str(log_a)
    )
    if out.returncode == 4:  # a rig stalled past the 1 s read timeout (tests/test_crossprocess.py)
        pytest.skip("this machine stalled the rig past the read timeout")
    assert out.returncode == 0, out.stderr
    reordered = tmp_path / "reordered.log"
    assert _heartbeats_after_their_sync(cap, reordered) >= 5
    out, events = _run(
        tmp_path / "again", "wall", ("--playback", str(reordered)), *LOCKSTEP, "--log", str(log_b)
    )
    assert out.returncode == 0, out.stderr
    pb = _playback_event(events)
    assert pb["first_difference"] is None, pb["report"]
    assert pb["matched"] == pb["master_frames"] > 1000
    a = np.genfromtxt(log_a, delimiter=",", names=True)
    b = np.genfromtxt(log_b, delimiter=",", names=True)
    assert len(a) == len(b) == 1000
    for name in ("counts", "u_nm"):
        np.testing.assert_array_equal(a[name], b[name])


def test_a_wall_clock_capture_plays_back_and_says_where_the_master_first_differs(
    tmp_path,
) -> None:
    """A wall-clock capture (realtime controller, the arm on the rig's clock): played back,
    it brings the drive up again (every NMT and SDO frame of the bring-up matches) and
    answers the ticks the capture has; where the second run's commands first differ (the
    wall clock's timing moves the arm) the rig's report names the master frame, never an
    order of kinds."""
    cap = tmp_path / "wall.log"
    out, _ = _run(tmp_path / "live", "wall", (), *STALL_TOLERANT, "--can-log", str(cap))
    if out.returncode == 1:  # a stall past the tolerances (200 ms) faulted the captured run
        pytest.skip("this machine stalled the captured run into a fault")
    assert out.returncode in (0, 4), out.stderr
    out, events = _run(tmp_path / "again", "wall", ("--playback", str(cap)), *STALL_TOLERANT)
    # 0 or 4 (lost samples, said so); 1 for a stall past the tolerances, or for the
    # capture's own quick stop: a second run that needs more SYNCs than the captured one
    # (its bring-up or its skipped periods fell otherwise) reaches the SYNCs the drive
    # answered with QUICK_STOP_ACTIVE. Never the drive's silence to a request (the
    # supervision's reads unanswered: "did not answer")
    assert out.returncode in (0, 1, 4), out.stderr
    s = json.loads(out.stdout)
    assert "did not answer" not in out.stderr, out.stderr
    if s["fault"] == "DRIVER":
        assert "drive left OPERATION ENABLED: QUICK_STOP_ACTIVE" in out.stderr, out.stderr
    else:
        assert s["fault"] in (None, "BAD_SAMPLES", "OVERRUN"), out.stderr
    assert s["ticks"] == 1000 or s["fault"] is not None
    pb = _playback_event(events)
    print(pb["report"])
    assert pb["master_frames"] > 1000 and pb["matched"] > 0
    diff = pb["first_difference"]
    if diff is None:
        return
    assert f"first difference at {diff}" in pb["report"]
    m = re.fullmatch(
        r"master frame (\d+): capture has (.+), got 0x([0-9A-F]{3}) \[[0-9a-f]*\]", diff
    )
    assert m is not None, diff
    got = int(m.group(3), 16)
    # the bring-up's NMT and SDO frames matched; a cyclic frame's payload (a torque) differs,
    # or the second run sent more of a cyclic kind (SYNC, heartbeat, RPDO) than the capture has
    assert got != 0x000 and not 0x600 <= got < 0x680, diff
    assert 0x200 <= got < 0x580 or got in (SYNC, HEARTBEAT), diff
    if m.group(2).startswith("0x"):
        assert m.group(2).startswith(f"0x{got:03X} ")  # matched by COB-ID
    else:
        assert m.group(2) == f"no more frames of 0x{got:03X}"
