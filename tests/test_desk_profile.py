"""The desk profile (configs/desk.yaml): a paced loop against the rig stepped by SYNC.

The paced clock (tests/test_driver_loop.py tests it on a fake clock) runs simulated time
on wall-clock deadlines and runs a late tick late instead of skipping it. It is right
only for an arm that moves one period per SYNC: the config refuses a real drive's
interface, and bring-up refuses a drive whose 0x2011 does not say TIME_BASE_SYNC (the
virtual drive's own object). Across processes (marked ``wallclock``): the paced run of
the shipped profile is the lockstep run of the in-process stack, tick for tick, however
the machine's scheduler treats the two processes; against a rig in wall mode it refuses
at bring-up.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tick_logs import assert_same_ticks

from rt_ctrl.app import run_config
from rt_ctrl.config import apply_overrides, load_config
from rt_ctrl.config.checks import coast_travel_rad, cross_checks
from rt_ctrl.control.safety import Fault
from rt_ctrl.drivers import cia402 as ds
from rt_ctrl.errors import ConfigError
from rt_ctrl.sim_plant.serve import spawn

ROOT = Path(__file__).resolve().parent.parent
DESK = ROOT / "configs" / "desk.yaml"


def _desk(*overrides: str):
    return load_config(str(DESK), list(overrides))


def test_the_desk_profile_is_paced_on_the_shared_bus_and_its_arm_cannot_coast() -> None:
    cfg = _desk()
    assert cfg.loop.clock == "paced"
    assert (cfg.driver.can.interface, cfg.driver.can.channel) == ("rtbus", "bus")
    # a read timeout of many periods is allowed: in simulated time a late answer only
    # delays the tick
    assert cfg.loop.read_timeout_s > 1.0 / cfg.loop.rate_hz
    # without SYNCs the arm does not move: nothing coasts while the drive's deadline runs
    assert coast_travel_rad(cfg) == 0.0
    # on the wall clock the same deadlines would let a dead controller's arm coast 9.6 rad
    with pytest.raises(ConfigError, match=r"coast_travel_max_rad: expected >= 9.55 rad"):
        apply_overrides(cfg, ["loop.clock=realtime", "loop.read_timeout_s=0.0008"])


def test_paced_against_a_real_drives_interface_is_refused_at_load() -> None:
    with pytest.raises(ConfigError) as exc:
        _desk("driver.can.interface=socketcan", "driver.can.channel=can0")
    msg = str(exc.value)
    assert "loop.clock" in msg and "socketcan" in msg and "realtime" in msg
    # the in-process rig and stack are SYNC-stepped by construction: allowed
    for kind in ("sim", "sim_can"):
        cross_checks(apply_overrides(_desk(), [f"driver.kind={kind}"]), "test")


def _stack_run(*overrides: str, wall: bool = False):
    """The desk profile over the in-process stack; ``wall``: its drive says its arm moves
    by the wall clock (0x2011 = TIME_BASE_WALL), as sim-plant serve --mode wall's does."""
    from rt_ctrl.app import cia402_driver, stack_encoder_client
    from rt_ctrl.sim_plant.can_stack import build_can_stack

    cfg = _desk("driver.kind=sim_can", "loop.duration_s=0.1", *overrides)
    stack = build_can_stack(cfg)
    stack.drive.sync_stepped = not wall
    drv = cia402_driver(cfg, stack.controller_bus, stack_encoder_client(cfg, stack))
    return run_config(cfg, drv)


def test_the_virtual_drive_says_its_time_base_in_0x2011() -> None:
    from rt_ctrl.drivers.sdo_client import SdoClient
    from rt_ctrl.drivers.sdo_codec import DT_UNSIGNED8
    from rt_ctrl.sim_plant.can_stack import build_can_stack

    stack = build_can_stack(_desk("driver.kind=sim_can"))
    sdo = SdoClient(stack.hub.bus("tool"), 1, timeout_s=0.01)
    assert sdo.read(ds.OD_TIME_BASE, 0, DT_UNSIGNED8) == ds.TIME_BASE_SYNC
    stack.drive.sync_stepped = False
    assert sdo.read(ds.OD_TIME_BASE, 0, DT_UNSIGNED8) == ds.TIME_BASE_WALL


def test_bring_up_of_a_paced_loop_refuses_a_drive_whose_arm_moves_by_the_wall_clock() -> None:
    res = _stack_run(wall=True)
    assert not res.enabled and res.fault == Fault.DRIVER
    assert "0x2011 = 2" in res.fault_reason and "--mode sync" in res.fault_reason
    ok = _stack_run()
    assert ok.enabled and ok.fault == Fault.NONE and ok.paced and ok.missed_ticks == 0


