"""The batched simulator's compiled kernel: each run's whole tick loop (imports numba).

Imported only by :mod:`rt_ctrl.simulation.batch_compiled`, where
:func:`rt_ctrl.sim_plant.kernel.compiled` says the compiled path (numba installed,
``RT_CTRL_KERNEL`` not ``python``). :func:`run_ticks` steps the runs of a batch through
ticks ``k0 .. k1-1``, run after run (run-major: one run's state stays in registers and
cache for the whole chunk), each tick the numpy path's (:mod:`rt_ctrl.simulation.batch_numpy`)
operations in the same order on one run's scalars:

* the rig: the arm integrated to t with the applied (clamped) command,
  :func:`rt_ctrl.sim_plant.kernel_numba.integrate_stribeck`, a run at rest inside its
  stiction band skipping; the command of the last tick latched for the next (the
  one-period latency);
* the encoder: floor of the position in counts plus the run's pre-drawn noise, wrapped;
* the shell: unwrap, the outer plausibility window, the count of bad samples in a row;
* pd_fc: the observer with the coefficients of the tick's step length (a table over the
  grid's distinct step lengths), the PD, r Ff(qhat) with the Stribeck curve, the clamp;
* the latches (bad samples, non-finite, soft limit) and the window's statistics, and
  with ``keep`` the tick's count, q and u.

A run that latched a fault keeps its firmware evaluated (not its plant, not its
statistics) up to the tick where the last run of the batch stopped, as the numpy path
does: the kernel therefore runs the live runs first, then the stopped ones up to that
tick. No ``fastmath`` (IEEE order, no fused multiply-add, the C library's exp and pow).

The compiled code is cached as the plant's kernels are (:mod:`rt_ctrl.sim_plant.kernel`).
numba's cache knows only this file's source and its functions' bytecode, not that of the
plant's kernel it calls: the kernel is therefore built in a closure over a digest of
:mod:`rt_ctrl.sim_plant.kernel_numba`'s source, so that a change there compiles it afresh
instead of loading a stale copy.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import os
from typing import Any

import numba
import numpy as np

from rt_ctrl.control.safety import Fault
from rt_ctrl.sim_plant import kernel_numba
from rt_ctrl.sim_plant.kernel_numba import _jit


def _jit_parallel(fn: Any) -> Any:
    try:
        return numba.njit(cache=True, fastmath=False, parallel=True)(fn)
    except RuntimeError:  # no cache locator (nothing writable): compile in each process
        return numba.njit(cache=False, fastmath=False, parallel=True)(fn)


# columns of the float parameters P (one row a run)
P_J, P_PLIM, P_LAG, P_KP, P_KD, P_L, P_R, P_LIM, P_SOFT, P_MARGIN, P_SPEED = range(11)
N_P = 11
# columns of the float state X
(X_Q, X_V, X_TAU, X_APPLIED, X_PENDING, X_TACC, X_QFW, X_Z, X_QPREV, X_UC, X_QHAT, X_XPREV,
 X_AMP1, X_AMP2, X_TFIRST, X_TLAST) = range(16)  # fmt: skip
N_X = 16
# columns of the integer state Y
(Y_COUNT, Y_LASTRAW, Y_BAD, Y_PREVCOUNT, Y_CROSS, Y_STUCK, Y_TAIL, Y_RAN, Y_FAULT, Y_FTICK,
 Y_LIVE, Y_NEXT) = range(12)  # fmt: skip
N_Y = 12
# integer parameters of the grid (G)
(G_NSUB, G_MASK, G_HALF, G_MOD, G_I0, G_IHALF, G_ISECOND, G_ITAIL, G_SYM, G_BETA1P,
 G_BETA1N, G_KEEP) = range(12)  # fmt: skip
N_G = 12
BAD_SAMPLES, NON_FINITE, SOFT_LIMIT = (
    int(Fault.BAD_SAMPLES),
    int(Fault.NON_FINITE),
    int(Fault.SOFT_LIMIT),
)


def _stamp() -> str:
    try:
        src = inspect.getsource(kernel_numba)
    except (OSError, TypeError):  # no source (a bytecode-only install): the bytecode
        src = repr(
            [
                f.py_func.__code__.co_code
                for f in (kernel_numba.slip_speed, kernel_numba.integrate_stribeck)
            ]
        )
    return hashlib.sha256(src.encode()).hexdigest()


@_jit
def dry(speed: float, crow: Any, i: int, o: int, beta1: bool) -> float:
    """The Stribeck curve g of the branch at offset o of run i's row (batch_numpy._dry)."""
    x = speed / crow[i, o + 3]
    if not beta1:
        x = x ** crow[i, o + 4]
    return crow[i, o + 1] + (crow[i, o + 0] - crow[i, o + 1]) * math.exp(-x)


