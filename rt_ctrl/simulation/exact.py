"""Event-driven reference of the continuous closed loop of docs/model.md.

The loop (q_ref = 0, no sampling, delay, quantisation or torque limit):

    J v' + b_p v = u - Ff(v),   Ff set-valued at v = 0 (stiction [-Fs_neg, +Fs_pos])
    u     = u_c + u_fc,   u_c = -kp q - kd qhat,   u_fc = r Ffhat(qhat), sgn(0) = 0
    qhat' = -(b/J) qhat + u_c/J + L (v - qhat)                   (b: the observer's)

b_p and the Stribeck curve of the plant are those of the direction of motion
(``params.plant``), Ffhat uses the branch of the sign of qhat (``params.compensator``),
any beta. The trajectory is a sequence of phases:

* **slip** in direction s = sign(v), with the compensator's sign c = sign(qhat)
  fixed: a smooth ODE in (q, v, qhat), integrated by ``scipy.integrate.solve_ivp``
  (DOP853, :data:`RTOL`, :data:`ATOL`, steps at most :data:`MAX_STEP_S`) with
  terminal events v = 0 (the arm stops or reverses) and qhat = 0 (u_fc jumps by
  r (Fs_c+ + Fs_c-)), located by the solver's root finder on its dense output;
* **stick** (v = 0, q fixed): the observer is linear with constant input, so
  qhat(t) = qhat_inf + (qhat_0 - qhat_inf) exp(-A t), A = (b + kd)/J + L,
  qhat_inf = -kp q/(b + kd + L J), in closed form. The torque on the stuck arm
  u(qhat) = -kp q - kd qhat + r Ffhat(qhat) is monotone in qhat on each side of
  qhat = 0 (needs kd >= 0, r >= 0 and Fs >= Fc), so the break-away, the first
  instant |u| exceeds Fs of the pushed direction, is found by bisection on qhat
  (to machine precision) and its time from the exponential; where qhat crosses 0
  during the stick the jump of u_fc alone may break the arm away.

At a stop (v = 0 located) the stick test is exact: stuck while -Fs_neg <= u <=
Fs_pos, else the arm reverses (u pushes against the old direction) or it was a
graze (u pushes on in the old direction: v touched 0 tangentially) and it slides
on. Grazing is counted: stops with the torque within :data:`GRAZE_TOL_NM` of the
stiction of the direction of motion (v' = 0 at v = 0), and slip minima of |v|
below :data:`GRAZE_SPEED_RAD_S` that do not reach 0.

Convergence (``benchmarks/bench_agreement.py``, docs/analysis.md): refining rtol
1e-10 -> 1e-12 (atol 1e-13 -> 1e-15) moves rest points, cycle amplitudes and
periods of the issue's ensemble by at most 1.6e-11 relative; only at r = 1 below
L_c, where round-off decides when the arm stops, does the outcome change. Slow
(pure Python right-hand side): for tests, benchmarks and ``--method exact``, never
for the loop.
"""

from __future__ import annotations

import concurrent.futures
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.simulation.continuous import SimResult, broadcast_cases, pool_context

#: solve_ivp's relative and absolute tolerances of the slip phases (state units rad, rad/s).
RTOL = 1e-10
ATOL = 1e-13
#: Longest solver step [s]: keeps two sign changes of v or qhat out of one step.
MAX_STEP_S = 0.02
#: A stop whose torque is this close to the stiction of its direction is a graze [Nm].
GRAZE_TOL_NM = 1e-6
#: A slip minimum of |v| below this, without a stop, is a near graze [rad/s].
GRAZE_SPEED_RAD_S = 1e-4
#: Phases in a row that advance time by less than :data:`_NO_PROGRESS_S` before giving up.
_MAX_STALLED_PHASES = 200
_NO_PROGRESS_S = 1e-13
_BISECT_ITER = 200


class EventLoopError(RuntimeError):
    """The reference could not continue (a Zeno accumulation of events, an invalid case)."""


