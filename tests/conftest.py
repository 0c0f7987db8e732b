"""Shared helpers for the tests: configs and closed-loop runs in simulated time."""

from __future__ import annotations

import os

# The suite runs the pure modules even where a compiled tick is built (rt_ctrl.native):
# compiled classes cannot be patched; tests/test_native.py runs the golden results both ways.
os.environ.setdefault("RT_CTRL_NATIVE", "0")

import pytest

from rt_ctrl.app import run_config
from rt_ctrl.config import Config, load_config
from rt_ctrl.runtime.loop import RunResult
from rt_ctrl.runtime.summary import summarize


def closed_loop(*overrides: str) -> tuple[Config, RunResult, dict]:
    """Run the default configuration with ``section.key=value`` overrides, in lockstep."""
    cfg = load_config(None, overrides)
    res = run_config(cfg)
    return cfg, res, summarize(res, cfg.encoder.counts_per_rev)


@pytest.fixture
def run_loop():
    return closed_loop


@pytest.fixture
def tree(tmp_path):
    """A fake host root for the doctor's checks (see doctor_tree.FakeTree)."""
    from doctor_tree import FakeTree

    return FakeTree(tmp_path / "root")


class DriveOnHub:
    """A virtual CiA 402 drive on an in-process CAN hub, with a plain endpoint to talk to it."""

    def __init__(self) -> None:
        import can

        from rt_ctrl.drivers.can_hub import CanHub
        from rt_ctrl.sim_plant.rig import build_rig
        from rt_ctrl.sim_plant.virtual_drive import VirtualDrive

        self.hub = CanHub()
        self.rig = build_rig(load_config())
        holder: list[VirtualDrive] = []
        dev = self.hub.attach(lambda m: holder[0].on_message(m))
        self.drive = VirtualDrive(
            self.rig,
            lambda a, d: dev.send(can.Message(arbitration_id=a, data=d, is_extended_id=False)),
        )
        holder.append(self.drive)
        self.bus = self.hub.bus()
        self._message = can.Message

    def tx(self, arb: int, data: bytes) -> None:
        self.bus.send(self._message(arbitration_id=arb, data=data, is_extended_id=False))

    def frames(self) -> list:
        out = []
        while (m := self.bus.recv(0.0)) is not None:
            out.append(m)
        return out
