"""What both paths of the batched simulator share: a batch's grid and parameters, the runs'
noise streams, the per-run outcome, and the statistics made of it.

:func:`prepare` turns N checked configurations (:func:`rt_ctrl.simulation.batched.simulate`)
into a :class:`Batch`: the shared time grid and reference, each run's plant, sensor, shell
and law parameters as arrays, the statistics' window; the numpy loop
(:mod:`rt_ctrl.simulation.batch_numpy`) and the compiled one
(:mod:`rt_ctrl.simulation.batch_compiled`) step it and leave an :class:`Outcome`, which
:func:`finish` reduces to the :class:`BatchResult` (the same code for both paths).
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
from rt_ctrl.friction.stribeck import Stribeck
from rt_ctrl.sim_plant.rig import plant_params
from rt_ctrl.simulation.batch_plant import branch_arrays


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


class NoiseStreams:
    """Each noisy run's encoder noise, ``random.Random(plant.seed).gauss(0, noise)`` drawn
    in the rig's order (one value a tick), handed out in blocks of ticks."""

    def __init__(self, cfgs: Sequence[Config]) -> None:
        sd = np.array([float(c.plant.noise_counts) for c in cfgs])
        #: the noisy runs' indices in the batch
        self.rows = np.flatnonzero(sd != 0.0)
        self._sd = sd[self.rows].tolist()
        self._rngs = [random.Random(cfgs[i].plant.seed) for i in self.rows.tolist()]

    def draw(self, m: int) -> np.ndarray:
        """The next m ticks of every noisy run, (m, noisy runs)."""
        draws = [[g.gauss(0.0, s) for _ in range(m)] for g, s in zip(self._rngs, self._sd,
                                                                     strict=True)]  # fmt: skip
        return np.array(draws).T.reshape(m, self.rows.size)


@dataclass
class Batch:
    """N runs on one grid: the shared values and each run's parameters (arrays of N)."""

    n: int
    n_ticks: int
    period: float
    q_ref: np.ndarray  # q_ref(k * period) at every tick
    rad_per_count: float
    counts_per_rad: float
    mod: int
    mask: int
    half: int
    substeps: int
    # the plant
    plant_laws: list[Stribeck]
    J: np.ndarray
    p_lim: np.ndarray
    lag: np.ndarray
    q0: np.ndarray
    v0: np.ndarray
    noise: NoiseStreams
    # the shell and the law
    kp: np.ndarray
    kd: np.ndarray
    L: np.ndarray
    r: np.ndarray
    lim: np.ndarray
    soft: np.ndarray
    margin: np.ndarray
    speed_counts_s: np.ndarray
    max_bad: np.ndarray
    #: the distinct observers and each run's index into them
    observers: list[ReducedOrderObserver]
    observer_of: np.ndarray
    comp_laws: list[Stribeck]
    cpos: dict[str, np.ndarray]
    cneg: dict[str, np.ndarray]
    comp_symmetric: bool
    # the statistics' window: [i0, n_ticks), its halves and its tail
    i0: int
    i_half: int
    i_second: int
    i_tail: int
    window_t0: float

    def coefficients(self, h_s: float) -> tuple[np.ndarray, ...]:
        """(Phi, c_q, c_q1, c_u) of a step of h_s [s] for every run (arrays of N)."""
        rows = np.array([o.coefficients(h_s) for o in self.observers])
        return tuple(rows[self.observer_of, j].copy() for j in range(4))


