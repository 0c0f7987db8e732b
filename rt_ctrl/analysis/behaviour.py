"""One classifier of closed-loop behaviour, for every simulator and the firmware check.

A run is reduced to window statistics (:class:`SimResult`): max |x1| over each
half of the analysed window, upward zero crossings of x1 (interpolated), the
sticking fraction, and whether the arm was at rest over the whole last tenth of
the window. :func:`classify` turns them into a label with one set of rules; the
only thing a caller chooses is the resolution ``origin_tol_rad`` (a simulation:
1e-3 encoder counts; the firmware: one count of its encoder).
:func:`window_stats` computes the statistics from a sampled record (a firmware
log); the simulators of :mod:`rt_ctrl.sim_plant` compute the same ones on the fly.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

ORIGIN = "origin"
EQUILIBRIUM_SET = "equilibrium_set"
LIMIT_CYCLE = "limit_cycle"
DECAYING = "decaying"  #: still moving, amplitude shrinking: converging, not yet at rest
LABELS = (ORIGIN, EQUILIBRIUM_SET, LIMIT_CYCLE, DECAYING)

#: A rest point this close to x1 = 0 counts as the origin [rad] (1e-3 encoder counts).
ORIGIN_TOL_RAD = 2.0 * math.pi / 131072 * 1e-3
#: A moving case whose second half keeps this share of the first half's max |x1| cycles.
STEADY_RATIO = 0.95


@dataclass
class SimResult:
    """What :func:`simulate` recorded per case (arrays of the cases' shape).

    Units: rad, rad/s, s. ``period_s`` is NaN with fewer than two upward zero
    crossings of x1 in the window; ``rest_at_end`` is true when the arm was stuck
    over the whole last tenth of the window.
    """

    q_rad: np.ndarray  #: final x1
    v_rad_s: np.ndarray  #: final true velocity x2 + x3
    qhat_rad_s: np.ndarray  #: final x2
    amp_first_half_rad: np.ndarray  #: max |x1| over the first half of the window
    amp_second_half_rad: np.ndarray  #: max |x1| over the second half
    crossings: np.ndarray  #: upward zero crossings of x1 in the window
    period_s: np.ndarray
    stick_fraction: np.ndarray  #: share of the window's steps with v = 0
    rest_at_end: np.ndarray
    step_s: float
    transient_s: float
    record_s: float

    @property
    def amplitude_rad(self) -> np.ndarray:
        """max |x1| over the window [rad]."""
        return np.maximum(self.amp_first_half_rad, self.amp_second_half_rad)


def window_stats(
    t_s: np.ndarray,
    x1_rad: np.ndarray,
    stuck: np.ndarray,
    transient_s: float,
    *,
    v_rad_s: float = math.nan,
    qhat_rad_s: float = math.nan,
) -> SimResult:
    """The statistics of a sampled record (e.g. a firmware log) over t >= transient_s.

    t_s, x1_rad, stuck: one entry per sample (stuck: the arm did not move in that
    sample). Zero crossings are interpolated between samples, as the simulators do.
    """
    t = np.asarray(t_s, dtype=float)
    x1 = np.asarray(x1_rad, dtype=float)
    st = np.asarray(stuck, dtype=bool)
    rec = t >= transient_s if transient_s < t[-1] else np.ones_like(t, dtype=bool)
    i0 = int(np.argmax(rec))
    # the sample before the window, so that a crossing at its start is seen
    lo = max(i0 - 1, 0)
    tr, xr = t[lo:], x1[lo:]
    inside = rec[lo:]
    xw, sw = x1[rec], st[rec]
    half = len(xw) // 2
    a1 = float(np.max(np.abs(xw[: max(half, 1)])))
    a2 = float(np.max(np.abs(xw[half:]))) if len(xw) > half else a1
    up = np.nonzero((xr[:-1] < 0.0) & (xr[1:] >= 0.0) & inside[1:])[0]
    t_c = tr[up + 1] - (tr[up + 1] - tr[up]) * xr[up + 1] / (xr[up + 1] - xr[up])
    n = len(up)
    tail = sw[-max(1, len(sw) // 10) :]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else math.nan
    return SimResult(
        q_rad=np.asarray(float(x1[-1])),
        v_rad_s=np.asarray(float(v_rad_s)),
        qhat_rad_s=np.asarray(float(qhat_rad_s)),
        amp_first_half_rad=np.asarray(a1),
        amp_second_half_rad=np.asarray(a2),
        crossings=np.asarray(n),
        period_s=np.asarray(float((t_c[-1] - t_c[0]) / (n - 1)) if n >= 2 else math.nan),
        stick_fraction=np.asarray(float(sw.mean()) if len(sw) else 1.0),
        rest_at_end=np.asarray(bool(tail.all())),
        step_s=dt,
        transient_s=float(t[i0]),
        record_s=float(t[-1] - t[i0] + (dt if math.isfinite(dt) else 0.0)),
    )


ORIGIN = "origin"
EQUILIBRIUM_SET = "equilibrium_set"
LIMIT_CYCLE = "limit_cycle"
DECAYING = "decaying"  #: still moving, amplitude shrinking: converging, not yet at rest


def classify(res: SimResult, origin_tol_rad: float = ORIGIN_TOL_RAD) -> np.ndarray:
    """Label each case: origin, equilibrium_set, limit_cycle or decaying (array of str).

    At rest over the last tenth of the window: the origin if |x1| <= origin_tol_rad,
    else a point of the equilibrium set. Still moving: the origin if max |x1| over
    the second half of the window is within origin_tol_rad (creeping into it), a
    limit cycle if that max is at least 95 % of the first half's, else decaying
    (it has not reached its attractor within the window).
    """
    rest = res.rest_at_end
    at_origin = np.abs(res.q_rad) <= origin_tol_rad
    # converging to the origin by ever smaller slips counts as the origin once the
    # whole second half stays within the tolerance
    near_origin = res.amp_second_half_rad <= origin_tol_rad
    steady = res.amp_second_half_rad >= STEADY_RATIO * res.amp_first_half_rad
    return np.where(
        rest,
        np.where(at_origin, ORIGIN, EQUILIBRIUM_SET),
        np.where(near_origin, ORIGIN, np.where(steady, LIMIT_CYCLE, DECAYING)),
    )


@dataclass
class CaseSummary:
    """One parameter value's verdict over its initial conditions (axis 1 of the cases).

    label: limit_cycle if any start cycles, else decaying if any is still moving,
    else equilibrium_set if any rests off the origin, else origin.
    amplitude_rad: max |x1| over the window of the starts that cycle (or, at rest,
    the largest |x1| of the rest points); period_s and stick_fraction: median over
    the starts with the chosen label; rest_min/max_rad: the range of rest points
    (NaN if none rests).
    """

    label: np.ndarray
    amplitude_rad: np.ndarray
    period_s: np.ndarray
    stick_fraction: np.ndarray
    rest_min_rad: np.ndarray
    rest_max_rad: np.ndarray
    n_cycling: np.ndarray
    n_rest: np.ndarray


def summarize_cases(res: SimResult, labels: np.ndarray | None = None) -> CaseSummary:
    """Reduce (values, starts) results to one verdict per value (see :class:`CaseSummary`)."""
    lab = classify(res) if labels is None else labels
    if lab.ndim == 1:
        lab = lab[:, None]
    shape = lab.shape

    def arr(x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float).reshape(shape)

    cyc = lab == LIMIT_CYCLE
    dec = lab == DECAYING
    rest = (lab == EQUILIBRIUM_SET) | (lab == ORIGIN)
    off = lab == EQUILIBRIUM_SET
    label = np.where(
        cyc.any(1),
        LIMIT_CYCLE,
        np.where(dec.any(1), DECAYING, np.where(off.any(1), EQUILIBRIUM_SET, ORIGIN)),
    )
    chosen = np.where(cyc.any(1)[:, None], cyc, np.where(dec.any(1)[:, None], dec, rest))
    amp = arr(res.amplitude_rad)
    q = arr(res.q_rad)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows give NaN, as meant
        moving_amp = np.nanmax(np.where(chosen, amp, np.nan), axis=1)
        rest_abs = np.nanmax(np.where(rest, np.abs(q), np.nan), axis=1)
        period = np.nanmedian(np.where(chosen, arr(res.period_s), np.nan), axis=1)
        stick = np.nanmedian(np.where(chosen, arr(res.stick_fraction), np.nan), axis=1)
        rest_min = np.nanmin(np.where(rest, q, np.nan), axis=1)
        rest_max = np.nanmax(np.where(rest, q, np.nan), axis=1)
    is_moving = (label == LIMIT_CYCLE) | (label == DECAYING)
    return CaseSummary(
        label=label,
        amplitude_rad=np.where(is_moving, moving_amp, rest_abs),
        period_s=np.where(is_moving, period, np.nan),
        stick_fraction=stick,
        rest_min_rad=rest_min,
        rest_max_rad=rest_max,
        n_cycling=cyc.sum(1),
        n_rest=rest.sum(1),
    )
