"""The continuous closed loop of MODEL.md, simulated for many cases at once.

States are numpy arrays with one element per case (a parameter value times an
initial condition); one step advances every case. The loop is the one of
MODEL.md with q_ref = 0 and no sampling, delay, quantisation or torque limit:

    J v' + b_plant v = u - Ff(v),   Ff set-valued at v = 0 (stiction)
    u     = -kp q - kd qhat + r Ffhat(qhat)
    qhat' = -(b/J) qhat + (-kp q - kd qhat)/J + L (v - qhat)      (b: observer's)

Time stepping (h fixed), one step from (q, v, qhat) at t_k:

* the PD torque u_c = -kp q - kd qhat is taken at t_k and held;
* the compensator enters as its impulse over the step: qhat is predicted at
  t_k + h with the current v (the observer below); without a sign change u_fc =
  r Ffhat(midpoint), with one the step is split at the linearly interpolated
  crossing, theta r Ffhat(qhat/2) + (1 - theta) r Ffhat(qhat_end/2). Holding the
  start value instead (the scheme before issue 11) keeps the old sign over the step
  in which the arm stops, which acts like over-compensation at stick: the stuck arm
  is pushed on and keeps cycling where the exact loop rests;
* the arm is advanced by the Moreau-Jean step of :mod:`sim_plant.plant` (stick test
  |P| <= Fs, P = J v/h + u; else (J/h + b) w + g(w) = |P|, here by vectorised
  Newton), q_next = q + h v_next;
* the observer qhat' = -A qhat - (kp/J) q + L v, A = (b + kd)/J + L, is integrated
  exactly with q ramping at v_next and v_next held (with v_next = 0 it is the
  closed-form stick solution of the event-driven reference).

The scheme is first order at stick-slip events; it never smooths the friction, so
the arm really sticks (v = 0 exactly) on the equilibrium set. Its agreement with
the event-driven reference :mod:`sim_plant.event_loop` is measured by
benchmarks/bench_agreement.py; :data:`DEFAULT_STEP_S` is the step of the analysis
tools.

Recorded over the window after the transient: max |x1| in
each half of the window (growing, steady or decaying), upward zero crossings of
x1 (their mean spacing is the period), the sticking fraction (steps with
v_next = 0), and whether the arm stayed stuck over the last tenth of the window.
:func:`rt_ctrl.analysis.behaviour.classify` (re-exported here) turns that into
origin / equilibrium set / limit cycle / decaying, the same rules for every simulator
and for the firmware check.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import sys
from typing import TextIO

import numpy as np

from rt_ctrl.analysis.behaviour import (  # noqa: F401  (re-exported: the one classifier)
    DECAYING,
    EQUILIBRIUM_SET,
    LIMIT_CYCLE,
    ORIGIN,
    ORIGIN_TOL_RAD,
    CaseSummary,
    SimResult,
    classify,
    summarize_cases,
)
from rt_ctrl.analysis.critical_gain import min_slope
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.model import FrictionModel, StribeckBranch

#: Step of the analysis tools [s] (accuracy against the event-driven reference:
#: benchmarks/bench_agreement.py and docs/analysis.md).
DEFAULT_STEP_S = 1.25e-3

#: Newton stops once every case's last step is below this [rad/s], as the scalar kernel.
_NEWTON_LAST_STEP_RAD_S = 1e-8
#: ... or, where the error bound C dw**2 holds, once that bound is below this [rad/s].
#: Over a 60 s window it moves x1 by at most 6e-6 rad, well below the step's own
#: error, and it spares the second Newton iteration on most steps.
_NEWTON_ERROR_RAD_S = 1e-7
_NEWTON_MAX_ITER = 60


def max_unique_step_s(inertia_kgm2: float, friction: FrictionModel) -> float:
    """Largest h for which the slip speed w is unique: J/h + b > max |g'| [s]."""
    out = math.inf
    for br in (friction.positive, friction.negative):
        excess = -min_slope(br).slope_nms_rad - br.b_nms_rad
        if excess > 0.0:
            out = min(out, inertia_kgm2 / excess)
    return out