@dataclass
class Trajectory:
    """One run of :func:`run`: final state, phases, events and (optionally) samples.

    Units: s, rad, rad/s, Nm. ``turns`` are the (t, q) of every stop of the arm
    (the extremes of q); ``stick`` the [t0, t1] intervals at rest; ``up_crossings``
    the times q crosses 0 upwards. ``samples`` (with ``sample_dt``): columns t, q,
    v, qhat, u_c, u_fc, stuck (1.0 at rest).
    """

    t_end_s: float
    q_rad: float
    v_rad_s: float
    qhat_rad_s: float
    turns: list[tuple[float, float]] = field(default_factory=list)
    stick: list[tuple[float, float]] = field(default_factory=list)
    up_crossings: list[float] = field(default_factory=list)
    boundary_q: dict[float, float] = field(default_factory=dict)
    n_stops: int = 0  #: v = 0 reached and stuck
    n_breakaways: int = 0
    n_reversals: int = 0  #: v = 0 reached, the torque pushed it straight back
    n_comp_switches: int = 0  #: qhat = 0 crossings (u_fc jumps)
    n_grazes: int = 0
    n_near_grazes: int = 0
    min_slip_speed_rad_s: float = math.inf  #: smallest slip minimum of |v| seen
    samples: np.ndarray | None = None

    @property
    def rests_for_ever(self) -> bool:
        """True when the last phase is a stick that no break-away ends."""
        return bool(self.stick) and self.stick[-1][1] == self.t_end_s and self.v_rad_s == 0.0


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class _Loop:
    """The closed loop of one parameter set: right-hand sides, stick solution, events."""

    def __init__(self, p: ClosedLoopParams) -> None:
        self.p = p
        self.J = p.inertia_kgm2
        self.bo = p.observer_b_nms_rad
        self.kp, self.kd, self.L, self.r = p.kp, p.kd, p.L, p.r
        if self.kd < 0.0 or self.r < 0.0 or self.L < 0.0:
            raise EventLoopError("the reference needs kd >= 0, r >= 0, L >= 0")
        for br in (p.compensator.positive, p.compensator.negative):
            if br.fs_nm < br.fc_nm:
                raise EventLoopError("the reference needs Fs >= Fc in the compensator")
        self.fs_pos = p.plant.positive.fs_nm
        self.fs_neg = p.plant.negative.fs_nm
        self.A = (self.bo + self.kd) / self.J + self.L

    # ----------------------------------------------------------- torques

    def comp(self, qh: float, side: float) -> float:
        """u_fc on the compensator's ``side`` of qhat = 0 (side +-1) [Nm]."""
        br = self.p.compensator.positive if side > 0.0 else self.p.compensator.negative
        return side * self.r * br.g(abs(qh))

    def stuck_torque(self, q: float, qh: float, side: float) -> float:
        return -self.kp * q - self.kd * qh + self.comp(qh, side)

    def in_band(self, u: float) -> bool:
        return self.p.plant.sticks(u)

    # ----------------------------------------------------------- slip

    def slip_rhs(self, s: float, c: float):
        J, bo, kp, kd, L = self.J, self.bo, self.kp, self.kd, self.L
        bp = self.p.plant.positive if s > 0.0 else self.p.plant.negative
        bc = self.p.compensator.positive if c > 0.0 else self.p.compensator.negative
        rc = self.r * c
        b_p, fcp, dfp, vsp, betap = (
            bp.b_nms_rad,
            bp.fc_nm,
            bp.fs_nm - bp.fc_nm,
            bp.vs_rad_s,
            bp.beta,
        )
        fcc, dfc, vsc, betac = bc.fc_nm, bc.fs_nm - bc.fc_nm, bc.vs_rad_s, bc.beta
        exp = math.exp

        def f(t: float, y: np.ndarray) -> list[float]:
            q, v, qh = y[0], y[1], y[2]
            uc = -kp * q - kd * qh
            # abs(): the branch of the phase continued smoothly past 0 for trial steps
            ufc = rc * (fcc + dfc * exp(-((abs(qh) / vsc) ** betac)))
            ff = s * (fcp + dfp * exp(-((abs(v) / vsp) ** betap)))
            return [v, (uc + ufc - b_p * v - ff) / J, (uc / J - bo / J * qh) + L * (v - qh)]

        return f

    # ----------------------------------------------------------- stick

    def stick_exit(self, q: float, qh0: float, side: float) -> tuple[float, float, float, float]:
        """(dt, qhat, direction, comp side) of the break-away from rest at q; dt inf if none.

        qhat starts at qh0 on the compensator's ``side`` and moves monotonically
        towards qhat_inf; on each side u(qhat) is non-increasing in qhat.
        """
        A = self.A
        qinf = -self.kp * q / (self.J * A)
        d = _sign(qinf - qh0)
        if d == 0.0:
            return math.inf, qh0, 0.0, side

        def time_to(x: float) -> float:
            return math.log((qh0 - qinf) / (x - qinf)) / A if x != qinf else math.inf

        # (from, to, side): the path crosses qhat = 0 if qhat_inf lies on the other side
        cross = side * qinf < 0.0
        segs = [(qh0, 0.0, side), (0.0, qinf, -side)] if cross else [(qh0, qinf, side)]
        for k, (a, b, sd) in enumerate(segs):
            if k == 1:
                # crossing qhat = 0: u_fc jumps to the other side's g(0+) = Fs_c
                u0 = self.stuck_torque(q, 0.0, sd)
                if not self.in_band(u0):
                    return time_to(0.0), 0.0, _sign(u0), sd
            # moving in direction d, u moves in direction -d: one bound can be hit
            bound = self.fs_pos if d < 0.0 else -self.fs_neg
            u_end = self.stuck_torque(q, b, sd)
            if (u_end - bound) * (-d) <= 0.0:
                continue

            def outside(x: float, sd: float = sd, bound: float = bound) -> bool:
                return (self.stuck_torque(q, x, sd) - bound) * (-d) > 0.0

            lo, hi = a, b  # inside at lo, outside at hi (or beyond)
            for _ in range(_BISECT_ITER):
                mid = 0.5 * (lo + hi)
                if mid in (lo, hi):
                    break
                if outside(mid):
                    hi = mid
                else:
                    lo = mid
            if hi == qinf:
                continue  # reached only in the limit t -> inf
            return time_to(hi), hi, -d, sd
        return math.inf, qinf, 0.0, segs[-1][2]


