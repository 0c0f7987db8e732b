"""The critical observer gain L_c (thesis eqs. 14-16, with docs/model.md's errata).

For exact compensation (r = 1) the equilibrium set of the closed loop shrinks to
the origin when G(x) = (b + L J) x + g(x) is strictly increasing for x > 0, i.e.
when L > L_c with

    L_c = (-lambda - b) / J,     lambda = min over v > 0 of dg/dv   [Nm s/rad]

lambda is found numerically for any beta
(:func:`rt_ctrl.friction.stribeck.min_slope`, a golden-section search on the
unimodal slope). Closed forms serve as checks: beta = 1 gives lambda = -(Fs - Fc)/vs
(the infimum, reached as v -> 0+), beta > 1 gives lambda = -eta (Fs - Fc)/vs with
eta = (beta - 1) exp(-(beta - 1)/beta) / ((beta - 1)/beta)**(1/beta) (eq. 16), and
beta < 1 has an unbounded slope at v = 0+: lambda = -inf, no finite L_c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rt_ctrl.config import Config
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import Stribeck, StribeckBranch, min_slope


def min_slope_closed_form(br: StribeckBranch) -> float:
    """lambda from the closed forms of eqs. (15)-(16) (the check on :func:`min_slope`)."""
    dfs = br.fs_nm - br.fc_nm
    if br.beta < 1.0:
        return -math.inf if dfs > 0.0 else (math.inf if dfs < 0.0 else 0.0)
    if br.beta == 1.0:
        eta = 1.0
    else:
        k = (br.beta - 1.0) / br.beta
        eta = (br.beta - 1.0) * math.exp(-k) / k ** (1.0 / br.beta)
    return -eta * dfs / br.vs_rad_s


def critical_gain(br: StribeckBranch, inertia_kgm2: float, b_nms_rad: float | None = None) -> float:
    """L_c = (-lambda - b)/J [1/s]; b defaults to the branch's own viscous coefficient."""
    b = br.b_nms_rad if b_nms_rad is None else b_nms_rad
    return (-min_slope(br).slope_nms_rad - b) / inertia_kgm2


def observer_decay_rate(b_nms_rad: float, inertia_kgm2: float, L: float) -> float:
    """Decay rate b/J + L [1/s] of the observer error e = q' - qhat (exact model)."""
    return b_nms_rad / inertia_kgm2 + L


@dataclass(frozen=True, slots=True)
class CriticalGainRow:
    """L_c of one parameter set ('mean', 'positive' or 'negative')."""

    name: str
    lambda_nms_rad: float  #: min slope of g, found numerically
    lambda_closed_form_nms_rad: float  #: the same from eqs. (15)-(16)
    speed_at_min_rad_s: float  #: where the minimum slope occurs (0: at v -> 0+)
    b_nms_rad: float
    critical_gain_per_s: float  #: L_c [1/s]
    critical_gain_closed_form_per_s: float


def critical_gains(friction: Stribeck, inertia_kgm2: float) -> list[CriticalGainRow]:
    """L_c for the mean set and each direction of ``friction`` (each with its own b)."""
    mean = friction.select(FrictionSet.MEAN).positive
    rows = []
    sets = (("mean", mean), ("positive", friction.positive), ("negative", friction.negative))
    for name, br in sets:
        ms = min_slope(br)
        lam_cf = min_slope_closed_form(br)
        rows.append(
            CriticalGainRow(
                name=name,
                lambda_nms_rad=ms.slope_nms_rad,
                lambda_closed_form_nms_rad=lam_cf,
                speed_at_min_rad_s=ms.speed_rad_s,
                b_nms_rad=br.b_nms_rad,
                critical_gain_per_s=(-ms.slope_nms_rad - br.b_nms_rad) / inertia_kgm2,
                critical_gain_closed_form_per_s=(-lam_cf - br.b_nms_rad) / inertia_kgm2,
            )
        )
    return rows


def verdict_gain(cfg: Config) -> tuple[str, float]:
    """(set name, L_c) that decides a verdict on the configured L: the compensator's set.

    With the mean set that is the mean L_c (the mean b is the observer's too).
    With per-direction compensation both sides' sets must vanish, each side's G
    having that branch's slope and the observer's mean b: the larger of the two.
    """
    J = cfg.model.inertia_kgm2
    fm = cfg.model.stribeck(FrictionSet.ASYMMETRIC)
    if cfg.controller.friction_set == "mean":
        return "mean", critical_gains(fm, J)[0].critical_gain_per_s
    b_obs = cfg.model.observer_b_nms_rad  # the firmware's observer's
    sides = {
        "positive": critical_gain(fm.positive, J, b_obs),
        "negative": critical_gain(fm.negative, J, b_obs),
    }
    name = max(sides, key=lambda n: sides[n])
    return name, sides[name]
