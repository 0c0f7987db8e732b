"""``bliman_sorine``: the second-order Bliman-Sorine model (Bliman and Sorine, 1991, 1995).

Rate independent, written in the distance travelled s (ds = |v| dt) rather than in
time, as the seed describes it (ch. 2: "a parallel connection of two Dahl models",
4 parameters) and Olsson et al. (Eur. J. Control 4, 1998) state it:

    dF1/ds = (f1 sgn(v) - F1) / (eta eps_f)      a fast Dahl model (alpha = 1), level f1
    dF2/ds = (-f2 sgn(v) - F2) / eps_f            a slow one, level -f2
    F = F1 + F2 + b v

The state is (F1, F2) [Nm]. From rest, F rises at the stiffness f1/(eta eps_f) -
f2/eps_f, peaks, and falls to f1 - f2 over the slow distance eps_f: a stiction peak
without any velocity dependence. Its four parameters (f1, f2, eps_f, eta):
``model.dynamic.bs_eps_rad`` = eps_f, ``model.dynamic.bs_eta`` = eta, and f1, f2
per direction such that the model's levels are the ``model`` section's: the sliding
level f1 - f2 = Fc and the peak (breakaway) Fs. The peak of a start from rest lies at

    s* = eps_f eta ln(f1 / (eta f2)) / (1 - eta)
    F(s*) = f1 (1 - e^(-s*/(eta eps_f))) - f2 (1 - e^(-s*/eps_f))

which is homogeneous in (f1, f2): f2 is found once, by bisection, from Fs and Fc
(:func:`levels`). The viscous b v of the branch is added as for the other laws (the
model itself is rate independent). The substep is exact along the distance h |w|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rt_ctrl.errors import LawError
from rt_ctrl.friction.coulomb_viscous import CoulombViscous
from rt_ctrl.friction.dynamic import DynamicParams, SlidesAsSteady, bracket, relax, solve_substep
from rt_ctrl.friction.stribeck import StribeckBranch


def peak(f1: float, f2: float, eta: float) -> tuple[float, float]:
    """(peak force [Nm], its distance as a multiple of eps_f) of a start from rest."""
    if f2 <= 0.0:
        return f1, math.inf
    u = eta * math.log(f1 / (eta * f2)) / (1.0 - eta)
    return f1 * -math.expm1(-u / eta) - f2 * -math.expm1(-u), u


def levels(fs_nm: float, fc_nm: float, eta: float) -> tuple[float, float]:
    """(f1, f2) [Nm] with f1 - f2 = Fc and the peak from rest = Fs (bisection on f2)."""
    if fs_nm < fc_nm:
        raise LawError(f"bliman_sorine: Fs = {fs_nm:g} Nm below Fc = {fc_nm:g} Nm")
    if fs_nm == fc_nm:
        return fc_nm, 0.0
    lo, hi = 0.0, max(fs_nm, 1e-300)
    while peak(fc_nm + hi, hi, eta)[0] < fs_nm:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if peak(fc_nm + mid, mid, eta)[0] < fs_nm:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    f2 = 0.5 * (lo + hi)
    return fc_nm + f2, f2


@dataclass(frozen=True, slots=True)
class BlimanSorine(SlidesAsSteady):
    """Bliman-Sorine per direction; the state is (F1, F2) [Nm]."""

    name: ClassVar[str] = "bliman_sorine"
    summary: ClassVar[str] = (
        "rate-independent presliding with a stiction peak: a fast and a slow Dahl model in "
        "parallel, levels from Fs and Fc, plus viscous b (Bliman and Sorine 1995)"
    )
    n_states: ClassVar[int] = 2
    #: substeps per 1 ms by default: 1.4e-5 rad; its order is 1.7 of the Radau reference
    substeps: ClassVar[int] = 8
    model_keys: ClassVar[tuple[str, ...]] = (
        "fs_nm", "fc_nm", "b_nms_rad", "dynamic.bs_eps_rad", "dynamic.bs_eta",
    )  # fmt: skip
    Params: ClassVar[type | None] = None
    #: its parameters are the shared section ``model.dynamic``
    shared_params: ClassVar[str] = "dynamic"

    steady: CoulombViscous  #: the sliding steady state: Coulomb plus viscous friction
    fs_pos: float
    fs_neg: float
    eps_rad: float
    eta: float
    #: (f1, f2) per direction [Nm]
    _lv: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p1, p2 = levels(self.fs_pos, self.steady.fc_pos_nm, self.eta)
        n1, n2 = levels(self.fs_neg, self.steady.fc_neg_nm, self.eta)
        object.__setattr__(self, "_lv", (p1, p2, n1, n2))

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> BlimanSorine:
        p = params if params is not None else DynamicParams()
        steady = CoulombViscous.from_model(positive, negative)
        return cls(steady, positive.fs_nm, negative.fs_nm, p.bs_eps_rad, p.bs_eta)

    def levels(self, v: float) -> tuple[float, float]:
        """(f1, f2) [Nm] of the direction of v (v = 0: the positive one)."""
        lv = self._lv
        return (lv[0], lv[1]) if v >= 0.0 else (lv[2], lv[3])

    def _b(self, v: float) -> float:
        return self.steady.b_pos_nms_rad if v >= 0.0 else self.steady.b_neg_nms_rad

    # -------------------------------------------------------------- the dynamic law

    def initial_state(self) -> tuple[float, ...]:
        return (0.0, 0.0)

    def state_rhs(self, v: float, state: tuple[float, ...]) -> tuple[float, ...]:
        if v == 0.0:
            return (0.0, 0.0)
        sgn = 1.0 if v > 0.0 else -1.0
        f1, f2 = self.levels(v)
        a, e = abs(v), self.eps_rad
        return (a * (sgn * f1 - state[0]) / (self.eta * e), a * (-sgn * f2 - state[1]) / e)

    def state_force(self, v: float, state: tuple[float, ...]) -> float:
        return state[0] + state[1] + self._b(v) * v

    def steady_state(self, v: float) -> tuple[float, ...]:
        f1, f2 = self.levels(v)
        sgn = 1.0 if v > 0.0 else -1.0
        return (sgn * f1, -sgn * f2)

    def _after(
        self, m: float, x1: float, x2: float, h: float, side: float
    ) -> tuple[float, float, float, float]:
        """(F1, F2 at the end, the mean of F1 + F2 over the step, its slope in m) moving
        at m over h: each state relaxes exponentially in the distance (exact)."""
        sgn = side if m == 0.0 else (1.0 if m > 0.0 else -1.0)
        f1, f2 = self.levels(sgn)
        e1, e2 = self.eta * self.eps_rad, self.eps_rad
        d = h * abs(m)
        t1, t2 = sgn * f1, -sgn * f2
        u1, u2 = d / e1, d / e2
        g1, _, dg1, _ = relax(u1)
        g2, _, dg2, _ = relax(u2)
        y1 = t1 + (x1 - t1) * (1.0 - u1 * g1)
        y2 = t2 + (x2 - t2) * (1.0 - u2 * g2)
        mean = t1 + (x1 - t1) * g1 + t2 + (x2 - t2) * g2
        slope = ((x1 - t1) * dg1 / e1 + (x2 - t2) * dg2 / e2) * h * sgn
        return y1, y2, mean, slope

    def _residual(
        self, w: float, v: float, x1: float, x2: float, torque: float, j_h: float, h: float
    ) -> tuple[float, float]:
        """R(w) = J/h (w - v) + mean(F1 + F2) + b m - T at m = (v + w)/2, and dR/dw."""
        m = 0.5 * (v + w)
        side = 1.0 if x1 + x2 + j_h * (w - v) - torque < 0.0 else -1.0
        _, _, mean, slope = self._after(m, x1, x2, h, side)
        b = self._b(m if m != 0.0 else side)
        return j_h * (w - v) + mean + b * m - torque, j_h + 0.5 * (slope + b)

    def state_step(
        self, v: float, state: tuple[float, ...], torque_nm: float, j_h: float, h: float
    ) -> tuple[float, tuple[float, ...]]:
        x1, x2 = state
        lv = self._lv
        f_max = max(abs(x1), lv[0], lv[2]) + max(abs(x2), lv[1], lv[3])
        lo, hi = bracket(v, torque_nm, j_h, f_max)
        w = solve_substep(self._residual, (v, x1, x2, torque_nm, j_h, h), v, lo, hi)
        m = 0.5 * (v + w)
        y1, y2, _, _ = self._after(m, x1, x2, h, 1.0 if m >= 0.0 else -1.0)
        return w, (y1, y2)

    # -------------------------------------------------------------- the steady state

    @property
    def fs_pos_nm(self) -> float:
        return self.fs_pos

    @property
    def fs_neg_nm(self) -> float:
        return self.fs_neg

    @property
    def observer_b_nms_rad(self) -> float:
        return 0.5 * (self.steady.b_pos_nms_rad + self.steady.b_neg_nms_rad)

    def sticks(self, torque_nm: Any) -> Any:
        """An arm at rest under this torque stays (after presliding): below the peak."""
        return (torque_nm <= self.fs_pos) & (torque_nm >= -self.fs_neg)

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        """R's slope J/h + h dF/ds stays > 0 while h^2 < J eps_f / f2 (the slow model's
        fall is the steepest)."""
        f2 = max(self._lv[1], self._lv[3])
        return math.inf if f2 == 0.0 else math.sqrt(inertia_kgm2 * self.eps_rad / f2)

    def scaled(self, r: float) -> BlimanSorine:
        st = self.steady
        steady = CoulombViscous(r * st.fc_pos_nm, r * st.fc_neg_nm, st.b_pos_nms_rad,
                                st.b_neg_nms_rad)  # fmt: skip
        return BlimanSorine(steady, r * self.fs_pos, r * self.fs_neg, self.eps_rad, self.eta)

    def stribeck_branches(self) -> None:
        """None: presliding and the rate-independent peak are beyond the seed's theory."""
        return None
