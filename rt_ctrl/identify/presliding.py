"""The presliding stiffness sigma0 from the breakaway ramps, and what the data cannot tell.

Below breakaway a dynamic-friction arm is not rigid: the bristles (LuGre), or Dahl's
spring, deflect under the torque, and the encoder sees the arm creep a little before it
breaks away. On a ramp that rises slowly from rest (the bristles' own transient, at
sqrt(sigma0 / J), is over in a few ms) the friction takes up the torque, F = T, and the
LuGre state equation at rest (|v| << vs, so g = g(0) = Fs) gives the displacement

    dq = dT / (sigma0 (1 - T / Fs))     while T rises,  so  q = q_a + Phi(T) / sigma0,
    Phi(T) = -Fs ln(1 - T / Fs)

(Dahl's model with alpha = 1 has the same form with its Coulomb level in place of Fs).
The pole of the log, the law's g(0), is fitted too (bounded, from the window's top
torque / ``UP_TO`` to ``POLE_UP_TO`` x Fs, the straight line in Phi for each pole): on an
arm that creeps far the breakaway the ramps show is below g(0) (the creep speeds up
as T nears it), and with the identified Fs as the pole sigma0 came out up to 30 %
high on soft arms.
The increments follow from the state alone whatever came before, so the offset q_a
(the jump to the ramp's start torque and its overshoot included) is fitted with the
slope 1/sigma0: linear least squares of the ramp's counts against Phi(T) on the
samples after the jump's transient and below ``UP_TO`` x Fs (near Fs the log diverges
and the slip begins), Fs the direction's identified breakaway torque. The ramp goes on
until the arm has moved ``breakaway.detect_counts``, so the creep below ``UP_TO`` x Fs
must stay below that: an arm softer than about 3 Fs / sigma0 > detect_counts (sigma0
below about 2e3 Nm/rad at Table 4.1's Fs and 17 bits) ends its ramps in presliding,
and the breakaway experiment rejects them.

Each accepted ramp gives one slope; sigma0's interval is Student's t over the ramps'
spread (the sub-count offset of the rest position differs from ramp to ramp, so the
encoder's quantisation, which biases one ramp's slope when there is no noise to dither
it, enters the spread). Where the slopes' interval reaches 0 the arm showed no
presliding the encoder resolves: sigma0 is then only bounded below (a static law's
arm, or one stiffer than the encoder can see), and the configuration's value is kept.

sigma1 (the bristles' damping) acts only in their transient after a torque step, at
sqrt(sigma0 / J) with a deflection of the step / sigma0: :func:`sigma1_visibility`
says how many counts and which frequency that is, and the report lists sigma1 as not
determined by these experiments (see docs/identify.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats

from rt_ctrl.identify.experiment import Phase
from rt_ctrl.identify.fit import BreakawayPoint, ExperimentData, _acting
from rt_ctrl.identify.plan import Plan

#: the fit uses a ramp's samples while its torque is below this share of Fs
UP_TO = 0.95
#: and from this long after the jump to the ramp's start torque [s]
AFTER_JUMP_S = 0.05
#: a ramp's fit needs this many samples and this rise of Phi(T)/Fs
MIN_SAMPLES = 50
MIN_PHI_RISE = 0.3
#: the creep's pole is fitted between the window's top torque / UP_TO and this x Fs
POLE_UP_TO = 1.3
#: and only where the creep is this large: a creep of a count or two has no curvature
#: the fit could tell from the encoder's steps
POLE_MIN_CREEP_COUNTS = 4.0


@dataclass(frozen=True)
class PreslidingFit:
    """sigma0 from the ramps' creep below breakaway."""

    slopes_rad_per_nm: list[float]  #: each ramp's 1/sigma0 [rad/Nm]
    slope_rad_per_nm: float  #: their mean
    slope_ci95: float  #: its 95 % half-width (Student t over the ramps)
    creep_counts: list[float]  #: each ramp's fitted creep over its window [counts]
    #: each ramp's fitted pole of the creep, the law's g(0) [Nm] (the identified Fs where
    #: the creep shows no curvature the fit can use)
    poles_nm: list[float]
    #: sigma0 [Nm/rad] and its 95 % half-width (delta method), None if not determined
    sigma0_nm_rad: float | None
    sigma0_ci95: float | None
    #: the lowest sigma0 the ramps allow (95 %) [Nm/rad]; inf if they give none
    sigma0_lower_nm_rad: float

    @property
    def determined(self) -> bool:
        return self.sigma0_nm_rad is not None


