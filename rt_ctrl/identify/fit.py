"""Fits of the identification: breakaway torques, friction points, the Stribeck curve.

Pure functions of the recorded ticks (``t, counts, q, u``), the phase events and the
plan, so a live run and ``rt-ctrl identify --from DIR`` give the same numbers.

Timing (CiA 402 cyclic synchronous torque, as the virtual rig): the command u[k]
computed at tick k acts over (t[k + d], t[k + d + 1]] with d = ``fit.command_delay_ticks``
(1). So the torque acting over the period that ends at sample j is u[j - 1 - d].

* **breakaway** (:func:`breakaway_torques`): per ramp, the rest level and noise of the
  counts come from the ramp's first ticks; motion is confirmed where the counts leave
  the rest level by more than 4 sigma (at least 1 count) for ``confirm_ticks`` ticks in
  a row; the onset is the last sample before that still within 2 sigma of rest, and
  Fs is the torque acting just after it.
* **constant velocity** (:func:`velocity_points`): per segment, the velocity is the
  slope of a straight line fitted to q over the window (unbiased, unlike a filtered
  estimate) and the friction point is the mean acting torque, with its standard
  deviation and the standard error of 10 block means (the samples are correlated).
* **friction curve** (:func:`fit_friction`): per direction, weighted nonlinear least
  squares (scipy ``least_squares``, trust region) of
  F(v) = Fc + (Fs - Fc) exp(-(v/vs)^beta) + b v on the points and the breakaway mean
  (F(0) = Fs), each weighted by 1 / sqrt(se^2 + sigma_floor^2). Confidence intervals
  (95 %) from the Jacobian at the optimum: cov = (J^T J)^-1 * chi2 / dof, Student t.
* **inertia**: :mod:`rt_ctrl.identify.inertia`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize, stats

from rt_ctrl.errors import RtCtrlError
from rt_ctrl.friction.stribeck import StribeckBranch
from rt_ctrl.identify.experiment import Phase
from rt_ctrl.identify.experiments import breakaway_ramps, velocity_windows
from rt_ctrl.identify.onset import BEFORE_S, OnsetData, onset_sensitivity, onset_torque
from rt_ctrl.identify.plan import Plan

RATE_TICKS = 20  #: ticks over which the ramp rate at an onset is measured
FAST_RATE = 1.5  #: an onset at a rate beyond this times the slow rate was on the fast part
N_BLOCKS = 10  #: blocks for the standard error of a mean torque
STEADY_SPREAD = 0.2  #: block velocities spread beyond this share of v: not steady
DIRECTIONS = (("positive", 1.0), ("negative", -1.0))


class IdentifyError(RtCtrlError):
    """An identification cannot go on: an experiment ended early, or too little data."""


@dataclass
class ExperimentData:
    """One experiment's ticks and phase events, as recorded (or held in memory)."""

    name: str
    t: np.ndarray  #: control time [s]
    counts: np.ndarray  #: unwrapped counts
    q: np.ndarray  #: position [rad]
    u: np.ndarray  #: torque command [Nm]
    events: list[dict[str, Any]]  #: phase events: t_s, phase (name), segment
    period_s: float
    k: np.ndarray | None = None  #: tick index (a skipped period skips its index)
    sample: np.ndarray | None = None  #: 0 good, else missing or rejected

    def clean(self, j0: int, j1: int) -> bool:
        """Rows j0 .. j1 - 1 are consecutive ticks, each with a good sample."""
        if self.k is None or self.sample is None:
            return True
        j0 = max(j0, 0)
        if j1 <= j0:
            return True
        return int(self.k[j1 - 1] - self.k[j0]) == j1 - 1 - j0 and not self.sample[j0:j1].any()

    @classmethod
    def from_ticks(
        cls, name: str, ticks: np.ndarray, events: Sequence[dict[str, Any]], period_s: float
    ) -> ExperimentData:
        return cls(
            name=name,
            t=np.asarray(ticks["t_s"], dtype=float),
            counts=np.asarray(ticks["counts"], dtype=np.int64),
            q=np.asarray(ticks["q_rad"], dtype=float),
            u=np.asarray(ticks["u_nm"], dtype=float),
            events=[e for e in events if e.get("kind") == "phase"],
            period_s=period_s,
            k=np.asarray(ticks["k"], dtype=np.int64),
            sample=np.asarray(ticks["sample"], dtype=np.uint8),
        )

    def phase_starts(self, phase: Phase) -> dict[int, tuple[float, float]]:
        """segment -> (start, end) [s] of each interval spent in ``phase``."""
        out: dict[int, tuple[float, float]] = {}
        ev = self.events
        t_end = float(self.t[-1]) + self.period_s if len(self.t) else 0.0
        for i, e in enumerate(ev):
            if e.get("phase") == phase.name:
                end = float(ev[i + 1]["t_s"]) if i + 1 < len(ev) else t_end
                out[int(e["segment"])] = (float(e["t_s"]), end)
        return out

    def index(self, t_s: float) -> int:
        return int(np.searchsorted(self.t, t_s - 0.5 * self.period_s))


