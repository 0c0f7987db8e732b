"""The breakaway torque from the dynamics of the onset, not from where the counts first move.

Why the counts alone are biased: once a ramp's torque passes Fs the arm slips, but
only just: with the Stribeck curve falling from Fs the excess torque grows the motion
like exp(gamma t), gamma = (-g'(0+) - b)/J (94 1/s and 55 1/s for Table 4.1's two
directions: their critical gains), from an excess of a few 1e-5 Nm. It takes 40 to 60 ms
to move the two or more counts (with encoder noise, more) that tell motion from rest,
and the ramp rises all the while: at 0.02 Nm/s the torque "at the onset" is then
0.001 Nm, 0.2 % of Fs, above the true breakaway, on every ramp alike. A slower ramp
shrinks the bias only in proportion, and a tighter detection is noise.

What this module does instead (:func:`onset_torque`): the model of the onset. The arm
at rest breaks away in the first period whose acting torque T exceeds Fs; from there it
slips, J v' = T(t) - g(v) - b v with g the direction's Stribeck curve through Fs
(g(0+) = Fs), while the ramp rises (no sticking: the torque only grows). Fs is the
value whose predicted displacement x(t), in counts, fits the measured counts of the
ramp from its rest to its end best (least squares; the rest position's part of a count
is fitted with it). The curve's Fc, vs, beta, b and J come from the other fits (the
identification iterates: the first curve fit uses the counts' onset), so an error in
them moves Fs only through gamma's error: about rate x 7 / gamma x (relative error
of gamma), 2e-5 Nm for a 5 % error at 0.02 Nm/s; :func:`onset_sensitivity` measures it
for the interval. The slip is integrated by classical RK4 at ``RK4_PER_PERIOD`` steps a
period (x to 1e-10 counts over a ramp's end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from rt_ctrl.friction.stribeck import StribeckBranch

RK4_PER_PERIOD = 8
#: values of Fs tried over the window before the refinement (the misfit is flat where
#: the model's onset falls outside the window)
GRID = 24
#: the window starts this long before the counts' onset [s] (rest, for the offset)
BEFORE_S = 0.1


@dataclass(frozen=True)
class OnsetData:
    """One ramp's samples in its own direction: what :func:`onset_torque` fits.

    torque_nm[j] is the |torque| acting over the period that ends at sample j
    (non-decreasing: the ramp), counts[j] the measured counts from the rest median,
    signed by the ramp's direction.
    """

    torque_nm: np.ndarray
    counts: np.ndarray
    period_s: float
    counts_per_rad: float


def displacement(
    data: OnsetData, fs_nm: float, branch: StribeckBranch, inertia_kgm2: float
) -> np.ndarray:
    """The model's displacement [rad] at each sample if the arm breaks away at fs_nm."""
    T = data.torque_nm
    n = len(T)
    x_out = np.zeros(n)
    above = np.flatnonzero(fs_nm < T)
    if not len(above):
        return x_out
    fc, dfs = branch.fc_nm, fs_nm - branch.fc_nm
    vs, beta, b = branch.vs_rad_s, branch.beta, branch.b_nms_rad
    exp = math.exp
    h = data.period_s / RK4_PER_PERIOD
    inv_j = 1.0 / inertia_kgm2

    def acc(v: float, tq: float) -> float:
        s = v / vs
        g = fc + dfs * (exp(-s) if beta == 1.0 else exp(-(s**beta)))
        return (tq - g - b * v) * inv_j

    x = v = 0.0
    for j in range(int(above[0]), n):
        tq = float(T[j])
        for _ in range(RK4_PER_PERIOD):
            k1 = acc(v, tq)
            k2 = acc(v + 0.5 * h * k1, tq)
            k3 = acc(v + 0.5 * h * k2, tq)
            k4 = acc(v + h * k3, tq)
            x += h * (v + h / 6.0 * (k1 + k2 + k3))
            v += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            if v < 0.0:  # the slip model ends where the arm would stick again
                v = 0.0
        x_out[j] = x
    return x_out


def _misfit(data: OnsetData, fs_nm: float, branch: StribeckBranch, J: float) -> float:
    pred = displacement(data, fs_nm, branch, J) * data.counts_per_rad
    resid = data.counts - pred
    resid -= resid.mean()  # the rest position's sub-count offset, fitted
    return float(resid @ resid)


def onset_torque(
    data: OnsetData, branch: StribeckBranch, inertia_kgm2: float, lo_nm: float, hi_nm: float
) -> float:
    """The breakaway torque Fs in [lo_nm, hi_nm] whose onset fits the counts best: the
    best of a grid of ``GRID`` values, refined by bounded Brent between its neighbours."""
    grid = np.linspace(lo_nm, hi_nm, GRID)
    cost = [_misfit(data, float(fs), branch, inertia_kgm2) for fs in grid]
    k = int(np.argmin(cost))
    a, b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, GRID - 1)])
    res = optimize.minimize_scalar(
        lambda fs: _misfit(data, fs, branch, inertia_kgm2),
        bounds=(a, b),
        method="bounded",
        options={"xatol": 1e-8},
    )
    return float(res.x) if res.fun <= cost[k] else float(grid[k])


def onset_sensitivity(
    data: OnsetData, branch: StribeckBranch, inertia_kgm2: float, fs_nm: float, rel: float
) -> float:
    """|change of Fs| [Nm] when gamma's parts (vs and J) are off by the share ``rel``
    (each alone, the larger): the model's part of the interval."""
    # a few dozen periods of the ramp around fs: the shift is a few periods at most
    step = float(np.median(np.diff(data.torque_nm))) if len(data.torque_nm) > 1 else 0.0
    half = max(40.0 * step, 1e-6 * abs(fs_nm))
    lo, hi = fs_nm - half, fs_nm + half
    out = 0.0
    slower = StribeckBranch(
        branch.fs_nm, branch.fc_nm, branch.vs_rad_s * (1.0 + rel), branch.beta, branch.b_nms_rad
    )
    for br, J in ((slower, inertia_kgm2), (branch, inertia_kgm2 * (1.0 + rel))):
        out = max(out, abs(onset_torque(data, br, J, lo, hi) - fs_nm))
    return out
