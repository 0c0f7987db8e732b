"""SIGINT, SIGTERM and SIGHUP stop a run like Ctrl-C.

In process: the stop reaches the drive (quick stop, zero torque) over the
protocol stack, and later signals are deferred. Across a process boundary:
``rt-ctrl run`` exits 130 / 143 / 129 with its summary and the whole log. The
subprocess tests wait for the run's own "drive enabled" line, never a fixed time.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from default_signals import default_signals

from rt_ctrl.app import cia402_driver
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.control.firmware import Firmware
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers.cia402 import State
from rt_ctrl.record.recorder import SEED_LAYOUT
from rt_ctrl.runtime.loop import LockstepClock, run
from rt_ctrl.runtime.stop import StopRequest, stop_signals
from rt_ctrl.sim_plant.can_stack import build_can_stack

LAYOUT = SEED_LAYOUT  # the seed's law's rows (pd_fc)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _default_dispositions():
    """Start each test from Python's defaults, whatever the runner inherited."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def test_previous_handlers_are_restored_and_later_signals_deferred():
    seen: list[int] = []

    def mine(signum, frame):
        seen.append(signum)

    old = signal.signal(signal.SIGTERM, mine)
    try:
        with stop_signals() as stop:
            os.kill(os.getpid(), signal.SIGTERM)
            assert stop.requested and stop.signum == signal.SIGTERM
            os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt: deferred
            os.kill(os.getpid(), signal.SIGHUP)  # and SIGHUP does not kill the process
            assert stop.deferred == 2 and stop.reason == "stopped by SIGTERM"
        assert signal.getsignal(signal.SIGTERM) is mine
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert seen == []
        assert stop.exit_status(0) == 143
    finally:
        signal.signal(signal.SIGTERM, old)


def test_an_exiting_process_ignores_stop_signals_after_a_signal_stop():
    with stop_signals(exiting=True) as stop:
        pass  # no signal: the handlers are restored
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with stop_signals(exiting=True) as stop:
        os.kill(os.getpid(), signal.SIGTERM)
    assert stop.signum == signal.SIGTERM
    assert all(signal.getsignal(s) is signal.SIG_IGN for s in (signal.SIGINT, signal.SIGTERM))


def test_a_signal_ignored_on_entry_stays_ignored():
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    try:
        with stop_signals() as stop:
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGHUP)
            assert not stop.requested
            assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # others handled
    finally:
        signal.signal(signal.SIGHUP, old)


def test_outside_the_main_thread_nothing_is_installed():
    box: dict[str, object] = {}

    def worker():
        with stop_signals() as stop:
            box["handler"] = signal.getsignal(signal.SIGTERM)
            stop.request("stopped by the supervisor")
        box["stop"] = stop

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert box["handler"] is before
    stop = box["stop"]
    assert isinstance(stop, StopRequest) and stop.requested and stop.exit_status(1) == 1


def test_sigterm_mid_run_quick_stops_the_drive_over_the_protocol_stack():
    cfg = apply_overrides(load_config(), ["driver.kind=sim_can", "loop.duration_s=5"])
    stack = build_can_stack(cfg)
    drv = cia402_driver(cfg, stack.controller_bus)
    torque_before: list[float] = []

    class SignalAt(LockstepClock):
        def wait(self, k):
            if k == 300:
                torque_before.append(stack.rig.applied_nm)
                os.kill(os.getpid(), signal.SIGTERM)
            if k == 301:
                os.kill(os.getpid(), signal.SIGINT)  # not reached: the loop stopped first
            return super().wait(k)

    with stop_signals() as stop:
        res = run(drv, Firmware.from_config(cfg), SignalAt(1e3), 5.0, stop=stop)
        os.kill(os.getpid(), signal.SIGINT)  # while "saving": deferred, no KeyboardInterrupt
    assert res.fault == Fault.STOPPED and res.fault_reason == "stopped by SIGTERM"
    assert res.ticks == 300 - 3 + 1 and res.log.n == res.ticks  # 3 bring-up ticks
    assert abs(torque_before[0]) > 0.05  # the arm was under torque when the signal came
    assert stack.rig.applied_nm == 0.0 and stack.rig.pending_nm == 0.0
    assert stack.drive.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED)
    assert stop.deferred == 1 and stop.exit_status(0) == 143


def _start(tmp_path: Path):
    log = tmp_path / "run.csv"
    cmd = [sys.executable, "-m", "rt_ctrl", "run", "--realtime", "--duration", "60"]
    proc = subprocess.Popen(
        [*cmd, "--json", "--log", str(log)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
    )
    line = proc.stderr.readline()  # blocks until the drive is enabled (or the process ends)
    assert "drive enabled" in line, line + proc.stderr.read()
    return proc, log


def _finish(proc: subprocess.Popen) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return proc.returncode, out, err


@pytest.mark.wallclock
@pytest.mark.parametrize(
    ("sig", "status"),
    [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)],
)
def test_each_stop_signal_gives_its_exit_status_summary_and_whole_log(tmp_path, sig, status):
    # main: SIGINT exited 1; SIGTERM and SIGHUP killed the process: no summary, no log
    proc, log = _start(tmp_path)
    proc.send_signal(sig)
    code, out, err = _finish(proc)
    assert code == status, err
    assert "Traceback" not in err
    s = json.loads(out)
    assert s["fault"] == "STOPPED" and s["fault_reason"].startswith(f"stopped by {sig.name}")
    rows = list(csv.reader(log.open()))
    assert rows[0] == list(LAYOUT.names) and len(rows) == s["ticks"] + 1 and s["ticks"] >= 1
    assert all(len(r) == len(LAYOUT.names) for r in rows)


@pytest.mark.wallclock
def test_second_ctrl_c_2ms_later_does_not_cut_the_log_short(tmp_path):
    proc, log = _start(tmp_path)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.002)  # the finding's interval; the outcome must not depend on it
    proc.send_signal(signal.SIGINT)
    code, out, err = _finish(proc)
    assert code == 130, err
    assert "Traceback" not in err
    s = json.loads(out)
    rows = list(csv.reader(log.open()))
    assert len(rows) == s["ticks"] + 1 and all(len(r) == len(LAYOUT.names) for r in rows)
