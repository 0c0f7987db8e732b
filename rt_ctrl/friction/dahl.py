"""``dahl``: Dahl's model (P. R. Dahl, "A solid friction model", Aerospace Corp. TOR-0158, 1968).

The friction force F as a function of the displacement x, rate independent, in the
form the seed gives it (ch. 2) and Olsson et al. (Eur. J. Control 4, 1998) write:

    dF/dx = sigma0 (1 - (F / Fc) sgn(v))^alpha,       i.e.   F' = sigma0 v (1 - (F/Fc) sgn v)^alpha

with sigma0 = ``model.dynamic.sigma0_nm_rad`` (the stiffness at F = 0), ``alpha`` =
``model.dynamic.alpha`` and Fc the Coulomb level of the direction of motion. The whole
friction adds the branch's viscous b v (Dahl's model itself has none; b = 0 gives it
alone). The state is the deflection z = F / sigma0 [rad]. A power of a negative base
(|F| beyond Fc after a change of parameters) is taken as sgn(y) |y|^alpha, so F
returns to Fc from either side.

With alpha = 1 the model is linear in the distance travelled and has a closed-form
hysteresis loop under x = A sin(w t): with k = sigma0 A / Fc, the peak force is
Fc tanh(k) and the loop's area 4 Fc^2 / sigma0 (k - tanh k), at any w (docs/friction_models.md).

The substep (:mod:`rt_ctrl.friction.dynamic`) moves the state along the distance
d = h |m| at the step's midpoint velocity m, exactly for any alpha (y = 1 - F sgn(m)/Fc):

    alpha = 1:  y1 = y0 exp(-sigma0 d / Fc)
    alpha != 1: y1^(1 - alpha) = y0^(1 - alpha) - (1 - alpha) sigma0 d / Fc   (y1 = 0 once it
                reaches 0, for alpha < 1)

and takes the force's mean over the step exactly (alpha = 1) or by Simpson's rule on
the exact y. F rises monotonically with d, so the momentum balance has one root.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from rt_ctrl.friction.coulomb_viscous import CoulombViscous
from rt_ctrl.friction.dynamic import DynamicParams, SlidesAsSteady, bracket, relax, solve_substep
from rt_ctrl.friction.stribeck import StribeckBranch


def _power(y: float, alpha: float) -> float:
    """sgn(y) |y|^alpha."""
    return math.copysign(abs(y) ** alpha, y) if alpha != 1.0 else y


@dataclass(frozen=True, slots=True)
class Dahl(SlidesAsSteady):
    """Dahl's model per direction (Fc, b); the state is (z = F / sigma0 [rad],)."""

    name: ClassVar[str] = "dahl"
    summary: ClassVar[str] = (
        "rate-independent presliding: dF/dx = sigma0 (1 - F/Fc sgn v)^alpha, plus viscous b "
        "(Dahl 1968)"
    )
    n_states: ClassVar[int] = 1
    #: substeps per 1 ms by default: 4e-6 rad of the Radau reference
    substeps: ClassVar[int] = 2
    model_keys: ClassVar[tuple[str, ...]] = (
        "fc_nm", "b_nms_rad", "dynamic.sigma0_nm_rad", "dynamic.alpha",
    )  # fmt: skip
    Params: ClassVar[type | None] = None
    #: its parameters are the shared section ``model.dynamic``
    shared_params: ClassVar[str] = "dynamic"

    steady: CoulombViscous  #: the steady state: Coulomb plus viscous friction
    sigma0_nm_rad: float
    alpha: float

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> Dahl:
        p = params if params is not None else DynamicParams()
        steady = CoulombViscous.from_model(positive, negative)
        return cls(steady, p.sigma0_nm_rad, p.alpha)

    def _fc_b(self, v: float) -> tuple[float, float]:
        st = self.steady
        return (st.fc_pos_nm, st.b_pos_nms_rad) if v >= 0.0 else (st.fc_neg_nm, st.b_neg_nms_rad)

    # -------------------------------------------------------------- the dynamic law

    def initial_state(self) -> tuple[float, ...]:
        return (0.0,)

    def _y(self, v: float, z: float) -> tuple[float, float, float]:
        """(y = 1 - F sgn(v)/Fc, Fc, b) for the direction of v."""
        fc, b = self._fc_b(v)
        sgn = 1.0 if v >= 0.0 else -1.0
        return (1.0 - self.sigma0_nm_rad * z * sgn / fc if fc > 0.0 else 0.0), fc, b

    def state_rhs(self, v: float, state: tuple[float, ...]) -> tuple[float, ...]:
        if v == 0.0:
            return (0.0,)
        y, _, _ = self._y(v, state[0])
        return (v * _power(y, self.alpha),)

    def state_force(self, v: float, state: tuple[float, ...]) -> float:
        return self.sigma0_nm_rad * state[0] + self._fc_b(v)[1] * v

    def steady_state(self, v: float) -> tuple[float, ...]:
        return (math.copysign(self._fc_b(v)[0], v) / self.sigma0_nm_rad,)

    def _y_after(self, y0: float, d: float, k: float) -> tuple[float, float]:
        """(y, dy/dd) after the distance d >= 0 from y0, k = sigma0/Fc (exact, module doc)."""
        a = self.alpha
        if a == 1.0:
            y = y0 * math.exp(-k * d)
            return y, -k * y
        if y0 < 0.0:  # beyond Fc: y rises back to 0 (mirror image)
            y, dy = self._y_after(-y0, d, k)
            return -y, -dy
        base = y0 ** (1.0 - a) - (1.0 - a) * k * d
        if base <= 0.0:  # alpha < 1: F has reached Fc within the distance
            return 0.0, 0.0
        y = base ** (1.0 / (1.0 - a))
        return y, -k * y**a

    def _after(self, m: float, z: float, h: float, side: float) -> tuple[float, float, float]:
        """(z at the end, z's mean over the step, d mean / dm) moving at m over h."""
        sgn = side if m == 0.0 else (1.0 if m > 0.0 else -1.0)
        fc, _ = self._fc_b(sgn)
        if fc <= 0.0:
            return 0.0, 0.0, 0.0
        k = self.sigma0_nm_rad / fc
        y0 = 1.0 - self.sigma0_nm_rad * z * sgn / fc
        d = h * abs(m)
        if self.alpha == 1.0:  # exponential in the distance: the exact mean
            f, _, df, _ = relax(k * d)
            y1, ym, dym = y0 * (1.0 - k * d * f), y0 * f, y0 * k * df
        else:  # Simpson's rule over the distance on the exact y
            y1, dy1 = self._y_after(y0, d, k)
            yh, dyh = self._y_after(y0, 0.5 * d, k)
            ym, dym = (y0 + 4.0 * yh + y1) / 6.0, (2.0 * dyh + dy1) / 6.0
        # z = sgn Fc (1 - y) / sigma0; d(distance)/dm = h sgn
        c = sgn * fc / self.sigma0_nm_rad
        return c * (1.0 - y1), c * (1.0 - ym), -fc * dym * h / self.sigma0_nm_rad

    def _residual(
        self, w: float, v: float, z: float, torque: float, j_h: float, h: float
    ) -> tuple[float, float]:
        """R(w) = J/h (w - v) + sigma0 mean(z) + b m - T at m = (v + w)/2, and dR/dw."""
        m = 0.5 * (v + w)
        side = 1.0 if self.sigma0_nm_rad * z + j_h * (w - v) - torque < 0.0 else -1.0
        _, zm, dzm = self._after(m, z, h, side)
        b = self._fc_b(m if m != 0.0 else side)[1]
        r = j_h * (w - v) + self.sigma0_nm_rad * zm + b * m - torque
        return r, j_h + 0.5 * (self.sigma0_nm_rad * dzm + b)

    def state_step(
        self, v: float, state: tuple[float, ...], torque_nm: float, j_h: float, h: float
    ) -> tuple[float, tuple[float, ...]]:
        z = state[0]
        st = self.steady
        f_max = max(abs(self.sigma0_nm_rad * z), st.fc_pos_nm, st.fc_neg_nm)
        lo, hi = bracket(v, torque_nm, j_h, f_max)
        w = solve_substep(self._residual, (v, z, torque_nm, j_h, h), v, lo, hi)
        m = 0.5 * (v + w)
        return w, (self._after(m, z, h, 1.0 if m >= 0.0 else -1.0)[0],)

    # -------------------------------------------------------------- the steady state

    @property
    def fs_pos_nm(self) -> float:
        return self.steady.fs_pos_nm

    @property
    def fs_neg_nm(self) -> float:
        return self.steady.fs_neg_nm

    @property
    def observer_b_nms_rad(self) -> float:
        return 0.5 * (self.steady.b_pos_nms_rad + self.steady.b_neg_nms_rad)

    def sticks(self, torque_nm: Any) -> Any:
        return self.steady.sticks(torque_nm)

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        return math.inf

    def scaled(self, r: float) -> Dahl:
        st = self.steady
        steady = CoulombViscous(r * st.fc_pos_nm, r * st.fc_neg_nm, st.b_pos_nms_rad,
                                st.b_neg_nms_rad)  # fmt: skip
        return Dahl(steady, self.sigma0_nm_rad, self.alpha)

    def stribeck_branches(self) -> None:
        """None: presliding is beyond the seed's static theory."""
        return None
