"""Across processes: `rt-ctrl run --config configs/hil.yaml` against `sim-plant serve`.

On the wall clock on purpose (marked ``wallclock``, run apart): the controller paces
at 1 kHz in real time, the rig is another process reached over SLCAN on a pty or
over the shared bus. A loaded machine stalls either process now and then, so the
tests assert what the design guarantees whatever the scheduler does: a run ends
clean, or says what it lost, or stops on a fault it names, and its record replays
bit for bit; when the controller stops talking (killed, or stalled past the drive's
deadline), the drive's own timer takes the torque off at the configured deadline,
on the drive's clock, however late the rig's process got to notice.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tick_logs import assert_same_ticks

from rt_ctrl.config import load_config
from rt_ctrl.sim_plant.serve import spawn

ROOT = Path(__file__).resolve().parent.parent
HIL = ROOT / "configs" / "hil.yaml"
pytestmark = [
    pytest.mark.wallclock,
    pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals"),
]


def _wait_for(pred, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _events(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _serve(tmp_path: Path, mode: str):
    status = tmp_path / "status.jsonl"
    proc, info = spawn(HIL, tmp_path, mode, status_file=status)
    try:
        yield info, status
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.fixture
def rig(tmp_path: Path):
    """The rig on the wall clock: a realtime controller that skips a tick (a loaded
    machine) then sees the arm move for the time that really passed."""
    yield from _serve(tmp_path, "wall")


@pytest.fixture
def rig_sync(tmp_path: Path):
    """The rig advancing one period per SYNC: deterministic, for a lockstep controller."""
    yield from _serve(tmp_path, "sync")


def _controller(info: dict, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "rt_ctrl",
        "run",
        "--config",
        str(HIL),
        "--set",
        f"driver.can.channel={info['can_link']}",
        # the desk profile's preflight refuses a loaded machine at the start (by design,
        # tests/test_preflight.py); these tests are about what happens across processes
        "--set",
        "loop.preflight_s=0",
        *extra,
    ]


#: This machine is shared: its scheduler stalls a process for 10-40 ms now and then
#: (cyclictest, docs/lab.md). The closed-loop test checks the loop across processes,
#: not how the safety layer reacts to such a stall (tests/test_overrun.py,
#: tests/test_drive_supervision.py do): it counts stalls instead of faulting on them.
STALL_TOLERANT = (
    "--set", "loop.overrun=skip", "--set", "controller.max_bad_samples=100",
    "--set", "driver.rpdo_deadline_ms=200", "--set", "driver.consumer_heartbeat_ms=400",
    # the arm's travel until the drive's own stop grows with the deadline: allowed here
    "--set", "safety.coast_travel_max_rad=10",
)  # fmt: skip


@pytest.mark.parametrize("link", ["can_link", "bus"])
def test_closed_loop_at_1khz_reaches_the_set_point(rig, tmp_path: Path, link: str) -> None:
    info, status = rig
    record = tmp_path / "hil.mcap"
    bus = ("--set", "driver.can.interface=rtbus") if link == "bus" else ()
    out = subprocess.run(
        [
            *_controller(info, "--duration", "3", "--json", "--record", str(record)),
            *STALL_TOLERANT,
            *bus,
            "--set",
            f"driver.can.channel={info[link]}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    # 0: clean; 4: it completed but lost ticks or samples and says so; 1: a stall past
    # the tolerances above (200 ms) faulted it, and it names why
    assert out.returncode in (0, 1, 4), out.stderr
    s = json.loads(out.stdout)
    assert (out.returncode == 4) == (s["lost"] and not s["fault"])
    # the wall-clock record of a run across processes replays bit for bit, whatever it lost
    from rt_ctrl.app.replay import replay
    from rt_ctrl.record.reader import read_record

    rec = read_record(record)
    assert rec.complete and len(rec.ticks) == s["ticks"]
    assert replay(rec).first_difference is None
    ev = _events(status)
    assert any(e.get("new") == "OPERATION_ENABLED" for e in ev)
    if out.returncode == 1:
        assert s["fault"] in ("BAD_SAMPLES", "OVERRUN", "DRIVER"), s
        return
    assert s["ticks"] == 3000
    if out.returncode == 0:
        # from 0.5 rad to within 0.01 rad of q_ref = 0 in 3 s (lockstep: 0.002 rad)
        assert abs(s["final_error_rad"]) < 0.01
    print(
        f"final error {s['final_error_rad']:+.4f} rad, late {s['late_ticks']} "
        f"missed {s['missed_ticks']} worst {s['max_late_us']:.0f} us "
        f"bad samples {s['bad_samples']}"
    )


def test_killing_the_controller_drops_torque_in_time(rig) -> None:
    info, status = rig
    # the controller rides out stalls (it must live until the kill); the drive keeps
    # configs/hil.yaml's deadlines, so a stall past them is a loss it reacts to as well
    tolerant = ("--set", "loop.overrun=skip", "--set", "controller.max_bad_samples=1000")
    proc = subprocess.Popen(
        _controller(info, "--duration", "60", *tolerant),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        _wait_for(
            lambda: any(e.get("new") == "OPERATION_ENABLED" for e in _events(status)),
            30,
            "the drive to be enabled",
        )
        time.sleep(0.5)  # let it run closed loop with torque applied
        proc.kill()
        proc.wait(10)
        lost = _wait_for(
            lambda: [e for e in _events(status) if e["event"] == "comm_lost"], 5, "the reaction"
        )
    finally:
        if proc.poll() is None:
            proc.kill()
    # the first loss the drive saw: the kill, or a stall of the controller before it
    first = lost[0]
    d = load_config(HIL).driver
    waited = first["t_detect_s"] - first["t_last_s"]
    print(
        f"reaction: {first['reason']}, torque off "
        f"{(first['t_react_s'] - first['t_last_s']) * 1e3:.2f}"
        f" ms after the last RPDO (drive's clock), noticed after {waited * 1e3:.2f} ms"
    )
    assert first["state_before"] == "OPERATION_ENABLED"
    assert first["torque_nm"] == 0.0
    assert first["state_after"] in ("FAULT_REACTION_ACTIVE", "FAULT")
    # the RPDO deadline is the shorter: it fires first, at exactly its time on the drive's
    # clock; the rig noticing it later (a stalled process) does not move that instant
    assert d.rpdo_deadline_ms < d.consumer_heartbeat_ms and first["reason"] == "rpdo"
    assert first["t_react_s"] - first["t_last_s"] == pytest.approx(d.rpdo_deadline_ms * 1e-3)
    assert waited >= d.rpdo_deadline_ms * 1e-3


def test_lockstep_across_processes_equals_the_in_process_stack(rig_sync, tmp_path: Path) -> None:
    """With the loop in lockstep and the rig advancing one period per SYNC, the run
    across processes is deterministic: the same torque commands, bit for bit, as the
    in-process protocol stack (driver.kind=sim_can) on the same configuration."""
    info, _ = rig_sync
    log_x, log_i = tmp_path / "x.csv", tmp_path / "i.csv"
    lockstep = [
        "--duration",
        "2",
        "--set",
        "loop.clock=lockstep",
        "--set",
        "loop.read_timeout_s=1.0",
        # the drive's deadlines run on the wall clock, a lockstep controller does not: a
        # stalled process must not look like a dead controller to it
        "--set",
        "driver.rpdo_deadline_ms=10000",
        "--set",
        "driver.consumer_heartbeat_ms=20000",
        # deadlines that long let a dead controller's arm coast far: accepted knowingly
        # (the arm is the virtual one), as the load-time check asks
        "--set",
        "safety.coast_travel_max_rad=1000",
    ]
    out = subprocess.run(
        _controller(info, "--log", str(log_x), "--json", *lockstep),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if out.returncode == 4:
        # a tick waits at most the read timeout (1 s, the most a config allows) for its
        # sample, on the wall clock: a rig stalled longer by the machine lost one, and the
        # run says so; determinism is promised for a run that lost nothing
        s = json.loads(out.stdout)
        assert s["lost"] and s["bad_samples"] > 0 and not s["fault"], s
        pytest.skip(f"this machine stalled the rig past the read timeout ({s['bad_samples']})")
    assert out.returncode == 0, out.stderr
    in_process = [sys.executable, "-m", "rt_ctrl", "run", "--config", str(HIL)]
    out = subprocess.run(
        [*in_process, "--set", "driver.kind=sim_can", "--log", str(log_i), *lockstep],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert_same_ticks(log_x, log_i, 2000)


def test_a_python_can_reader_on_the_shared_bus_sees_one_sync_per_tick(tmp_path: Path) -> None:
    """A python-can program joined to the shared bus during a run
    (here a reader thread, as `python -m can.logger -i rtbus -c bus` joins) gets every
    SYNC the controller sent, one per tick, in order, as many as the rig's drive got: the
    rig keeps a backlog for a reader that falls behind (8192 frames, more than this run's
    traffic), so a loaded machine makes it late, never short."""
    import itertools
    import threading

    import can

    status = tmp_path / "status.jsonl"
    proc, info = spawn(HIL, tmp_path, "wall", status_file=status)
    reader = can.Bus(interface="rtbus", channel=info["bus"])
    syncs: list[bytes] = []
    stop = threading.Event()

    def read() -> None:
        quiet = 0.0
        while quiet < 2.0:  # after the run: until the bus has been quiet for 2 s
            m = reader.recv(0.1)
            if m is None:
                quiet += 0.1 if stop.is_set() else 0.0
            elif m.arbitration_id == 0x080:
                syncs.append(bytes(m.data))

    t = threading.Thread(target=read)
    t.start()
    try:
        out = subprocess.run(
            [
                *_controller(info, "--duration", "1", "--json"),
                *STALL_TOLERANT,
                "--set",
                "driver.can.interface=rtbus",
                "--set",
                f"driver.can.channel={info['bus']}",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        stop.set()
        t.join(60)
        reader.shutdown()
        proc.terminate()
        proc.wait(10)
    assert out.returncode in (0, 1, 4), out.stderr
    s = json.loads(out.stdout)
    (exit_event,) = [e for e in _events(status) if e["event"] == "exit"]
    # the bring-up's SYNCs, one per control tick, the one that confirms the quick stop
    assert len(syncs) == exit_event["syncs"] > s["ticks"], (len(syncs), exit_event, s["ticks"])
    counters = [d[0] for d in syncs]
    assert all(b == a + 1 or b == 1 for a, b in itertools.pairwise(counters)), "a SYNC missing"
