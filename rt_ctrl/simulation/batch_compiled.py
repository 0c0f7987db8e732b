"""The batched simulator's compiled path: every run's whole tick loop in one numba kernel.

Where :func:`rt_ctrl.sim_plant.kernel.compiled` says the compiled path (numba installed,
``RT_CTRL_KERNEL`` not ``python``), :func:`rt_ctrl.simulation.batched.simulate` runs here:
the kernel :func:`rt_ctrl.simulation.batch_kernel_numba.run_ticks` steps each run through
a chunk of ticks (the rig, the encoder, the shell, pd_fc, the latches, the statistics),
run after run, with the numpy path's operations in the same order
(:mod:`rt_ctrl.simulation.batch_numpy`, the reference): the same bits, tested in
tests/test_batched.py. What stays in Python, prepared here:

* the parameters as one row a run (float ``P``, the friction laws' rows), the state as
  one row a run (float ``X``, integer ``Y``), kept between chunks;
* the noise: each noisy run's ``random.Random(seed).gauss`` stream, drawn a chunk ahead
  in the rig's order (:class:`rt_ctrl.simulation.batch_setup.NoiseStreams`);
* the reference over the shared grid (an array), and the observer's coefficients: a
  table over the distinct step lengths of the float time grid (``k*T - (k-1)*T``) and
  the distinct observers, with the index of each tick's step length;
* the progress callback, called after each chunk (at most :data:`CHUNKS` a batch).

For one run's state the kernel pays loads and stores once a chunk; at rest (the arm's
period skipped) a tick of the firmware costs about 30 ns.

By default one thread: the runs are stepped one after another on one core. With
``threads`` > 1 the runs are spread over numba's threads (``prange``, the same bits: a run's
arithmetic does not depend on where it runs); for one process alone on the machine, not
inside a pool's workers (their processes already share the cores, and numba's OpenMP
threads do not survive a fork).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from types import ModuleType

import numpy as np

from rt_ctrl.config import load_config
from rt_ctrl.sim_plant import kernel
from rt_ctrl.simulation.batch_setup import Batch, Outcome, prepare

#: At most this many chunks (kernel calls, progress reports) a batch ...
CHUNKS = 100
#: ... of at least this many ticks (a run's state is loaded and stored once a chunk).
MIN_CHUNK = 1000


def module() -> ModuleType | None:
    """The compiled batch kernel's module, or None where the pure path is chosen."""
    if kernel.compiled() is None:
        return None
    return importlib.import_module("rt_ctrl.simulation.batch_kernel_numba")


def coefficient_table(b: Batch) -> tuple[np.ndarray, np.ndarray]:
    """(coef, idx): coef[j, o] the (Phi, c_q, c_q1, c_u) of observer o for the j-th
    distinct step length of the grid, idx[k] the j of tick k's step (t_k - t_(k-1))."""
    k = np.arange(1, b.n_ticks)
    steps = k * b.period - (k - 1) * b.period  # as the loop: k*T - (k-1)*T, in floats
    hs, inv = np.unique(steps, return_inverse=True)
    coef = np.zeros((max(hs.size, 1), len(b.observers), 4))
    for j, h in enumerate(hs.tolist()):
        coef[j] = [o.coefficients(h) for o in b.observers]
    idx = np.zeros(b.n_ticks, dtype=np.int64)
    idx[1:] = inv.ravel()
    return coef, idx


