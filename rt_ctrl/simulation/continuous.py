"""The continuous closed loop of docs/model.md, simulated for many cases at once.

States are numpy arrays with one element per case (a parameter value times an
initial condition); one step advances every case. The loop is the one of
docs/model.md with q_ref = 0 and no sampling, delay, quantisation or torque limit:

    J v' + b_plant v = u - Ff(v),   Ff set-valued at v = 0 (stiction)
    u     = -kp q - kd qhat + r Ffhat(qhat)
    qhat' = -(b/J) qhat + (-kp q - kd qhat)/J + L (v - qhat)      (b: observer's)

Time stepping (h fixed): :class:`rt_ctrl.simulation.fixed_step.ClosedLoopStep`. Slip steps
by Heun's method (second order) on the smooth slip ODE, stick steps in closed form
(q fixed, qhat exponential), and inside a step the events placed where they happen:
a stop at the interpolated zero of v with the exact stick test there, the jump of
u_fc where qhat crosses 0 (also while stuck, where it may break the arm away); the
rare rest by a first-order Moreau-Jean step (the kernel of
:mod:`rt_ctrl.sim_plant.moreau`). Friction is never smoothed, so the arm really
sticks (v = 0 exactly) on the equilibrium set.
Its agreement with the event-driven reference :mod:`rt_ctrl.simulation.exact` is
measured by benchmarks/bench_agreement.py; :data:`DEFAULT_STEP_S` is the step of
the analysis tools.

Recorded over the window after the transient: max |x1| in
each half of the window (growing, steady or decaying), upward zero crossings of
x1 (their mean spacing is the period), the sticking fraction (steps with
v_next = 0), and whether the arm stayed stuck over the last tenth of the window.
:func:`rt_ctrl.analysis.behaviour.classify` (re-exported here) turns that into
origin / equilibrium set / limit cycle / decaying, the same rules for every simulator
and for the firmware check.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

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
from rt_ctrl.analysis.equilibrium import ClosedLoopParams
from rt_ctrl.simulation.executor import Executor, executor_for, map_items
from rt_ctrl.simulation.fixed_step import ClosedLoopStep

#: Step of the analysis tools [s] (accuracy against the event-driven reference:
#: benchmarks/bench_agreement.py and docs/analysis.md).
DEFAULT_STEP_S = 2.5e-3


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


Gain = np.ndarray | float | None


def broadcast_cases(
    params: ClosedLoopParams,
    kp: Gain,
    kd: Gain,
    L: Gain,
    r: Gain,
    q0_rad: np.ndarray | float,
    v0_rad_s: np.ndarray | float,
    qhat0_rad_s: np.ndarray | float,
) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """The cases' shape and their flat arrays (kp, kd, L, r, q0, v0, qhat0).

    A gain left None is ``params``'; gains and starts broadcast to one shape.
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
    return arrs[0].shape, [np.array(a, dtype=float).ravel() for a in arrs]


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
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    executor: Executor | None = None,
) -> SimResult:
    """Simulate every case of the broadcast gains and initial states at once.

    kp, kd, L, r: arrays (or scalars) overriding ``params``' gains; they and the
    initial states broadcast to one shape, the cases'. ``progress``: a callback
    ``progress(steps_done, steps_total)`` called now and then (this module never prints;
    on several workers it moves as their shares finish), or None. ``workers`` > 1 (or
    an ``executor``, :mod:`~rt_ctrl.simulation.executor`) splits the cases into one
    share per worker. Each case's arithmetic does not depend on the others (masks select
    cases, Newton iterates per case), so the result is the same bit for bit for any split
    and any executor.
    """
    shape, flat = broadcast_cases(params, kp, kd, L, r, q0_rad, v0_rad_s, qhat0_rad_s)
    n = flat[0].size
    workers = max(1, min(int(workers), n // _MIN_CASES_PER_WORKER))
    if executor is None and workers == 1:
        res = _simulate_flat(params, flat, step_s, transient_s, record_s, progress)
    else:
        n_steps = round(transient_s / step_s) + round(record_s / step_s)

        def cases_done(done: int, total: int) -> None:
            if progress is not None:
                progress(round(done / total * n_steps), n_steps)

        fn = functools.partial(_simulate_cases, params, flat, step_s, transient_s, record_s)
        with executor_for(executor, workers) as ex:
            # one share per worker: the vectorised step costs per share as much as per case
            rows = map_items(
                ex, fn, list(range(n)), item_cost_s=_CASE_STEP_COST_S * n_steps,
                progress=cases_done, per_worker=1,
            )  # fmt: skip
        h = float(step_s)
        res = SimResult(
            **{name: np.array([row[i] for row in rows]) for i, name in enumerate(_CASE_FIELDS)},
            step_s=h, transient_s=round(transient_s / h) * h, record_s=round(record_s / h) * h,
        )  # fmt: skip
    for name in _CASE_FIELDS:
        setattr(res, name, getattr(res, name).reshape(shape))
    return res


#: Wall time of one case's step, roughly [s] (numpy over a few hundred cases), for batching.
_CASE_STEP_COST_S = 2e-6


def _simulate_cases(
    params: ClosedLoopParams,
    flat: list[np.ndarray],
    step_s: float,
    transient_s: float,
    record_s: float,
    cases: list[int],
) -> list[tuple]:
    """:func:`_simulate_flat` on the cases ``cases`` of ``flat``: one row of
    :data:`_CASE_FIELDS` per case."""
    res = _simulate_flat(params, [a[cases] for a in flat], step_s, transient_s, record_s)
    cols = [getattr(res, name) for name in _CASE_FIELDS]
    return [tuple(c[i] for c in cols) for i in range(len(cases))]


#: Steps between the checks for cases at rest for good (they are then not stepped).
_FREEZE_EVERY = 200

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
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """:func:`simulate` on flat case arrays (kp, kd, L, r, q0, v0, qhat0)."""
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
    # Cases at rest for good (stuck, qhat heading to its limit without crossing 0, the
    # torque in the band there) leave the stepped set at the checks every
    # _FREEZE_EVERY steps; each case's check is its own, so the split over workers
    # does not change any result.
    act = np.arange(n)
    step = ClosedLoopStep(params, kp_a, kd_a, L_a, r_a, h)
    qa, va, qha = q.copy(), v.copy(), qh.copy()
    stuck = v == 0.0
    frozen_at = np.full(n, -1)
    for k in range(n_total):
        qa, va, qha, st_a, _, _ = step(qa, va, qha)
        if act.size == n:
            q, stuck = qa, st_a
        else:
            q = q.copy()
            q[act] = qa
            stuck = stuck.copy()
            stuck[act] = st_a
        if (k + 1) % _FREEZE_EVERY == 0 and act.size:
            fr = step.at_rest_for_good(qa, va, qha)
            if fr.any():
                idx = act[fr]
                v[idx], qh[idx], frozen_at[idx] = 0.0, qha[fr], k
                keep = ~fr
                act, qa, va, qha = act[keep], qa[keep], va[keep], qha[keep]
                step = ClosedLoopStep(params, kp_a[act], kd_a[act], L_a[act], r_a[act], h)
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
            progress(k + 1, n_total)
    v[act], qh[act] = va, qha
    fz = np.flatnonzero(frozen_at >= 0)
    if fz.size:
        # qhat of a case at rest for good, in closed form from where it froze
        A = (params.observer_b_nms_rad + kd_a[fz]) / params.inertia_kgm2 + L_a[fz]
        qinf = -kp_a[fz] * q[fz] / (params.inertia_kgm2 * A)
        qh[fz] = qinf + (qh[fz] - qinf) * np.exp(-A * h * (n_total - 1 - frozen_at[fz]))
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
