"""The scorecard's block machine: motion, reversals and the error's extremes, block by block.

:class:`MotionBlocks` is the sequential part of :class:`rt_ctrl.analysis.metrics.
MetricsAccumulator` (its module docstring defines blocks, the anchor and reversals):
each block's verdict depends on the anchor the blocks before it left, so it is a loop
over the blocks, not array arithmetic. It is its own module so that the compiled tick
(:mod:`rt_ctrl.native`) compiles it: the recorder feeds the metrics a chunk every second
of control time, and this loop, interpreted, was most of that (a tenth of a resting
tick's time); compiled it is C arithmetic on the same floats, the same results.
"""

from __future__ import annotations


class MotionBlocks:
    """The state of the block machine; ``feed`` takes the next complete blocks.

    ``motion_counts``: a block mean this far from the anchor is motion [counts];
    ``half_s``, ``q3_s``: the start of the run's last half and last quarter [s]."""

    def __init__(self, motion_counts: float, half_s: float, q3_s: float) -> None:
        self._thr = motion_counts
        self._half = half_s
        self._q3 = q3_s
        self.anchor: float | None = None
        self.last_dir = 0
        self.ref_prev_block: float | None = None
        #: blocks in which q_ref moved, and of them those in which the arm was stuck
        self.ref_blocks = 0
        self.ref_stuck_blocks = 0
        #: the end of the last moving block [s]
        self.t_last_motion: float | None = None
        #: the arm's reversals in the last half: how many, the first's and last's time [s]
        self.rev_n = 0
        self.rev_first = float("nan")
        self.rev_last = float("nan")
        #: the extremes of the blocks' mean error [rad]: last half, third quarter, last quarter
        self.lo = [float("inf")] * 3
        self.hi = [-float("inf")] * 3

    def feed(
        self, t_end: list[float], mean_c: list[float], mean_r: list[float], mean_e: list[float]
    ) -> None:
        """Blocks in time order: each one's end time [s], mean count, mean q_ref [rad] and
        mean error [rad]."""
        thr, half, q3 = self._thr, self._half, self._q3
        lo, hi = self.lo, self.hi
        for k in range(len(t_end)):
            tk = t_end[k]
            m = mean_c[k]
            r = mean_r[k]
            prev = self.ref_prev_block
            ref_moving = prev is not None and r != prev
            self.ref_prev_block = r
            anchor = self.anchor
            if anchor is None:
                anchor = m
                self.anchor = m
            diff = m - anchor
            moving = diff > thr or -diff > thr
            if moving:
                self.anchor = m
                self.t_last_motion = tk
                direction = 1 if diff > 0.0 else -1
                if self.last_dir and direction != self.last_dir and tk >= half:
                    if not self.rev_n:
                        self.rev_first = tk
                    self.rev_last = tk
                    self.rev_n += 1
                self.last_dir = direction
            if ref_moving:
                self.ref_blocks += 1
                if not moving:
                    self.ref_stuck_blocks += 1
            if tk >= half:
                ek = mean_e[k]
                j = 1 if tk < q3 else 2
                if ek < lo[0]:
                    lo[0] = ek
                if ek > hi[0]:
                    hi[0] = ek
                if ek < lo[j]:
                    lo[j] = ek
                if ek > hi[j]:
                    hi[j] = ek