def ramp_slope(
    data: ExperimentData,
    plan: Plan,
    p: BreakawayPoint,
    t0: float,
    fs_nm: float,
    counts_per_rad: float,
) -> tuple[float, float, float] | None:
    """Ramp ``p`` (its RAMP phase from ``t0``): (1/sigma0 [rad/Nm], the creep it fits
    [counts], the creep's pole [Nm]), or None when its window is too short."""
    if p.t_onset_s is None:
        return None
    delay = plan.fit.command_delay_ticks
    ja = data.index(t0 + AFTER_JUMP_S)
    # to the ramp's end (the onset model's window), not the counts' onset: that is at
    # the first count of creep, and most of the creep comes after it (Phi's log)
    jb = max(p.window[1], data.index(p.t_onset_s))
    if jb - ja < MIN_SAMPLES or ja < 1 + delay:
        return None
    torque = np.abs(_acting(data.u, ja, jb, delay))
    keep = np.flatnonzero(torque < UP_TO * fs_nm)
    if len(keep) < MIN_SAMPLES:
        return None
    t = torque[keep]
    if float(-np.log1p(-t[-1] / fs_nm) + np.log1p(-t[0] / fs_nm)) < MIN_PHI_RISE:
        return None
    x = p.direction * data.counts[ja:jb][keep].astype(float) / counts_per_rad

    def fit(pole: float) -> tuple[float, float, float]:
        """(residual, slope, Phi's rise) of the straight line of x against Phi(T; pole)."""
        phi = -pole * np.log1p(-t / pole)
        a = np.vstack([np.ones_like(phi), phi]).T
        coef, *_ = np.linalg.lstsq(a, x, rcond=None)
        res = float(np.sum((a @ coef - x) ** 2))
        return res, float(coef[1]), float(phi[-1] - phi[0])

    # the pole of the creep (g(0) of the law) is fitted too, from the creep's curvature:
    # where the arm creeps far the breakaway seen is below it (the creep speeds up, g
    # falls), and the identified Fs, below the true pole, would bias sigma0 high
    pole = fs_nm
    _, slope, rise = fit(pole)
    if abs(slope * rise) * counts_per_rad >= POLE_MIN_CREEP_COUNTS:
        lo, hi = float(t[-1]) / UP_TO, POLE_UP_TO * fs_nm
        best = optimize.minimize_scalar(
            lambda f: fit(f)[0], bounds=(lo, max(hi, lo * 1.0001)), method="bounded",
            options={"xatol": 1e-6 * fs_nm},
        )  # fmt: skip
        if fit(float(best.x))[0] < fit(fs_nm)[0]:
            pole = float(best.x)
            _, slope, rise = fit(pole)
    return slope, slope * rise * counts_per_rad, pole


def fit_presliding(
    data: ExperimentData,
    plan: Plan,
    points: Sequence[BreakawayPoint],
    fs_nm: dict[float, float],
    counts_per_rad: float,
) -> PreslidingFit | None:
    """sigma0 over the accepted ramps, ``fs_nm`` the identified Fs per direction (+-1);
    None with fewer than two ramps to fit."""
    starts = data.phase_starts(Phase.RAMP)
    rows = []
    for p in points:
        if p.reason or p.segment not in starts or p.direction not in fs_nm:
            continue
        r = ramp_slope(data, plan, p, starts[p.segment][0], fs_nm[p.direction], counts_per_rad)
        if r is not None:
            rows.append(r)
    if len(rows) < 2:
        return None
    s = np.array([r[0] for r in rows])
    mean = float(s.mean())
    # the encoder's quantisation (uniform over a count: 1/sqrt(12) count) moves a ramp's
    # slope by about that over its creep: the floor of the spread when the few ramps
    # happen to agree better
    quant = float(np.median([abs(r[0]) / (math.sqrt(12.0) * max(abs(r[1]), 1e-12)) for r in rows]))
    sd = max(float(s.std(ddof=1)), quant)
    ci = float(stats.t.ppf(0.975, len(s) - 1)) * sd / math.sqrt(len(s))
    lower = 1.0 / (mean + ci) if mean + ci > 0.0 else math.inf
    if mean - ci > 0.0:
        sigma0: float | None = 1.0 / mean
        sigma0_ci: float | None = ci / mean**2
    else:
        sigma0 = sigma0_ci = None
    return PreslidingFit(
        [float(x) for x in s], mean, ci, [float(r[1]) for r in rows],
        [float(r[2]) for r in rows], sigma0, sigma0_ci, lower,
    )  # fmt: skip


def sigma1_visibility(
    sigma0_nm_rad: float, inertia_kgm2: float, step_nm: float, counts_per_rad: float
) -> tuple[float, float]:
    """(frequency [Hz], deflection [counts]) of the bristles' transient after a torque
    step of ``step_nm``: where sigma1 would show."""
    return (
        math.sqrt(sigma0_nm_rad / inertia_kgm2) / (2.0 * math.pi),
        step_nm / sigma0_nm_rad * counts_per_rad,
    )
