"""The plant of a batch of runs: the arm of N runs through one period at once, as arrays.

The virtual rig's :class:`~rt_ctrl.sim_plant.plant.Plant` for the batched simulator's
numpy path (:mod:`rt_ctrl.simulation.batch_numpy`; its compiled path,
:mod:`rt_ctrl.simulation.batch_kernel_numba`, calls the plant's kernel itself): each
run's Moreau-Jean substeps with the Stribeck law's slip solve
(:meth:`rt_ctrl.friction.stribeck.Stribeck.slip_speed`), a run at rest under a torque
inside its stiction band skipping the period, as the plant does (exact).
Two paths with the same bits:

* compiled (numba installed, ``RT_CTRL_KERNEL`` not ``python``): one loop over the runs
  in :func:`rt_ctrl.sim_plant.kernel_numba.advance_rows`, the scalar kernel per run;
* numpy (the reference): the substeps over the moving runs as arrays; the slip solve
  element by element, each run's Newton iteration stopping at its own iterate as the
  scalar one does (up to :data:`_SCALAR_ROWS` slipping runs, the law's own scalar solve).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rt_ctrl.friction import libm
from rt_ctrl.friction.stribeck import NEWTON_LAST_STEP_RAD_S, NEWTON_MAX_ITER, Stribeck
from rt_ctrl.sim_plant import kernel

#: Up to this many slipping runs the slip solve is the law's own scalar one (the same
#: numbers: the array form is its operations element by element), beyond it numpy's.
_SCALAR_ROWS = 24


def branch_arrays(laws: Sequence[Stribeck], positive: bool) -> dict[str, np.ndarray]:
    brs = [law.positive if positive else law.negative for law in laws]
    return {
        "fs": np.array([b.fs_nm for b in brs]),
        "fc": np.array([b.fc_nm for b in brs]),
        "dfs": np.array([b.fs_nm - b.fc_nm for b in brs]),
        "vs": np.array([b.vs_rad_s for b in brs]),
        "beta": np.array([b.beta for b in brs]),
        "b": np.array([b.b_nms_rad for b in brs]),
        # x ** 1.0 is x exactly: the power is spared where every beta is 1
        "beta1": np.array(all(b.beta == 1.0 for b in brs)),
    }


class _SlipSolve:
    """Stribeck.slip_speed over arrays, each element's Newton iteration its own."""

    def __init__(self, laws: Sequence[Stribeck]) -> None:
        self.laws = list(laws)
        self.pos = branch_arrays(laws, True)
        self.neg = branch_arrays(laws, False)
        self.beta1 = bool((self.pos["beta"] == 1.0).all() and (self.neg["beta"] == 1.0).all())

    def __call__(
        self, pabs: np.ndarray, j_h: np.ndarray, positive: np.ndarray, rows: np.ndarray
    ) -> np.ndarray:
        """w for ``rows`` of the batch (pabs, j_h, positive: those rows' values)."""
        if rows.size <= _SCALAR_ROWS:
            laws = self.laws
            return np.array([
                laws[i].slip_speed(x, jh, bool(pos))
                for i, x, jh, pos in zip(rows.tolist(), pabs.tolist(), j_h.tolist(),
                                         positive.tolist(), strict=True)
            ])  # fmt: skip
        P, N = self.pos, self.neg

        def pick(key: str) -> np.ndarray:
            return np.where(positive, P[key][rows], N[key][rows])

        fc, dfs, vs, beta, b = pick("fc"), pick("dfs"), pick("vs"), pick("beta"), pick("b")
        a = j_h + b
        hi = (pabs - fc) / a
        lo = np.zeros_like(hi)
        w = hi.copy()
        out = np.empty_like(hi)
        live = np.arange(hi.size)
        general = not self.beta1
        for _ in range(NEWTON_MAX_ITER):
            s = w / vs
            if general:
                beta1 = beta == 1.0
                e = np.where(beta1, dfs * libm.exp(-s), dfs * libm.exp(-libm.power(s, beta)))
                with np.errstate(divide="ignore"):  # 0 ** (beta - 1 < 0): not taken
                    pw = np.where(s > 0.0, libm.power(s, beta - 1.0), 0.0)
                df = np.where(beta1, a - e / vs, a - beta / vs * pw * e)
            else:  # the identified case: beta = 1 everywhere, as the scalar's shortcut
                e = dfs * libm.exp(-s)
                df = a - e / vs
            f = a * w + fc + e - pabs
            pos = f > 0.0
            hi = np.where(pos, w, hi)
            lo = np.where(pos, lo, w)
            mid = 0.5 * (lo + hi)
            w_new = np.where(df > 0.0, w - f / df, mid)
            w_new = np.where((lo <= w_new) & (w_new <= hi), w_new, mid)
            dw = w_new - w
            w = w_new
            done = (dw >= -NEWTON_LAST_STEP_RAD_S) & (dw <= NEWTON_LAST_STEP_RAD_S)
            if done.any():
                out[live[done]] = w[done]
                keep = ~done
                live = live[keep]
                if not live.size:
                    return out
                w, lo, hi, a, fc, dfs, vs, beta, pabs = (
                    x[keep] for x in (w, lo, hi, a, fc, dfs, vs, beta, pabs)
                )
        out[live] = w
        return out


