"""One fixed time step of the continuous closed loop, for arrays of cases.

The loop of :mod:`rt_ctrl.simulation.continuous` (docs/model.md with q_ref = 0). Each case's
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
* **qhat crossing 0 while slipping**: the step split at the interpolated crossing,
  u_fc on the new side for the rest;
* anything else (a stop and a crossing in one step, a break-away without a jump,
  qhat = 0 while moving): the first-order Moreau-Jean step with the compensator's
  impulse split at the crossing (:meth:`_Events.moreau`).

Why the sign change of u_fc is placed inside the step: holding the compensator's
value at the start of the step keeps its old sign over the step in which the arm
stops and turns, so the stuck arm is pushed on, an error that acts like
over-compensation at stick (it kept cycling at r = 1 - 1e-5 where the exact loop
rests). Every case's arithmetic is its own (masks select cases; the
event cases are solved one by one), so results do not depend on the other cases.
"""

from __future__ import annotations

import math

import numpy as np

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.friction.stribeck import Stribeck, StribeckBranch, branch_arrays
from rt_ctrl.sim_plant.moreau import velocity_update


def _branch(friction: Stribeck, side: np.ndarray, symmetric: bool) -> StribeckBranch:
    """The branch of each case's side (+1 / -1), parameters as arrays if asymmetric."""
    return (
        friction.positive
        if symmetric
        else branch_arrays(friction.positive, friction.negative, side > 0.0)
    )


def _g(br: StribeckBranch, x: np.ndarray) -> np.ndarray:
    """g(|x|) of a branch; beta = 1 without the power (the common case, on the hot path)."""
    if isinstance(br.beta, float) and br.beta == 1.0:
        return br.fc_nm + (br.fs_nm - br.fc_nm) * np.exp(np.abs(x) * (-1.0 / br.vs_rad_s))
    return br.g_array(x)


