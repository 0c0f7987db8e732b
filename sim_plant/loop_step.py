"""One fixed time step of the continuous closed loop, for arrays of cases.

The loop of :mod:`sim_plant.closed_loop` (MODEL.md with q_ref = 0). Each case's
step from (q, v, qhat) at t to t + h is, by what happens inside it:

* **slip** (v != 0, qhat != 0, neither changes sign in the step): Heun's method
  (second order) on the smooth slip ODE of the direction of motion s and the
  compensator side c, friction never smoothed: J v' = u_c + r c g_c(|qhat|) - b v
  - s g_p(|v|), qhat' = -(b_o/J) qhat + u_c/J + L (v - qhat);
* **a stop** (v changes sign): the stop is placed at the linearly interpolated zero
  of v, the slip integrated up to it; there the exact stick test: at rest for the
  rest of the step (the stick solution below) or, if |u| exceeds the stiction of
  the direction it pushes, slipping back from v = 0 for the rest of the step;
* **stick** (v = 0): q fixed and qhat in closed form, qhat(t) = qhat_inf + (qhat -
  qhat_inf) exp(-A t), A = (b_o + kd)/J + L; where qhat crosses 0 inside the step
  (at a time known exactly) u_fc jumps and, if the new torque leaves the stiction
  band, the arm breaks away there and slips for the rest of the step;
* anything else (qhat crossing 0 while slipping, a stop and a crossing in one step,
  a break-away without a jump, qhat = 0 while moving): the first-order Moreau-Jean
  step with the compensator's impulse split at the crossing
  (:meth:`ClosedLoopStep.moreau_step`).

Holding the compensator's value at the start of the step (the scheme before
issue 11) keeps its old sign over the step in which the arm stops and turns: the
stuck arm is pushed on, an error that acts like over-compensation at stick (it kept
cycling at r = 1 - 1e-5 where the exact loop rests). Here the sign change is placed
inside the step. Every case's arithmetic is its own (masks select cases; the
subset Newton iterates per case), so results do not depend on the other cases.
"""

from __future__ import annotations

import numpy as np
from rt_ctrl.sim_plant.moreau import _branch_arrays, moreau_velocity_cases

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.model import FrictionModel, StribeckBranch


def _branch(friction: FrictionModel, side: np.ndarray, symmetric: bool) -> StribeckBranch:
    """The branch of each case's side (+1 / -1), parameters as arrays if asymmetric."""
    return friction.positive if symmetric else _branch_arrays(friction, side > 0.0)


def _g(br: StribeckBranch, x: np.ndarray) -> np.ndarray:
    """g(|x|) of a branch; beta = 1 without the power (the common case, on the hot path)."""
    if isinstance(br.beta, float) and br.beta == 1.0:
        return br.fc_nm + (br.fs_nm - br.fc_nm) * np.exp(np.abs(x) * (-1.0 / br.vs_rad_s))
    return br.g_array(x)


