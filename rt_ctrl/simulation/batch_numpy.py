"""The batched simulator's numpy path: all N runs a tick at a time, as arrays (the reference).

The path without numba (``RT_CTRL_KERNEL=python``) and the reference of the compiled one
(:mod:`rt_ctrl.simulation.batch_compiled`, the same bits): each tick is the scalar loop's
arithmetic over arrays of N, about 60 numpy calls a tick for all runs (the arms in
:class:`~rt_ctrl.simulation.batch_plant.BatchPlant`, itself compiled where numba is).
A run's fault ends its plant and its statistics; its firmware is still evaluated (and kept,
with ``keep``) until the last run stops, as the compiled path does too.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rt_ctrl.control.safety import Fault
from rt_ctrl.friction import libm
from rt_ctrl.simulation.batch_plant import BatchPlant
from rt_ctrl.simulation.batch_setup import Batch, Outcome

#: Ticks of encoder noise drawn per run at a time.
NOISE_BLOCK = 1024


def _dry(br: dict[str, np.ndarray], speed: np.ndarray) -> np.ndarray:
    """The Stribeck curve g at speeds (a branch's arrays), as StribeckBranch.g."""
    x = speed / br["vs"]
    if not br["beta1"]:
        x = libm.power(x, br["beta"])
    return br["fc"] + (br["fs"] - br["fc"]) * libm.exp(-x)


def run(b: Batch, keep: bool, progress: Callable[[int, int], None] | None) -> Outcome:
    """Step the batch tick by tick (see the module docstring)."""
    n, n_ticks, period = b.n, b.n_ticks, b.period
    counts_per_rad, rad_per_count = b.counts_per_rad, b.rad_per_count
    mod, mask, half = b.mod, b.mask, b.half
    i0, i_half, i_second, i_tail = b.i0, b.i_half, b.i_second, b.i_tail

    # ---- the plant
    p_lim = b.p_lim
    plant = BatchPlant(b.plant_laws, b.J, b.lag, b.substeps)
    q = b.q0.copy()
    v = b.v0.copy()
    tau = np.zeros(n)
    applied = np.zeros(n)
    pending = np.zeros(n)
    rig_t = 0.0

    # ---- the encoder's noise, each run's own stream
    noisy = b.noise.rows
    noise_blk = np.zeros((0, noisy.size))

    # ---- the shell and the law
    kp, kd, L, r, lim, soft = b.kp, b.kd, b.L, b.r, b.lim, b.soft
    margin, speed_counts_s, max_bad = b.margin, b.speed_counts_s, b.max_bad
    coef_of: dict[float, tuple[np.ndarray, ...]] = {}
    cpos, cneg, comp_symmetric = b.cpos, b.cneg, b.comp_symmetric
    z = np.zeros(n)
    q_prev = np.zeros(n)
    u_c = np.zeros(n)
    qhat = np.zeros(n)
    last_raw = np.zeros(n, dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    t_accepted = np.zeros(n)
    bad = np.zeros(n, dtype=np.int64)
    q_fw = np.zeros(n)
    fault = np.zeros(n, dtype=np.int64)
    fault_tick = np.full(n, -1)
    live = np.ones(n, dtype=bool)

    # ---- the statistics (as behaviour.window_stats on the firmware's log)
    amp1, amp2 = np.zeros(n), np.zeros(n)
    crossings = np.zeros(n, dtype=np.int64)
    t_first, t_last = np.full(n, np.nan), np.full(n, np.nan)
    stuck_n, tail_stuck = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    x_prev = np.zeros(n)
    ran = np.zeros(n, dtype=np.int64)
    keep_counts = np.zeros((n_ticks, n), dtype=np.int64) if keep else None
    keep_q = np.zeros((n_ticks, n)) if keep else None
    keep_u = np.zeros((n_ticks, n)) if keep else None
    report_every = max(1, n_ticks // 200)
    t_prev = 0.0
    prev_count = count

    for k in range(n_ticks):
        t = k * period
        # ---- the rig: integrate to t with the applied torque, then latch the command
        dt = t - rig_t
        if dt > 0.0:
            cmd = np.where(applied > p_lim, p_lim, np.where(applied < -p_lim, -p_lim, applied))
            plant.advance(q, v, tau, cmd, live, dt)
            rig_t = t
        applied = pending.copy()
        # ---- the encoder
        cnt = q * counts_per_rad
        if noisy.size:
            j = k % NOISE_BLOCK
            if j == 0:
                noise_blk = b.noise.draw(min(NOISE_BLOCK, n_ticks - k))
            cnt[noisy] = cnt[noisy] + noise_blk[j]
        raw = np.floor(cnt).astype(np.int64) & mask
        # ---- the shell's intake: unwrap, the outer plausibility window
        if k == 0:
            count = np.where(raw >= half, raw - mod, raw)
            last_raw = raw
            accepted = np.ones(n, dtype=bool)
        else:
            d = (raw - last_raw) & mask
            d = np.where(d >= half, d - mod, d)
            window = speed_counts_s * (t - t_accepted) + margin
            accepted = np.abs(d) <= np.maximum(window, margin)
            count = np.where(accepted, count + d, count)
            last_raw = np.where(accepted, raw, last_raw)
        t_accepted = np.where(accepted, t, t_accepted)
        bad = np.where(accepted, 0, bad + 1)
        q_fw = np.where(accepted, count * rad_per_count, q_fw)
        # ---- the law: pd_fc
        q_ref = float(b.q_ref[k])
        if k == 0:
            z = 0.0 - L * q_fw
            q_prev = q_fw.copy()
            u_c = np.zeros(n)
        else:
            h_obs = t - t_prev
            coef = coef_of.get(h_obs)
            if coef is None:
                coef = coef_of[h_obs] = b.coefficients(h_obs)
            phi, cq, cq1, cu = coef
            z = phi * z + cq * q_prev + cq1 * q_fw + cu * u_c
        t_prev = t
        qhat = z + L * q_fw
        u_c = kp * (q_ref - q_fw) - kd * qhat
        if comp_symmetric:  # g(|qhat|) sgn(qhat): the sign's product is exact
            ff = np.sign(qhat) * _dry(cpos, np.abs(qhat))
        else:
            ff = np.where(qhat > 0.0, _dry(cpos, qhat), np.where(qhat < 0.0, -_dry(cneg, -qhat),
                                                                 0.0))  # fmt: skip
        u_fc = r * ff
        u = u_c + u_fc
        q_prev = q_fw
        u = np.where(u > lim, lim, np.where(u < -lim, -lim, u))
        # ---- the shell's latches (the first fault of a run ends it, as in the loop)
        new = np.zeros(n, dtype=np.int64)
        new = np.where(bad > max_bad, int(Fault.BAD_SAMPLES), new)
        new = np.where((new == 0) & ~np.isfinite(u), int(Fault.NON_FINITE), new)
        new = np.where((new == 0) & (np.abs(q_fw) > soft), int(Fault.SOFT_LIMIT), new)
        new = np.where(live, new, 0)
        u = np.where(new != 0, 0.0, u)
        pending = np.where(live & (new == 0), u, pending)
        # ---- the record's statistics, for the runs still running
        x1 = q_fw - q_ref
        if keep:
            keep_counts[k] = count  # type: ignore[index]
            keep_q[k] = q_fw  # type: ignore[index]
            keep_u[k] = u  # type: ignore[index]
        if k >= i0:
            ax = np.where(live, np.abs(x1), 0.0)
            if k < i_half:
                np.maximum(amp1, ax, out=amp1)
            if k >= i_second:
                np.maximum(amp2, ax, out=amp2)
            st = live & (count == prev_count) if k > 0 else np.zeros(n, dtype=bool)
            stuck_n += st
            if k >= i_tail:
                tail_stuck += st
            if k > 0:
                up = live & (x_prev < 0.0) & (x1 >= 0.0)
                if up.any():
                    # interpolated inside the tick, as window_stats does
                    tc = t - (t - (k - 1) * period) * x1 / (x1 - x_prev)
                    crossings += up
                    t_first = np.where(up & np.isnan(t_first), tc, t_first)
                    t_last = np.where(up, tc, t_last)
        ran += live
        prev_count = count
        x_prev = x1
        if new.any():
            fault = np.where(new != 0, new, fault)
            fault_tick = np.where(new != 0, k, fault_tick)
            live &= new == 0
            if not live.any():
                break
        if progress is not None and (k % report_every == 0 or k == n_ticks - 1):
            progress(k + 1, n_ticks)

    return Outcome(
        x_prev=x_prev, v=v, qhat=qhat, amp1=amp1, amp2=amp2, crossings=crossings,
        t_first=t_first, t_last=t_last, stuck_n=stuck_n, tail_stuck=tail_stuck, ran=ran,
        fault=fault, fault_tick=fault_tick, counts=keep_counts, q_rad=keep_q, u_nm=keep_u,
    )  # fmt: skip