def _build(stamp: str) -> tuple[Any, Any, Any]:
    # steps and run_ticks call each other and the plant's kernel as module globals, never
    # as closure variables (the cache's key pickles a closure's cells: only the digest)

    @_jit
    def _steps(
        i: int, ka: int, kb: int, k0: int, period: float, cpr_f: float, rpc: float, G: Any,
        q_ref: Any, coef: Any, coef_idx: Any, obs: Any, noise: Any, noise_idx: Any, P: Any,
        max_bad: Any, prow: Any, crow: Any, X: Any, Y: Any, kc: Any, kq: Any, ku: Any,
    ) -> int:  # fmt: skip
        """Run i through ticks ka .. kb-1 (of the chunk from k0), or to the tick of its
        fault; its state in locals meanwhile. The next tick to run."""
        stamp  # noqa: B018  (the closure's digest: part of the cache's key)
        # the run's parameters and the grid's
        nsub, mask, half, mod = G[G_NSUB], G[G_MASK], G[G_HALF], G[G_MOD]
        i0, i_half, i_second, i_tail = G[G_I0], G[G_IHALF], G[G_ISECOND], G[G_ITAIL]
        sym, beta1p, beta1n, keep = (
            G[G_SYM] != 0,
            G[G_BETA1P] != 0,
            G[G_BETA1N] != 0,
            G[G_KEEP] != 0,
        )
        J, plim, lag, kp, kd = P[i, P_J], P[i, P_PLIM], P[i, P_LAG], P[i, P_KP], P[i, P_KD]
        L, r, ulim, soft = P[i, P_L], P[i, P_R], P[i, P_LIM], P[i, P_SOFT]
        margin, speed = P[i, P_MARGIN], P[i, P_SPEED]
        fs_p, fs_n = prow[i, 0], prow[i, 6]
        mbad = max_bad[i]
        oi = obs[i]
        nj = noise_idx[i]
        # the run's state
        q, v, tau = X[i, X_Q], X[i, X_V], X[i, X_TAU]
        applied, pending, t_acc, q_fw = X[i, X_APPLIED], X[i, X_PENDING], X[i, X_TACC], X[i, X_QFW]
        z, q_prev, u_c, qhat, x_prev = (
            X[i, X_Z],
            X[i, X_QPREV],
            X[i, X_UC],
            X[i, X_QHAT],
            X[i, X_XPREV],
        )
        amp1, amp2, t_first, t_last = X[i, X_AMP1], X[i, X_AMP2], X[i, X_TFIRST], X[i, X_TLAST]
        count, last_raw, bad, prev_count = (
            Y[i, Y_COUNT],
            Y[i, Y_LASTRAW],
            Y[i, Y_BAD],
            Y[i, Y_PREVCOUNT],
        )
        cross, stuck, tail, ran = Y[i, Y_CROSS], Y[i, Y_STUCK], Y[i, Y_TAIL], Y[i, Y_RAN]
        live = Y[i, Y_LIVE] != 0
        new = 0
        k = ka
        while k < kb:
            t = k * period
            # ---- the rig: integrate to t with the applied torque, then latch the command
            if k > 0:
                dt = t - (k - 1) * period
                if dt > 0.0 and live:
                    c = plim if applied > plim else (-plim if applied < -plim else applied)
                    if not (v == 0.0 and tau == c and c <= fs_p and c >= -fs_n):
                        q, v, tau = kernel_numba.integrate_stribeck(
                            q, v, tau, c, dt / nsub, nsub, J, lag, prow[i]
                        )
            applied = pending
            # ---- the encoder
            cnt = q * cpr_f
            if nj >= 0:
                cnt = cnt + noise[nj, k - k0]
            raw = np.int64(np.floor(cnt)) & mask
            # ---- the shell's intake: unwrap, the outer plausibility window
            if k == 0:
                count = raw - mod if raw >= half else raw
                last_raw = raw
                accepted = True
            else:
                d = (raw - last_raw) & mask
                if d >= half:
                    d = d - mod
                window = speed * (t - t_acc) + margin
                bound = window if (window >= margin or window != window) else margin  # np.maximum
                accepted = float(abs(d)) <= bound
                if accepted:
                    count = count + d
                    last_raw = raw
            if accepted:
                t_acc = t
                bad = 0
                q_fw = count * rpc
            else:
                bad = bad + 1
            # ---- the law: pd_fc
            qr = q_ref[k]
            if k == 0:
                z = 0.0 - L * q_fw
                q_prev = q_fw
            else:
                ci = coef_idx[k]
                z = (coef[ci, oi, 0] * z + coef[ci, oi, 1] * q_prev + coef[ci, oi, 2] * q_fw
                     + coef[ci, oi, 3] * u_c)  # fmt: skip
            qhat = z + L * q_fw
            u_c = kp * (qr - q_fw) - kd * qhat
            if sym:  # np.sign(qhat) * g(|qhat|)
                sgn = (
                    1.0 if qhat > 0.0 else (-1.0 if qhat < 0.0 else (0.0 if qhat == 0.0 else qhat))
                )
                ff = sgn * dry(abs(qhat), crow, i, 0, beta1p)
            elif qhat > 0.0:
                ff = dry(qhat, crow, i, 0, beta1p)
            elif qhat < 0.0:
                ff = -dry(-qhat, crow, i, 6, beta1n)
            else:
                ff = 0.0
            u = u_c + r * ff
            q_prev = q_fw
            u = ulim if u > ulim else (-ulim if u < -ulim else u)
            # ---- the shell's latches (the first fault of a run ends it)
            if live:
                if bad > mbad:
                    new = BAD_SAMPLES
                elif not np.isfinite(u):
                    new = NON_FINITE
                elif abs(q_fw) > soft:
                    new = SOFT_LIMIT
            if new != 0:
                u = 0.0
            elif live:
                pending = u
            # ---- the record's statistics, for the runs still running
            x1 = q_fw - qr
            if keep:
                kc[k, i] = count
                kq[k, i] = q_fw
                ku[k, i] = u
            if k >= i0:
                ax = abs(x1) if live else 0.0
                if k < i_half:
                    amp1 = amp1 if (amp1 >= ax or amp1 != amp1) else ax  # np.maximum
                if k >= i_second:
                    amp2 = amp2 if (amp2 >= ax or amp2 != amp2) else ax
                if k > 0 and live and count == prev_count:
                    stuck += 1
                    if k >= i_tail:
                        tail += 1
                if k > 0 and live and x_prev < 0.0 and x1 >= 0.0:
                    # interpolated inside the tick, as window_stats does
                    tc = t - (t - (k - 1) * period) * x1 / (x1 - x_prev)
                    cross += 1
                    if np.isnan(t_first):
                        t_first = tc
                    t_last = tc
            if live:
                ran += 1
            prev_count = count
            x_prev = x1
            k += 1
            if new != 0:
                Y[i, Y_FAULT] = new
                Y[i, Y_FTICK] = k - 1
                live = False
                break
        X[i, X_Q], X[i, X_V], X[i, X_TAU] = q, v, tau
        X[i, X_APPLIED], X[i, X_PENDING], X[i, X_TACC], X[i, X_QFW] = applied, pending, t_acc, q_fw
        X[i, X_Z], X[i, X_QPREV], X[i, X_UC], X[i, X_QHAT], X[i, X_XPREV] = (
            z,
            q_prev,
            u_c,
            qhat,
            x_prev,
        )
        X[i, X_AMP1], X[i, X_AMP2], X[i, X_TFIRST], X[i, X_TLAST] = amp1, amp2, t_first, t_last
        Y[i, Y_COUNT], Y[i, Y_LASTRAW], Y[i, Y_BAD], Y[i, Y_PREVCOUNT] = (
            count,
            last_raw,
            bad,
            prev_count,
        )
        Y[i, Y_CROSS], Y[i, Y_STUCK], Y[i, Y_TAIL], Y[i, Y_RAN] = cross, stuck, tail, ran
        Y[i, Y_LIVE] = 1 if live else 0
        return k

    @_jit
    def _run_ticks(
        k0: int, k1: int, period: float, cpr_f: float, rpc: float, G: Any, q_ref: Any,
        coef: Any, coef_idx: Any, obs: Any, noise: Any, noise_idx: Any, P: Any,
        max_bad: Any, prow: Any, crow: Any, X: Any, Y: Any, kc: Any, kq: Any, ku: Any,
    ) -> int:  # fmt: skip
        """Ticks k0 .. k1-1 of every run (the module docstring); the last tick run: k1-1,
        or the tick where the last live run stopped (then no run is live)."""
        stamp  # noqa: B018  (the closure's digest: part of the cache's key)
        n = X.shape[0]
        for i in range(n):  # the live runs, each to its fault or to k1
            if Y[i, Y_LIVE] != 0:
                Y[i, Y_NEXT] = steps(i, k0, k1, k0, period, cpr_f, rpc, G, q_ref, coef,
                                     coef_idx, obs, noise, noise_idx, P, max_bad, prow, crow,
                                     X, Y, kc, kq, ku)  # fmt: skip
        stop = k1 - 1
        if not (Y[:, Y_LIVE] != 0).any():  # the batch ends at the last run's fault
            stop = Y[:, Y_FTICK].max()
        for i in range(n):  # the stopped runs' firmware, up to the batch's last tick
            if Y[i, Y_LIVE] == 0:
                Y[i, Y_NEXT] = steps(i, Y[i, Y_NEXT], stop + 1, k0, period, cpr_f, rpc, G, q_ref,
                                     coef, coef_idx, obs, noise, noise_idx, P, max_bad, prow,
                                     crow, X, Y, kc, kq, ku)  # fmt: skip
        return stop

    @_jit_parallel
    def _run_ticks_parallel(
        k0: int, k1: int, period: float, cpr_f: float, rpc: float, G: Any, q_ref: Any,
        coef: Any, coef_idx: Any, obs: Any, noise: Any, noise_idx: Any, P: Any,
        max_bad: Any, prow: Any, crow: Any, X: Any, Y: Any, kc: Any, kq: Any, ku: Any,
    ) -> int:  # fmt: skip
        """:func:`run_ticks` with the runs spread over numba's threads (``prange``): each
        run's arithmetic is the same, only which core runs it changes."""
        stamp  # noqa: B018  (the closure's digest: part of the cache's key)
        n = X.shape[0]
        for i in numba.prange(n):  # the live runs, each to its fault or to k1
            if Y[i, Y_LIVE] != 0:
                Y[i, Y_NEXT] = steps(i, k0, k1, k0, period, cpr_f, rpc, G, q_ref, coef,
                                     coef_idx, obs, noise, noise_idx, P, max_bad, prow, crow,
                                     X, Y, kc, kq, ku)  # fmt: skip
        stop = k1 - 1
        if not (Y[:, Y_LIVE] != 0).any():  # the batch ends at the last run's fault
            stop = Y[:, Y_FTICK].max()
        for i in numba.prange(n):  # the stopped runs' firmware, up to the batch's last tick
            if Y[i, Y_LIVE] == 0:
                Y[i, Y_NEXT] = steps(i, Y[i, Y_NEXT], stop + 1, k0, period, cpr_f, rpc, G, q_ref,
                                     coef, coef_idx, obs, noise, noise_idx, P, max_bad, prow,
                                     crow, X, Y, kc, kq, ku)  # fmt: skip
        return stop

    return _run_ticks, _steps, _run_ticks_parallel


def use_threads(n: int) -> int:
    """Let :func:`run_ticks_parallel` use n threads (at most numba's, one a core by
    default); the number it will use."""
    # before numba loads OpenMP (its first parallel call): idle workers sleep instead of
    # spinning for milliseconds after each chunk, on the cores the rest of the process uses
    os.environ.setdefault("OMP_WAIT_POLICY", "passive")
    used = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    numba.set_num_threads(used)
    return used


#: :func:`run_ticks` (see the module docstring), the run's ticks it calls, and the same
#: over numba's threads (compiled on its first call only).
run_ticks, steps, run_ticks_parallel = _build(_stamp())