def _branch_arrays(friction: FrictionModel, positive: np.ndarray) -> StribeckBranch:
    """A branch whose parameters are arrays: the positive branch where ``positive``."""
    p, n = friction.positive, friction.negative
    return StribeckBranch(
        fs_nm=np.where(positive, p.fs_nm, n.fs_nm),
        fc_nm=np.where(positive, p.fc_nm, n.fc_nm),
        vs_rad_s=np.where(positive, p.vs_rad_s, n.vs_rad_s),
        beta=np.where(positive, p.beta, n.beta),
        b_nms_rad=np.where(positive, p.b_nms_rad, n.b_nms_rad),
    )


class MoreauSolver:
    """The Moreau-Jean velocity update for arrays of cases, for one step h and friction.

    The vectorised twin of the kernel of :func:`sim_plant.plant.moreau_step`
    (without drive lag), in the same torque units: with the torque T held over
    the step and P = J v / h + T, a case sticks if |P| <= Fs(sign P), else
    v_next = sign(P) w where (J/h + b) w + g(w) = |P|, solved by Newton from the
    upper bound (|P| - Fc)/(J/h + b), where g >= Fc puts it.
    """

    def __init__(self, step_s: float, inertia_kgm2: float, friction: FrictionModel) -> None:
        self.h = float(step_s)
        self.J = float(inertia_kgm2)
        self.friction = friction
        self._sym = friction.symmetric
        self._j_h = self.J / self.h
        # Symmetric, beta = 1 and h below the uniqueness bound: the residual is
        # convex with a positive slope, so Newton from the upper bound descends
        # monotonically and the error left after a step dw is below C dw**2.
        # Otherwise a bisection bracket guards every iteration.
        br = friction.positive
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._safe = self._sym and br.beta == 1.0 and self.h < max_unique_step_s(self.J, friction)
        if self._safe:
            dfs = br.fs_nm - br.fc_nm
            curv = dfs / br.vs_rad_s**2  # max |F''|
            slope = self._j_h + br.b_nms_rad - dfs / br.vs_rad_s  # min F'
            self._c = curv / (2.0 * slope)
        else:
            self._c = math.inf

    def __call__(self, v: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v_next [rad/s], stuck mask) from velocities v and torques held over the step [Nm]."""
        P = self._j_h * v + torque
        pabs = np.abs(P)
        br = self.friction.positive if self._sym else _branch_arrays(self.friction, P >= 0.0)
        stuck = pabs <= br.fs_nm
        # A stuck case is solved as if |P| = Fs, whose root is w = 0: no masking
        # inside the iteration, and no wandering to negative w.
        target = np.maximum(pabs, br.fs_nm)
        a = self._j_h + br.b_nms_rad
        if self._safe:
            prev = self._prev
            if prev is not None and prev[0].shape == target.shape:
                # Predictor: the last step's root moved along the last tangent. Any
                # start w >= 0 converges (convex, increasing residual: from the
                # right Newton descends monotonically, from the left one step
                # jumps right); a close one spares an iteration on most steps.
                w_prev, t_prev, df_prev = prev
                w = np.maximum(w_prev + (target - t_prev) / df_prev, 0.0)
            else:
                w = (target - br.fc_nm) / a
            tol_sq = _NEWTON_ERROR_RAD_S / self._c if self._c > 0.0 else math.inf
            df = a + br.dg(w)
            dw = (a * w + br.g_array(w) - target) / df
            w = w - dw
            bad = dw * dw > tol_sq
            if bad.any():
                # Only the few cases still off (a breakaway, a hard turn) iterate on.
                idx = np.flatnonzero(bad)
                ws, ts = w[idx], target[idx]
                for _ in range(_NEWTON_MAX_ITER):
                    dfs = a + br.dg(ws)
                    dws = (a * ws + br.g_array(ws) - ts) / dfs
                    ws = ws - dws
                    if float(np.square(dws).max()) <= tol_sq:
                        break
                w[idx] = ws
                df[idx] = dfs
            self._prev = (w, target, df)
        else:
            hi = (target - br.fc_nm) / a
            lo = np.zeros_like(hi)
            w = hi.copy()
            for _ in range(_NEWTON_MAX_ITER):
                f = a * w + br.g_array(w) - target
                df = a + br.dg(w)
                pos = f > 0.0
                hi = np.where(pos, w, hi)
                lo = np.where(pos, lo, w)
                mid = 0.5 * (lo + hi)
                w_new = np.where(df > 0.0, w - f / np.where(df > 0.0, df, 1.0), mid)
                w_new = np.where((w_new < lo) | (w_new > hi), mid, w_new)
                dw = w_new - w
                w = w_new
                if float(np.abs(dw).max(initial=0.0)) <= _NEWTON_LAST_STEP_RAD_S:
                    break
        v_next = np.copysign(w, P)
        v_next[stuck] = 0.0
        return v_next, stuck


def moreau_velocity(
    v: np.ndarray, torque: np.ndarray, h: float, inertia_kgm2: float, friction: FrictionModel
) -> tuple[np.ndarray, np.ndarray]:
    """One Moreau-Jean velocity update (see :class:`MoreauSolver`): (v_next, stuck)."""
    return MoreauSolver(h, inertia_kgm2, friction)(np.asarray(v, float), np.asarray(torque, float))


class ClosedLoopStep:
    """One time step of the closed loop for arrays of cases (the scheme of the module doc).

    Built once per (params, gains, h); calling it with (q, v, qhat) arrays returns
    (q, v, qhat) at t + h, the stuck mask, and the step's u_c and mean u_fc [Nm].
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
        h = float(step_s)
        J = params.inertia_kgm2
        self.h = h
        self.solver = MoreauSolver(h, J, params.plant)
        comp = params.compensator
        # sgn(0) = 0 as in FrictionModel.dry; one branch and no where() when symmetric.
        self._comp_g = comp.positive.g_array if comp.symmetric else None
        self._comp = comp
        # Observer with q ramping at the step's velocity and v held: qh' = -A qh + c(t),
        # A = (b + kd)/J + L, c = -(kp/J)(q + tau v) + L v, integrated exactly. With
        # v = 0 (a stuck arm) this is the closed-form stick solution of the reference.
        A = (params.observer_b_nms_rad + kd) / J + L
        self.decay = np.exp(-A * h)
        w0 = -np.expm1(-A * h) / A  # integral of exp(-A (h - tau)) over the step
        w1 = (h - w0) / A  # ... of tau exp(-A (h - tau))
        kp_j = kp / J
        self.w_q = w0 * kp_j  # qh_next = decay qh - w_q q + c_v v_next
        self.c_v = w0 * L - kp_j * w1
        self.neg_kp, self.kd, self.r = -kp, kd, r

    def dry(self, x: np.ndarray) -> np.ndarray:
        g = self._comp_g
        return g(x) * np.sign(x) if g is not None else self._comp.dry_array(x)

    def __call__(self, q: np.ndarray, v: np.ndarray, qh: np.ndarray) -> tuple[np.ndarray, ...]:
        u_c = self.neg_kp * q - self.kd * qh
        free = self.decay * qh - self.w_q * q
        # The compensator's impulse over the step, not its value at the start: qhat
        # predicted at the step's end with the current v; where it changes sign the
        # impulse is split at the (linearly interpolated) crossing. Holding the old
        # sign over the whole step pushes a stopping arm on: over-compensation at stick.
        qh_end = free + self.c_v * v
        cross = qh * qh_end < 0.0
        theta = np.where(cross, qh / np.where(cross, qh - qh_end, 1.0), 1.0)
        d_old = self.dry(np.where(cross, 0.5 * qh, 0.5 * (qh + qh_end)))
        d_new = self.dry(0.5 * qh_end)
        u_fc = self.r * (theta * d_old + (1.0 - theta) * d_new)
        v, stuck = self.solver(v, u_c + u_fc)
        return q + self.h * v, v, free + self.c_v * v, stuck, u_c, u_fc


