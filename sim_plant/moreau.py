"""The one Moreau-Jean kernel of the arm, for every friction law: scalar and vectorised.

Over a step h the torque is held (its mean T over the step, with the drive's lag
integrated exactly). With the momentum balance divided by h, P = J v / h + T:

* if -Fs_neg <= P <= Fs_pos (:meth:`~rt_ctrl.friction.law.FrictionLaw.sticks`): the
  arm sticks, v_next = 0 exactly: friction takes up the whole impulse, the position
  does not creep;
* otherwise v_next = sign(P) w, where w > 0 solves (J/h) w + S(w) = |P| with S the
  slip friction's magnitude in the direction of P (implicit in the dry and viscous
  friction; the law's :meth:`~rt_ctrl.friction.law.FrictionLaw.slip_speed`, in closed
  form where it has one);

and q_next = q + h v_next (theta = 1). First order for slip phases and stick-slip
transitions; it never creeps while stuck and never chatters at velocity reversals.
The root w is unique while J/h exceeds the steepest fall of S (h below ~13 ms for
Table 4.1's Stribeck curve; the law's ``max_unique_step_s``); the Stribeck law's
safeguarded Newton stays robust beyond that.

A law with internal states (Dahl, LuGre, Bliman-Sorine: no set-valued stiction, an
elastic presliding instead) takes the place of the stick test and the slip solve with
its own implicit substep, the momentum balance solved together with its state's exact
update (:meth:`~rt_ctrl.friction.law.DynamicFrictionLaw.state_step`,
:mod:`rt_ctrl.friction.dynamic`): :func:`integrate_states`, the same loop around it.
Stable at any step, first order (docs/friction_models.md states the order measured
against the reference).

The plant (:mod:`rt_ctrl.sim_plant.plant`), the analysis' continuous loop and its
batched twins all step the arm through this module.
"""

from __future__ import annotations

import math

import numpy as np

from rt_ctrl.errors import LawError
from rt_ctrl.friction.law import DynamicFrictionLaw, FrictionLaw


def _static(law: FrictionLaw) -> None:
    if law.n_states:
        raise LawError(
            f"friction law {law.name!r} has {law.n_states} internal state(s): the Moreau "
            "kernel of the static laws cannot integrate it"
        )


def integrate(
    q: float,
    v: float,
    tau: float,
    c: float,
    h: float,
    n: int,
    law: FrictionLaw,
    inertia_kgm2: float,
    lag_s: float = 0.0,
) -> tuple[float, float, float]:
    """n steps of length h [s] with the (clamped) command c [Nm] held; (q, v, tau) after.

    ``tau`` is the torque the drive applies, following c with the first-order lag
    ``lag_s`` (0: at once).
    """
    j_h = inertia_kgm2 / h
    fs_p, fs_n = law.fs_pos_nm, law.fs_neg_nm
    solve = law.slip_speed
    if lag_s == 0.0:
        t_mean = c
        decay = 0.0
    else:
        decay = math.exp(-h / lag_s)
    for _ in range(n):
        if lag_s != 0.0:
            t_mean = c + (tau - c) * lag_s / h * (1.0 - decay)
            tau = c + (tau - c) * decay
        else:
            tau = c
        p = j_h * v + t_mean
        # the stick test written out (law.sticks, which tests/test_model_quantities.py
        # checks it against): the innermost loop, where a call costs 7-12 % of a tick
        if p >= 0.0:
            if p <= fs_p:
                v = 0.0
                continue
            v = solve(p, j_h, True)
        else:
            if -p <= fs_n:
                v = 0.0
                continue
            v = -solve(-p, j_h, False)
        q += h * v
    return q, v, tau


def integrate_states(
    q: float,
    v: float,
    state: tuple[float, ...],
    tau: float,
    c: float,
    h: float,
    n: int,
    law: DynamicFrictionLaw,
    inertia_kgm2: float,
    lag_s: float = 0.0,
) -> tuple[float, float, tuple[float, ...], float]:
    """:func:`integrate` for a law with internal states: (q, v, state, tau) after n steps."""
    j_h = inertia_kgm2 / h
    step = law.state_step
    if lag_s == 0.0:
        t_mean = c
        decay = 0.0
    else:
        decay = math.exp(-h / lag_s)
    for _ in range(n):
        if lag_s != 0.0:
            t_mean = c + (tau - c) * lag_s / h * (1.0 - decay)
            tau = c + (tau - c) * decay
        else:
            tau = c
        w, state = step(v, state, t_mean, j_h, h)
        q += 0.5 * h * (v + w)  # the velocity is linear over the step (dynamic module)
        v = w
    return q, v, state, tau


def velocity_update(
    v: float, torque_nm: float, h: float, inertia_kgm2: float, law: FrictionLaw
) -> float:
    """One step's v_next [rad/s] from v with the torque held over h (see the module doc)."""
    j_h = inertia_kgm2 / h
    p = j_h * v + torque_nm
    if law.sticks(p):
        return 0.0
    return law.slip_speed(p, j_h, True) if p > 0.0 else -law.slip_speed(-p, j_h, False)


def velocity_update_array(
    v: np.ndarray, torque_nm: np.ndarray, h: float, inertia_kgm2: float, law: FrictionLaw
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`velocity_update` for arrays of cases: (v_next [rad/s], stuck mask)."""
    _static(law)
    j_h = inertia_kgm2 / h
    P = j_h * np.asarray(v, dtype=float) + np.asarray(torque_nm, dtype=float)
    stuck = np.asarray(law.sticks(P), dtype=bool)
    w = law.slip_speed_array(np.abs(P), j_h, P >= 0.0)
    v_next = np.copysign(w, P)
    v_next[stuck] = 0.0
    return v_next, stuck


def check_static(law: FrictionLaw) -> None:
    """Refuse (LawError) a law with internal states: this kernel is for static laws."""
    _static(law)
