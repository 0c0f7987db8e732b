"""Any control law against the exact plant at a fixed step: the loop the theory does not cover.

The continuous loop of :mod:`rt_ctrl.simulation.continuous` and its event-driven
reference :mod:`rt_ctrl.simulation.exact` are the seed's closed loop: ``pd_fc`` on a
Stribeck-type friction law, written out in closed form. Every other control law
(:mod:`rt_ctrl.control.law`) and friction law runs here, through its own protocol:

    for each step of length h:   u = clamp(law.update(q, q_ref(t), t, h))
                                 the plant advances h with u held (the Moreau kernel)

The law sees the plant's exact position (no encoder, no transport delay: the
analysis' idealisation, as the continuous loop's), the torque is held over each step,
and the plant is the one the virtual rig integrates (:mod:`rt_ctrl.sim_plant.plant`,
one Moreau-Jean step per h: first order, exact at stiction). Cases run one by one in
floats; a process pool splits many of them, each case's arithmetic its own, so the
split never changes a result.
"""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable, Sequence

import numpy as np

from rt_ctrl.analysis.behaviour import SimResult, window_stats
from rt_ctrl.config import Config
from rt_ctrl.control.firmware import build_law
from rt_ctrl.control.reference import Reference
from rt_ctrl.sim_plant.plant import Plant
from rt_ctrl.sim_plant.rig import plant_params

#: The step of the law loop [s]: the firmware's period at 1 kHz.
DEFAULT_STEP_S = 1e-3

#: Fields of a :class:`SimResult` that hold one value per case.
CASE_FIELDS = (
    "q_rad", "v_rad_s", "qhat_rad_s", "amp_first_half_rad", "amp_second_half_rad",
    "crossings", "period_s", "stick_fraction", "rest_at_end",
)  # fmt: skip


def trajectory(
    cfg: Config, duration_s: float, step_s: float = DEFAULT_STEP_S
) -> dict[str, np.ndarray]:
    """One run of ``cfg``'s control law on its plant from ``plant.q0_rad``, ``v0_rad_s``.

    Returns columns ``t_s, q_rad, v_rad_s, q_ref_rad, u_nm, stuck`` and the law's
    signals by name; row k is the state at t = k h with the command of the step after it.
    """
    law = build_law(cfg)
    signals = tuple(type(law).signals)
    ref = Reference(cfg.reference).value
    pp = plant_params(cfg)
    plant = Plant(pp, cfg.plant.q0_rad, cfg.plant.v0_rad_s, substeps=1)
    lim = min(cfg.controller.torque_limit_nm, pp.torque_limit_nm)
    n = round(duration_s / step_s) + 1
    cols = {name: np.empty(n) for name in ("t_s", "q_rad", "v_rad_s", "q_ref_rad", "u_nm")}
    stuck = np.empty(n, dtype=bool)
    sig = {s.name: np.empty(n) for s in signals}
    law.reset(plant.q, 0.0)
    for k in range(n):
        t = k * step_s
        q_ref = ref(t)
        u = law.update(plant.q, q_ref, t, 0.0 if k == 0 else step_s)
        u = lim if u > lim else (-lim if u < -lim else u)
        cols["t_s"][k], cols["q_rad"][k], cols["v_rad_s"][k] = t, plant.q, plant.v
        cols["q_ref_rad"][k], cols["u_nm"][k] = q_ref, u
        for s in signals:
            sig[s.name][k] = getattr(law, s.attr)
        stuck[k] = plant.v == 0.0
        plant.advance(step_s, u)
    return {**cols, "stuck": stuck, **sig}


def run_case(cfg: Config, transient_s: float, record_s: float, step_s: float) -> SimResult:
    """The window statistics of one case (x1 = q - q_ref over t >= transient_s)."""
    tr = trajectory(cfg, transient_s + record_s, step_s)
    qhat = tr.get("qhat_rad_s")
    return window_stats(
        tr["t_s"],
        tr["q_rad"] - tr["q_ref_rad"],
        tr["stuck"],
        transient_s,
        v_rad_s=float(tr["v_rad_s"][-1]),
        qhat_rad_s=float(qhat[-1]) if qhat is not None else float("nan"),
    )


def _run_many(
    cfgs: Sequence[Config],
    transient_s: float,
    record_s: float,
    step_s: float,
    progress: Callable[[int, int], None] | None = None,
    share: int = 1,
    total: int = 0,
) -> list[SimResult]:
    """The cases one by one; ``progress`` counts them as ``share`` each (the first of
    ``share`` equal parts stands for all of them)."""
    out = []
    total = total or len(cfgs)
    for i, c in enumerate(cfgs):
        out.append(run_case(c, transient_s, record_s, step_s))
        if progress is not None:
            progress(min(total, (i + 1) * share), total)
    return out


def simulate(
    cfgs: Sequence[Config],
    *,
    transient_s: float = 20.0,
    record_s: float = 60.0,
    step_s: float = DEFAULT_STEP_S,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """Every case of ``cfgs`` (one configuration each), flat; with the statistics of
    :func:`rt_ctrl.simulation.continuous.simulate`. ``progress(cases done, cases)``."""
    n = len(cfgs)
    workers = max(1, min(int(workers), n))
    if workers == 1:
        parts = _run_many(cfgs, transient_s, record_s, step_s, progress)
    else:
        from rt_ctrl.simulation.continuous import pool_context

        chunks = np.array_split(np.arange(n), workers)
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=pool_context()) as pool:
            futs = [
                pool.submit(_run_many, [cfgs[i] for i in c], transient_s, record_s, step_s)
                for c in chunks[1:]
            ]
            first = [cfgs[i] for i in chunks[0]]
            parts = _run_many(first, transient_s, record_s, step_s, progress, workers, n)
            for f in futs:
                parts += f.result()
    res = parts[0]
    for name in CASE_FIELDS:
        setattr(res, name, np.array([np.ravel(getattr(p, name))[0] for p in parts]))
    res.step_s = step_s
    return res