def run(
    p: ClosedLoopParams,
    q0_rad: float = 0.5,
    v0_rad_s: float = 0.0,
    qhat0_rad_s: float = 0.0,
    t_end_s: float = 20.0,
    *,
    rtol: float = RTOL,
    atol: float = ATOL,
    max_step_s: float = MAX_STEP_S,
    sample_dt_s: float | None = None,
    boundaries_s: tuple[float, ...] = (),
    max_phases: int = 1_000_000,
) -> Trajectory:
    """Integrate the closed loop from (q0, v0, qhat0) at t = 0 to ``t_end_s``.

    ``sample_dt_s``: also return samples on that grid (for plots); ``boundaries_s``:
    times at which q is recorded exactly (``Trajectory.boundary_q``).
    """
    lp = _Loop(p)
    q, v, qh = float(q0_rad), float(v0_rad_s), float(qhat0_rad_s)
    t = 0.0
    tr = Trajectory(t_end_s, q, v, qh)
    grid = [] if sample_dt_s is None else [float(x) for x in np.arange(0.0, t_end_s, sample_dt_s)]
    # t_end is always evaluated: solve_ivp with t_eval returns only those points
    bset = sorted({float(b) for b in boundaries_s if 0.0 <= b <= t_end_s} | {float(t_end_s)})
    t_eval_all = np.array(sorted(set(grid) | set(bset)))
    samples: list[np.ndarray] = []
    bset_lookup = set(bset)

    def record(ts: np.ndarray, ys: np.ndarray, c: float, stuck: bool) -> None:
        ts, ys = np.asarray(ts, dtype=float), np.asarray(ys, dtype=float).reshape(3, -1)
        for i, tt in enumerate(ts):
            if float(tt) in bset_lookup:
                tr.boundary_q[float(tt)] = float(ys[0, i])
        if sample_dt_s is not None and ts.size:
            uc = -lp.kp * ys[0] - lp.kd * ys[2]
            ufc = np.array([lp.comp(x, c) for x in ys[2]])
            samples.append(
                np.column_stack([ts, ys[0], ys[1], ys[2], uc, ufc, np.full(ts.size, float(stuck))])
            )

    def evals(t0: float, t1: float) -> np.ndarray:
        if t_eval_all.size == 0:
            return t_eval_all
        i0 = np.searchsorted(t_eval_all, t0, side="left")
        i1 = np.searchsorted(t_eval_all, t1, side="right")
        return t_eval_all[i0:i1]

    # phase: ("stick", side) or ("slip", s, c)
    if v == 0.0:
        mode = "stop"  # run the stick test first
        c = _sign(qh) if qh != 0.0 else 0.0
        s = 0.0
    else:
        mode = "slip"
        s = _sign(v)
        c = _sign(qh)
        if c == 0.0:
            c = _sign(-lp.kp * q / lp.J + lp.L * v) or 1.0
    stalled = 0
    for _ in range(max_phases):
        if t >= t_end_s:
            break
        t_phase = t
        if mode == "stop":
            # the arm is at rest at (q, qh): stick test, with the side qhat moves to
            if c == 0.0:
                qinf = -lp.kp * q / (lp.J * lp.A)
                c = _sign(qinf - qh) or 1.0
                # q = qh = 0: the origin, at rest for ever
                u = 0.0 if qinf == qh else lp.stuck_torque(q, qh, c)
            else:
                u = lp.stuck_torque(q, qh, c)
            if lp.in_band(u):
                mode = "stick"
            else:
                s = _sign(u)
                mode = "slip"
                tr.n_breakaways += 1
                continue
        if mode == "stick":
            dt, qh1, d, side = lp.stick_exit(q, qh, c)
            t1 = min(t + dt, t_end_s)
            ts = evals(t, t1)
            if ts.size:
                qinf = -lp.kp * q / (lp.J * lp.A)
                qhs = qinf + (qh - qinf) * np.exp(-lp.A * (ts - t))
                record(ts, np.vstack([np.full(ts.size, q), np.zeros(ts.size), qhs]), c, True)
            tr.stick.append((t, t1))
            if t + dt >= t_end_s:
                qinf = -lp.kp * q / (lp.J * lp.A)
                qh = qinf + (qh - qinf) * math.exp(-lp.A * (t_end_s - t))
                t = t_end_s
                break
            if side != c:
                tr.n_comp_switches += 1
            t, qh, c, s = t + dt, qh1, side, d
            tr.n_breakaways += 1
            mode = "slip"
            v = 0.0
            continue
        # ---- slip in direction s with compensator side c
        f = lp.slip_rhs(s, c)

        ev_v = _event(lambda t_, y: y[1], terminal=True, direction=-s)
        ev_qh = _event(lambda t_, y: y[2], terminal=True, direction=-c)
        ev_q = _event(lambda t_, y: y[0], terminal=False, direction=1.0)
        # s v' from < 0 to > 0: a minimum of |v|
        ev_acc = _event(lambda t_, y, f=f, s=s: s * f(t_, y)[1], terminal=False, direction=1.0)
        ts = evals(t, t_end_s)
        sol = solve_ivp(
            f,
            (t, t_end_s),
            [q, v, qh],
            method="DOP853",
            rtol=rtol,
            atol=atol,
            max_step=max_step_s,
            events=[ev_v, ev_qh, ev_q, ev_acc],
            t_eval=ts if ts.size else None,
        )
        if sol.status < 0:
            raise EventLoopError(f"solve_ivp failed at t = {t:.9g} s: {sol.message}")
        if ts.size:
            record(sol.t, sol.y, c, False)
        tr.up_crossings.extend(float(x) for x in sol.t_events[2])
        for ya in sol.y_events[3]:
            sp = abs(float(ya[1]))
            tr.min_slip_speed_rad_s = min(tr.min_slip_speed_rad_s, sp)
            if sp < GRAZE_SPEED_RAD_S:
                tr.n_near_grazes += 1
        if sol.status == 0:  # reached t_end
            t = t_end_s
            q, v, qh = (float(x) for x in sol.y[:, -1])
            break
        if len(sol.t_events[0]) and (
            not len(sol.t_events[1]) or sol.t_events[0][-1] <= sol.t_events[1][-1]
        ):
            t = float(sol.t_events[0][-1])
            q, _, qh = (float(x) for x in sol.y_events[0][-1])
            v = 0.0
            tr.turns.append((t, q))
            u = lp.stuck_torque(q, qh, c)
            if abs(u - s * (lp.fs_pos if s > 0 else lp.fs_neg)) <= GRAZE_TOL_NM:
                tr.n_grazes += 1
            if lp.in_band(u):
                mode = "stick"
                if c * qh < 0.0:
                    qh = 0.0  # round-off across 0: stay on the phase's side
                tr.n_stops += 1
            elif u * s < 0.0:
                s = -s
                tr.n_reversals += 1
            # else: u pushes on beyond stiction: v only touched 0; slide on in s
        else:
            t = float(sol.t_events[1][-1])
            q, v, _ = (float(x) for x in sol.y_events[1][-1])
            qh = 0.0
            c = -c
            tr.n_comp_switches += 1
            if s * v <= 0.0:
                # v reached 0 together with qhat (round-off on the wrong side):
                # a stop, judged with the new side of the compensator
                v = 0.0
                tr.turns.append((t, q))
                mode = "stop"
        if t - t_phase < _NO_PROGRESS_S:
            stalled += 1
            if stalled > _MAX_STALLED_PHASES:
                raise EventLoopError(f"events accumulate at t = {t:.12g} s (Zeno)")
        else:
            stalled = 0
    else:
        raise EventLoopError(f"more than {max_phases} phases before t = {t_end_s} s")
    tr.q_rad, tr.v_rad_s, tr.qhat_rad_s = q, v, qh
    if samples:
        tr.samples = np.vstack(samples)
    return tr


