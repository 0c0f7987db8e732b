"""An actuator and a position sensor, seen by the loop as one Driver.

ros2_control's split: the torque drive (any :class:`~rt_ctrl.drivers.base.Driver`)
is the actuator, the position comes from a
:class:`~rt_ctrl.drivers.sensor.PositionSensor` beside it, so a drive without an
encoder (its own 0x6064) and an encoder without a CAN drive (an in-process rig's
torque input, a serial encoder on its own line) both fit. The loop's data flow is
unchanged: ``read`` -> ``step`` -> ``write``, with one safe stop.

Per tick, ``read(t_s)``:

1. the actuator's read starts the cycle (CAN: SYNC). An actuator with a sample
   hook (``on_sync``, :class:`~rt_ctrl.drivers.cia402_driver.Cia402Driver`) calls
   the sensor's ``request`` right after its SYNC, so the encoder samples at the
   drive's instant and both transactions run at once; for any other actuator the
   request follows its read (the in-process rig has sampled by then);
2. the sensor's ``read`` collects the position: the tick's counts; status and
   torque actual are the actuator's.

Second opinion (``position_check``): where the actuator reports a position of its
own (a CiA 402 drive's 0x6064, :class:`~rt_ctrl.drivers.sensor.SamplingDrive`), the
sensor's reading is compared with it on every tick. The offset between the two is
calibrated while the drive is brought up (it must be steady, and within the margin of
the expected offset, or the bring-up is refused: the two disagree before the first
torque); from then on a difference beyond the margin is a fault (DriverFaultError):
one of the two position sensors is wrong (stuck, reset, drifting, stepped) and the
firmware must not act on either.

Errors: the first failing device's typed error is the tick's error (a
transient one is a bad sample); a non-transient one from either puts this driver
in FAULT. ``disable`` disables the actuator (zero torque); ``close`` closes the
actuator, then the sensor; what fails there is in ``shutdown_errors``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from rt_ctrl.drivers.base import Driver, Measurement
from rt_ctrl.drivers.sensor import PositionSensor
from rt_ctrl.errors import DriverFaultError, DriverInitError


@runtime_checkable
class SyncHooked(Protocol):
    """An actuator that calls ``on_sync(t_s)`` at its sample instant, inside its read."""

    on_sync: Callable[[float], None] | None


class SensedDriver(Driver):
    """``actuator`` for torque (and status), ``sensor`` for the position."""

    def __init__(
        self,
        actuator: Driver,
        sensor: PositionSensor,
        position_check: tuple[int, int] | None = None,
    ) -> None:
        self.actuator = actuator
        self.sensor = sensor
        super().__init__()
        #: (margin, expected offset) [counts] of the second opinion, or None: not checked
        self.position_check = position_check
        self.offset_counts: int | None = None  #: sensor - actuator, calibrated at bring-up
        self._offsets: list[int] = []  # bring-up: the offsets seen
        self.max_divergence_counts = 0  #: the largest |difference| after the offset
        self._m = Measurement()
        self._request_after_read = True
        if isinstance(actuator, SyncHooked):
            if actuator.on_sync is not None:
                raise ValueError(f"{type(actuator).__name__} already triggers another sensor")
            actuator.on_sync = sensor.request
            self._request_after_read = False
        self._actuator_read = actuator.read
        self._sensor_read = sensor.read

    # on_event (set by the loop) goes to the actuator: its bring-up steps and EMCYs
    @property
    def on_event(self) -> Callable[[str, str], None] | None:
        return self.actuator.on_event

    @on_event.setter
    def on_event(self, fn: Callable[[str, str], None] | None) -> None:
        self.actuator.on_event = fn

    def _open(self) -> None:
        self.sensor.open()
        try:
            self.actuator.open()
        except BaseException:
            # a caller whose open() raised does not call close(): release the sensor here
            self.sensor.close()
            raise

    def _read(self, t_s: float, timeout_s: float) -> Measurement:
        a = self._actuator_read(t_s, timeout_s)
        if self._request_after_read:
            self.sensor.request(t_s)
        counts = self._sensor_read(t_s, timeout_s)
        if self.position_check is not None:
            self._compare(counts, a.counts)
        m = self._m
        m.counts = counts
        m.t_s = t_s
        m.status = a.status
        m.torque_nm = a.torque_nm
        return m

    def _compare(self, sensor_counts: int, drive_counts: int) -> None:
        """The sensor against the drive's own position (32-bit wrapping difference)."""
        d = (sensor_counts - drive_counts + (1 << 31)) % (1 << 32) - (1 << 31)
        off = self.offset_counts
        if off is None:  # bring-up: calibrating
            self._offsets.append(d)
            return
        e = d - off
        if e < 0:
            e = -e
        if e > self.max_divergence_counts:
            self.max_divergence_counts = e
        margin = self.position_check[0]  # type: ignore[index]
        if e > margin:
            raise DriverFaultError(
                f"the position sensors disagree: {type(self.sensor).__name__} reads "
                f"{sensor_counts}, the drive {drive_counts} ({d - off:+d} counts after the "
                f"offset {off:+d} calibrated at bring-up, margin {margin}): one of them is "
                "wrong (stuck, reset, drifting or stepped)"
            )

    def _calibrate(self) -> None:
        """At enabling: the bring-up's offsets steady, and where they are expected."""
        margin, expected = self.position_check  # type: ignore[misc]
        seen = self._offsets[-8:]
        if not seen:
            raise DriverInitError("no position of both sensors during the bring-up")
        lo, hi = min(seen), max(seen)
        if hi - lo > margin or abs(seen[-1] - expected) > margin:
            raise DriverInitError(
                f"the position sensors disagree at bring-up: {type(self.sensor).__name__} - "
                f"drive 0x6064 = {seen[-1]:+d} counts (over the last {len(seen)} samples "
                f"{lo:+d}..{hi:+d}), expected {expected:+d} +- {margin} "
                "(safety.position_offset_counts, safety.position_margin_counts): a sensor "
                "reset, moved or wrong; refusing to start"
            )
        self.offset_counts = seen[-1]

    def _write(self, torque_nm: float) -> None:
        self.actuator.write(torque_nm)

    def _enable_step(self, t_s: float) -> bool:
        if self.position_check is not None and self.offset_counts is None:
            enabled = self.actuator.enable_step(t_s)
            if enabled:
                self._calibrate()
            return enabled
        return self.actuator.enable_step(t_s)

    def _disable(self) -> None:
        a = self.actuator
        n = len(a.shutdown_errors)
        a.disable()
        self.shutdown_errors += a.shutdown_errors[n:]

    def _close(self) -> None:
        a, s = self.actuator, self.sensor
        n, ns = len(a.shutdown_errors), len(s.shutdown_errors)
        try:
            a.close()
        finally:
            s.close()
            self.shutdown_errors += a.shutdown_errors[n:] + s.shutdown_errors[ns:]

    def counters(self) -> dict[str, int]:
        """The actuator's counters and the sensor's (prefixed ``sensor_``)."""
        counters = getattr(self.actuator, "counters", None)
        out = dict(counters()) if counters is not None else {}
        out.update({f"sensor_{k}": v for k, v in self.sensor.counters().items()})
        return out


def compose(
    actuator: Driver,
    sensor: PositionSensor | None = None,
    position_check: tuple[int, int] | None = None,
) -> Driver:
    """``actuator`` with its position from ``sensor``; the actuator alone without one.

    ``position_check`` = (margin, expected offset) [counts]: compare the sensor with
    the actuator's own position every tick (an actuator that has one)."""
    if sensor is None:
        return actuator
    return SensedDriver(actuator, sensor, position_check)