def test_the_summary_of_a_paced_run_says_how_far_it_fell_behind_not_what_it_skipped() -> None:
    from rt_ctrl.runtime.summary import format_summary

    s = _stack_run().summary
    assert s["paced"] is True and s["skipped_periods"] == 0
    late = s | {"late_ticks": 58078, "p99_late_us": 9.6e6, "max_late_us": 14558109.6}
    line = next(ln for ln in format_summary(late).splitlines() if ln.startswith("late ticks"))
    assert "paced: run late, none skipped" in line and "at most 14.6 s" in line
    assert "p99 9.6 s" in line and "skipped 0" not in line


def test_bring_up_of_a_paced_loop_refuses_a_drive_without_0x2011() -> None:
    from rt_ctrl.sim_plant import drive_objects

    real = drive_objects.DriveObjects._sdo_read

    def no_such_object(self, index: int, sub: int) -> bytes:
        if index == ds.OD_TIME_BASE:
            return real(self, 0x2FFF, 0)  # the abort a real drive gives: no such object
        return real(self, index, sub)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(drive_objects.DriveObjects, "_sdo_read", no_such_object)
        res = _stack_run()
    assert not res.enabled and res.fault == Fault.DRIVER
    assert "has no 0x2011" in res.fault_reason and "realtime" in res.fault_reason


def test_the_rig_refuses_wall_mode_with_a_paced_configuration(capsys) -> None:
    from rt_ctrl.cli.sim_plant_cli import main

    assert main(["serve", "--config", str(DESK), "--mode", "wall", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected --mode sync with a paced configuration" in err[0]


# ---------------------------------------------------------------- across processes


def _controller(info: dict, *extra: str) -> list[str]:
    return [
        sys.executable, "-m", "rt_ctrl", "run", "--config", str(DESK),
        "--set", f"driver.can.channel={info['bus']}", *extra,
    ]  # fmt: skip


@pytest.mark.wallclock
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_the_paced_desk_run_across_processes_is_the_lockstep_run(tmp_path: Path) -> None:
    """The shipped profile as the README runs it, for 3 s: exit 0, no tick skipped, no
    sample lost, and the counts and torques of the in-process stack's lockstep run, tick
    for tick, whatever the scheduler did to the two processes in between."""
    proc, info = spawn(DESK, tmp_path, "sync")
    log_x, log_i = tmp_path / "x.csv", tmp_path / "i.csv"
    try:
        out = subprocess.run(
            _controller(info, "--duration", "3", "--log", str(log_x), "--json"),
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        proc.terminate()
        proc.wait(10)
    s = json.loads(out.stdout)
    if out.returncode == 4:
        # a tick waits for its sample at most loop.read_timeout_s (0.1 s) on the wall
        # clock: a rig stalled longer than that lost one, and the run said so
        assert s["lost"] and s["bad_samples"] > 0 and not s["fault"], s
        assert s["skipped_periods"] == 0
        pytest.skip(f"this machine stalled the rig past 0.1 s ({s['bad_samples']} samples)")
    assert out.returncode == 0, out.stderr
    assert s["ticks"] == 3000 and s["skipped_periods"] == 0 and s["bad_samples"] == 0
    ref = subprocess.run(
        [sys.executable, "-m", "rt_ctrl", "run", "--config", str(DESK), "--duration", "3",
         "--set", "driver.kind=sim_can", "--set", "loop.clock=lockstep", "--log", str(log_i),
         # in lockstep the load-time check asks for the travel a wall-clock arm could make
         "--set", "safety.coast_travel_max_rad=10"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert ref.returncode == 0, ref.stderr
    assert_same_ticks(log_x, log_i, 3000)


@pytest.mark.wallclock
@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")
def test_the_desk_profile_refuses_a_rig_in_wall_mode_at_bring_up(tmp_path: Path) -> None:
    # a rig started for the realtime profile: sim-plant serve --config bus --mode wall
    proc, info = spawn(ROOT / "configs" / "bus.yaml", tmp_path, "wall")
    try:
        out = subprocess.run(
            _controller(info, "--duration", "1"),
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        proc.terminate()
        proc.wait(10)
    assert out.returncode == 3, out.stdout + out.stderr
    assert "0x2011 = 2" in out.stdout and "--mode sync" in out.stdout