def window_result(
    tr: Trajectory, transient_s: float, record_s: float
) -> dict[str, float | bool | int]:
    """The statistics of :class:`~rt_ctrl.simulation.continuous.SimResult` for one run.

    Extremes of q happen at stops (v = 0) or at the window's ends, so max |x1|
    per half window is exact; upward zero crossings are located events.
    """
    t0, t1 = transient_s, transient_s + record_s
    tm = transient_s + 0.5 * record_s
    bq = tr.boundary_q

    def amp(a: float, b: float) -> float:
        vals = [abs(bq[a]), abs(bq[b])]
        vals += [abs(q) for t, q in tr.turns if a <= t <= b]
        return max(vals)

    ups = [t for t in tr.up_crossings if t0 < t <= t1]
    n = len(ups)
    stick_time = sum(max(0.0, min(b, t1) - max(a, t0)) for a, b in tr.stick)
    tail = t1 - max(record_s / 10.0, 0.0)
    rest = any(a <= tail and b >= t1 for a, b in tr.stick)
    return {
        "q_rad": tr.q_rad,
        "v_rad_s": tr.v_rad_s,
        "qhat_rad_s": tr.qhat_rad_s,
        "amp_first_half_rad": amp(t0, tm),
        "amp_second_half_rad": amp(tm, t1),
        "crossings": n,
        "period_s": (ups[-1] - ups[0]) / (n - 1) if n >= 2 else math.nan,
        "stick_fraction": stick_time / record_s if record_s > 0 else 0.0,
        "rest_at_end": rest,
    }


