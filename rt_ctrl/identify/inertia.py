"""Inertia from the multisine experiment: the measured frequency response and the fit.

Frequency domain, as the seed. Per direction the DFTs of the position increments and of u over every
whole period of the multisine are averaged, and G = mean(dQ) / mean(U) at the
excited lines. The model is the exact zero-order-hold discretisation of
1 / (s (J s + b')) with the command delay, fitted (J common, b' per direction) by
least squares on the relative complex error, each line weighted by its relative
standard error. b' is the equivalent linear slope of the whole friction over the
velocities the multisine swept, b + E[g'(|v|)] (for a Gaussian-like input the best
linear gain of a smooth nonlinearity is its mean slope, Bussgang); with the fitted
Stribeck curve, b = b' - E[g'(|v|)] over the measured speeds is the inertia
experiment's own estimate of b (a cross-check of the curve fit's b).

Timing and the acting torque as in :mod:`rt_ctrl.identify.fit`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from rt_ctrl.identify.experiment import Phase
from rt_ctrl.identify.fit import DIRECTIONS, ExperimentData, IdentifyError, ci95
from rt_ctrl.identify.plan import Plan

SPEED_TICKS = 10  #: ticks of the differences that give the speeds of the inertia experiment
REL_SE_FLOOR = 1e-3  #: floor of a line's relative standard error in the inertia fit


def zoh_increment_response(z: np.ndarray, J: float, b: float, h: float, delay: int) -> np.ndarray:
    """dQ/U at z for 1/(s (J s + b)) under a zero-order hold of h [s] and ``delay`` ticks.

    With a = b/J, e = exp(-a h), the held torque gives the exact discrete model
    Q = z^-delay (B0 (z - e) + B1 (1 - e)/a) / ((z - 1)(z - e)) U, B0 = (h - (1-e)/a)/b,
    B1 = (1-e)/b; the increments dQ = (1 - z^-1) Q cancel the pole at z = 1.
    """
    a = b / J
    ah = a * h
    if abs(ah) < 1e-6:  # series: no cancellation for b -> 0
        one_e_a = h * (1.0 - ah / 2.0 + ah * ah / 6.0)
        b0 = h * h / (2.0 * J) * (1.0 - ah / 3.0)
    else:
        one_e_a = -math.expm1(-ah) / a
        b0 = (h - one_e_a) / (a * J)
    e = math.exp(-ah)
    b1 = one_e_a / J
    return z ** (-1.0 - delay) * (b0 * (z - e) + b1 * one_e_a) / (z - e)


@dataclass
class FrequencyResponse:
    """Measured dQ/U at the excited lines, per direction (averaged over whole periods)."""

    freqs_hz: list[float]
    z: np.ndarray  #: exp(j w h) at the lines
    period_s: float  #: the tick period h [s]
    g: dict[str, np.ndarray] = field(default_factory=dict)  #: dQ/U per direction
    g_se: dict[str, np.ndarray] = field(default_factory=dict)  #: std. error of dQ/U
    periods: dict[str, int] = field(default_factory=dict)
    offset_rad_s: dict[str, float] = field(default_factory=dict)  #: measured mean velocity
    skipped_periods: int = 0  #: periods left out: a tick skipped or a sample missing
    #: speeds |v| over the analysed periods (10-tick differences of q) [rad/s]
    speeds: dict[str, np.ndarray] = field(default_factory=dict)


def frequency_response(data: ExperimentData, plan: Plan) -> FrequencyResponse:
    """Average the spectra of every whole multisine period after the discarded ones."""
    ip = plan.inertia
    h = data.period_s
    P = round(ip.period_s / h)
    n_per = ip.periods_per_segment(plan.limits.travel_rad)
    k = np.asarray(ip.harmonics)
    z = np.exp(2j * np.pi * k / P)
    fr = FrequencyResponse(freqs_hz=list(map(float, k / (P * h))), z=z, period_s=h)
    basis = np.exp(-2j * np.pi * np.outer(k, np.arange(P)) / P)
    speeds: dict[str, list[np.ndarray]] = {"positive": [], "negative": []}
    per_dir: dict[str, list[tuple[np.ndarray, np.ndarray, float]]] = {
        "positive": [],
        "negative": [],
    }
    for seg, (t0, t1) in sorted(data.phase_starts(Phase.EXCITE).items()):
        name = "positive" if seg % 2 == 0 else "negative"
        for m in range(ip.discard_periods, n_per):
            j0 = data.index(t0 + m * P * h)  # by time: rows skip a skipped tick
            j1 = j0 + P
            if data.index(t1) < j1 or j0 < 1:
                break
            if not data.clean(j0 - 1, j1):
                fr.skipped_periods += 1
                continue
            dq = data.q[j0:j1] - data.q[j0 - 1 : j1 - 1]
            u = data.u[j0:j1]
            per_dir[name].append((basis @ dq, basis @ u, float(dq.mean() / h)))
            lo, hi = max(j0 - SPEED_TICKS // 2, 0), j1 + SPEED_TICKS // 2
            v = (data.q[lo + SPEED_TICKS : hi] - data.q[lo : hi - SPEED_TICKS]) / (SPEED_TICKS * h)
            speeds[name].append(np.abs(v))
    for name, items in per_dir.items():
        if not items:
            continue
        dqs = np.array([a for a, _, _ in items])
        us = np.array([b for _, b, _ in items])
        g = dqs.mean(axis=0) / us.mean(axis=0)
        each = dqs / us
        se = each.std(axis=0, ddof=1) / math.sqrt(len(items)) if len(items) > 1 else np.abs(g)
        fr.g[name], fr.g_se[name] = g, np.abs(se)
        fr.periods[name] = len(items)
        fr.offset_rad_s[name] = float(np.mean([v for _, _, v in items]))
        fr.speeds[name] = np.concatenate(speeds[name])
    return fr


@dataclass
class InertiaFit:
    """J (common) and the local damping b' per direction from the frequency response."""

    inertia_kgm2: float
    inertia_ci95: float
    b_local_nms_rad: dict[str, float]  #: b' = b + g'(v0) [Nm s/rad]
    b_local_ci95: dict[str, float]
    rms_rel_error: float  #: rms of |model / measured - 1| over the lines
    dof: int
    model: Callable[[np.ndarray, str], np.ndarray] | None = None