class ClosedLoopStep:
    """The step of the module doc for arrays of cases, built once per (params, gains, h).

    Calling it with (q, v, qhat) arrays returns (q, v, qhat) at t + h, the stuck
    mask (v = 0 at t + h), and u_c and u_fc at t [Nm]. Plain slip and stick steps
    run on whole arrays; the few cases with an event inside the step are solved one
    by one in floats (:class:`_Events`), which on a handful of cases is cheaper.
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
        self.plant_sym = params.plant.symmetric
        self.comp_sym = params.compensator.symmetric
        shape = np.broadcast(kp, kd, L, r).shape
        self.kp, self.kd, self.L, self.r = (
            np.broadcast_to(np.asarray(x, dtype=float), shape).copy() for x in (kp, kd, L, r)
        )
        #: decay rate of qhat while stuck [1/s]
        self.A = (params.observer_b_nms_rad + self.kd) / self.J + self.L
        self.decay = np.exp(-self.A * self.h)
        self.qinf_per_q = -self.kp / (self.J * self.A)  # qhat_inf = this * q while stuck
        self.events = _Events(params, self.h)
        self.n_fallback = 0  #: cases stepped by the first-order Moreau step (diagnostics)

    def comp_dry(self, qh: np.ndarray) -> np.ndarray:
        """r-free compensator law Ffhat(qhat), sgn(0) = 0 [Nm]."""
        if self.comp_sym:
            return _g(self.comp.positive, qh) * np.sign(qh)
        return self.comp.dry_array(qh)

    def _stuck_torque(self, q, qh, side):
        bc = _branch(self.comp, side, self.comp_sym)
        return -self.kp * q - self.kd * qh + self.r * side * _g(bc, qh)

    def at_rest_for_good(self, q: np.ndarray, v: np.ndarray, qh: np.ndarray) -> np.ndarray:
        """Cases that will never move again: at rest, qhat heading to qhat_inf on its side
        (no crossing of 0 ahead), the torque in the band now and in the limit.

        On one side of qhat = 0 the torque on the stuck arm is monotone in qhat, so
        in the band at both ends means in the band all the way.
        """
        qinf = self.qinf_per_q * q
        u_now = self._stuck_torque(q, qh, np.sign(qh))
        u_inf = self._stuck_torque(q, qinf, np.sign(qinf))
        same = (qh * qinf > 0.0) & self.plant.sticks(u_now) & self.plant.sticks(u_inf)
        origin = (q == 0.0) & (qh == 0.0)
        return (v == 0.0) & (same | origin)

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
            done = slip
            q1, v1, qh1 = np.where(slip, qa, q), np.where(slip, va, 0.0), np.where(slip, qha, qh)
        else:
            qinf = self.qinf_per_q * q
            qh_st = qinf + (qh - qinf) * self.decay
            u_st = self._stuck_torque(q, qh_st, np.sign(qh_st))
            at_origin = (q == 0.0) & (qh == 0.0)
            stick = ~moving & (((qh * qh_st > 0.0) & self.plant.sticks(u_st)) | at_origin)
            done = slip | stick
            q1 = np.where(slip, qa, q)
            v1 = np.where(slip, va, 0.0)
            qh1 = np.where(slip, qha, np.where(at_origin, 0.0, qh_st))
        if not done.all():
            ev = self.events
            for i in np.flatnonzero(~done).tolist():
                g = (float(kp[i]), float(kd[i]), float(L[i]), float(r[i]), float(self.A[i]))
                out = ev.step(
                    g, float(q[i]), float(v[i]), float(qh[i]), float(va[i]), float(qha[i])
                )
                q1[i], v1[i], qh1[i] = out[:3]
                self.n_fallback += out[3]
        return q1, v1, qh1, v1 == 0.0, u_c, u_fc


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class _Events:
    """One case's step with an event inside it, in floats (the module doc's rules).

    ``g`` = (kp, kd, L, r, A) of the case. :meth:`step` returns (q, v, qhat, 1 if the
    first-order Moreau step was needed else 0).
    """

    def __init__(self, params: ClosedLoopParams, h: float) -> None:
        self.h = h
        self.J = params.inertia_kgm2
        self.bo = params.observer_b_nms_rad
        self.plant = params.plant
        self.comp = params.compensator

    def torque(self, g, q: float, qh: float, side: float) -> float:
        """Torque on the stuck arm with u_fc on ``side`` of qhat = 0 [Nm]."""
        br = self.comp.positive if side > 0.0 else self.comp.negative
        return -g[0] * q - g[1] * qh + g[3] * side * br.g(abs(qh))

    def rhs(self, g, q, v, qh, s, c):
        kp, kd, L, r, _ = g
        bp = self.plant.positive if s > 0.0 else self.plant.negative
        bc = self.comp.positive if c > 0.0 else self.comp.negative
        u_c = -kp * q - kd * qh
        dv = (u_c + r * c * bc.g(abs(qh)) - bp.b_nms_rad * v - s * bp.g(abs(v))) / self.J
        return v, dv, (u_c - self.bo * qh) / self.J + L * (v - qh)

    def heun(self, g, q, v, qh, dt, s, c):
        a = self.rhs(g, q, v, qh, s, c)
        b = self.rhs(g, q + dt * a[0], v + dt * a[1], qh + dt * a[2], s, c)
        half = 0.5 * dt
        return q + half * (a[0] + b[0]), v + half * (a[1] + b[1]), qh + half * (a[2] + b[2])

    def stick(self, g, q, qh, dt):
        """At rest at t for dt: (q, v, qhat, ok); not ok: break-away without a jump."""
        kp, _, _, _, A = g
        qinf = -kp * q / (self.J * A)
        c = _sgn(qh) if qh != 0.0 else _sgn(qinf)
        if c == 0.0:
            return q, 0.0, 0.0, True  # q = qhat = 0: the origin
        # u_fc jumps at once if qhat = 0 (it moves to qhat_inf's side), or where qhat
        # crosses 0 on its way to qhat_inf
        if qh == 0.0:
            t_j, side_j = 0.0, c
        elif qinf * c < 0.0:
            t_j, side_j = math.log1p(qh / -qinf) / A, -c
        else:
            t_j, side_j = math.inf, c
        if t_j < dt:
            u_j = self.torque(g, q, 0.0, side_j)
            if not self.plant.sticks(u_j):
                s2 = _sgn(u_j)
                qa, va, qha = self.heun(g, q, 0.0, 0.0, dt - t_j, s2, side_j)
                return qa, va, qha, s2 * va > 0.0 and side_j * qha >= 0.0
        qh_end = qinf + (qh - qinf) * math.exp(-A * dt)
        side = side_j if t_j < dt else c
        return q, 0.0, qh_end, self.plant.sticks(self.torque(g, q, qh_end, side))

    def moreau(self, g, q, v, qh):
        """The first-order Moreau-Jean step, u_fc's impulse split at qhat's crossing."""
        kp, kd, L, r, A = g
        h, J = self.h, self.J
        # observer with q ramping at v_next and v_next held, exactly
        decay = math.exp(-A * h)
        w0 = -math.expm1(-A * h) / A
        w1 = (h - w0) / A
        free = decay * qh - w0 * kp / J * q
        c_v = w0 * L - kp / J * w1
        qh_end = free + c_v * v
        if qh * qh_end < 0.0:
            th = qh / (qh - qh_end)
            u_fc = r * (th * self.comp.dry(0.5 * qh) + (1.0 - th) * self.comp.dry(0.5 * qh_end))
        else:
            u_fc = r * self.comp.dry(0.5 * (qh + qh_end))
        v1 = velocity_update(v, -kp * q - kd * qh + u_fc, h, J, self.plant)
        return q + h * v1, v1, free + c_v * v1

    def step(self, g, q, v, qh, va, qha):
        h = self.h
        s, c = _sgn(v), _sgn(qh)
        if s == 0.0:
            out = self.stick(g, q, qh, h)
            if out[3]:
                return out[0], out[1], out[2], 0
        elif c != 0.0 and c * qha > 0.0 and s * va <= 0.0:
            # a stop at the interpolated zero of v, the exact stick test there
            th = v / (v - va)
            qb, _, qhb = self.heun(g, q, v, qh, th * h, s, c)
            rest = (1.0 - th) * h
            u = self.torque(g, qb, qhb, c)
            if self.plant.sticks(u):
                out = self.stick(g, qb, qhb, rest)
                if out[3]:
                    return out[0], out[1], out[2], 0
            else:
                s2 = _sgn(u)  # straight back from v = 0
                qr, vr, qhr = self.heun(g, qb, 0.0, qhb, rest, s2, c)
                if s2 * vr > 0.0 and c * qhr > 0.0:
                    return qr, vr, qhr, 0
        elif c != 0.0 and s * va > 0.0 and c * qha <= 0.0:
            # qhat crosses 0 while slipping: u_fc changes side there
            th = qh / (qh - qha)
            qb, vb, _ = self.heun(g, q, v, qh, th * h, s, c)
            if s * vb > 0.0:
                qr, vr, qhr = self.heun(g, qb, vb, 0.0, (1.0 - th) * h, s, -c)
                if s * vr > 0.0 and -c * qhr >= 0.0:
                    return qr, vr, qhr, 0
        q1, v1, qh1 = self.moreau(g, q, v, qh)
        return q1, v1, qh1, 1