#: Chunks of cases handed to each worker process of :func:`simulate` (granularity of progress).
_CHUNKS_PER_WORKER = 4


def _run_cases(
    params: ClosedLoopParams,
    cases: list[tuple[float, ...]],
    transient_s: float,
    record_s: float,
    rtol: float,
    atol: float,
) -> list[dict]:
    out = []
    t1 = transient_s + record_s
    bounds = (transient_s, transient_s + 0.5 * record_s, t1)
    for kp, kd, L, r, q0, v0, qh0 in cases:
        p = params.with_gains(kp=kp, kd=kd, L=L, r=r)
        tr = run(p, q0, v0, qh0, t1, rtol=rtol, atol=atol, boundaries_s=bounds)
        out.append(window_result(tr, transient_s, record_s))
    return out


def _event(fn: Callable[..., Any], *, terminal: bool, direction: float) -> Any:
    """An event function for solve_ivp, with its ``terminal`` and ``direction`` attributes."""
    ev: Any = fn
    ev.terminal = terminal
    ev.direction = direction
    return ev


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
    transient_s: float = 20.0,
    record_s: float = 60.0,
    rtol: float = RTOL,
    atol: float = ATOL,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
) -> SimResult:
    """The event-driven twin of :func:`rt_ctrl.sim_plant.continuous.simulate`.

    Same broadcasting of gains and starts, same statistics (:class:`SimResult`,
    ``step_s`` NaN: there is no step), one :func:`run` per case, split over
    ``workers`` processes. ``progress``: a callback ``progress(cases_done, cases)``
    called as cases finish (this module never prints), or None.
    """
    shape, flat = broadcast_cases(params, kp, kd, L, r, q0_rad, v0_rad_s, qhat0_rad_s)
    cases = [tuple(float(x) for x in row) for row in np.stack(flat, axis=1)]
    n = len(cases)
    workers = max(1, min(int(workers), n))
    rows: list[dict] = []
    if workers == 1:
        for i, case in enumerate(cases):
            rows += _run_cases(params, [case], transient_s, record_s, rtol, atol)
            if progress is not None:
                progress(i + 1, n)
    else:
        # interleaved chunks: the slow cases (cycling ones) spread over the workers; a few
        # chunks per worker, so that the progress moves while they run (each case's
        # result is its own: the chunking never changes one)
        n_chunks = min(n, _CHUNKS_PER_WORKER * workers)
        chunks = [list(range(w, n, n_chunks)) for w in range(n_chunks)]
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=pool_context()) as pool:
            futs = [
                pool.submit(
                    _run_cases, params, [cases[i] for i in c], transient_s, record_s, rtol, atol
                )
                for c in chunks
            ]
            if progress is not None:
                sizes = dict(zip(futs, map(len, chunks), strict=True))
                done = 0
                for f in concurrent.futures.as_completed(futs):
                    done += sizes[f]
                    progress(done, n)
            parts = [f.result() for f in futs]
        rows = [{}] * n
        for c, part in zip(chunks, parts, strict=True):
            for i, row in zip(c, part, strict=True):
                rows[i] = row

    def col(name: str, dtype: type = float) -> np.ndarray:
        return np.array([row[name] for row in rows], dtype=dtype).reshape(shape)

    return SimResult(
        q_rad=col("q_rad"),
        v_rad_s=col("v_rad_s"),
        qhat_rad_s=col("qhat_rad_s"),
        amp_first_half_rad=col("amp_first_half_rad"),
        amp_second_half_rad=col("amp_second_half_rad"),
        crossings=col("crossings", int),
        period_s=col("period_s"),
        stick_fraction=col("stick_fraction"),
        rest_at_end=col("rest_at_end", bool),
        step_s=math.nan,
        transient_s=float(transient_s),
        record_s=float(record_s),
    )