def trajectory(
    params: ClosedLoopParams,
    q0_rad: float = 0.5,
    v0_rad_s: float = 0.0,
    qhat0_rad_s: float = 0.0,
    duration_s: float = 20.0,
    step_s: float = DEFAULT_STEP_S,
) -> np.ndarray:
    """One case stepped over ``duration_s``: columns t, q, v, qhat, u_c, u_fc, stuck.

    Row k is the state at t = k h (row 0 the start) with the torques of the step
    that follows it (the last row repeats the last step's); stuck is 1.0 where the
    step into that row ended at rest. The same step as :func:`simulate`.
    """
    one = np.ones(1)
    step = ClosedLoopStep(
        params, params.kp * one, params.kd * one, params.L * one, params.r * one, step_s
    )
    n = round(duration_s / step_s)
    out = np.empty((n + 1, 7))
    q, v, qh = q0_rad * one, v0_rad_s * one, qhat0_rad_s * one
    stuck_prev = 1.0 if v0_rad_s == 0.0 else 0.0
    for k in range(n):
        q1, v1, qh1, stuck, u_c, u_fc = step(q, v, qh)
        out[k] = k * step_s, q[0], v[0], qh[0], u_c[0], u_fc[0], stuck_prev
        q, v, qh, stuck_prev = q1, v1, qh1, float(stuck[0])
    out[n] = n * step_s, q[0], v[0], qh[0], out[n - 1, 4], out[n - 1, 5], stuck_prev
    return out


