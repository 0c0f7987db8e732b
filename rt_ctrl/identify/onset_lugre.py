"""The breakaway torque of an arm that creeps before it breaks away: the LuGre onset model.

The Stribeck onset model (:mod:`rt_ctrl.identify.onset`) has the arm rigid until the
torque passes Fs. A dynamic-friction arm is not: below breakaway its bristles creep,
dq = dT / (sigma0 (1 - T / g(v))), and as T nears g the creep speeds up, g falls with
the speed, and the creep folds into the slip at a torque below Fs (by about
2 sqrt(((Fs - Fc) / vs) Fs T' / sigma0) at a slow ramp rate T'), or, on a soft arm, the
ramp ends at its detection counts while still creeping. The Stribeck model then puts
Fs at that fold or lower: 0.5 to 6 % low on the LuGre arms of the coverage benchmark.

This model is the LuGre arm itself (Canudas de Wit et al. 1995, as the plant's law):

    J v' = T - sigma0 z - sigma1 z' - b v,   z' = v - sigma0 |v| z / g(v),
    g(v) = Fc + (Fs - Fc) exp(-(|v| / vs)^beta)

with sigma0 as identified (the presliding experiment, or the ramps' creep), sigma1 the
config's (no experiment here determines it), the direction's curve (Fc, vs, beta, b)
and J. Over the ramp's window up to ``WINDOW_S`` before its end the arm creeps
quasi-statically, q = q_a + Phi(T; Fs) / sigma0 with Phi(T) = -Fs ln(1 - T / Fs) (g at
the creep's speed, a few 1e-5 rad/s, is Fs to 1e-4 of its excess over T: a soft arm's
ramp ends in this creep, and the creep's size over the window tells its pole Fs); from
there (F = T, sigma0 z = T, v = T' / (sigma0 (1 - T / Fs))) it is integrated by RK4 at
steps of ``RK4_PHASE`` rad of the bristles' oscillation and damping (at least 2 a period),
for many values of Fs at once; Fs is the value whose displacement fits the ramp's counts
best (least squares, the offset of the creep before the window fitted with it), found
on a grid refined twice around its best point. :func:`lugre_onset_error` gives the
model's part of the interval: how far Fs moves when sigma0 is at either end of its
interval, sigma1 at half or twice the config's, vs or J off by their share either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rt_ctrl.friction.stribeck import StribeckBranch
from rt_ctrl.identify.fit import BreakawayPoint, ExperimentData, _onset_data
from rt_ctrl.identify.onset import OnsetData
from rt_ctrl.identify.plan import Plan

#: RK4 steps a period: enough for this share of a radian per step of the bristles'
#: oscillation sqrt(sigma0 / J) and of their damping sigma1 / J, at least 2
RK4_PHASE = 0.35
#: the arm is integrated over this long before the ramp's end [s], and before that
#: taken in quasi-static creep, over at most ``CREEP_S`` more of the ramp's window
WINDOW_S = 0.4
CREEP_S = 3.0
#: values of Fs tried per round, and the rounds (each spans two steps of the last)
GRID = 40
ROUNDS = 3
#: Fs is sought from this share below the window's last torque to this share above it
BELOW, ABOVE = 0.03, 0.25
#: sigma1 (not determined) is taken as the config's, off by this factor either way
SIGMA1_FACTOR = 2.0


@dataclass(frozen=True)
class Bristles:
    """The dynamic parameters the model takes: sigma0 [Nm/rad], sigma1 [Nm s/rad]."""

    sigma0_nm_rad: float
    sigma1_nms_rad: float


def lugre_displacement(
    data: OnsetData,
    fs_nm: np.ndarray,
    branch: StribeckBranch,
    inertia_kgm2: float,
    bristles: Bristles,
    fc_share: float | None = None,
) -> np.ndarray:
    """The model's displacement [rad] from the window's start, one row per value of Fs
    (with ``fc_share``, Fc = that share of each Fs instead of the branch's)."""
    T = data.torque_nm
    fs = np.atleast_1d(np.asarray(fs_nm, dtype=float))
    n = len(T)
    out = np.zeros((len(fs), n))
    s0, s1 = bristles.sigma0_nm_rad, bristles.sigma1_nms_rad
    vs, beta, b = branch.vs_rad_s, branch.beta, branch.b_nms_rad
    fc = branch.fc_nm if fc_share is None else fc_share * fs
    dfs = fs - fc
    inv_j = 1.0 / inertia_kgm2
    rate = max(math.sqrt(s0 * inv_j), s1 * inv_j)
    n_sub = max(2, math.ceil(rate * data.period_s / RK4_PHASE))
    h = data.period_s / n_sub
    k = min(20, n - 1)
    tdot = max((float(T[k]) - float(T[0])) / (k * data.period_s), 0.0) if k > 0 else 0.0
    # quasi-static creep at the start: F = T, and the creep's speed at that torque
    z = np.full(len(fs), float(T[0]) / s0)
    ratio = np.minimum(float(T[0]) / fs, 0.999)
    v = tdot / (s0 * (1.0 - ratio))
    x = np.zeros(len(fs))

    def deriv(v: np.ndarray, z: np.ndarray, tq: float) -> tuple[np.ndarray, np.ndarray]:
        av = np.abs(v)
        g = fc + dfs * np.exp(-((av / vs) ** beta))
        dz = v - s0 * av * z / g
        return dz, (tq - s0 * z - s1 * dz - b * v) * inv_j

    with np.errstate(all="ignore"):  # a far-off Fs may diverge: its misfit is inf
        for j in range(n):
            tq = float(T[j])
            for _ in range(n_sub):
                z1, a1 = deriv(v, z, tq)
                v2, zz2 = v + 0.5 * h * a1, z + 0.5 * h * z1
                z2, a2 = deriv(v2, zz2, tq)
                v3, zz3 = v + 0.5 * h * a2, z + 0.5 * h * z2
                z3, a3 = deriv(v3, zz3, tq)
                v4, zz4 = v + h * a3, z + h * z3
                z4, a4 = deriv(v4, zz4, tq)
                x = x + h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
                z = z + h / 6.0 * (z1 + 2.0 * z2 + 2.0 * z3 + z4)
                v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            out[:, j] = x
    return out


def window(data: OnsetData) -> OnsetData:
    """The last ``CREEP_S`` of a ramp's window at most (the model starts there)."""
    n = round(CREEP_S / data.period_s)
    if len(data.torque_nm) <= n:
        return data
    return OnsetData(data.torque_nm[-n:], data.counts[-n:], data.period_s, data.counts_per_rad)


def predicted_counts(
    data: OnsetData,
    fs: np.ndarray,
    branch: StribeckBranch,
    J: float,
    bristles: Bristles,
    fc_share: float | None = None,
) -> np.ndarray:
    """The model's counts (one row per Fs): the quasi-static creep Phi(T; Fs) / sigma0 up
    to ``WINDOW_S`` before the end, the LuGre arm integrated from there."""
    T = data.torque_nm
    n_ode = min(round(WINDOW_S / data.period_s), len(T))
    js = len(T) - n_ode
    fs = np.atleast_1d(fs)[:, None]
    with np.errstate(all="ignore"):  # T beyond Fs: no creep, an infinite misfit
        phi = -fs * np.log1p(-T[None, : js + 1] / fs) / bristles.sigma0_nm_rad
    tail = OnsetData(T[js:], data.counts[js:], data.period_s, data.counts_per_rad)
    x = lugre_displacement(tail, fs[:, 0], branch, J, bristles, fc_share) + phi[:, js : js + 1]
    return np.concatenate([phi[:, :js], x], axis=1) * data.counts_per_rad


def _misfit(
    data: OnsetData,
    fs: np.ndarray,
    branch: StribeckBranch,
    J: float,
    bristles: Bristles,
    fc_share: float | None,
) -> np.ndarray:
    pred = predicted_counts(data, fs, branch, J, bristles, fc_share)
    with np.errstate(all="ignore"):  # a diverged or impossible Fs: an infinite misfit
        resid = data.counts[None, :] - pred
        resid -= resid.mean(axis=1, keepdims=True)  # the offset: the creep before the window
        cost = np.einsum("ij,ij->i", resid, resid)
    return np.where(np.isfinite(cost), cost, np.inf)


def lugre_onset_torque(
    data: OnsetData,
    branch: StribeckBranch,
    inertia_kgm2: float,
    bristles: Bristles,
    fc_share: float | None = None,
) -> float:
    """Fs [Nm] whose LuGre creep and slip fit the ramp's counts best (module docstring);
    with ``fc_share`` (a curve no experiment here measured: the prior's) Fc is that share
    of each Fs tried, the prior's shape, not its level."""
    w = window(data)
    first, last = float(w.torque_nm[0]), float(w.torque_nm[-1])
    lo, hi = max((1.0 - BELOW) * last, first), (1.0 + ABOVE) * last
    best = lo
    for _ in range(ROUNDS):
        grid = np.linspace(lo, hi, GRID)
        cost = _misfit(w, grid, branch, inertia_kgm2, bristles, fc_share)
        i = int(np.argmin(cost))
        best = float(grid[i])
        step = (hi - lo) / (GRID - 1)
        lo, hi = max(best - step, first), best + step
    return best


def lugre_onset_error(
    data: OnsetData,
    branch: StribeckBranch,
    inertia_kgm2: float,
    bristles: Bristles,
    fs_nm: float,
    sigma0_range: tuple[float, float],
    rel: float,
    fc_share: float | None = None,
) -> float:
    """|change of Fs| [Nm], the largest when sigma0 is at either end of ``sigma0_range``,
    sigma1 off by ``SIGMA1_FACTOR``, vs or J off by the share ``rel`` either way (on the
    prior's curve the fold's slope (Fs - Fc) / vs is that uncertain): the model's part."""
    cases = [Bristles(s, bristles.sigma1_nms_rad) for s in sigma0_range] + [
        Bristles(bristles.sigma0_nm_rad, bristles.sigma1_nms_rad * f)
        for f in (1.0 / SIGMA1_FACTOR, SIGMA1_FACTOR)
    ]
    out = 0.0
    for br in cases:
        out = max(out, abs(lugre_onset_torque(data, branch, inertia_kgm2, br, fc_share) - fs_nm))
    for f in (max(1.0 - rel, 0.2), 1.0 + rel):
        other = StribeckBranch(
            branch.fs_nm, branch.fc_nm, branch.vs_rad_s * f, branch.beta, branch.b_nms_rad
        )
        for brn, J in ((other, inertia_kgm2), (branch, inertia_kgm2 * f)):
            out = max(out, abs(lugre_onset_torque(data, brn, J, bristles, fc_share) - fs_nm))
    return out if math.isfinite(out) else abs(fs_nm)


def lugre_onsets(
    data: ExperimentData,
    plan: Plan,
    points: Sequence[BreakawayPoint],
    branches: dict[float, StribeckBranch],
    inertia_kgm2: float,
    counts_per_rad: float,
    bristles: Bristles,
    fc_share: dict[float, float | None],
) -> None:
    """Replace each accepted ramp's fs_nm by the LuGre model's onset; in place."""
    for p in points:
        if p.fs_counts_nm is None or p.reason:
            continue
        od = _onset_data(data, plan, p, counts_per_rad)
        p.fs_nm = lugre_onset_torque(
            od, branches[p.direction], inertia_kgm2, bristles, fc_share[p.direction]
        )


def lugre_model_error(
    data: ExperimentData,
    plan: Plan,
    points: Sequence[BreakawayPoint],
    branch: StribeckBranch,
    direction: float,
    inertia_kgm2: float,
    counts_per_rad: float,
    bristles: Bristles,
    sigma0_range: tuple[float, float],
    rel: float,
    fc_share: float | None = None,
) -> float:
    """The LuGre onset model's part of Fs's interval [Nm] (a 95 % deviation), from the
    first accepted ramp of ``direction`` (:func:`lugre_onset_error`), with the ramp's
    rise over one period."""
    for p in points:
        if p.direction != direction or p.fs_nm is None:
            continue
        od = _onset_data(data, plan, p, counts_per_rad)
        err = lugre_onset_error(
            od, branch, inertia_kgm2, bristles, float(p.fs_nm), sigma0_range, rel, fc_share
        )
        step = float(np.median(np.diff(od.torque_nm))) if len(od.torque_nm) > 1 else 0.0
        return math.hypot(err, step)
    return 0.0
