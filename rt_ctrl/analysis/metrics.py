"""The scorecard's metrics of a run, from its ticks: one pure function and its streaming form.

A run is judged from what its record holds per tick (``t_s``, ``counts``, ``q_rad``,
``q_ref_rad``, ``u_nm``), never from the plant's state, so that a run on the lab's
arm is judged like one on the virtual arm. The error is ``e = q_ref - q`` [rad].

Motion is read from the counts in **blocks** of ``block_s`` (10 ms): the mean count
of a block against an *anchor*, the mean where the arm last moved. A block whose mean
is more than ``motion_counts`` from the anchor is motion (its direction the sign of
the difference) and becomes the anchor; any other block is *stuck*. Averaging over a
block makes this robust to encoder noise of a count or so (the mean of 10 samples of
0.5-count noise varies by 0.16 counts), and the anchor catches a slow creep as it
adds up. A **reversal** is a moving block whose direction is opposite to the last
moving block's.

Metrics (:meth:`MetricsAccumulator.result`; the run summary's keys, README):

======================  ============================================================
tracking_rms_rad        sqrt of the mean of e^2 over every tick [rad]
peak_torque_nm          max |u| over every tick [Nm]
energy_nm2s             the integral of u^2 over the run [Nm^2 s] (sum of u^2 times the period)
stick_fraction          of the blocks in which q_ref moved, the share in which the arm was
                        stuck [-]; null if q_ref never moved
reversal_spike_rad      max |e| within ``reversal_window_s`` after a reversal of q_ref's
                        direction (a tracking task's quadrant glitch) [rad]; null if q_ref
                        never reversed
hunting                 true when the arm keeps stick-slipping about a fixed set-point: q_ref
                        fixed over the last half of the run, at least two reversals of the
                        arm in it, and the error's peak-to-peak over the last quarter at
                        least ``hunting_min_counts`` and at least half that of the third
                        quarter (not dying out); null when q_ref moves in the last half
hunting_ptp_rad         peak-to-peak of the 10 ms means of e over the last half [rad]
hunting_period_s        the cycle's period: twice the mean time between the reversals of
                        the last half [s]; null unless hunting
ref_last_change_s       the time of the last tick at which q_ref changed [s]; null if never
t_last_motion_s         the end of the last moving block [s]; null if the arm never moved
======================  ============================================================

The halves and quarters are of the run's planned ``duration_s`` (known before it
starts, so the metrics stream): a run stopped before its half has no last half and
says null. :func:`run_metrics` is the same computation on a whole run at once; the
recorder feeds the same accumulator chunk by chunk (the sums then group differently,
so the two agree to rounding, 1e-15 relative, and each is deterministic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rt_ctrl.analysis.motion_blocks import MotionBlocks

#: the fields of a run's ticks the metrics read
FIELDS = ("t_s", "counts", "q_rad", "q_ref_rad", "u_nm")


@dataclass(frozen=True)
class MetricsSpec:
    """How a run is judged: its encoder, period and planned duration, and the thresholds."""

    counts_per_rev: int
    period_s: float
    duration_s: float
    #: the length of a motion block [s]
    block_s: float = 0.01
    #: a block mean this far from the anchor is motion [counts]
    motion_counts: float = 1.0
    #: the window after a reversal of q_ref in which its spike is taken [s]
    reversal_window_s: float = 0.25
    #: the smallest peak-to-peak over the last quarter that is hunting [counts]
    hunting_min_counts: float = 2.0

    @property
    def block_rows(self) -> int:
        return max(1, round(self.block_s / self.period_s))


class MetricsAccumulator:
    """The metrics of :mod:`this module <rt_ctrl.analysis.metrics>`, fed chunk by chunk.

    ``update(rows)`` takes any mapping of equal-length arrays with :data:`FIELDS` (a
    record's structured array, a chunk of it, a dict), in time order; it runs at a
    chunk's pace, never per tick. :meth:`result` may be called at any time.
    """

    def __init__(self, spec: MetricsSpec) -> None:
        self.spec = spec
        self._half = 0.5 * spec.duration_s
        self._q3 = 0.75 * spec.duration_s
        self._n = 0
        self._sum_e2 = 0.0
        self._sum_u2 = 0.0
        self._peak_u = 0.0
        self._t_end = -math.inf
        # the rows of an unfinished block, carried to the next update
        self._carry: dict[str, np.ndarray] = {}
        # the block machine (motion, reversals, the error extremes of the block means)
        self._bm = MotionBlocks(spec.motion_counts, self._half, self._q3)
        # q_ref per tick: its last value and direction, and where it changed or reversed
        self._ref_last: float | None = None
        self._ref_dir = 0.0
        self._t_ref_change: float | None = None
        self._ref_moved_in_half = False
        self._t_ref_rev = -math.inf
        self._ref_reversed = False
        self._spike = 0.0

    # ------------------------------------------------------------------ feeding

    def update(self, rows: Any) -> None:
        """Take the next rows (time order, after those already taken)."""
        t = np.asarray(rows["t_s"], dtype=float)
        if not len(t):
            return
        q = np.asarray(rows["q_rad"], dtype=float)
        q_ref = np.asarray(rows["q_ref_rad"], dtype=float)
        u = np.asarray(rows["u_nm"], dtype=float)
        counts = np.asarray(rows["counts"], dtype=float)
        e = q_ref - q
        self._n += len(t)
        self._sum_e2 += float(np.dot(e, e))
        self._sum_u2 += float(np.dot(u, u))
        self._peak_u = max(self._peak_u, float(np.max(np.abs(u))))
        self._t_end = float(t[-1])
        self._reference(t, q_ref, e)
        self._blocks(t, counts, q_ref, e)

    def _reference(self, t: np.ndarray, q_ref: np.ndarray, e: np.ndarray) -> None:
        """Where q_ref changed and reversed, and the error's spike after each reversal."""
        prev = q_ref[0] if self._ref_last is None else self._ref_last
        d = np.diff(q_ref, prepend=prev)
        moved = np.nonzero(d)[0]
        if len(moved):
            self._t_ref_change = float(t[moved[-1]])
            if t[moved[-1]] >= self._half:
                self._ref_moved_in_half = True
        s = np.sign(d)
        nz = s != 0.0
        # the direction q_ref last had, before each row: carried across rows with s = 0
        idx = np.where(nz, np.arange(len(s)), -1)
        last = np.maximum.accumulate(idx)
        held = np.where(last >= 0, s[np.maximum(last, 0)], self._ref_dir)
        before = np.concatenate(([self._ref_dir], held[:-1]))
        rev = nz & (before != 0.0) & (s != before)
        t_rev = np.where(rev, t, -np.inf)
        t_since = np.maximum(np.maximum.accumulate(t_rev), self._t_ref_rev)
        inside = t - t_since <= self.spec.reversal_window_s
        if inside.any():
            self._spike = max(self._spike, float(np.max(np.abs(e[inside]))))
        if rev.any():
            self._ref_reversed = True
        self._t_ref_rev = float(t_since[-1])
        self._ref_dir = float(held[-1])
        self._ref_last = float(q_ref[-1])

    def _blocks(self, t: np.ndarray, counts: np.ndarray, q_ref: np.ndarray, e: np.ndarray) -> None:
        """The motion blocks: stuck or moving, reversals, the error's extremes by quarter."""
        parts = {"t": t, "c": counts, "r": q_ref, "e": e}
        if self._carry:
            parts = {k: np.concatenate((self._carry[k], v)) for k, v in parts.items()}
        b = self.spec.block_rows
        n_full = len(parts["t"]) // b * b
        self._carry = {k: v[n_full:].copy() for k, v in parts.items()}
        if not n_full:
            return
        t_end = parts["t"][b - 1 : n_full : b]
        mean_c = parts["c"][:n_full].reshape(-1, b).mean(axis=1)
        mean_r = parts["r"][:n_full].reshape(-1, b).mean(axis=1)
        mean_e = parts["e"][:n_full].reshape(-1, b).mean(axis=1)
        # float lists: the same values as float(x[k]), for the compiled loop
        self._bm.feed(t_end.tolist(), mean_c.tolist(), mean_r.tolist(), mean_e.tolist())

    # ------------------------------------------------------------------ the verdict

    def _ptp(self, i: int) -> float | None:
        hi, lo = self._bm.hi[i], self._bm.lo[i]
        return hi - lo if hi >= lo else None

    def result(self) -> dict[str, Any]:
        """The metrics so far (see the module docstring for the keys)."""
        s = self.spec
        rad_per_count = 2.0 * math.pi / s.counts_per_rev
        n = self._n
        ptp_half, ptp_q3, ptp_q4 = self._ptp(0), self._ptp(1), self._ptp(2)
        bm = self._bm
        fixed = not self._ref_moved_in_half
        hunting: bool | None
        if not fixed or ptp_half is None:
            hunting = None
        else:
            q4 = ptp_q4 or 0.0
            hunting = bool(
                bm.rev_n >= 2
                and q4 >= s.hunting_min_counts * rad_per_count
                and q4 >= 0.5 * (ptp_q3 or 0.0)
            )
        period = (
            2.0 * (bm.rev_last - bm.rev_first) / (bm.rev_n - 1)
            if hunting and bm.rev_n >= 2
            else None
        )
        return {
            "tracking_rms_rad": math.sqrt(self._sum_e2 / n) if n else None,
            "peak_torque_nm": self._peak_u if n else None,
            "energy_nm2s": self._sum_u2 * s.period_s if n else None,
            "stick_fraction": bm.ref_stuck_blocks / bm.ref_blocks if bm.ref_blocks else None,
            "reversal_spike_rad": self._spike if self._ref_reversed else None,
            "hunting": hunting,
            "hunting_ptp_rad": ptp_half,
            "hunting_period_s": period,
            "ref_last_change_s": self._t_ref_change,
            "t_last_motion_s": bm.t_last_motion,
        }

    def at_rest_since(self, t_s: float) -> bool:
        """Whether no block from ``t_s`` on was motion (the arm rests since then)."""
        t = self._bm.t_last_motion
        return t is None or t < t_s


def run_metrics(ticks: Any, spec: MetricsSpec) -> dict[str, Any]:
    """The metrics of a whole run's ticks at once (the same as the streaming form)."""
    acc = MetricsAccumulator(spec)
    acc.update(ticks)
    return acc.result()
