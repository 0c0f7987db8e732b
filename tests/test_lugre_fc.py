"""Compensation with a dynamic model, and static compensation on a dynamic arm.

* The hunting example of Canudas de Wit, Olsson, Astrom, Lischinsky (IEEE TAC 1995):
  unit inertia, a LuGre arm (sigma0 1e5, sigma1 sqrt(1e5), sigma2 0.4, Fc 1, Fs 1.5,
  vs 0.001, beta 2), PID kp 3, ki 4, kd 6 towards q_ref = 1 from rest at 0: the PID
  hunts, both the ``pid`` control law and a plain test-local PID (no anti-windup, the
  paper's); ``lugre_fc`` with the same gains and the friction-state observer does not.
* The thesis arm with LuGre friction: ``pd_fc``'s static Stribeck compensation hunts
  (the model error of a static model), ``lugre_fc`` comes to rest at the set-point.
"""

from __future__ import annotations

import itertools
import math
from typing import ClassVar

import numpy as np

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.control.law import Signal
from rt_ctrl.control.observer import ReducedOrderObserver

CDW = [
    "model.inertia_kgm2=1",
    "plant.friction_law=lugre",
    *[
        f"model.{d}.{kv}"
        for d in ("positive", "negative")
        for kv in ("fs_nm=1.5", "fc_nm=1", "vs_rad_s=0.001", "beta=2", "b_nms_rad=0.4")
    ],
    "model.dynamic.sigma0_nm_rad=1e5",
    f"model.dynamic.sigma1_nms_rad={math.sqrt(1e5)!r}",
    "plant.q0_rad=0",
    "reference.offset_rad=1",
    "controller.torque_limit_nm=20",
    "plant.torque_limit_nm=20",
    "plant.dynamic_substeps=4",
    "loop.duration_s=60",
]


class LocalPid:
    """u = kp e + ki integral(e) - kd qhat, qhat from the reduced-order observer on u."""

    name: ClassVar[str] = "test_pid"
    summary: ClassVar[str] = "PID (test-local)"
    Params: ClassVar[type | None] = None
    uses: ClassVar[tuple[str, ...]] = ()
    signals: ClassVar[tuple[Signal, ...]] = (Signal("u_c_nm", "PID command [Nm]", "u"),)

    def __init__(self, kp: float, ki: float, kd: float, J: float, b: float) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.obs = ReducedOrderObserver(J, b, 80.0, "foh")
        self.i = self.u = self._q = 0.0

    def reset(self, q: float, t: float) -> None:
        self.obs.reset(q)
        self._q, self.i, self.u = q, 0.0, 0.0

    def update(self, q: float, q_ref: float, t: float, dt: float) -> float:
        if dt > 0.0:
            self.obs.propagate(self._q, self.u, dt, q)
        e = q_ref - q
        self.i += e * dt
        self._q = q
        self.u = self.kp * e + self.ki * self.i - self.kd * self.obs.estimate(q)
        return self.u


def rests(q: np.ndarray, t: np.ndarray, after_s: float) -> list[float]:
    """Positions where the arm rested (no motion for 0.5 s) after ``after_s``, each once."""
    out: list[float] = []
    dq = np.abs(np.diff(q)) < 1e-7
    run = 0
    for k in range(len(dq)):
        run = run + 1 if dq[k] else 0
        if run == 500 and t[k] >= after_s and (not out or abs(q[k] - out[-1]) > 1e-3):
            out.append(float(q[k]))
    return out


def test_the_canudas_de_wit_example_hunts_with_a_pid():
    res = run_config(load_config(None, CDW), law=LocalPid(3.0, 4.0, 6.0, 1.0, 0.4))
    q, t = res.log.column("q_rad"), res.log.column("t_s")
    late = rests(q, t, 30.0)
    sides = [math.copysign(1.0, x - 1.0) for x in late]
    assert len(late) >= 2 and all(a != b for a, b in itertools.pairwise(sides))
    assert min(late) < 0.95 and max(late) > 1.05  # stick-slip across the set-point
    assert float(np.ptp(q[t >= 30.0])) > 0.1


def test_the_canudas_de_wit_example_hunts_with_the_pid_law():
    pid = ["controller.law=pid", "controller.pid.kp=3", "controller.pid.ki=4",
           "controller.pid.kd=6"]  # fmt: skip
    res = run_config(load_config(None, [*CDW, *pid]))
    q, t = res.log.column("q_rad"), res.log.column("t_s")
    late = rests(q, t, 30.0)
    sides = [math.copysign(1.0, x - 1.0) for x in late]
    assert len(late) >= 2 and all(a != b for a, b in itertools.pairwise(sides))
    assert float(np.ptp(q[t >= 30.0])) > 0.1


def test_lugre_fc_removes_the_hunting_of_the_canudas_de_wit_example():
    cfg = load_config(None, [*CDW, "controller.law=lugre_fc", "controller.kp=3",
                             "controller.kd=6", "controller.lugre_fc.ki_nm_rad_s=4",
                             "controller.lugre_fc.k_per_s=1"])  # fmt: skip
    res = run_config(cfg)
    q, t = res.log.column("q_rad"), res.log.column("t_s")
    assert res.summary["fault"] is None
    # the PID's stick-slip swings 0.07 rad to either side; this stays within 5 mrad and ends
    # within 1 mrad
    assert float(np.max(np.abs(q[t >= 30.0] - 1.0))) < 5e-3
    assert abs(float(q[-1]) - 1.0) < 1e-3
    assert "zhat_rad" in res.log.ticks.dtype.names


def test_static_compensation_hunts_on_a_lugre_arm_and_lugre_fc_rests():
    base = ["plant.friction_law=lugre", "loop.duration_s=20"]
    pd = run_config(load_config(None, base)).summary
    assert pd["final_ptp_counts"] > 20 and pd["settling_time_s"] is None
    lg = run_config(load_config(None, [*base, "controller.law=lugre_fc"])).summary
    assert lg["final_ptp_counts"] == 0 and abs(lg["final_error_counts"]) <= 3
    assert lg["settling_time_s"] is not None and lg["settling_time_s"] < 5.0