def simulate(
    params: ClosedLoopParams,
    *,
    kp: np.ndarray | float | None = None,
    kd: np.ndarray | float | None = None,
    L: np.ndarray | float | None = None,
    r: np.ndarray | float | None = None,
    q0_rad: np.ndarray | float = 0.5,
    v0_rad_s: np.ndarray | float = 0.0,
    qhat0_rad_s: np.ndarray | float = 0.0,
    step_s: float = DEFAULT_STEP_S,
    transient_s: float = 20.0,
    record_s: float = 60.0,
    progress: TextIO | None = None,
    workers: int = 1,
) -> SimResult:
    """Simulate every case of the broadcast gains and initial states at once.

    kp, kd, L, r: arrays (or scalars) overriding ``params``' gains; they and the
    initial states broadcast to one shape, the cases'. ``progress``: a stream
    (e.g. sys.stderr) for a progress line, or None. ``workers`` > 1 splits the
    cases over that many processes. With symmetric friction and beta = 1 each
    case's arithmetic does not depend on the others (Newton iterates per case), so
    the result is the same bit for bit; otherwise the safeguarded Newton stops on
    the worst case and results agree to its tolerance (1e-8 rad/s per step).
    """
    gains = (
        params.kp if kp is None else kp,
        params.kd if kd is None else kd,
        params.L if L is None else L,
        params.r if r is None else r,
    )
    arrs = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (*gains, q0_rad, v0_rad_s, qhat0_rad_s))
    )
    shape = arrs[0].shape
    flat = [np.array(a, dtype=float).ravel() for a in arrs]
    n = flat[0].size
    workers = max(1, min(int(workers), n // _MIN_CASES_PER_WORKER))
    if workers == 1:
        res = _simulate_flat(params, flat, step_s, transient_s, record_s, progress)
    else:
        chunks = np.array_split(np.arange(n), workers)
        ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            futs = [
                pool.submit(
                    _simulate_flat, params, [a[c] for a in flat], step_s, transient_s, record_s
                )
                for c in chunks[1:]
            ]
            # this process takes the first share and reports progress for all
            parts = [
                _simulate_flat(
                    params,
                    [a[chunks[0]] for a in flat],
                    step_s,
                    transient_s,
                    record_s,
                    progress,
                    n,
                )
            ]
            parts += [f.result() for f in futs]
        res = parts[0]
        for name in _CASE_FIELDS:
            setattr(res, name, np.concatenate([getattr(x, name) for x in parts]))
    for name in _CASE_FIELDS:
        setattr(res, name, getattr(res, name).reshape(shape))
    return res


#: Fewer cases than this per process are not worth a process.
_MIN_CASES_PER_WORKER = 16

_CASE_FIELDS = (
    "q_rad",
    "v_rad_s",
    "qhat_rad_s",
    "amp_first_half_rad",
    "amp_second_half_rad",
    "crossings",
    "period_s",
    "stick_fraction",
    "rest_at_end",
)


def _simulate_flat(
    params: ClosedLoopParams,
    flat: list[np.ndarray],
    step_s: float,
    transient_s: float,
    record_s: float,
    progress: TextIO | None = None,
    n_reported: int | None = None,
) -> SimResult:
    """:func:`simulate` on flat case arrays (kp, kd, L, r, q0, v0, qhat0).

    n_reported: the number of cases the progress line names (all workers' cases).
    """
    kp_a, kd_a, L_a, r_a, q, v, qh = (np.array(a, dtype=float) for a in flat)
    h = float(step_s)
    n_tr = round(transient_s / h)
    n_rec = round(record_s / h)
    n_half = n_tr + n_rec // 2
    n_tail = n_tr + n_rec - max(1, n_rec // 10)
    n_total = n_tr + n_rec

    n = q.size
    amp1 = np.zeros(n)
    amp2 = np.zeros(n)
    crossings = np.zeros(n)
    t_first = np.full(n, np.nan)
    t_last = np.full(n, np.nan)
    stuck_steps = np.zeros(n)
    tail_stuck = np.zeros(n)
    # The window is analysed in blocks of steps (rows of q and of the stuck mask),
    # which costs a fraction of per-step bookkeeping. Row 0 of q_blk is the last q
    # before the block, so that crossings between blocks are seen.
    blk = 200
    q_blk = np.empty((blk + 1, n))
    s_blk = np.empty((blk, n), dtype=bool)
    j = 0
    k0 = n_tr  # step index of the block's first row
    q_blk[0] = q

    def flush(rows: int) -> None:
        qb = q_blk[: rows + 1]
        sb = s_blk[:rows]
        idx = k0 + np.arange(rows)  # step index of each row of qb[1:]
        first_half = idx < n_half
        absq = np.abs(qb[1:])
        if first_half.any():
            np.maximum(amp1, absq[first_half].max(axis=0), out=amp1)
        if not first_half.all():
            np.maximum(amp2, absq[~first_half].max(axis=0), out=amp2)
        stuck_steps[:] += sb.sum(axis=0)
        tail = idx >= n_tail
        if tail.any():
            tail_stuck[:] += sb[tail].sum(axis=0)
        up = (qb[:-1] < 0.0) & (qb[1:] >= 0.0)
        rr, cc = np.nonzero(up)
        if rr.size:
            # the crossing instant by linear interpolation inside the step
            q0, q1 = qb[rr, cc], qb[rr + 1, cc]
            t_c = (idx[rr] + 1) * h - h * q1 / (q1 - q0)
            order = np.argsort(t_c, kind="stable")
            rr, cc, t_c = rr[order], cc[order], t_c[order]
            np.add.at(crossings, cc, 1)
            # numpy does not promise which of repeated fancy-index writes wins, so
            # pick each case's first and last crossing of the block explicitly
            cases, first = np.unique(cc, return_index=True)
            _, last_rev = np.unique(cc[::-1], return_index=True)
            t_last[cases] = t_c[len(cc) - 1 - last_rev]
            fresh = np.isnan(t_first[cases])
            t_first[cases[fresh]] = t_c[first[fresh]]

    report_every = max(1, n_total // 200)
    n_cases = n if n_reported is None else n_reported
    step = ClosedLoopStep(params, kp_a, kd_a, L_a, r_a, h)
    for k in range(n_total):
        q, v, qh, stuck, _, _ = step(q, v, qh)
        if k >= n_tr:
            j += 1
            q_blk[j] = q
            s_blk[j - 1] = stuck
            if j == blk:
                flush(j)
                q_blk[0] = q
                k0 += j
                j = 0
        elif k == n_tr - 1:
            q_blk[0] = q
        if progress is not None and (k % report_every == 0 or k == n_total - 1):
            progress.write(f"\rsimulating {n_cases} cases: {100.0 * (k + 1) / n_total:5.1f} %")
            if k == n_total - 1:
                progress.write("\n")
            progress.flush()
    if j:
        flush(j)
    with np.errstate(invalid="ignore", divide="ignore"):
        period = np.where(crossings >= 2, (t_last - t_first) / (crossings - 1), np.nan)
    n_tail_steps = n_total - n_tail

    return SimResult(
        q_rad=q,
        v_rad_s=v,
        qhat_rad_s=qh,
        amp_first_half_rad=amp1,
        amp_second_half_rad=amp2,
        crossings=crossings.astype(int),
        period_s=period,
        stick_fraction=stuck_steps / max(n_rec, 1),
        rest_at_end=tail_stuck >= n_tail_steps,
        step_s=h,
        transient_s=n_tr * h,
        record_s=n_rec * h,
    )