def run(
    b: Batch, keep: bool, progress: Callable[[int, int], None] | None, threads: int = 1
) -> Outcome:
    """Step the batch in the compiled kernel (see the module docstring), on ``threads``
    threads (more than 1: the runs spread over them, the same bits)."""
    km = module()
    if km is None:
        raise RuntimeError("the compiled batch kernel is not chosen (RT_CTRL_KERNEL, numba)")
    step = km.run_ticks
    if threads > 1 and km.use_threads(threads) > 1:
        step = km.run_ticks_parallel
    n, n_ticks = b.n, b.n_ticks
    P = np.zeros((n, km.N_P))
    for col, val in ((km.P_J, b.J), (km.P_PLIM, b.p_lim), (km.P_LAG, b.lag), (km.P_KP, b.kp),
                     (km.P_KD, b.kd), (km.P_L, b.L), (km.P_R, b.r), (km.P_LIM, b.lim),
                     (km.P_SOFT, b.soft), (km.P_MARGIN, b.margin),
                     (km.P_SPEED, b.speed_counts_s)):  # fmt: skip
        P[:, col] = val
    prow = np.stack([kernel.stribeck_row(law) for law in b.plant_laws])
    crow = np.stack([kernel.stribeck_row(law) for law in b.comp_laws])
    G = np.zeros(km.N_G, dtype=np.int64)
    for col, ival in ((km.G_NSUB, b.substeps), (km.G_MASK, b.mask), (km.G_HALF, b.half),
                      (km.G_MOD, b.mod), (km.G_I0, b.i0), (km.G_IHALF, b.i_half),
                      (km.G_ISECOND, b.i_second), (km.G_ITAIL, b.i_tail),
                      (km.G_SYM, b.comp_symmetric), (km.G_BETA1P, bool(b.cpos["beta1"])),
                      (km.G_BETA1N, bool(b.cneg["beta1"])), (km.G_KEEP, keep)):  # fmt: skip
        G[col] = int(ival)
    coef, coef_idx = coefficient_table(b)
    q_ref = np.ascontiguousarray(b.q_ref, dtype=np.float64)
    noise_idx = np.full(n, -1, dtype=np.int64)
    noise_idx[b.noise.rows] = np.arange(b.noise.rows.size)

    X = np.zeros((n, km.N_X))
    X[:, km.X_Q] = b.q0
    X[:, km.X_V] = b.v0
    X[:, km.X_TFIRST] = np.nan
    X[:, km.X_TLAST] = np.nan
    Y = np.zeros((n, km.N_Y), dtype=np.int64)
    Y[:, km.Y_FTICK] = -1
    Y[:, km.Y_LIVE] = 1
    shape = (n_ticks, n) if keep else (0, 0)
    kc = np.zeros(shape, dtype=np.int64)
    kq = np.zeros(shape)
    ku = np.zeros(shape)

    chunk = max(MIN_CHUNK, -(-n_ticks // CHUNKS), 1)
    for k0 in range(0, n_ticks, chunk):
        k1 = min(n_ticks, k0 + chunk)
        noise = np.ascontiguousarray(b.noise.draw(k1 - k0).T)
        step(k0, k1, b.period, b.counts_per_rad, b.rad_per_count, G, q_ref, coef,
                     coef_idx, b.observer_of, noise, noise_idx, P, b.max_bad, prow, crow, X, Y,
                     kc, kq, ku)  # fmt: skip
        if not Y[:, km.Y_LIVE].any():
            break
        if progress is not None:
            progress(k1, n_ticks)

    return Outcome(
        x_prev=X[:, km.X_XPREV].copy(), v=X[:, km.X_V].copy(), qhat=X[:, km.X_QHAT].copy(),
        amp1=X[:, km.X_AMP1].copy(), amp2=X[:, km.X_AMP2].copy(),
        crossings=Y[:, km.Y_CROSS].copy(), t_first=X[:, km.X_TFIRST].copy(),
        t_last=X[:, km.X_TLAST].copy(), stuck_n=Y[:, km.Y_STUCK].copy(),
        tail_stuck=Y[:, km.Y_TAIL].copy(), ran=Y[:, km.Y_RAN].copy(),
        fault=Y[:, km.Y_FAULT].copy(), fault_tick=Y[:, km.Y_FTICK].copy(),
        counts=kc if keep else None, q_rad=kq if keep else None, u_nm=ku if keep else None,
    )  # fmt: skip


def warm() -> None:
    """Load the compiled batch kernel now (a run of three ticks), where it is chosen and
    installed (else nothing): a pool calls it before it forks (see kernel.warm)."""
    if module() is None:
        return
    run(prepare([load_config(None, ["loop.duration_s=0.003"])], None), False, None)