def fit_inertia(fr: FrequencyResponse, plan: Plan, period_s: float, j0: float) -> InertiaFit:
    """Least squares of the ZOH model on the relative complex error, J common."""
    dirs = [d for d, _ in DIRECTIONS if d in fr.g]
    n_lines = len(fr.freqs_hz)
    n_par = 1 + len(dirs)
    if not dirs or 2 * n_lines * len(dirs) < n_par + 1 or n_lines < 2:
        raise IdentifyError(
            f"inertia fit: {n_par} parameters need at least 2 excited lines in a direction "
            f"with whole periods, got {n_lines} lines and {len(dirs)} directions: "
            "check inertia.harmonics and inertia.segments"
        )
    delay = plan.fit.command_delay_ticks

    def res(x: np.ndarray) -> np.ndarray:
        out = []
        for i, d in enumerate(dirs):
            m = zoh_increment_response(fr.z, x[0], x[1 + i], period_s, delay)
            rel = (m / fr.g[d] - 1.0) * weights[d]
            out += [rel.real, rel.imag]
        return np.concatenate(out)

    # Each line weighted by its relative standard error (floored at REL_SE_FLOOR): the
    # lines where the loop's noise is large against the response count less.
    weights = {}
    for d in dirs:
        rel_se = np.maximum(fr.g_se[d] / np.abs(fr.g[d]), REL_SE_FLOOR)
        weights[d] = 1.0 / rel_se / np.sqrt(np.mean(1.0 / rel_se**2))

    x0 = np.array([j0] + [0.0] * len(dirs))
    r = optimize.least_squares(
        res, x0, bounds=([1e-6] + [-np.inf] * len(dirs), np.inf), method="trf", x_scale="jac"
    )
    dof = len(r.fun) - n_par
    ci = ci95(r.jac, r.fun, dof)
    J = float(r.x[0])
    bl = {d: float(r.x[1 + i]) for i, d in enumerate(dirs)}

    def model(z: np.ndarray, d: str) -> np.ndarray:
        return zoh_increment_response(z, J, bl[d], period_s, delay)

    rel = np.array(
        [
            [(model(fr.z, d) / fr.g[d] - 1.0).real, (model(fr.z, d) / fr.g[d] - 1.0).imag]
            for d in dirs
        ]
    )
    return InertiaFit(
        inertia_kgm2=J,
        inertia_ci95=float(ci[0]),
        b_local_nms_rad=bl,
        b_local_ci95={d: float(ci[1 + i]) for i, d in enumerate(dirs)},
        rms_rel_error=float(np.sqrt(np.mean(rel[:, 0] ** 2 + rel[:, 1] ** 2))),
        dof=dof,
        model=model,
    )