def prepare(cfgs: Sequence[Config], transient_s: float | None) -> Batch:
    """The :class:`Batch` of checked configurations sharing the grid (see batched)."""
    c0 = cfgs[0]
    period = 1.0 / c0.loop.rate_hz
    n_ticks = max(1, round(c0.loop.duration_s / period))
    if transient_s is None:
        transient_s = 0.5 * c0.loop.duration_s
    ref = Reference(c0.reference).value
    cpr = c0.encoder.counts_per_rev
    mod = 1 << c0.encoder.wrap_bits

    def arr(fn: Callable[[Config], float]) -> np.ndarray:
        return np.array([float(fn(c)) for c in cfgs])

    pps = [plant_params(c) for c in cfgs]
    obs_key = [
        (c.model.inertia_kgm2, c.model.observer_b_nms_rad, c.controller.L,
         c.controller.observer_hold)
        for c in cfgs
    ]  # fmt: skip
    # one observer per distinct parameter set (repr: -0.0 and 0.0 stay apart)
    distinct = list({repr(key): key for key in obs_key}.values())
    where = {repr(key): j for j, key in enumerate(distinct)}
    comp: list[Stribeck] = [c.compensator_friction() for c in cfgs]  # type: ignore[misc]

    # the statistics (as behaviour.window_stats on the firmware's log)
    times = np.arange(n_ticks) * period
    in_window = times >= transient_s if transient_s < times[-1] else np.ones(n_ticks, bool)
    i0 = int(np.argmax(in_window))
    n_win = n_ticks - i0
    half_w = n_win // 2
    return Batch(
        n=len(cfgs),
        n_ticks=n_ticks,
        period=period,
        q_ref=np.array([ref(k * period) for k in range(n_ticks)]),
        rad_per_count=2.0 * math.pi / cpr,
        counts_per_rad=cpr / (2.0 * math.pi),
        mod=mod,
        mask=mod - 1,
        half=mod >> 1,
        substeps=c0.plant.substeps,
        plant_laws=[p.friction for p in pps],  # type: ignore[misc]
        J=np.array([p.inertia_kgm2 for p in pps]),
        p_lim=np.array([p.torque_limit_nm for p in pps]),
        lag=np.array([p.torque_lag_s for p in pps]),
        q0=arr(lambda c: c.plant.q0_rad),
        v0=arr(lambda c: c.plant.v0_rad_s),
        noise=NoiseStreams(cfgs),
        kp=arr(lambda c: c.controller.kp),
        kd=arr(lambda c: c.controller.kd),
        L=arr(lambda c: c.controller.L),
        r=arr(lambda c: c.controller.r),
        lim=arr(lambda c: c.controller.torque_limit_nm),
        soft=arr(lambda c: c.controller.soft_limit_rad),
        margin=arr(lambda c: c.controller.jump_margin_counts),
        speed_counts_s=np.array([max_speed_rad_s(c) for c in cfgs]) / (2.0 * math.pi / cpr),
        max_bad=np.array([c.controller.max_bad_samples for c in cfgs], dtype=np.int64),
        observers=[ReducedOrderObserver(*key) for key in distinct],
        observer_of=np.array([where[repr(key)] for key in obs_key], dtype=np.int64),
        comp_laws=comp,
        cpos=branch_arrays(comp, True),
        cneg=branch_arrays(comp, False),
        comp_symmetric=all(law.positive == law.negative for law in comp),
        i0=i0,
        i_half=i0 + max(half_w, 1),  # first-half amplitude over [i0, i_half)
        i_second=i0 + half_w,
        i_tail=n_ticks - max(1, n_win // 10),
        window_t0=float(times[i0]),
    )


@dataclass
class Outcome:
    """Each run's state when the loop ended (arrays of N), the statistics' sums over the
    window, and with ``keep`` the per-tick arrays (ticks x runs)."""

    x_prev: np.ndarray  # x1 = q - q_ref of the last tick
    v: np.ndarray
    qhat: np.ndarray
    amp1: np.ndarray
    amp2: np.ndarray
    crossings: np.ndarray
    t_first: np.ndarray
    t_last: np.ndarray
    stuck_n: np.ndarray
    tail_stuck: np.ndarray
    ran: np.ndarray
    fault: np.ndarray
    fault_tick: np.ndarray
    counts: np.ndarray | None
    q_rad: np.ndarray | None
    u_nm: np.ndarray | None


def finish(b: Batch, o: Outcome) -> BatchResult:
    """The statistics of each run (as behaviour.window_stats) and the result."""
    win_ticks = np.maximum(o.ran - b.i0, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        period_s = np.where(o.crossings >= 2, (o.t_last - o.t_first) / (o.crossings - 1), np.nan)
        stick_fraction = np.where(win_ticks > 0, o.stuck_n / np.maximum(win_ticks, 1), 1.0)
    stats = SimResult(
        q_rad=o.x_prev,
        v_rad_s=o.v.copy(),
        qhat_rad_s=o.qhat,
        amp_first_half_rad=o.amp1,
        amp_second_half_rad=o.amp2,
        crossings=o.crossings,
        period_s=period_s,
        stick_fraction=stick_fraction,
        rest_at_end=(o.tail_stuck >= b.n_ticks - b.i_tail) & (o.fault == 0),
        step_s=b.period,
        transient_s=b.window_t0,
        record_s=float((b.n_ticks - b.i0) * b.period),
    )
    return BatchResult(
        stats=stats, fault=o.fault, fault_tick=o.fault_tick, ticks=b.n_ticks, period_s=b.period,
        counts=o.counts, q_rad=o.q_rad, u_nm=o.u_nm,
    )  # fmt: skip
