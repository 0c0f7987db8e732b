"""The firmware and the virtual rig of N runs stepped at once, as arrays.

``rt-ctrl run`` on the in-process rig (lockstep) runs one configuration tick by tick
in floats: the rig integrates the arm to the tick's instant, samples the encoder,
the firmware's shell takes the sample, the control law makes a command, the rig
applies it from the next sync on (:mod:`rt_ctrl.sim_plant.rig`). Here the same
arithmetic runs on arrays over N configurations that share a time grid, so that a
map or a Monte Carlo study pays numpy's per-call cost once per tick for all its runs:

* the plant: the Moreau-Jean kernel of :mod:`rt_ctrl.sim_plant.moreau` with the
  Stribeck law's slip solve (:meth:`rt_ctrl.friction.stribeck.Stribeck.slip_speed`)
  written out element by element: each run's Newton iteration stops at its own
  iterate, as the scalar one does; a run at rest under a torque inside its stiction
  band skips the period, as :class:`~rt_ctrl.sim_plant.plant.Plant` does (exact);
  :mod:`rt_ctrl.simulation.batch_plant`, compiled where numba is installed (the same bits);
* the encoder: floor of the position in counts plus each run's own noise stream
  (``random.Random(plant.seed)``, drawn in the same order as the rig's encoder),
  the counter wrapped and unwrapped as the shell does;
* the law: ``pd_fc`` (observer, PD, compensation r Ff(qhat)) with the observer's
  coefficients of :meth:`~rt_ctrl.control.observer.ReducedOrderObserver.coefficients`
  for each step length the float time grid produces;
* the shell: the torque clamp, the soft limit and the non-finite check latch a fault
  (the run stops there, as the loop does).

The arithmetic is the scalar loop's operation for operation (IEEE-754 gives the same
bits for the same operations; numpy's exp and power are the C library's on this
build), so the counts agree tick for tick: tests/test_batched.py checks it against
``rt-ctrl run`` over 20 s for the default and five other cases.

Not modelled (the simplifications, said plainly): of the shell's plausibility checks
only the outer window (the speed limit plus the jump margin) and the count of bad
samples in a row; the trusted-state window and the stuck-sensor check are not run (on
the in-process rig no sample is implausible, the default run never trips them); no
record, no drive faults, no missing samples. Runs must share the time grid
(``loop.rate_hz``, ``loop.duration_s``), the reference, the encoder's resolution and
width and ``plant.substeps``; gains, friction (scale, set), inertia, torque limits,
lag, starts and noise may differ per run. Only ``pd_fc`` with Stribeck friction on
both sides declares itself vectorisable: other laws run in
:mod:`rt_ctrl.simulation.law_loop`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rt_ctrl.analysis.behaviour import SimResult
from rt_ctrl.config import Config
from rt_ctrl.config.checks import max_speed_rad_s
from rt_ctrl.control.observer import ReducedOrderObserver
from rt_ctrl.control.reference import Reference
from rt_ctrl.control.safety import Fault
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.friction.stribeck import Stribeck
from rt_ctrl.sim_plant.rig import plant_params
from rt_ctrl.simulation.batch_plant import BatchPlant, branch_arrays

#: The control laws this module steps as arrays.
VECTORISED_LAWS = ("pd_fc",)

#: Keys every run of a batch must share (one time grid, one sensor, one reference).
SHARED_KEYS = (
    "loop.rate_hz", "loop.duration_s", "encoder.counts_per_rev", "encoder.wrap_bits",
    "plant.substeps", "reference",
)  # fmt: skip

#: Ticks of encoder noise drawn per run at a time.
_NOISE_BLOCK = 1024


def shared_values(cfg: Config) -> tuple:
    """The values of :data:`SHARED_KEYS` in ``cfg`` (runs of one batch share them)."""
    return (
        cfg.loop.rate_hz, cfg.loop.duration_s, cfg.encoder.counts_per_rev,
        cfg.encoder.wrap_bits, cfg.plant.substeps, cfg.reference,
    )  # fmt: skip


def check_vectorisable(cfg: Config) -> None:
    """Refuse (LawError, ConfigError) a configuration this module cannot step."""
    if cfg.controller.law not in VECTORISED_LAWS:
        raise LawError(
            f"control law {cfg.controller.law!r} is not vectorised (the batched firmware "
            f"steps {', '.join(VECTORISED_LAWS)}); run it with --method law"
        )
    for where, law in (("plant", cfg.plant_friction()), ("controller", cfg.compensator_friction())):
        if not isinstance(law, Stribeck):
            raise LawError(
                f"{where}.friction_law {law.name!r}: the batched firmware steps the stribeck "
                "law only"
            )
    if cfg.driver.kind != "sim":
        raise ConfigError("config", "driver.kind", f"expected sim (the in-process rig), got "
                          f"{cfg.driver.kind}")  # fmt: skip
    if cfg.encoder.wrap_bits > 62:
        raise ConfigError("config", "encoder.wrap_bits", "expected at most 62 for the batch")


@dataclass
class BatchResult:
    """What N runs gave: the firmware-log statistics of each (as ``analyze --firmware``
    reduces a log: x1 = q - q_ref with the firmware's q, stuck = the count did not
    change), the fault each latched (Fault, 0 none) and at which tick, the ticks run,
    and with ``keep`` the per-tick ``counts``, ``q_rad``, ``u_nm`` (ticks x runs)."""

    stats: SimResult
    fault: np.ndarray
    fault_tick: np.ndarray
    ticks: int
    period_s: float
    counts: np.ndarray | None = None
    q_rad: np.ndarray | None = None
    u_nm: np.ndarray | None = None


def _dry(br: dict[str, np.ndarray], speed: np.ndarray) -> np.ndarray:
    """The Stribeck curve g at speeds (a branch's arrays), as StribeckBranch.g."""
    x = speed / br["vs"]
    if not br["beta1"]:
        x = x ** br["beta"]
    return br["fc"] + (br["fs"] - br["fc"]) * np.exp(-x)


def simulate(
    cfgs: Sequence[Config],
    *,
    transient_s: float | None = None,
    keep: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> BatchResult:
    """Run every configuration of ``cfgs`` for ``loop.duration_s`` at once (see the module
    docstring); the statistics over t >= ``transient_s`` (default: the second half)."""
    # a run's NaN or overflow is its own business (the shell latches it): no warnings
    with np.errstate(all="ignore"):
        return _run(cfgs, transient_s, keep, progress)


def _run(
    cfgs: Sequence[Config],
    transient_s: float | None,
    keep: bool,
    progress: Callable[[int, int], None] | None,
) -> BatchResult:
    if not cfgs:
        raise ValueError("no runs")
    shared = shared_values(cfgs[0])
    for c in cfgs:
        check_vectorisable(c)
        if shared_values(c) != shared:
            raise ConfigError(
                "config", "/".join(SHARED_KEYS), "the same values for every run of a batch"
            )
    c0 = cfgs[0]
    n = len(cfgs)
    period = 1.0 / c0.loop.rate_hz
    n_ticks = max(1, round(c0.loop.duration_s / period))
    if transient_s is None:
        transient_s = 0.5 * c0.loop.duration_s
    ref = Reference(c0.reference).value
    cpr = c0.encoder.counts_per_rev
    rad_per_count = 2.0 * math.pi / cpr
    counts_per_rad = cpr / (2.0 * math.pi)
    mod = 1 << c0.encoder.wrap_bits
    mask, half = mod - 1, mod >> 1
    substeps = c0.plant.substeps

    def arr(fn: Callable[[Config], float]) -> np.ndarray:
        return np.array([float(fn(c)) for c in cfgs])

    # ---- the plant
    pps = [plant_params(c) for c in cfgs]
    plant_laws: list[Stribeck] = [p.friction for p in pps]  # type: ignore[misc]
    J = np.array([p.inertia_kgm2 for p in pps])
    p_lim = np.array([p.torque_limit_nm for p in pps])
    plant = BatchPlant(plant_laws, J, np.array([p.torque_lag_s for p in pps]), substeps)
    q = arr(lambda c: c.plant.q0_rad)
    v = arr(lambda c: c.plant.v0_rad_s)
    tau = np.zeros(n)
    applied = np.zeros(n)
    pending = np.zeros(n)
    rig_t = 0.0

    # ---- the encoder's noise, each run's own stream
    noise = arr(lambda c: c.plant.noise_counts)
    noisy = np.flatnonzero(noise != 0.0)
    rngs = [random.Random(cfgs[i].plant.seed) for i in noisy.tolist()]
    noise_blk = np.zeros((0, noisy.size))

    # ---- the shell and the law
    kp, kd = arr(lambda c: c.controller.kp), arr(lambda c: c.controller.kd)
    L, r = arr(lambda c: c.controller.L), arr(lambda c: c.controller.r)
    lim = arr(lambda c: c.controller.torque_limit_nm)
    soft = arr(lambda c: c.controller.soft_limit_rad)
    margin = arr(lambda c: c.controller.jump_margin_counts)
    speed_counts_s = np.array([max_speed_rad_s(c) for c in cfgs]) / rad_per_count
    max_bad = np.array([c.controller.max_bad_samples for c in cfgs])
    observers = [
        ReducedOrderObserver(
            c.model.inertia_kgm2, c.model.observer_b_nms_rad, c.controller.L,
            c.controller.observer_hold,
        )
        for c in cfgs
    ]  # fmt: skip
    coef_of: dict[float, tuple[np.ndarray, ...]] = {}
    comp = [c.compensator_friction() for c in cfgs]
    cpos = branch_arrays(comp, True)  # type: ignore[arg-type]
    cneg = branch_arrays(comp, False)  # type: ignore[arg-type]
    comp_symmetric = all(law.positive == law.negative for law in comp)  # type: ignore[attr-defined]
    z = np.zeros(n)
    q_prev = np.zeros(n)
    u_c = np.zeros(n)
    last_raw = np.zeros(n, dtype=np.int64)
    count = np.zeros(n, dtype=np.int64)
    t_accepted = np.zeros(n)
    bad = np.zeros(n, dtype=np.int64)
    q_fw = np.zeros(n)
    fault = np.zeros(n, dtype=np.int64)
    fault_tick = np.full(n, -1)
    live = np.ones(n, dtype=bool)

    # ---- the statistics (as behaviour.window_stats on the firmware's log)
    times = np.arange(n_ticks) * period
    in_window = times >= transient_s if transient_s < times[-1] else np.ones(n_ticks, bool)
    i0 = int(np.argmax(in_window))
    n_win = n_ticks - i0
    half_w = n_win // 2
    i_half = i0 + max(half_w, 1)  # first-half amplitude over [i0, i_half)
    i_second = i0 + half_w
    i_tail = n_ticks - max(1, n_win // 10)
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
            j = k % _NOISE_BLOCK
            if j == 0:
                m = min(_NOISE_BLOCK, n_ticks - k)
                draws = [
                    [g.gauss(0.0, s) for _ in range(m)]
                    for g, s in zip(rngs, noise[noisy].tolist(), strict=True)
                ]
                noise_blk = np.array(draws).T.reshape(m, noisy.size)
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
        q_ref = ref(t)
        if k == 0:
            z = 0.0 - L * q_fw
            q_prev = q_fw.copy()
            u_c = np.zeros(n)
        else:
            h_obs = t - t_prev
            coef = coef_of.get(h_obs)
            if coef is None:
                rows4 = [o.coefficients(h_obs) for o in observers]
                coef = tuple(np.array(col) for col in zip(*rows4, strict=True))
                coef_of[h_obs] = coef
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

    win_ticks = np.maximum(ran - i0, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        period_s = np.where(crossings >= 2, (t_last - t_first) / (crossings - 1), np.nan)
        stick_fraction = np.where(win_ticks > 0, stuck_n / np.maximum(win_ticks, 1), 1.0)
    stats = SimResult(
        q_rad=x_prev,
        v_rad_s=v.copy(),
        qhat_rad_s=qhat,
        amp_first_half_rad=amp1,
        amp_second_half_rad=amp2,
        crossings=crossings,
        period_s=period_s,
        stick_fraction=stick_fraction,
        rest_at_end=(tail_stuck >= n_ticks - i_tail) & (fault == 0),
        step_s=period,
        transient_s=float(times[i0]),
        record_s=float(n_win * period),
    )
    return BatchResult(
        stats=stats, fault=fault, fault_tick=fault_tick, ticks=n_ticks, period_s=period,
        counts=keep_counts, q_rad=keep_q, u_nm=keep_u,
    )  # fmt: skip
