"""Equilibrium sets of the closed loop of docs/model.md, solved exactly from G(x).

With x1 = q, x2 = qhat, x3 = q' - qhat the equilibria are x3 = -x2 (the arm at
rest), x1 = -k x2 with k = (L J + b + kd)/kp, and the torque on the stuck arm

    G(x2) = (b + L J) x2 + r Ffhat(x2)

must fit inside the stiction band [-Fs_neg, +Fs_pos]. Here b is the observer's
viscous coefficient (the firmware uses the mean of the model's two), Ffhat the
compensator's friction and Fs the plant's stiction.

Sign handling (asymmetric friction): a point with x2 > 0 pushes the stuck arm in
the positive direction (G > 0), so it uses the compensator's positive branch and
is held by the plant's positive stiction Fs_pos; it sits at x1 < 0 (the arm stops
short below the set-point). x2 < 0 mirrors this with the negative branches and
x1 > 0. Each side is solved on its own, for x = |x2| > 0:

    H(x) = c x + r g(x) - Fs,    c = b + L J

G'(x) = c + r g'(x) and g' is unimodal (one minimum at the speed of
:func:`~rt_ctrl.friction.stribeck.min_slope`), so G has at most three
monotone pieces. Their ends are found by bisection on G', the roots of H on
each piece by bisection on H, all to machine precision: no grid. The origin is
always an equilibrium; a side's set is the union of the intervals where H <= 0
(one interval [0, x*] for r <= 1, possibly [x_a, x_b] away from 0 for r > 1).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from rt_ctrl.config import Config
from rt_ctrl.errors import LawError
from rt_ctrl.friction.law import FrictionLaw
from rt_ctrl.friction.stribeck import Stribeck, min_slope

_BISECT_ITER = 200


def stribeck_of(law: FrictionLaw, key: str) -> Stribeck:
    """``law`` as Stribeck branches for the seed's theory, or LawError naming ``key``."""
    branches = law.stribeck_branches()
    if branches is None:
        raise LawError(
            f"{key}: the seed's theory (critical gain, equilibrium sets, the continuous loop) "
            f"is for Stribeck-type friction laws (stribeck, coulomb, coulomb_viscous), "
            f"not {law.name}"
        )
    return law if isinstance(law, Stribeck) else Stribeck(*branches)


@dataclass(frozen=True, slots=True)
class ClosedLoopParams:
    """Parameters of the continuous closed loop of docs/model.md (q_ref = 0).

    inertia_kgm2: J; observer_b_nms_rad: b in the observer and in G (the firmware
    uses the mean of the model's two); compensator: the friction model Ffhat of
    u_fc = r Ffhat(qhat); plant: the friction acting on the arm (its stiction
    bounds the set, its Stribeck curve and viscous b act while slipping);
    kp [Nm/rad], kd [Nm s/rad], L [1/s], r [-]: the gains.
    """

    inertia_kgm2: float
    observer_b_nms_rad: float
    compensator: Stribeck
    plant: Stribeck
    kp: float
    kd: float
    L: float
    r: float

    @classmethod
    def from_config(cls, cfg: Config, **gains: float | None) -> ClosedLoopParams:
        """The closed loop of a run configuration; kp/kd/L/r keywords override it."""
        c = cfg.controller
        p = cls(
            inertia_kgm2=cfg.model.inertia_kgm2,
            observer_b_nms_rad=cfg.model.observer_b_nms_rad,
            compensator=stribeck_of(cfg.compensator_friction(), "controller.friction_law"),
            plant=stribeck_of(cfg.plant_friction(), "plant.friction_law"),
            kp=c.kp,
            kd=c.kd,
            L=c.L,
            r=c.r,
        )
        return p.with_gains(**gains)

    def with_gains(self, **gains: float | None) -> ClosedLoopParams:
        """A copy with some of kp, kd, L, r replaced (None keeps the value)."""
        changes: dict[str, Any] = {k: float(v) for k, v in gains.items() if v is not None}
        return replace(self, **changes)

    @property
    def position_per_estimate_s(self) -> float:
        """k = (L J + b + kd)/kp [s]: |x1| = k |x2| on the equilibrium set (inf if kp = 0)."""
        num = self.L * self.inertia_kgm2 + self.observer_b_nms_rad + self.kd
        return math.inf if self.kp == 0.0 else num / self.kp


@dataclass(frozen=True, slots=True)
class SideSet:
    """The equilibrium set on one side: intervals of |x2| [rad/s] where G fits the band.

    sign: +1 for x2 > 0 (x1 < 0), -1 for x2 < 0 (x1 > 0). ``intervals`` are closed
    intervals (lo, hi) of |x2|; empty when only the origin is left on this side.
    An interval with lo = 0 is attached to the origin.
    """

    sign: int
    intervals: tuple[tuple[float, float], ...]
    stiction_nm: float  #: the plant's Fs on this side [Nm]

    @property
    def max_abs_x2(self) -> float:
        return max((hi for _, hi in self.intervals), default=0.0)

    @property
    def min_abs_x2(self) -> float:
        """The nearest non-zero equilibrium to the origin (0 if attached to it)."""
        return min((lo for lo, _ in self.intervals), default=0.0)


