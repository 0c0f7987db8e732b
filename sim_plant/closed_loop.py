"""The continuous closed loop of docs/model.md, simulated for many cases at once.

States are numpy arrays with one element per case (a parameter value times an
initial condition); one step advances every case. The loop is the one of
docs/model.md with q_ref = 0 and no sampling, delay, quantisation or torque limit:

    J v' + b_plant v = u - Ff(v),   Ff set-valued at v = 0 (stiction)
    u     = -kp q - kd qhat + r Ffhat(qhat)
    qhat' = -(b/J) qhat + (-kp q - kd qhat)/J + L (v - qhat)      (b: observer's)

Time stepping (h fixed): the torque u is evaluated at the start of the step
and held; the arm is advanced by the Moreau-Jean step of
:mod:`sim_plant.plant` (the same stick test |P| <= Fs, P = J v/h + u, and the
same implicit equation (J/h + b) w + g(w) = |P| for the slip speed, here by a
vectorised Newton iteration), q_next = q + h v_next; the observer, linear, is
then advanced exactly over the step with u_c held and q moving at v_next. The scheme is first
order; it never smooths the friction, so the arm really sticks (v = 0 exactly)
on the equilibrium set. :data:`DEFAULT_STEP_S` is the step used by the
analysis tools; the benchmark (benchmarks/bench_bifurcation.py) measures the
change of amplitude and period when it is refined 10x.

Recorded over the window after the transient: max |x1| in
each half of the window (growing, steady or decaying), upward zero crossings of
x1 (their mean spacing is the period), the sticking fraction (steps with
v_next = 0), and whether the arm stayed stuck over the last tenth of the window.
:func:`classify` turns that into origin / equilibrium set / limit cycle.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import sys
import warnings
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from rt_ctrl.analysis.critical_gain import min_slope
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.model import FrictionModel, StribeckBranch

#: Step of the analysis tools [s]. Refined 10x, the amplitudes of the seed's limit
#: cycles (L = 73.5, r in (1, 2]) change by at most 0.04 % and their periods by at
#: most 0.34 % (0.03 % and 0.26 % from 1 ms; benchmarks/bench_bifurcation.py).
DEFAULT_STEP_S = 1.25e-3

#: Newton stops once every case's last step is below this [rad/s], as the scalar kernel.
_NEWTON_LAST_STEP_RAD_S = 1e-8
#: ... or, where the error bound C dw**2 holds, once that bound is below this [rad/s].
#: Over a 60 s window it moves x1 by at most 6e-6 rad, well below the step's own
#: error, and it spares the second Newton iteration on most steps.
_NEWTON_ERROR_RAD_S = 1e-7
_NEWTON_MAX_ITER = 60

#: A rest point this close to x1 = 0 counts as the origin [rad] (1e-3 encoder counts).
ORIGIN_TOL_RAD = 2.0 * math.pi / 131072 * 1e-3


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


@dataclass
class SimResult:
    """What :func:`simulate` recorded per case (arrays of the cases' shape).

    Units: rad, rad/s, s. ``period_s`` is NaN with fewer than two upward zero
    crossings of x1 in the window; ``rest_at_end`` is true when the arm was stuck
    over the whole last tenth of the window.
    """

    q_rad: np.ndarray  #: final x1
    v_rad_s: np.ndarray  #: final true velocity x2 + x3
    qhat_rad_s: np.ndarray  #: final x2
    amp_first_half_rad: np.ndarray  #: max |x1| over the first half of the window
    amp_second_half_rad: np.ndarray  #: max |x1| over the second half
    crossings: np.ndarray  #: upward zero crossings of x1 in the window
    period_s: np.ndarray
    stick_fraction: np.ndarray  #: share of the window's steps with v = 0
    rest_at_end: np.ndarray
    step_s: float
    transient_s: float
    record_s: float

    @property
    def amplitude_rad(self) -> np.ndarray:
        """max |x1| over the window [rad]."""
        return np.maximum(self.amp_first_half_rad, self.amp_second_half_rad)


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
    J = params.inertia_kgm2
    comp = params.compensator
    plant = params.plant
    a_obs = params.observer_b_nms_rad / J + L_a
    phi = np.exp(-a_obs * h)
    gain_obs = (1.0 - phi) / a_obs  # exact ZOH weight of the held input
    inv_j = 1.0 / J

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
    solver = MoreauSolver(h, J, plant)
    # sgn(0) = 0 as in FrictionModel.dry; one branch and no where() when symmetric.
    comp_g = comp.positive.g_array if comp.symmetric else None
    neg_kp = -kp_a
    w_uc = gain_obs * inv_j  # observer: qh_next = phi qh + w_uc u_c + w_v v_next
    w_v = gain_obs * L_a
    for k in range(n_total):
        u_c = neg_kp * q - kd_a * qh
        ff_hat = comp_g(qh) * np.sign(qh) if comp_g is not None else comp.dry_array(qh)
        v, stuck = solver(v, u_c + r_a * ff_hat)
        q = q + h * v
        qh = phi * qh + w_uc * u_c + w_v * v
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


ORIGIN = "origin"
EQUILIBRIUM_SET = "equilibrium_set"
LIMIT_CYCLE = "limit_cycle"
DECAYING = "decaying"  #: still moving, amplitude shrinking: converging, not yet at rest


def classify(res: SimResult, origin_tol_rad: float = ORIGIN_TOL_RAD) -> np.ndarray:
    """Label each case: origin, equilibrium_set, limit_cycle or decaying (array of str).

    At rest over the last tenth of the window: the origin if |x1| <= origin_tol_rad,
    else a point of the equilibrium set. Still moving: the origin if max |x1| over
    the second half of the window is within origin_tol_rad (creeping into it), a
    limit cycle if that max is at least 95 % of the first half's, else decaying
    (it has not reached its attractor within the window).
    """
    rest = res.rest_at_end
    at_origin = np.abs(res.q_rad) <= origin_tol_rad
    # converging to the origin by ever smaller slips counts as the origin once the
    # whole second half stays within the tolerance
    near_origin = res.amp_second_half_rad <= origin_tol_rad
    steady = res.amp_second_half_rad >= 0.95 * res.amp_first_half_rad
    return np.where(
        rest,
        np.where(at_origin, ORIGIN, EQUILIBRIUM_SET),
        np.where(near_origin, ORIGIN, np.where(steady, LIMIT_CYCLE, DECAYING)),
    )


@dataclass
class CaseSummary:
    """One parameter value's verdict over its initial conditions (axis 1 of the cases).

    label: limit_cycle if any start cycles, else decaying if any is still moving,
    else equilibrium_set if any rests off the origin, else origin.
    amplitude_rad: max |x1| over the window of the starts that cycle (or, at rest,
    the largest |x1| of the rest points); period_s and stick_fraction: median over
    the starts with the chosen label; rest_min/max_rad: the range of rest points
    (NaN if none rests).
    """

    label: np.ndarray
    amplitude_rad: np.ndarray
    period_s: np.ndarray
    stick_fraction: np.ndarray
    rest_min_rad: np.ndarray
    rest_max_rad: np.ndarray
    n_cycling: np.ndarray
    n_rest: np.ndarray


def summarize_cases(res: SimResult, labels: np.ndarray | None = None) -> CaseSummary:
    """Reduce (values, starts) results to one verdict per value (see :class:`CaseSummary`)."""
    lab = classify(res) if labels is None else labels
    if lab.ndim == 1:
        lab = lab[:, None]
    shape = lab.shape

    def arr(x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float).reshape(shape)

    cyc = lab == LIMIT_CYCLE
    dec = lab == DECAYING
    rest = (lab == EQUILIBRIUM_SET) | (lab == ORIGIN)
    off = lab == EQUILIBRIUM_SET
    label = np.where(
        cyc.any(1),
        LIMIT_CYCLE,
        np.where(dec.any(1), DECAYING, np.where(off.any(1), EQUILIBRIUM_SET, ORIGIN)),
    )
    chosen = np.where(cyc.any(1)[:, None], cyc, np.where(dec.any(1)[:, None], dec, rest))
    amp = arr(res.amplitude_rad)
    q = arr(res.q_rad)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows give NaN, as meant
        moving_amp = np.nanmax(np.where(chosen, amp, np.nan), axis=1)
        rest_abs = np.nanmax(np.where(rest, np.abs(q), np.nan), axis=1)
        period = np.nanmedian(np.where(chosen, arr(res.period_s), np.nan), axis=1)
        stick = np.nanmedian(np.where(chosen, arr(res.stick_fraction), np.nan), axis=1)
        rest_min = np.nanmin(np.where(rest, q, np.nan), axis=1)
        rest_max = np.nanmax(np.where(rest, q, np.nan), axis=1)
    is_moving = (label == LIMIT_CYCLE) | (label == DECAYING)
    return CaseSummary(
        label=label,
        amplitude_rad=np.where(is_moving, moving_amp, rest_abs),
        period_s=np.where(is_moving, period, np.nan),
        stick_fraction=stick,
        rest_min_rad=rest_min,
        rest_max_rad=rest_max,
        n_cycling=cyc.sum(1),
        n_rest=rest.sum(1),
    )
