"""The summary of a run: errors in rad and counts, settling, timing, fault.

Keys of :func:`summarize` (also the ``--json`` output of ``rt-ctrl run``):

==========================  ==============================================================
ticks                       control ticks run
duration_s                  simulated (or wall-paced) control time covered [s]
final_error_rad / _counts   q_ref - q at the last tick
peak_error_rad / _counts    max |q_ref - q| over the run
settle_band_counts          the band used for settling [counts]
settling_time_s             first time from which |q_ref - q| stays in the band to the end
                            (at least 0.5 s of it); null if not settled
final_ptp_counts            peak-to-peak counts over the last 0.5 s (0 at rest, > 0 hunting)
late_ticks / missed_ticks   realtime: ticks later than the threshold / skipped (0 in lockstep)
max_late_us / p99_late_us   realtime: worst and 99th-percentile lateness of a tick [us]
bad_samples                 missing or malformed samples tolerated by the safety layer
fault / fault_reason        the latched fault's name and why, or null
wall_s / realtime_factor    wall time of the run [s] and simulated seconds per wall second
==========================  ==============================================================
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from rt_ctrl.firmware import Fault
from rt_ctrl.loop import RunResult

#: how long the error must stay in the band at the end of a run to count as settled [s]
SETTLE_HOLD_S = 0.5


def summarize(
    result: RunResult, counts_per_rev: int, settle_band_counts: float = 3.0
) -> dict[str, Any]:
    """The summary dictionary of a run (see the module docstring for the keys)."""
    rows = result.log.rows
    rad_per_count = 2.0 * math.pi / counts_per_rev
    out: dict[str, Any] = {"ticks": int(result.ticks)}
    if len(rows):
        t = rows[:, 0]
        err = rows[:, 4] - rows[:, 2]
        counts = rows[:, 1]
        band = settle_band_counts * rad_per_count
        outside = np.nonzero(np.abs(err) > band + 1e-12)[0]
        if len(outside) == 0:
            settling: float | None = float(t[0])
        elif outside[-1] + 1 < len(t):
            settling = float(t[outside[-1] + 1])
        else:
            settling = None
        if settling is not None and t[-1] + result.period_s - settling < SETTLE_HOLD_S:
            settling = None  # inside the band only for the last instant: not settled
        tail = counts[t >= t[-1] - 0.5]
        out.update(
            duration_s=float(t[-1] + result.period_s),
            final_error_rad=float(err[-1]),
            final_error_counts=float(err[-1] / rad_per_count),
            peak_error_rad=float(np.max(np.abs(err))),
            peak_error_counts=float(np.max(np.abs(err)) / rad_per_count),
            settle_band_counts=float(settle_band_counts),
            settling_time_s=settling,
            final_ptp_counts=int(tail.max() - tail.min()),
        )
    out.update(
        late_ticks=int(result.late_ticks),
        missed_ticks=int(result.missed_ticks),
        max_late_us=float(result.max_late_s * 1e6),
        p99_late_us=float(result.p99_late_s * 1e6),
        bad_samples=int(result.bad_samples),
        fault=None if result.fault == Fault.NONE else result.fault.name,
        fault_reason=result.fault_reason or None,
        wall_s=float(result.wall_s),
        realtime_factor=float(result.ticks * result.period_s / result.wall_s)
        if result.wall_s
        else None,
    )
    return out


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable lines for a summary dictionary."""
    lines = [f"ticks            {s['ticks']}  ({s.get('duration_s', 0.0):.3f} s)"]
    if "final_error_rad" in s:
        lines += [
            f"final error      {s['final_error_rad']:+.6f} rad"
            f"  ({s['final_error_counts']:+.0f} counts)",
            f"peak error       {s['peak_error_rad']:.6f} rad"
            f"  ({s['peak_error_counts']:.0f} counts)",
            "settling time    "
            + (
                f"{s['settling_time_s']:.3f} s  (into +-{s['settle_band_counts']:g} counts)"
                if s["settling_time_s"] is not None
                else f"not settled into +-{s['settle_band_counts']:g} counts"
            ),
            f"last 0.5 s       {s['final_ptp_counts']} counts peak-to-peak"
            + ("  (at rest)" if s["final_ptp_counts"] == 0 else "  (still moving)"),
        ]
    lines.append(
        f"late ticks       {s['late_ticks']}"
        f"  (missed {s['missed_ticks']}, p99 {s['p99_late_us']:.0f} us,"
        f" worst {s['max_late_us']:.0f} us)"
    )
    if s["bad_samples"]:
        lines.append(f"bad samples      {s['bad_samples']}")
    rf = s.get("realtime_factor")
    lines.append(
        f"wall time        {s['wall_s']:.3f} s" + (f"  ({rf:.0f}x real time)" if rf else "")
    )
    lines.append(
        "fault            " + (f"{s['fault']}: {s['fault_reason']}" if s["fault"] else "none")
    )
    return "\n".join(lines)


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float (also numpy's) replaced by None, recursively."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    return obj


def to_json(obj: Any) -> str:
    """Strict JSON of ``obj`` (RFC 8259: null for NaN and infinities), keys sorted, one line."""
    return json.dumps(finite_or_none(obj), sort_keys=True, allow_nan=False)
