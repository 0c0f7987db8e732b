"""Replay driver: logged encoder counts in, the firmware's commands out.

It fits the same cycle as a live drive: ``read(t)`` hands out the sample that
was logged for the tick at t, ``write`` records the command. Fed to the same
firmware with the same configuration, a replay reproduces the logged commands
bit for bit (tests/test_replay.py), which is what makes a logged run from the rig
something one can debug at a desk.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

from rt_ctrl.drivers.base import Driver, Measurement

from rt_ctrl.errors import DriverInitError, DriverTimeoutError

#: Columns a log must have to be replayed (the CSV of ``rt-ctrl run --log``).
REQUIRED_COLUMNS = ("t", "counts")


class ReplayDriver(Driver):
    """Hands out ``counts[k]`` for the tick at t = k * period_s; keeps every command written."""

    def __init__(self, counts: Sequence[int], period_s: float) -> None:
        super().__init__()
        if period_s <= 0.0:
            raise ValueError("period_s must be > 0")
        self.counts = list(counts)
        self.period_s = period_s
        self.commands: list[float] = []
        self._m = Measurement()

    @classmethod
    def from_csv(cls, path: str | Path, period_s: float | None = None) -> ReplayDriver:
        """Load a log written by ``rt-ctrl run --log``; the period defaults to the log's."""
        try:
            with open(path, encoding="utf-8", newline="") as fh:
                rows = list(csv.DictReader(fh))
        except OSError as exc:
            raise DriverInitError(
                f"{path}: cannot read replay log: {exc.strerror or exc}"
            ) from None
        if not rows or any(c not in rows[0] for c in REQUIRED_COLUMNS):
            raise DriverInitError(f"{path}: not a replay log (needs columns {REQUIRED_COLUMNS})")
        try:
            counts = [int(r["counts"]) for r in rows]
            t = [float(r["t"]) for r in rows]
        except (TypeError, ValueError) as exc:
            raise DriverInitError(f"{path}: bad value in replay log: {exc}") from None
        if period_s is None:
            if len(t) < 2 or t[1] <= t[0]:
                raise DriverInitError(f"{path}: cannot tell the period from the log's t column")
            period_s = (t[-1] - t[0]) / (len(t) - 1)
        return cls(counts, period_s)

    @property
    def duration_s(self) -> float:
        """Control time the log covers [s]."""
        return len(self.counts) * self.period_s

    def _open(self) -> None:
        self.commands.clear()

    def _read(self, t_s: float, timeout_s: float) -> Measurement:
        k = round(t_s / self.period_s)
        if not 0 <= k < len(self.counts):
            raise DriverTimeoutError(f"replay log has no sample for t = {t_s:.6f} s (tick {k})")
        m = self._m
        m.counts = self.counts[k]
        m.t_s = t_s
        return m

    def _write(self, torque_nm: float) -> None:
        self.commands.append(torque_nm)

    def _close(self) -> None:
        pass