class BatchPlant:
    """The arms of N runs (Stribeck friction each), advanced in place by :meth:`advance`."""

    def __init__(
        self, laws: Sequence[Stribeck], inertia: np.ndarray, lag: np.ndarray, substeps: int
    ) -> None:
        self.slip = _SlipSolve(laws)
        self.inertia = np.asarray(inertia, dtype=np.float64)
        self.lag = np.asarray(lag, dtype=np.float64)
        self.substeps = substeps
        self.fs_p, self.fs_n = self.slip.pos["fs"], self.slip.neg["fs"]
        self._decay_of: dict[float, np.ndarray] = {}  # the lag's decay per substep length
        compiled = None if any(type(law) is not Stribeck for law in laws) else kernel.compiled()
        self.compiled = compiled is not None
        self._fast = None if compiled is None else compiled.advance_rows
        self._rows = np.stack([kernel.stribeck_row(law) for law in laws]) if compiled else None

    def advance(
        self,
        q: np.ndarray,
        v: np.ndarray,
        tau: np.ndarray,
        cmd: np.ndarray,
        live: np.ndarray,
        dt: float,
    ) -> None:
        """Integrate the live runs over dt [s] with their (clamped) commands held: q, v and
        tau (the applied torque) in place."""
        n = self.substeps
        if self._fast is not None:
            self._fast(q, v, tau, cmd, live, dt / n, n, self.inertia, self.lag, self._rows)
            return
        skip = (v == 0.0) & (tau == cmd) & (cmd <= self.fs_p) & (cmd >= -self.fs_n)
        rows = np.flatnonzero(~skip & live)
        if not rows.size:
            return
        h = dt / n
        qr, vr, taur, cr = q[rows], v[rows], tau[rows], cmd[rows]
        j_h = self.inertia[rows] / h
        lr = self.lag[rows]
        lagged = lr != 0.0
        any_lag = bool(lagged.any())
        if any_lag:
            dec = self._decay_of.get(h)
            if dec is None:
                dec = np.array([math.exp(-h / x) if x != 0.0 else 0.0 for x in self.lag])
                self._decay_of[h] = dec
            decr = dec[rows]
        fpr, fnr = self.fs_p[rows], self.fs_n[rows]
        for _ in range(n):
            if any_lag:
                t_mean = np.where(lagged, cr + (taur - cr) * lr / h * (1.0 - decr), cr)
                taur = np.where(lagged, cr + (taur - cr) * decr, cr)
            else:
                t_mean = cr
                taur = cr
            p = j_h * vr + t_mean
            stick = np.where(p >= 0.0, p <= fpr, -p <= fnr)
            slipping = np.flatnonzero(~stick)
            vr = np.where(stick, 0.0, vr)
            if slipping.size:
                ps = p[slipping]
                w = self.slip(np.abs(ps), j_h[slipping], ps >= 0.0, rows[slipping])
                vs_ = np.where(ps >= 0.0, w, -w)
                vr[slipping] = vs_
                qr[slipping] = qr[slipping] + h * vs_
        q[rows], v[rows], tau[rows] = qr, vr, taur
