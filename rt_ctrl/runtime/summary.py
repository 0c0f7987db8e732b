"""The summary of a run: errors in rad and counts, settling, rest torque, timing, losses, fault.

It is computed from the recorder's running statistics and its last ticks
(:class:`rt_ctrl.record.recorder.Recorder`), never from the whole run in memory, so an
8-hour run is summarised as cheaply as a short one. The position error is
``q_ref - q`` everywhere (positive: the arm is short of the set-point in the
positive direction).

Keys of :func:`summarize` (also the ``--json`` output of ``rt-ctrl run``):

==========================  ==============================================================
ticks                       control ticks run
duration_s                  control time covered [s] (last tick's time + one period)
final_error_rad / _counts   q_ref - q at the last tick (counts: an integer)
steady_error_counts         \\|mean of q_ref - q\\| over the last 0.5 s [counts] (noise averaged)
peak_error_rad / _counts    max \\|q_ref - q\\| over the run (counts: an integer)
settle_band_counts          the band used for settling [counts]
settling_time_s             first time from which \\|q_ref - q\\| stays in the band to the end
                            (at least 0.5 s of it); null if not settled
settling_after_ref_s        the same, counted from the last change of q_ref (the end of the last
                            move); null if not settled or q_ref held still less than 0.5 s
final_ptp_counts            peak-to-peak counts over the last 0.5 s (0 at rest, > 0 moving)
rest_torque_nm              mean \\|u\\| over the last 0.5 s when the arm is at rest there (no
                            motion block, rt_ctrl.analysis.metrics: robust to encoder noise):
                            the torque that holds it (with r = 1 the compensator's Fs); else null
torque_sign_changes         sign changes of u over the last 0.5 s (0 at a clean rest)
hunting                     the arm keeps stick-slipping about a fixed set-point over the last
                            half (rt_ctrl.analysis.metrics); null when q_ref moves there
hunting_period_s            the period of that cycle [s]; null unless hunting
hunting_ptp_rad             peak-to-peak of the error over the last half (10 ms means) [rad]
tracking_rms_rad            RMS of q_ref - q over the run [rad]
stick_fraction              share of the time q_ref moves in which the arm is stuck [-]; null if
                            q_ref never moves
reversal_spike_rad          max \\|q_ref - q\\| within 0.25 s after q_ref reverses [rad]; null if it
                            never does
peak_torque_nm              max \\|u\\| [Nm]
energy_nm2s                 the integral of u^2 over the run [Nm^2 s]
late_ticks / skipped_periods  wall clock: ticks later than the threshold / periods the loop
                            skipped (0 in lockstep); missed_ticks is the same as skipped
paced                       the loop was paced (loop.clock paced): a late tick ran late, none
                            was skipped, and the lateness is how far the run was behind
max_late_us / p99_late_us   wall clock: worst and 99th-percentile lateness of a tick [us]
bad_samples                 missing, malformed or rejected samples the safety layer tolerated
rejected_samples            of those, samples rejected as jumps the arm cannot make
lost_record_rows            ticks the record could not take (a stalled disk); 0 normally
record_error                why the record writer failed (its last words), or null
record_file                 the record written (set by rt_ctrl.app.run_config), or null
protections                 what guarded the run and what it lacked (rt_ctrl.config.checks
                            .protections: second opinion on the position, cycle counter,
                            the supervision's blind window, the torque-off bound)
fault / fault_reason        the latched fault's name and why, or null
wall_s / realtime_factor    wall time of the run [s] and control seconds per wall second
native_tick                 the tick's modules ran compiled (rt-ctrl native build), false:
                            the pure modules (the same results; rt_ctrl.native)
lost                        true when the run lost ticks, samples, record rows or its record
                            (exit 4)
==========================  ==============================================================
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from rt_ctrl import native
from rt_ctrl.control.safety import Fault
from rt_ctrl.runtime.loop import RunResult

#: how long the error must stay in the band at the end of a run to count as settled [s]
SETTLE_HOLD_S = 0.5
#: the final window of final_ptp_counts, steady_error_counts, rest_torque_nm and
#: torque_sign_changes [s]
TAIL_S = 0.5
#: the scorecard's metrics (rt_ctrl.analysis.metrics) a summary carries, null without them
METRIC_KEYS = (
    "hunting", "hunting_period_s", "hunting_ptp_rad", "tracking_rms_rad", "stick_fraction",
    "reversal_spike_rad", "peak_torque_nm", "energy_nm2s",
)  # fmt: skip

#: exit statuses of a run (README: exit status)
EXIT_OK, EXIT_FAULT, EXIT_LOST, EXIT_NOT_ENABLED = 0, 1, 4, 3


def _counts(x_rad: float, rad_per_count: float) -> int | None:
    """x in whole counts, or None where it is no finite number (never an OverflowError)."""
    c = x_rad / rad_per_count
    return round(c) if math.isfinite(c) else None


def band_rad(counts_per_rev: int, settle_band_counts: float) -> float:
    """The settling band in rad (a hair wider, so an error of exactly N counts is inside)."""
    return settle_band_counts * 2.0 * math.pi / counts_per_rev + 1e-12


def summarize(
    result: RunResult, counts_per_rev: int, settle_band_counts: float = 3.0
) -> dict[str, Any]:
    """The summary dictionary of a run (see the module docstring for the keys).

    The recorder must have been built with ``band_rad(counts_per_rev,
    settle_band_counts)`` for the settling time to use that band.
    """
    rec = result.recorder
    rad_per_count = 2.0 * math.pi / counts_per_rev
    out: dict[str, Any] = {"ticks": int(result.ticks)}
    tail = rec.tail()
    acc = rec.metrics
    metrics = acc.result() if acc is not None else {}
    if len(tail):
        t_end = float(tail["t_s"][-1]) + result.period_s
        err = float(tail["q_ref_rad"][-1] - tail["q_rad"][-1])
        if rec.t_outside_s is None:
            settling: float | None = rec.t_first_s
        else:
            settling = rec.t_after_outside_s  # None: outside the band at the last tick
        if settling is not None and t_end - settling < SETTLE_HOLD_S:
            settling = None  # inside the band only for the last instant: not settled
        t_ref = metrics.get("ref_last_change_s")
        after_ref: float | None = None
        if settling is not None and (t_ref is None or t_end - t_ref >= SETTLE_HOLD_S):
            after_ref = max(0.0, settling - (t_ref or 0.0))
        window = tail[tail["t_s"] >= tail["t_s"][-1] - TAIL_S]
        counts = window["counts"]
        ptp = int(counts.max() - counts.min())
        u = window["u_nm"]
        signs = np.sign(u[u != 0.0])
        watched = result.fault == Fault.NONE and t_end - window["t_s"][0] >= TAIL_S
        # the torque that holds the arm: only for a run that ended at rest on its own,
        # watched for the whole window (a fault's zero command holds nothing)
        still = acc.at_rest_since(float(window["t_s"][0])) if acc is not None else ptp == 0
        e_mean = float(np.mean(window["q_ref_rad"] - window["q_rad"]))
        out.update(
            duration_s=t_end,
            final_error_rad=err,
            final_error_counts=_counts(err, rad_per_count),
            steady_error_counts=abs(e_mean) / rad_per_count,
            peak_error_rad=float(rec.peak_error_rad),
            peak_error_counts=_counts(rec.peak_error_rad, rad_per_count),
            settle_band_counts=float(settle_band_counts),
            settling_time_s=settling,
            settling_after_ref_s=after_ref,
            final_ptp_counts=ptp,
            rest_torque_nm=float(np.mean(np.abs(u))) if still and watched else None,
            torque_sign_changes=int(np.count_nonzero(np.diff(signs))) if len(signs) > 1 else 0,
        )
    out.update({k: metrics.get(k) for k in METRIC_KEYS})
    out.update(
        late_ticks=int(result.late_ticks),
        missed_ticks=int(result.missed_ticks),
        paced=bool(result.paced),
        skipped_periods=int(result.missed_ticks),
        max_late_us=float(result.max_late_s * 1e6),
        p99_late_us=float(result.p99_late_s * 1e6),
        bad_samples=int(result.bad_samples),
        rejected_samples=int(result.rejected_samples),
        lost_record_rows=int(result.lost_record_rows),
        record_error=None,
        fault=None if result.fault == Fault.NONE else result.fault.name,
        fault_reason=result.fault_reason or None,
        wall_s=float(result.wall_s),
        native_tick=bool(native.status()["compiled"]),
        realtime_factor=float(result.ticks * result.period_s / result.wall_s)
        if result.wall_s
        else None,
    )
    out["lost"] = bool(out["skipped_periods"] or out["bad_samples"] or out["lost_record_rows"])
    return out


def exit_status(summary: dict[str, Any], enabled: bool = True) -> int:
    """0 clean; 1 a fault latched; 3 the drive never came up; 4 done, but ticks or samples lost."""
    if summary["fault"]:
        return EXIT_FAULT if enabled else EXIT_NOT_ENABLED
    return EXIT_LOST if summary["lost"] else EXIT_OK


def _protection_lines(p: dict[str, Any] | None) -> list[str]:
    """What guarded the run: the absent protections in words, the bounds in figures."""
    if not p:
        return []
    out = [
        f"not guarded      {what}: {p[key].removeprefix('absent').lstrip(': ')}"
        for key, what in (("position_check", "position"), ("cycle_counter", "freshness"))
        if str(p.get(key, "")).startswith("absent")
    ]
    if p.get("supervision_window_ms") is not None:
        out.append(
            f"supervision      drive objects read back within {p['supervision_window_ms']:.3g} ms;"
            f" torque off {p['torque_off_after_death_ms']:.3g} ms after a controller death"
            f" (at most {p['coast_travel_rad']:.3g} rad of travel)"
        )
    return out


def _ms(us: float) -> str:
    return f"{us / 1e6:.3g} s" if us >= 1e6 else f"{us / 1e3:.3g} ms"


def _signed(n: int | None) -> str:
    return "n/a" if n is None else f"{n:+d}"


def _factor(rf: float) -> str:
    return f"{rf:.3g}x real time" if rf < 100 else f"{rf:.0f}x real time"


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable lines for a summary dictionary."""
    lines = [f"ticks            {s['ticks']}  ({s.get('duration_s', 0.0):.3f} s)"]
    if "final_error_rad" in s:
        lines += [
            f"final error      {s['final_error_rad']:+.6f} rad"
            f"  ({_signed(s['final_error_counts'])} counts, q_ref - q)",
            f"peak error       {s['peak_error_rad']:.6f} rad  ({s['peak_error_counts']} counts)",
            "settling time    "
            + (
                f"{s['settling_time_s']:.3f} s  (into +-{s['settle_band_counts']:g} counts)"
                if s["settling_time_s"] is not None
                else f"not settled into +-{s['settle_band_counts']:g} counts"
            ),
            f"last 0.5 s       {s['final_ptp_counts']} counts peak-to-peak"
            + (
                "  (at rest)"
                if s["final_ptp_counts"] == 0
                else "  (at rest within the noise)"
                if s["rest_torque_nm"] is not None
                else "  (still moving)"
            )
            + (
                f", {s['torque_sign_changes']} torque sign changes"
                if s.get("torque_sign_changes")
                else ""
            ),
        ]
        if s["rest_torque_nm"] is not None:
            lines.append(f"holding torque   {s['rest_torque_nm']:.4f} Nm  (mean |u| at rest)")
        lines.extend(_metric_lines(s))
    if s.get("paced"):
        lines.append(
            f"late ticks       {s['late_ticks']}  (paced: run late, none skipped; behind the "
            f"wall clock p99 {_ms(s['p99_late_us'])}, at most {_ms(s['max_late_us'])})"
        )
    else:
        lines.append(
            f"late ticks       {s['late_ticks']}"
            f"  (skipped {s['skipped_periods']}, p99 {s['p99_late_us']:.0f} us,"
            f" worst {s['max_late_us']:.0f} us)"
        )
    if s["bad_samples"]:
        rej = f", {s['rejected_samples']} rejected as implausible" if s["rejected_samples"] else ""
        lines.append(f"bad samples      {s['bad_samples']}{rej}")
    err, n_lost = s.get("record_error"), s["lost_record_rows"]
    if err:
        more = f" ({n_lost} ticks never reached it)" if n_lost else ""
        lines.append(f"record           failed: {err}{more}")
    elif n_lost:
        lines.append(f"record           {n_lost} ticks lost (the writer fell behind)")
    rf = s.get("realtime_factor")
    how = ", compiled tick" if s.get("native_tick") else ""
    lines.append(
        f"wall time        {s['wall_s']:.3f} s" + (f"  ({_factor(rf)}{how})" if rf else "")
    )
    lines.append(
        "fault            " + (f"{s['fault']}: {s['fault_reason']}" if s["fault"] else "none")
    )
    if s["lost"] and not s["fault"]:
        lines.append("lost             ticks, samples or record rows were lost (exit status 4)")
    lines += _protection_lines(s.get("protections"))
    return "\n".join(lines)


def _metric_lines(s: dict[str, Any]) -> list[str]:
    """The scorecard's metrics as lines (those the run has)."""
    out = []
    if s.get("hunting") is not None:
        if s["hunting"]:
            out.append(
                f"hunting          yes: period {s['hunting_period_s']:.3f} s, "
                f"{s['hunting_ptp_rad']:.6f} rad peak-to-peak over the last half"
            )
        else:
            out.append("hunting          no")
    if s.get("tracking_rms_rad") is not None:
        out.append(
            f"tracking         RMS {s['tracking_rms_rad']:.6f} rad"
            + (
                f", stuck {100.0 * s['stick_fraction']:.1f} % of the time q_ref moves"
                if s.get("stick_fraction") is not None
                else ""
            )
            + (
                f", reversal spike {s['reversal_spike_rad']:.6f} rad"
                if s.get("reversal_spike_rad") is not None
                else ""
            )
        )
    if s.get("peak_torque_nm") is not None:
        out.append(
            f"torque           peak {s['peak_torque_nm']:.4f} Nm, "
            f"energy {s['energy_nm2s']:.4g} Nm^2 s (integral of u^2)"
        )
    return out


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