def _acting(u: np.ndarray, j0: int, j1: int, delay: int) -> np.ndarray:
    """The torques acting over the periods ending at samples j0 .. j1 - 1."""
    lo = j0 - 1 - delay
    if lo < 0:
        raise IdentifyError("a window starts before the record's first commands")
    return u[lo : j1 - 1 - delay]


# --------------------------------------------------------------------------- breakaway


@dataclass
class BreakawayPoint:
    """One ramp: the onset of motion, or why none was taken."""

    segment: int
    direction: float
    position_rad: float  #: q at the onset (or the ramp's start)
    fs_nm: float | None  #: |torque| at the onset [Nm], None if rejected
    t_onset_s: float | None
    rest_noise_counts: float
    reason: str = ""  #: why it was rejected ("" if accepted)
    rate_nm_s: float = math.nan  #: torque ramp rate at the onset [Nm/s]
    #: |torque| acting just after the first sample the counts show moving [Nm]; fs_nm is
    #: the model's onset (:func:`model_onsets`) once the curve is known, this until then
    fs_counts_nm: float | None = None
    #: samples [first, end) of the ramp the onset model fits, and the rest median [counts]
    window: tuple[int, int] = (0, 0)
    rest_counts: float = 0.0


def _ramp_onset(
    data: ExperimentData, plan: Plan, seg: int, d: float, t0: float, t1: float
) -> BreakawayPoint:
    """Ramp ``seg`` (direction ``d``) from ``t0`` to ``t1``: its onset, or why none was taken."""
    delay = plan.fit.command_delay_ticks
    confirm = plan.breakaway.confirm_ticks
    j0, j1 = data.index(t0), data.index(t1)
    c = data.counts[j0:j1].astype(float)

    def rejected(sigma: float, why: str) -> BreakawayPoint:
        return BreakawayPoint(seg, d, float(data.q[j0]), None, None, sigma, why)

    n_rest = max(5, min(50, len(c) // 4))
    if len(c) < 2 * n_rest:
        return rejected(0.0, "ramp too short to tell rest from motion")
    rest = c[:n_rest]
    c0 = float(np.median(rest))
    sigma = max(1.4826 * float(np.median(np.abs(rest - c0))), 0.5)
    x = d * (c - c0)
    beyond = x > max(4.0 * sigma, 1.0)
    run = np.convolve(beyond.astype(int), np.ones(confirm, dtype=int), "valid") == confirm
    hits = np.flatnonzero(run)
    if not len(hits):
        return rejected(sigma, "no motion confirmed in the ramp")
    i_d = int(hits[0])
    if i_d < n_rest:
        return rejected(
            sigma,
            "moved as the ramp began: its start torque is above "
            "the breakaway torque (lower breakaway.start_fraction)",
        )
    within = np.flatnonzero(x[:i_d] <= 2.0 * sigma)
    i_o = int(within[-1]) if len(within) else i_d - 1
    j = j0 + i_o + 1  # first sample showing motion
    if not data.clean(j - 2 - delay - RATE_TICKS, j + 1):
        return rejected(sigma, "a tick skipped or a sample missing at the onset")
    torque = float(_acting(data.u, j, j + 1, delay)[0])
    back = min(RATE_TICKS, j - 1 - delay - j0)
    rate = (
        d * (torque - float(data.u[j - 1 - delay - back])) / (back * data.period_s)
        if back > 0
        else math.nan
    )
    # the window of the onset model: from rest before the onset to the ramp's last torque
    ja = max(j0 + n_rest, j - round(BEFORE_S / data.period_s))
    acting = np.abs(_acting(data.u, ja, j1, delay))
    drops = np.flatnonzero(np.diff(acting) < 0.0)
    jb = ja + (int(drops[0]) + 1 if len(drops) else len(acting))
    return BreakawayPoint(
        seg, d, float(data.q[j0 + i_o]), abs(torque), float(data.t[j0 + i_o]), sigma, "", rate,
        fs_counts_nm=abs(torque), window=(ja, jb), rest_counts=c0,
    )  # fmt: skip


def breakaway_torques(data: ExperimentData, plan: Plan) -> list[BreakawayPoint]:
    """The onset torque of every ramp in the record (see the module docstring)."""
    ramps = breakaway_ramps(plan)
    out = [
        _ramp_onset(data, plan, seg, ramps[seg][1] if seg < len(ramps) else math.nan, t0, t1)
        for seg, (t0, t1) in sorted(data.phase_starts(Phase.RAMP).items())
    ]
    # Onsets on the fast part of a ramp (before the knee) only placed the knee.
    slow = plan.breakaway.slow_rate_nm_s
    for d in (1.0, -1.0):
        mine = [p for p in out if p.direction == d and p.fs_nm is not None]
        if any(p.rate_nm_s <= FAST_RATE * slow for p in mine):
            for p in mine:
                if not p.rate_nm_s <= FAST_RATE * slow:
                    p.fs_nm, p.reason = (
                        None,
                        "moved on the fast part of the ramp (before "
                        "the knee): used only to place the next knee",
                    )
    return out


@dataclass
class BreakawayStats:
    """Fs of one direction from the accepted ramps."""

    values_nm: list[float]
    mean_nm: float
    std_nm: float  #: sample standard deviation (0 for one ramp)
    se_nm: float  #: standard error of the mean (the onset model's error included)
    #: the onset model's part: how far an error of the curve's gamma moves Fs [Nm]
    model_error_nm: float = 0.0

    def with_model_error(self, err_nm: float) -> BreakawayStats:
        """These stats with the onset model's error (a 95 % deviation) in se_nm."""
        se = math.sqrt(self.se_nm**2 + (err_nm / 1.96) ** 2)
        return dataclasses.replace(self, se_nm=se, model_error_nm=err_nm)


def breakaway_stats(points: Sequence[BreakawayPoint], direction: float) -> BreakawayStats | None:
    vals = [p.fs_nm for p in points if p.direction == direction and p.fs_nm is not None]
    if not vals:
        return None
    a = np.asarray(vals)
    sd = float(a.std(ddof=1)) if len(a) > 1 else 0.0
    return BreakawayStats(list(map(float, a)), float(a.mean()), sd, sd / math.sqrt(len(a)))


def counts_per_rad(data: ExperimentData) -> float:
    """The encoder's counts per rad, from the record itself (q = counts x rad per count)."""
    k = int(np.argmax(np.abs(data.q)))
    if data.q[k] == 0.0:
        raise IdentifyError("the breakaway record never left 0 rad: no counts per rad")
    return float(data.counts[k] / data.q[k])


def model_onsets(
    data: ExperimentData,
    plan: Plan,
    points: Sequence[BreakawayPoint],
    branches: dict[float, StribeckBranch],
    inertia_kgm2: float,
    counts_per_rad: float,
) -> None:
    """Replace each accepted ramp's fs_nm by the model's onset (rt_ctrl.identify.onset),
    with the direction's curve ``branches[d]`` (its Fs unused) and J; in place."""
    for p in points:
        if p.fs_counts_nm is None or p.reason:
            continue
        od = _onset_data(data, plan, p, counts_per_rad)
        lo, hi = float(od.torque_nm[0]), float(od.torque_nm[-1])
        p.fs_nm = onset_torque(od, branches[p.direction], inertia_kgm2, lo, hi)


def onset_model_error(
    data: ExperimentData,
    plan: Plan,
    points: Sequence[BreakawayPoint],
    branch: StribeckBranch,
    direction: float,
    inertia_kgm2: float,
    counts_per_rad: float,
    rel: float,
) -> float:
    """The onset model's part of Fs's interval [Nm], as a 95 % deviation: the largest
    change of a ramp's onset (of the first two accepted ramps of ``direction``) when the
    curve's vs or J are off by ``rel`` (:func:`rt_ctrl.identify.onset.onset_sensitivity`),
    with the ramp's rise over one period."""
    out = 0.0
    for p in [p for p in points if p.direction == direction and p.fs_nm is not None][:2]:
        od = _onset_data(data, plan, p, counts_per_rad)
        sens = onset_sensitivity(od, branch, inertia_kgm2, float(p.fs_nm or 0.0), rel)
        # the arm breaks in the first period whose torque exceeds Fs: within the period
        # only the growth's model places it, and no model of an arm is that exact
        step = float(np.median(np.diff(od.torque_nm))) if len(od.torque_nm) > 1 else 0.0
        out = max(out, math.hypot(sens, step))
    return out


def _onset_data(
    data: ExperimentData, plan: Plan, p: BreakawayPoint, counts_per_rad: float
) -> OnsetData:
    """Ramp ``p``'s window as the onset model fits it, in the ramp's direction."""
    ja, jb = p.window
    return OnsetData(
        torque_nm=np.abs(_acting(data.u, ja, jb, plan.fit.command_delay_ticks)),
        counts=p.direction * (data.counts[ja:jb].astype(float) - p.rest_counts),
        period_s=data.period_s,
        counts_per_rad=counts_per_rad,
    )


# --------------------------------------------------------------------------- velocity


@dataclass
class FrictionPoint:
    """One constant-velocity segment: measured velocity and mean acting torque."""

    segment: int
    v_ref_rad_s: float
    v_rad_s: float  #: from a line fitted to q over the window
    torque_nm: float  #: mean acting torque
    sd_nm: float  #: its standard deviation over the window
    se_nm: float  #: standard error of the mean (block means)
    reason: str = ""  #: why it was rejected ("" if accepted)

    @classmethod
    def rejected(cls, segment: int, v_ref_rad_s: float, reason: str) -> FrictionPoint:
        """A segment that gave no point, and why."""
        nan = math.nan
        return cls(segment, v_ref_rad_s, nan, nan, nan, nan, reason)


def velocity_points(data: ExperimentData, plan: Plan) -> list[FrictionPoint]:
    """One friction point per recorded constant-velocity segment."""
    wins = velocity_windows(plan)
    delay = plan.fit.command_delay_ticks
    lim = 0.999 * plan.limits.torque_nm
    out = []
    for seg, (t0, t1) in sorted(data.phase_starts(Phase.SPEED).items()):
        if seg >= len(wins):
            continue
        v_ref, ws, we = wins[seg]
        j0, j1 = data.index(t0 + ws), min(data.index(t0 + we), data.index(t1))
        if j1 - j0 < 4 * N_BLOCKS:
            out.append(
                FrictionPoint.rejected(
                    seg, v_ref, "window too short (segment cut, or settle_s too long)"
                )
            )
            continue
        good = data.sample[j0:j1] == 0 if data.sample is not None else slice(None)
        t, q = data.t[j0:j1][good], data.q[j0:j1][good]
        if len(t) < 4 * N_BLOCKS:
            out.append(FrictionPoint.rejected(seg, v_ref, "too few good samples in the window"))
            continue
        v = float(np.polyfit(t - t[0], q, 1)[0])
        u = _acting(data.u, j0, j1, delay)
        means = np.array([b.mean() for b in np.array_split(u, N_BLOCKS)])
        bv = np.array(
            [
                np.polyfit(tb - tb[0], qb, 1)[0]
                for tb, qb in zip(
                    np.array_split(t, N_BLOCKS), np.array_split(q, N_BLOCKS), strict=True
                )
            ]
        )
        reason = ""
        if np.any(np.abs(u) >= lim):
            reason = "torque at the limit in the window"
        elif v * v_ref <= 0.0 or float(bv.std()) > STEADY_SPREAD * abs(v):
            reason = "velocity not steady in the window (stick-slip, or not settled)"
        out.append(
            FrictionPoint(
                seg,
                v_ref,
                v,
                float(u.mean()),
                float(u.std()),
                float(means.std(ddof=1) / math.sqrt(N_BLOCKS)),
                reason,
            )
        )
    return out


# --------------------------------------------------------------------------- friction curve


def friction_curve(
    v: np.ndarray | float, fs: float, fc: float, vs: float, b: float, beta: float = 1.0
) -> np.ndarray:
    """F(v) = Fc + (Fs - Fc) exp(-(v/vs)^beta) + b v for speeds v >= 0 [Nm]."""
    v = np.asarray(v, dtype=float)
    return fc + (fs - fc) * np.exp(-((v / vs) ** beta)) + b * v


PARAM_NAMES = ("fs_nm", "fc_nm", "vs_rad_s", "b_nms_rad", "beta")


@dataclass
class FrictionFit:
    """The fitted Stribeck curve of one direction, with 95 % intervals and residuals."""

    direction: str
    params: dict[str, float]
    ci95: dict[str, float]  #: half-widths of the 95 % confidence intervals
    fitted: tuple[str, ...]  #: parameters the fit moved (the rest fixed)
    speeds_rad_s: list[float]  #: the points' speeds (0 = the breakaway mean)
    torques_nm: list[float]
    sigmas_nm: list[float]
    residuals_nm: list[float]  #: data - model at each point
    dof: int
    cost: float

    def branch(self) -> StribeckBranch:
        p = self.params
        return StribeckBranch(p["fs_nm"], p["fc_nm"], p["vs_rad_s"], p["beta"], p["b_nms_rad"])


def ci95(jac: np.ndarray, resid: np.ndarray, dof: int, sigma_dof: int | None = None) -> np.ndarray:
    """95 % half-widths from the Jacobian, cov = (J^T J)^-1 s2, Student t.

    Without ``sigma_dof`` the residuals' weights are relative: s2 = chi2/dof, t with the
    fit's dof. With it they are the points' standard errors (estimated with ``sigma_dof``
    degrees of freedom): s2 = max(1, chi2/dof) (scatter beyond them, model error,
    widens the interval; less never narrows it), t with ``sigma_dof`` unless widened.
    """
    chi2_dof = float(resid @ resid) / dof
    if sigma_dof is None or chi2_dof > 1.0:
        s2, q = chi2_dof, stats.t.ppf(0.975, dof)
    else:
        s2, q = 1.0, stats.t.ppf(0.975, sigma_dof)
    cov = np.linalg.pinv(jac.T @ jac) * s2
    return q * np.sqrt(np.clip(np.diag(cov), 0.0, None))


def fit_friction(
    direction: str, points: Sequence[FrictionPoint], fs: BreakawayStats | None, plan: Plan
) -> FrictionFit:
    """Weighted nonlinear least squares of the Stribeck curve for one direction."""
    ok = [p for p in points if not p.reason]
    v = [abs(p.v_rad_s) for p in ok]
    f = [abs(p.torque_nm) for p in ok]
    se = [p.se_nm for p in ok]
    # the constant-velocity points' uncertainty: their own and the curve's model error
    sig_list = [math.hypot(x, plan.fit.sigma_floor_nm) for x in se]
    if fs is not None:  # the breakaway mean is F(0) = Fs with its own error (onset model's)
        v, f, sig_list = [0.0, *v], [fs.mean_nm, *f], [max(fs.se_nm, 1e-9), *sig_list]
    beta_free = plan.fit.beta_free
    n_par = 5 if beta_free else 4
    if len(v) < n_par + 1 or len(ok) < n_par - 1:
        raise IdentifyError(
            f"friction fit, {direction} direction: {n_par} parameters need at least "
            f"{n_par + 1} points (the breakaway mean and {n_par - 1} or more constant-velocity "
            f"points), got {len(v)} ({len(ok)} constant-velocity"
            f"{', no breakaway' if fs is None else ''}; {len(points) - len(ok)} rejected): "
            "run more speeds (velocity.n_speeds) or the breakaway experiment"
        )
    va, fa = np.asarray(v), np.asarray(f)
    sig = np.asarray(sig_list)
    beta0 = plan.fit.beta

    def model(x: np.ndarray) -> np.ndarray:
        return friction_curve(va, x[0], x[1], x[2], x[3], x[4] if beta_free else beta0)

    def res(x: np.ndarray) -> np.ndarray:
        return (model(x) - fa) / sig

    order = np.argsort(va)
    hi2 = order[-2:]
    b0 = max(0.0, float(np.polyfit(va[hi2], fa[hi2], 1)[0])) if va[hi2[0]] != va[hi2[1]] else 0.0
    fs0 = fs.mean_nm if fs is not None else float(fa.max())
    fc0 = min(float(np.min(fa - b0 * va)), fs0)
    pos = va[va > 0]
    best = None
    lo = [0.0, 0.0, 1e-6, 0.0] + ([0.05] if beta_free else [])
    hi = [np.inf, np.inf, np.inf, np.inf] + ([20.0] if beta_free else [])
    for vs0 in np.geomspace(pos.min(), pos.max(), 6):
        start = [fs0, fc0, float(vs0), b0] + ([1.0] if beta_free else [])
        x0 = np.clip(start, np.array(lo) + 1e-9, None)
        r = optimize.least_squares(res, x0, bounds=(lo, hi), method="trf", x_scale="jac")
        if best is None or r.cost < best.cost:
            best = r
    assert best is not None
    dof = len(va) - n_par
    ci = ci95(best.jac, best.fun, dof, sigma_dof=N_BLOCKS - 1)
    x = best.x
    names = ("fs_nm", "fc_nm", "vs_rad_s", "b_nms_rad") + (("beta",) if beta_free else ())
    params = dict(zip(names, map(float, x), strict=True))
    params.setdefault("beta", beta0)
    return FrictionFit(
        direction=direction,
        params=params,
        ci95=dict(zip(names, map(float, ci), strict=True)),
        fitted=names,
        speeds_rad_s=list(map(float, va)),
        torques_nm=list(map(float, fa)),
        sigmas_nm=list(map(float, sig)),
        residuals_nm=list(map(float, fa - model(x))),
        dof=dof,
        cost=float(best.cost),
    )
