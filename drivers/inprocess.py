"""In-process driver onto a virtual device object (the virtual rig of ``sim_plant``).

The device is anything with the :class:`SyncDevice` shape; this module does not
import ``sim_plant``, so the dependency runs one way (sim_plant -> drivers).
"""

from __future__ import annotations

from typing import Protocol

from rt_ctrl.drivers.base import Driver, Measurement, mypyc_attr


class SyncDevice(Protocol):
    """A device driven like a CiA 402 drive in cyclic synchronous mode."""

    def sync(self, t_s: float) -> int:
        """Advance to t_s [s], apply the command queued before, return raw counts sampled at t_s."""

    def command(self, torque_nm: float) -> None:
        """Queue a torque command [Nm] to take effect at the next sync."""


@mypyc_attr(allow_interpreted_subclasses=True)  # tests extend it
class InProcessDriver(Driver):
    """Calls the device directly: no wire, no latency, deterministic."""

    def __init__(self, device: SyncDevice) -> None:
        super().__init__()
        self.device = device
        self._m = Measurement()

    def _open(self) -> None:
        pass

    def _read(self, t_s: float, timeout_s: float) -> Measurement:
        m = self._m
        m.counts = self.device.sync(t_s)
        m.t_s = t_s
        return m

    def _write(self, torque_nm: float) -> None:
        self.device.command(torque_nm)

    def _close(self) -> None:
        pass
