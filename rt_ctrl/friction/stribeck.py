"""``stribeck``: dry friction with the Stribeck curve and viscous friction, per direction.

Sign convention: friction opposes motion, ``F(v) = g(|v|) sgn(v) + b v`` for v != 0,
with the Stribeck curve

    g(v) = Fc + (Fs - Fc) * exp(-(|v| / vs) ** beta)

and at v = 0 the set-valued stiction ``F(0) in [-Fs_neg, +Fs_pos]``. Each direction
has its own parameters (a :class:`StribeckBranch`, one column of thesis Table 4.1).
This is the seed's model: its critical gain and equilibrium sets are theory for it
(:mod:`rt_ctrl.analysis`), and the other static laws are its special cases or
variants (``coulomb``: Fs = Fc, no viscous part; ``karnopp``: a zero-velocity band).

Parameters default to thesis Table 4.1 (identified on the rig). The thesis rounds
the means to 0.3939 and 0.0753; the unrounded means below are what give its
critical gain L_c = 73.07.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from rt_ctrl.friction import libm
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck_dry import StribeckDry
from rt_ctrl.friction.stribeck_slip import NEWTON_LAST_STEP_RAD_S as NEWTON_LAST_STEP_RAD_S
from rt_ctrl.friction.stribeck_slip import NEWTON_MAX_ITER as NEWTON_MAX_ITER
from rt_ctrl.friction.stribeck_slip import slip_speed as _slip_speed

#: Link plus driveline inertia identified on the rig [kg m^2/rad].
INERTIA_KGM2 = 0.026


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
#: Golden-section stops when the bracket is below this fraction of vs: the slope
#: is quadratic near its minimum, so lambda is then exact to ~1e-24 relative.
_REL_TOL = 1e-12


@dataclass(frozen=True, slots=True)
class StribeckBranch:
    """Friction for one direction of motion (one column of Table 4.1).

    fs_nm: static (breakaway) friction [Nm]; fc_nm: Coulomb level [Nm];
    vs_rad_s: Stribeck velocity [rad/s]; beta: Stribeck shape [-];
    b_nms_rad: viscous coefficient [Nm s/rad].
    """

    fs_nm: float
    fc_nm: float
    vs_rad_s: float
    beta: float
    b_nms_rad: float

    def g(self, speed: float) -> float:
        """Stribeck curve g at ``speed = |v| >= 0`` [rad/s] -> [Nm] (math, scalar)."""
        try:
            return _stribeck(speed, self, math.exp)
        except OverflowError:  # (|v|/vs)**beta beyond a float: exp(-inf) = 0, g is exactly Fc
            return self.fc_nm

    def g_array(self, speed: np.ndarray) -> np.ndarray:
        """Stribeck curve g over an array of speeds |v| >= 0 (numpy, vectorised; each
        element g's bits, :mod:`rt_ctrl.friction.libm`)."""
        return _stribeck(np.abs(speed), self, libm.exp, libm.power)

    def dg(self, speed: np.ndarray | float) -> np.ndarray | float:
        """Slope dg/d|v| [Nm s/rad] at speed > 0 (numpy-friendly)."""
        s = np.asarray(speed, dtype=float) / self.vs_rad_s
        return (
            -(self.fs_nm - self.fc_nm)
            * self.beta
            / self.vs_rad_s
            * libm.power(s, self.beta - 1.0)
            * libm.exp(-libm.power(s, self.beta))
        )


def _stribeck(speed: Any, br: StribeckBranch, exp: Any, power: Any = pow) -> Any:
    # Written once for floats and arrays so that the scalar and vector paths cannot drift.
    return br.fc_nm + (br.fs_nm - br.fc_nm) * exp(-power(speed / br.vs_rad_s, br.beta))


def mean_branch(a: StribeckBranch, b: StribeckBranch) -> StribeckBranch:
    """The parameter-wise mean of two branches (the thesis' symmetric model)."""
    return StribeckBranch(
        fs_nm=0.5 * (a.fs_nm + b.fs_nm),
        fc_nm=0.5 * (a.fc_nm + b.fc_nm),
        vs_rad_s=0.5 * (a.vs_rad_s + b.vs_rad_s),
        beta=0.5 * (a.beta + b.beta),
        b_nms_rad=0.5 * (a.b_nms_rad + b.b_nms_rad),
    )


def scaled_branch(br: StribeckBranch, r: float) -> StribeckBranch:
    """The branch with its dry friction (Fs and Fc) times r; vs, beta and b kept."""
    return StribeckBranch(r * br.fs_nm, r * br.fc_nm, br.vs_rad_s, br.beta, br.b_nms_rad)


@dataclass(frozen=True, slots=True)
class MinSlope:
    """Minimum slope of g: lambda [Nm s/rad] and the speed where it occurs [rad/s]."""

    slope_nms_rad: float
    speed_rad_s: float


def min_slope(br: StribeckBranch) -> MinSlope:
    """lambda = min over v > 0 of dg/dv, found by golden-section search (any beta > 0).

    dg/dv is unimodal in v (it falls from dg(0+) to one minimum, then rises towards
    0), so a golden-section search over a bracket scaled by vs converges to the
    minimum without derivatives of g; beta < 1 has an unbounded slope at 0+.
    """
    dfs = br.fs_nm - br.fc_nm
    if dfs == 0.0:
        return MinSlope(0.0, 0.0)
    if br.beta < 1.0:
        # s**(beta-1) diverges at 0+: the Stribeck curve starts vertically.
        return MinSlope(-math.inf if dfs > 0.0 else math.inf, 0.0)

    def slope(v: float) -> float:
        return float(br.dg(v))

    lo, hi = 0.0, 2.0 * br.vs_rad_s
    # The minimum lies below vs for every beta >= 1; widen anyway if the upper end
    # still falls (a guard against parameters this reasoning did not foresee).
    while slope(hi) < slope(0.5 * hi) and hi < 1e6 * br.vs_rad_s:
        hi *= 2.0
    a = hi - _GOLDEN * (hi - lo)
    b = lo + _GOLDEN * (hi - lo)
    fa, fb = slope(a), slope(b)
    while hi - lo > _REL_TOL * br.vs_rad_s:
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - _GOLDEN * (hi - lo)
            fa = slope(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + _GOLDEN * (hi - lo)
            fb = slope(b)
    v = 0.5 * (lo + hi)
    # The end point v = 0 (beta = 1) is the infimum itself; golden section only
    # approaches it, so compare with the end explicitly.
    best = min((slope(v), v), (slope(0.0), 0.0))
    return MinSlope(best[0], best[1])


def branch_arrays(positive: StribeckBranch, negative: StribeckBranch, mask: Any) -> StribeckBranch:
    """A branch whose parameters are arrays: ``positive``'s where ``mask``, else ``negative``'s.

    StribeckBranch's formulas are numpy-clean, so its float fields may hold arrays."""
    p, n = positive, negative
    make: Any = StribeckBranch  # (its fields are annotated float)
    return make(
        fs_nm=np.where(mask, p.fs_nm, n.fs_nm),
        fc_nm=np.where(mask, p.fc_nm, n.fc_nm),
        vs_rad_s=np.where(mask, p.vs_rad_s, n.vs_rad_s),
        beta=np.where(mask, p.beta, n.beta),
        b_nms_rad=np.where(mask, p.b_nms_rad, n.b_nms_rad),
    )


def newton_slip_speed_array(target: np.ndarray, a: Any, br: StribeckBranch) -> np.ndarray:
    """:meth:`Stribeck.slip_speed` for arrays (``br`` may hold arrays); target >= Fs.

    Where target == Fs the root is w = 0: stuck cases are solved as if at the
    breakaway level, so no case is masked inside the iteration."""
    hi = np.asarray((target - br.fc_nm) / a, dtype=np.float64)
    lo = np.zeros_like(hi)
    w = hi.copy()
    for _ in range(NEWTON_MAX_ITER):
        f = a * w + br.g_array(w) - target
        df = np.asarray(a + br.dg(w), dtype=np.float64)
        pos = f > 0.0
        hi = np.where(pos, w, hi)
        lo = np.where(pos, lo, w)
        mid = 0.5 * (lo + hi)
        w_new = np.where(df > 0.0, w - f / np.where(df > 0.0, df, 1.0), mid)
        w_new = np.where((w_new < lo) | (w_new > hi), mid, w_new)
        dw = w_new - w
        w = w_new
        if float(np.abs(dw).max(initial=0.0)) <= NEWTON_LAST_STEP_RAD_S:
            break
    return w


@dataclass(frozen=True, slots=True)
class Stribeck:
    """The Stribeck law: ``positive`` acts for v > 0 (and a positive push), ``negative``
    for v < 0. The protocol of :class:`rt_ctrl.friction.law.FrictionLaw`."""

    name: ClassVar[str] = "stribeck"
    summary: ClassVar[str] = (
        "stiction Fs, Stribeck curve down to Coulomb Fc over vs (shape beta), viscous b; "
        "per direction (the seed's model)"
    )
    n_states: ClassVar[int] = 0
    model_keys: ClassVar[tuple[str, ...]] = ("fs_nm", "fc_nm", "vs_rad_s", "beta", "b_nms_rad")
    Params: ClassVar[type | None] = None

    positive: StribeckBranch
    negative: StribeckBranch
    # the slip solve's constants per direction (Fc, Fs - Fc, vs, beta, b), flattened once
    _kp: tuple[float, float, float, float, float] = field(init=False, repr=False, compare=False)
    _kn: tuple[float, float, float, float, float] = field(init=False, repr=False, compare=False)
    # the stiction band's ends, Fs_pos and -Fs_neg [Nm] (the stick test, every resting tick)
    _fs_pos: float = field(init=False, repr=False, compare=False)
    _fs_neg: float = field(init=False, repr=False, compare=False)
    #: ``dry(v)`` [Nm]: single-valued dry friction g(|v|) sgn(v) with sgn(0) = 0 at v
    #: [rad/s], the compensators' law. :meth:`StribeckBranch.g`'s arithmetic on the
    #: flattened constants, a callable of its own module (:mod:`rt_ctrl.friction.stribeck_dry`:
    #: compiled with the tick); the same bits as g (tests/test_friction_laws.py).
    dry: StribeckDry = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name, br in (("_kp", self.positive), ("_kn", self.negative)):
            k = (br.fc_nm, br.fs_nm - br.fc_nm, br.vs_rad_s, br.beta, br.b_nms_rad)
            object.__setattr__(self, name, k)
        object.__setattr__(self, "_fs_pos", self.positive.fs_nm)
        object.__setattr__(self, "_fs_neg", -self.negative.fs_nm)
        object.__setattr__(self, "dry", StribeckDry(self._kp[:4], self._kn[:4]))

    def __reduce__(self) -> tuple[Any, ...]:
        # rebuilt from its two branches: the derived fields are made again
        return (Stribeck, (self.positive, self.negative))

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> Stribeck:
        return cls(positive, negative)

    # -------------------------------------------------------------- the set at rest

    @property
    def fs_pos_nm(self) -> float:
        return self.positive.fs_nm

    @property
    def fs_neg_nm(self) -> float:
        return self.negative.fs_nm

    def sticks(self, torque_nm: Any) -> Any:
        """The stick test: an arm at rest stays at rest under ``torque_nm`` [Nm] iff the
        torque lies in the stiction band -Fs_neg <= torque <= +Fs_pos (friction takes it
        all up). A float gives a bool, a numpy array a bool array."""
        return (torque_nm <= self._fs_pos) & (torque_nm >= self._fs_neg)

    # -------------------------------------------------------------- single-valued parts

    @property
    def symmetric(self) -> bool:
        return self.positive == self.negative

    def branch(self, direction: float) -> StribeckBranch:
        """The branch acting for motion (or a push) in the sign of ``direction``."""
        return self.positive if direction >= 0.0 else self.negative

    @property
    def observer_b_nms_rad(self) -> float:
        """The observer's viscous coefficient [Nm s/rad]: the observer is linear, one b
        for both signs of v, the mean of the two directions' (the mean set's b)."""
        return mean_branch(self.positive, self.negative).b_nms_rad

    def dry_array(self, v: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`dry` over an array of velocities [rad/s] -> [Nm]."""
        v = np.asarray(v, dtype=float)
        return np.where(
            v > 0.0,
            self.positive.g_array(v),
            np.where(v < 0.0, -self.negative.g_array(v), 0.0),
        )

    def slip_force(self, v: float) -> float:
        br = self.positive if v > 0.0 else self.negative
        return br.g(abs(v)) * (1.0 if v > 0.0 else -1.0) + br.b_nms_rad * v

    def slip_force_array(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        b = np.where(v > 0.0, self.positive.b_nms_rad, self.negative.b_nms_rad)
        return self.dry_array(v) + b * v

    # -------------------------------------------------------------- the slip solve

    def slip_speed(self, pabs: float, j_h: float, positive: bool) -> float:
        """w > 0 with (J/h + b) w + Fc + (Fs - Fc) exp(-(w/vs)**beta) = pabs (pabs > Fs),
        for the branch in the direction of the slip (:mod:`rt_ctrl.friction.stribeck_slip`).
        """
        fc, dfs, vs, beta, b = self._kp if positive else self._kn
        return _slip_speed(pabs, j_h, fc, dfs, vs, beta, b)

    def slip_speed_array(self, pabs: np.ndarray, j_h: float, positive: np.ndarray) -> np.ndarray:
        br = (
            self.positive
            if self.symmetric
            else branch_arrays(self.positive, self.negative, positive)
        )
        target = np.maximum(pabs, br.fs_nm)
        return newton_slip_speed_array(target, j_h + br.b_nms_rad, br)

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        out = math.inf
        for br in (self.positive, self.negative):
            excess = -min_slope(br).slope_nms_rad - br.b_nms_rad
            if excess > 0.0:
                out = min(out, inertia_kgm2 / excess)
        return out

    # -------------------------------------------------------------- derived models

    def select(self, which: FrictionSet) -> Stribeck:
        """This model as used with ``which`` parameters (the mean set is symmetric)."""
        if which is FrictionSet.ASYMMETRIC:
            return self
        m = mean_branch(self.positive, self.negative)
        return Stribeck(m, m)

    def scaled(self, r: float) -> Stribeck:
        """Dry friction scaled by r (the seed's compensation scale); viscous kept."""
        return Stribeck(scaled_branch(self.positive, r), scaled_branch(self.negative, r))

    def stribeck_branches(self) -> tuple[StribeckBranch, StribeckBranch]:
        return self.positive, self.negative


#: Thesis Table 4.1, as identified on the rig.
TABLE_4_1 = Stribeck(
    positive=StribeckBranch(
        fs_nm=0.5735, fc_nm=0.3990, vs_rad_s=0.0688, beta=1.0, b_nms_rad=0.0828
    ),
    negative=StribeckBranch(
        fs_nm=0.5123, fc_nm=0.3887, vs_rad_s=0.0817, beta=1.0, b_nms_rad=0.0790
    ),
)