class ClosedLoopStep:
    """The step of the module doc for arrays of cases, built once per (params, gains, h).

    Calling it with (q, v, qhat) arrays returns (q, v, qhat) at t + h, the stuck
    mask (v = 0 at t + h), and u_c and u_fc at t [Nm].
    """

    def __init__(
        self,
        params: ClosedLoopParams,
        kp: np.ndarray,
        kd: np.ndarray,
        L: np.ndarray,
        r: np.ndarray,
        step_s: float,
    ) -> None:
        self.h = float(step_s)
        self.J = params.inertia_kgm2
        self.bo_j = params.observer_b_nms_rad / self.J
        self.plant = params.plant
        self.comp = params.compensator
        self.n_fallback = 0  #: cases stepped by the first-order Moreau step (diagnostics)
        self.plant_sym = params.plant.symmetric
        self.comp_sym = params.compensator.symmetric
        self.fs_pos = params.plant.positive.fs_nm
        self.fs_neg = params.plant.negative.fs_nm
        shape = np.broadcast(kp, kd, L, r).shape
        self.kp, self.kd, self.L, self.r = (
            np.broadcast_to(np.asarray(x, dtype=float), shape).copy() for x in (kp, kd, L, r)
        )
        #: decay rate of qhat while stuck [1/s]
        self.A = (params.observer_b_nms_rad + self.kd) / self.J + self.L
        h = self.h
        # The Moreau step's observer: qhat' = -A qhat - (kp/J) q(tau) + L v with q
        # ramping at v_next, v_next held, integrated exactly (at v_next = 0 the stick
        # solution itself).
        self.decay = np.exp(-self.A * h)
        self.qinf_per_q = -self.kp / (self.J * self.A)  # qhat_inf = this * q while stuck
        w0 = -np.expm1(-self.A * h) / self.A
        w1 = (h - w0) / self.A
        kp_j = self.kp / self.J
        self.w_q = w0 * kp_j
        self.c_v = w0 * self.L - kp_j * w1

    # ------------------------------------------------------------------ pieces

    def comp_dry(self, qh: np.ndarray) -> np.ndarray:
        """r-free compensator law Ffhat(qhat), sgn(0) = 0 [Nm]."""
        if self.comp_sym:
            return _g(self.comp.positive, qh) * np.sign(qh)
        return self.comp.dry_array(qh)

    def _rhs(self, i, q, v, qh, s, c):
        """Slip right-hand side of cases ``i`` in direction s, compensator side c."""
        kp, kd, L, r = self.kp[i], self.kd[i], self.L[i], self.r[i]
        bp, bc = _branch(self.plant, s, self.plant_sym), _branch(self.comp, c, self.comp_sym)
        u_c = -kp * q - kd * qh
        dv = (u_c + r * c * _g(bc, qh) - bp.b_nms_rad * v - s * _g(bp, v)) / self.J
        dqh = u_c / self.J - self.bo_j * qh + L * (v - qh)
        return v, dv, dqh

    def _heun(self, i, q, v, qh, dt, s, c):
        """Heun's method over dt (array or scalar) on the slip ODE of cases ``i``."""
        k1 = self._rhs(i, q, v, qh, s, c)
        k2 = self._rhs(i, q + dt * k1[0], v + dt * k1[1], qh + dt * k1[2], s, c)
        half = 0.5 * dt
        return q + half * (k1[0] + k2[0]), v + half * (k1[1] + k2[1]), qh + half * (k1[2] + k2[2])

    def _stuck_torque(self, i, q, qh, side):
        bc = _branch(self.comp, side, self.comp_sym)
        return -self.kp[i] * q - self.kd[i] * qh + self.r[i] * side * _g(bc, qh)

    def _in_band(self, u):
        return (u <= self.fs_pos) & (u >= -self.fs_neg)

    def _stick(self, i, q, qh, dt):
        """Cases ``i`` at rest at t for dt: (q, v, qhat, ok) at t + dt.

        ok is False where the exact answer needs the Moreau step (the torque leaves
        the band without a jump of u_fc).
        """
        A = self.A[i]
        qinf = -self.kp[i] * q / (self.J * A)
        c = np.where(qh != 0.0, np.sign(qh), np.sign(qinf))
        # when u_fc jumps: at once if qhat = 0 (it moves to the side of qhat_inf),
        # else where qhat crosses 0 on its way to qhat_inf (if it does in dt)
        crosses = (qh != 0.0) & (qinf * c < 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_c = np.where(crosses, np.log1p(qh / np.where(crosses, -qinf, 1.0)) / A, np.inf)
        t_j = np.where(qh == 0.0, 0.0, t_c)
        side_j = np.where(qh == 0.0, c, -c)
        jump = (t_j < dt) & (c != 0.0)
        u_j = self._stuck_torque(i, q, np.zeros_like(q), side_j)
        brk = jump & ~self._in_band(u_j)
        qh_end = qinf + (qh - qinf) * np.exp(-A * dt)
        side_end = np.where(jump, side_j, c)
        u_end = self._stuck_torque(i, q, qh_end, side_end)
        ok = brk | self._in_band(u_end) | (c == 0.0)  # c = 0: q = qhat = 0, the origin
        q1, v1, qh1 = q.copy(), np.zeros_like(q), np.where(c == 0.0, 0.0, qh_end)
        if brk.any():
            k = np.flatnonzero(brk)
            s2 = np.sign(u_j[k])
            dt_k = (dt if np.ndim(dt) == 0 else dt[k]) - t_j[k]
            qa, va, qha = self._heun(
                i[k], q[k], np.zeros(k.size), np.zeros(k.size), dt_k, s2, side_j[k]
            )
            good = (s2 * va > 0.0) & (side_j[k] * qha >= 0.0)
            q1[k], v1[k], qh1[k] = qa, va, qha
            ok[k] = good
        return q1, v1, qh1, ok

    def moreau_step(self, i, q, v, qh):
        """The first-order Moreau-Jean step of cases ``i`` (impulse-split compensator)."""
        u_c = -self.kp[i] * q - self.kd[i] * qh
        free = self.decay[i] * qh - self.w_q[i] * q
        qh_end = free + self.c_v[i] * v
        cross = qh * qh_end < 0.0
        theta = np.where(cross, qh / np.where(cross, qh - qh_end, 1.0), 1.0)
        d_old = self.comp_dry(np.where(cross, 0.5 * qh, 0.5 * (qh + qh_end)))
        d_new = self.comp_dry(0.5 * qh_end)
        u_fc = self.r[i] * (theta * d_old + (1.0 - theta) * d_new)
        v1, _ = moreau_velocity_cases(v, u_c + u_fc, self.h, self.J, self.plant)
        return q + self.h * v1, v1, free + self.c_v[i] * v1

    # ------------------------------------------------------------------ step

    def __call__(self, q: np.ndarray, v: np.ndarray, qh: np.ndarray) -> tuple[np.ndarray, ...]:
        h, J = self.h, self.J
        kp, kd, L, r = self.kp, self.kd, self.L, self.r
        s, c = np.sign(v), np.sign(qh)
        bp, bc = _branch(self.plant, s, self.plant_sym), _branch(self.comp, c, self.comp_sym)
        # Slip by Heun and stick in closed form, for every case at once (full arrays
        # are cheaper than subsets); each case then takes the one that applies.
        u_c = -kp * q - kd * qh
        u_fc = r * c * _g(bc, qh)
        moving = s != 0.0
        any_moving = bool(moving.any())
        if any_moving:
            dv1 = (u_c + u_fc - bp.b_nms_rad * v - s * _g(bp, v)) / J
            dqh1 = u_c / J - self.bo_j * qh + L * (v - qh)
            q2, v2, qh2 = q + h * v, v + h * dv1, qh + h * dqh1
            u_c2 = -kp * q2 - kd * qh2
            dv2 = (u_c2 + r * c * _g(bc, qh2) - bp.b_nms_rad * v2 - s * _g(bp, v2)) / J
            dqh2 = u_c2 / J - self.bo_j * qh2 + L * (v2 - qh2)
            half = 0.5 * h
            qa, va = q + half * (v + v2), v + half * (dv1 + dv2)
            qha = qh + half * (dqh1 + dqh2)
            slip = (s * va > 0.0) & (c * qha > 0.0)
        else:
            qa, va, qha, slip = q, v, qh, moving
        if any_moving and moving.all():
            stick = ~moving
            q1, v1, qh1 = np.where(slip, qa, q), np.where(slip, va, 0.0), np.where(slip, qha, qh)
        else:
            qinf = self.qinf_per_q * q
            qh_st = qinf + (qh - qinf) * self.decay
            side = np.sign(qh_st)
            bce = _branch(self.comp, side, self.comp_sym)
            u_st = -kp * q - kd * qh_st + r * side * _g(bce, qh_st)
            at_origin = (q == 0.0) & (qh == 0.0)
            stick = ~moving & (((qh * qh_st > 0.0) & self._in_band(u_st)) | at_origin)
            q1 = np.where(slip, qa, q)
            v1 = np.where(slip, va, 0.0)
            qh1 = np.where(slip, qha, np.where(at_origin, 0.0, qh_st))
        done = slip | stick
        if not done.all():
            self._events(np.flatnonzero(~done), q, v, qh, qa, va, qha, q1, v1, qh1)
        return q1, v1, qh1, v1 == 0.0, u_c, u_fc

    def _events(self, i, q, v, qh, qa, va, qha, q1, v1, qh1) -> None:
        """The cases ``i`` with an event in the step, written into q1, v1, qh1."""
        h = self.h
        s, c = np.sign(v[i]), np.sign(qh[i])
        done = np.zeros(i.size, dtype=bool)
        stop = (s != 0.0) & (c != 0.0) & (s * va[i] <= 0.0) & (c * qha[i] > 0.0)
        if stop.any():
            j, sj, cj = i[stop], s[stop], c[stop]
            theta = v[j] / (v[j] - va[j])
            qb, _, qhb = self._heun(j, q[j], v[j], qh[j], theta * h, sj, cj)
            vb = np.zeros(j.size)
            rest = (1.0 - theta) * h
            u = self._stuck_torque(j, qb, qhb, cj)
            stays = self._in_band(u)
            # at rest for the rest of the step ...
            qs, vs, qhs, oks = self._stick(j, qb, qhb, rest)
            # ... or slipping straight back from v = 0
            s2 = np.where(stays, sj, np.sign(u))
            qr, vr, qhr = self._heun(j, qb, vb, qhb, rest, s2, cj)
            okr = (s2 * vr > 0.0) & (cj * qhr > 0.0)
            ok = np.where(stays, oks, okr)
            k = j[ok]
            q1[k] = np.where(stays, qs, qr)[ok]
            v1[k] = np.where(stays, vs, vr)[ok]
            qh1[k] = np.where(stays, qhs, qhr)[ok]
            done[np.flatnonzero(stop)[ok]] = True
        cross = (s != 0.0) & (c != 0.0) & (s * va[i] > 0.0) & (c * qha[i] <= 0.0)
        if cross.any():
            # qhat crosses 0 while slipping: split the step there, u_fc changes side
            j, sj, cj = i[cross], s[cross], c[cross]
            theta = qh[j] / (qh[j] - qha[j])
            qb, vb, _ = self._heun(j, q[j], v[j], qh[j], theta * h, sj, cj)
            qhb = np.zeros(j.size)
            qr, vr, qhr = self._heun(j, qb, vb, qhb, (1.0 - theta) * h, sj, -cj)
            ok = (sj * vb > 0.0) & (sj * vr > 0.0) & (-cj * qhr >= 0.0)
            k = j[ok]
            q1[k], v1[k], qh1[k] = qr[ok], vr[ok], qhr[ok]
            done[np.flatnonzero(cross)[ok]] = True
        rest0 = (s == 0.0) & ~done
        if rest0.any():
            j = i[rest0]
            qa_, va_, qha_, ok = self._stick(j, q[j], qh[j], h)
            q1[j[ok]], v1[j[ok]], qh1[j[ok]] = qa_[ok], va_[ok], qha_[ok]
            done[np.flatnonzero(rest0)[ok]] = True
        if not done.all():
            j = i[~done]
            self.n_fallback += j.size
            q1[j], v1[j], qh1[j] = self.moreau_step(j, q[j], v[j], qh[j])