@dataclass(frozen=True, slots=True)
class EquilibriumSet:
    """The whole equilibrium set: both sides, and the position error they allow."""

    params: ClosedLoopParams
    positive: SideSet  #: x2 > 0, x1 < 0
    negative: SideSet  #: x2 < 0, x1 > 0

    @property
    def max_abs_x1_rad(self) -> float:
        """The worst steady-state position error max |x1| over the set [rad]."""
        k = self.params.position_per_estimate_s
        m = max(self.positive.max_abs_x2, self.negative.max_abs_x2)
        return 0.0 if m == 0.0 else k * m

    def x1_interval_rad(self, side: SideSet) -> tuple[float, float]:
        """(min, max) of x1 over one side's non-zero points [rad] (0, 0 if none)."""
        k = self.params.position_per_estimate_s
        if not side.intervals:
            return (0.0, 0.0)
        a, b = -side.sign * k * side.min_abs_x2, -side.sign * k * side.max_abs_x2
        return (min(a, b) + 0.0, max(a, b) + 0.0)  # + 0.0: no negative zero

    @property
    def is_origin_only(self) -> bool:
        return not self.positive.intervals and not self.negative.intervals

    def contains_x1(self, x1_rad: float, tol_rad: float = 0.0) -> bool:
        """Whether a rest position x1 lies in the set (within tol_rad)."""
        if abs(x1_rad) <= tol_rad:
            return True
        side = self.positive if x1_rad < 0.0 else self.negative
        k = self.params.position_per_estimate_s
        x = abs(x1_rad) / k
        tol_x = tol_rad / k
        return any(lo - tol_x <= x <= hi + tol_x for lo, hi in side.intervals)


def _bisect(f: Callable[[float], float], lo: float, hi: float) -> float:
    """A root of f in [lo, hi], given f(lo) and f(hi) of opposite signs (or zero)."""
    flo = f(lo)
    for _ in range(_BISECT_ITER):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        fm = f(mid)
        if (fm <= 0.0) == (flo <= 0.0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def side_set(p: ClosedLoopParams, sign: int) -> SideSet:
    """The equilibrium set on one side (sign +1: x2 > 0, sign -1: x2 < 0)."""
    br = p.compensator.branch(float(sign))
    fs = p.plant.branch(float(sign)).fs_nm
    c = p.observer_b_nms_rad + p.L * p.inertia_kgm2
    r = p.r

    def H(x: float) -> float:
        # H <= 0 is the stick test (Stribeck.sticks) of the torque on this side,
        # kept as a residual: the set's ends are its roots.
        # G(0+) uses the limit g(0+) = Fs_comp: the origin itself is treated apart.
        return c * x + r * br.g(x) - fs

    def dG(x: float) -> float:
        return c + r * float(br.dg(x)) if x > 0.0 else c + r * min_slope_at0

    gmin = min(br.fc_nm, br.fs_nm)
    x_max = (fs - r * gmin) / c  # G >= c x + r min(g), so no equilibrium beyond
    if x_max <= 0.0:
        return SideSet(sign, (), fs)
    ms = min_slope(br)
    min_slope_at0 = float(br.dg(0.0)) if br.beta >= 1.0 else -math.inf
    v_star = ms.speed_rad_s
    # Ends of the monotone pieces of G inside (0, x_max).
    breaks = [0.0]
    if r > 0.0 and c + r * ms.slope_nms_rad < 0.0:
        if v_star > 0.0 and dG(0.0) > 0.0:
            breaks.append(_bisect(dG, 0.0, v_star))  # G rises, then falls from here
        hi = max(v_star, x_max)
        while dG(hi) <= 0.0:
            hi *= 2.0
        breaks.append(_bisect(dG, max(v_star, 0.0), hi))  # G falls, then rises from here
    breaks = [*sorted(b for b in breaks if b < x_max), x_max]
    # Roots of H on each monotone piece.
    points = [breaks[0]]
    for lo, hi in itertools.pairwise(breaks):
        hlo = r * br.fs_nm - fs if lo == 0.0 else H(lo)
        hhi = H(hi)
        if (hlo < 0.0 < hhi) or (hhi < 0.0 < hlo):
            points.append(_bisect(H, lo, hi))
        points.append(hi)
    points = sorted(set(points))
    # Keep the pieces where H <= 0 (test the middle), merging neighbours.
    intervals: list[list[float]] = []
    for lo, hi in itertools.pairwise(points):
        if hi <= lo or H(0.5 * (lo + hi)) > 0.0:
            continue
        if intervals and intervals[-1][1] == lo:
            intervals[-1][1] = hi
        else:
            intervals.append([lo, hi])
    return SideSet(sign, tuple((lo, hi) for lo, hi in intervals), fs)


def equilibrium_set(p: ClosedLoopParams) -> EquilibriumSet:
    """Both sides of the equilibrium set of ``p``."""
    return EquilibriumSet(p, side_set(p, +1), side_set(p, -1))
