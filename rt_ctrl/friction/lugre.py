"""``lugre``: the LuGre model (Canudas de Wit, Olsson, Astrom, Lischinsky, IEEE TAC 40(3), 1995).

Friction as the mean deflection z [rad] of elastic bristles, in the standard form
(the seed prints it wrongly: docs/friction_models.md):

    z' = v - sigma0 |v| z / g(v)
    F  = sigma0 z + sigma1 z' + sigma2 v
    g(v) = Fc + (Fs - Fc) exp(-|v / vs|^beta)          (the Stribeck curve, in Nm)

with sigma0 [Nm/rad] and sigma1 [Nm s/rad] from ``model.dynamic``, the Stribeck
parameters and sigma2 = b of the branch of the direction of motion (``model.positive``
for v > 0, ``model.negative`` for v < 0). At constant v the bristles settle at
z = g(v) sgn(v) / sigma0 and F = g(v) sgn(v) + sigma2 v: the Stribeck law's slip
friction. At rest there is no set-valued stiction: a torque below Fs deflects the
bristles (presliding) until sigma0 z takes it up.

The substep (:mod:`rt_ctrl.friction.dynamic`): with the velocity held at the step's
midpoint m = (v + w)/2 the bristle equation is linear in z with rate lambda =
sigma0 |m| / g(m), so

    z_next = exp(-lambda h) z + (1 - exp(-lambda h)) / lambda * m      (exact for held m)

and the momentum balance with the step's mean friction, sigma0 mean(z) + sigma1
(z_next - z)/h + sigma2 m, is solved for w. lambda h reaches 1e4 at sigma0 = 1e5,
1 rad/s and h = 0.125 ms; the update stays exact there (z_next is z's steady state)
and is stable at any h.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rt_ctrl.friction.dynamic import (
    MAX_ITER,
    SERIES_BELOW,
    STEP_TOL_RAD_S,
    DynamicParams,
    SlidesAsSteady,
    bracket,
)
from rt_ctrl.friction.stribeck import Stribeck, StribeckBranch


@dataclass(frozen=True, slots=True)
class LuGre(SlidesAsSteady):
    """LuGre on per-direction Stribeck branches; the state is (z [rad],)."""

    name: ClassVar[str] = "lugre"
    summary: ClassVar[str] = (
        "bristle model: presliding stiffness sigma0, damping sigma1, the Stribeck curve as "
        "its steady state, viscous b (Canudas de Wit et al. 1995)"
    )
    n_states: ClassVar[int] = 1
    #: substeps per 1 ms by default: 1.3e-6 rad, also at sigma0 = 1e5 of the Radau reference
    substeps: ClassVar[int] = 2
    model_keys: ClassVar[tuple[str, ...]] = (
        "fs_nm", "fc_nm", "vs_rad_s", "beta", "b_nms_rad",
        "dynamic.sigma0_nm_rad", "dynamic.sigma1_nms_rad",
    )  # fmt: skip
    Params: ClassVar[type | None] = None
    #: its parameters are the shared section ``model.dynamic``
    shared_params: ClassVar[str] = "dynamic"

    steady: Stribeck  #: the steady state: the Stribeck law of the same branches
    sigma0_nm_rad: float
    sigma1_nms_rad: float
    # per direction (positive, negative): Fc, Fs - Fc, vs, beta, b, flattened once
    _kp: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _kn: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _fs_max: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for attr, br in (("_kp", self.steady.positive), ("_kn", self.steady.negative)):
            k = (br.fc_nm, br.fs_nm - br.fc_nm, br.vs_rad_s, br.beta, br.b_nms_rad)
            object.__setattr__(self, attr, k)
        object.__setattr__(self, "_fs_max", max(self.steady.fs_pos_nm, self.steady.fs_neg_nm))

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> LuGre:
        p = params if params is not None else DynamicParams()
        return cls(Stribeck(positive, negative), p.sigma0_nm_rad, p.sigma1_nms_rad)

    # -------------------------------------------------------------- the dynamic law

    def initial_state(self) -> tuple[float, ...]:
        return (0.0,)

    def g(self, v: float) -> float:
        """The Stribeck curve g(v) > 0 of v's direction [Nm] (v = 0: the positive one)."""
        return self.steady.positive.g(v) if v >= 0.0 else self.steady.negative.g(-v)

    def state_rhs(self, v: float, state: tuple[float, ...]) -> tuple[float, ...]:
        z = state[0]
        return (v - self.sigma0_nm_rad * abs(v) * z / self.g(v),)

    def state_force(self, v: float, state: tuple[float, ...]) -> float:
        z = state[0]
        b = self.steady.branch(v).b_nms_rad
        zdot = v - self.sigma0_nm_rad * abs(v) * z / self.g(v)
        return self.sigma0_nm_rad * z + self.sigma1_nms_rad * zdot + b * v

    def steady_state(self, v: float) -> tuple[float, ...]:
        return (math.copysign(self.g(v), v) / self.sigma0_nm_rad,)

    def state_step(
        self, v: float, state: tuple[float, ...], torque_nm: float, j_h: float, h: float
    ) -> tuple[float, tuple[float, ...]]:
        """The substep of :mod:`rt_ctrl.friction.dynamic` at the midpoint velocity
        m = (v + w)/2: Newton on R(w) inside the bracket, written out (the lockstep loop's
        innermost code). With x = lambda(m) h, e = exp(-x) and the targets of
        :func:`~rt_ctrl.friction.dynamic.relax`: z_next = e z + h f m, the mean of z over
        the step f z + h f2 m, and R = J/h (w - v) + sigma0 mean(z) + sigma1 (z_next -
        z)/h + sigma2 m - T."""
        z = state[0]
        s0 = self.sigma0_nm_rad
        s1_h = self.sigma1_nms_rad / h
        zb = max(abs(z), self._fs_max / s0)
        lo, hi = bracket(v, torque_nm, j_h, s0 * zb + s1_h * (zb + abs(z)))
        exp, expm1 = math.exp, math.expm1
        w = v if lo <= v <= hi else 0.5 * (lo + hi)
        z1 = z
        for _ in range(MAX_ITER):
            m = 0.5 * (v + w)
            if m > 0.0:
                sgn, k = 1.0, self._kp
            elif m < 0.0:
                sgn, k = -1.0, self._kn
            elif s0 * z + j_h * (w - v) - torque_nm < 0.0:  # m = 0: the side of the root
                sgn, k = 1.0, self._kp
            else:
                sgn, k = -1.0, self._kn
            fc, dfs, vs, beta, b = k
            a = sgn * m
            if beta == 1.0:  # the identified case: no powers
                ex = dfs * exp(-a / vs)
                adg = -ex * a / vs  # |m| dg/d|m|
            else:
                sb = (a / vs) ** beta
                ex = dfs * exp(-sb)
                adg = -ex * beta * sb
            g = fc + ex
            x = s0 * a / g * h  # lambda h
            if x < SERIES_BELOW:  # relax(x), written out
                f = 1.0 - x * (0.5 - x * ((1.0 / 6.0) - x * ((1.0 / 24.0) - x * (1.0 / 120.0))))
                f2 = 0.5 - x * (
                    (1.0 / 6.0) - x * ((1.0 / 24.0) - x * ((1.0 / 120.0) - x * (1.0 / 720.0)))
                )
                df = -0.5 + x * ((1.0 / 3.0) - x * (0.125 - x * (1.0 / 30.0)))
                df2 = -(1.0 / 6.0) + x * ((1.0 / 12.0) - x * (1.0 / 40.0))
            else:
                f = -expm1(-x) / x
                f2 = (1.0 - f) / x
                df = (1.0 - x * f - f) / x
                df2 = (-df - f2) / x
            z1 = (1.0 - x * f) * z + h * f * m
            zm = f * z + h * f2 * m  # the mean of z over the step
            r = j_h * (w - v) + s0 * zm + s1_h * (z1 - z) + b * m - torque_nm
            if r > 0.0:
                hi = w
            elif r < 0.0:
                lo = w
            else:
                break
            # slopes in m through x(m) and the explicit m; dm/dw = 1/2
            dx = h * s0 * sgn * (g - adg) / (g * g)
            dz1 = (h * df * m - (f + x * df) * z) * dx + h * f
            dzm = (df * z + h * df2 * m) * dx + h * f2
            dr = j_h + 0.5 * (s0 * dzm + s1_h * dz1 + b)
            w_new = w - r / dr if dr > 0.0 else 0.5 * (lo + hi)
            if not lo <= w_new <= hi:
                w_new = 0.5 * (lo + hi)
            dw = w_new - w
            w = w_new
            z1 += 0.5 * dz1 * dw  # z1 at w_new to first order: exact to dw^2
            if -STEP_TOL_RAD_S <= dw <= STEP_TOL_RAD_S:
                break
        return w, (z1,)

    # -------------------------------------------------------------- the steady state

    @property
    def fs_pos_nm(self) -> float:
        return self.steady.fs_pos_nm

    @property
    def fs_neg_nm(self) -> float:
        return self.steady.fs_neg_nm

    @property
    def observer_b_nms_rad(self) -> float:
        return self.steady.observer_b_nms_rad

    def sticks(self, torque_nm: Any) -> Any:
        return self.steady.sticks(torque_nm)

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        return self.steady.max_unique_step_s(inertia_kgm2)

    def scaled(self, r: float) -> LuGre:
        return LuGre(self.steady.scaled(r), self.sigma0_nm_rad, self.sigma1_nms_rad)

    def stribeck_branches(self) -> None:
        """None: presliding and frictional lag are beyond the seed's static theory."""
        return None
