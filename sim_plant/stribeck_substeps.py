"""The Stribeck plant's substeps in plain float arithmetic: what the compiled tick runs.

:class:`StribeckSubsteps` is :func:`rt_ctrl.sim_plant.moreau.integrate` for the
Stribeck law over the law's constants held as floats, calling the law's own slip solve
(:func:`rt_ctrl.friction.stribeck_slip.slip_speed`) directly: the same operations in
the same order, so the same bits (tests/test_plant_substeps.py). It is its own module so
that the compiled tick (:mod:`rt_ctrl.native`) compiles it with the plant that calls it:
compiled, it is C double arithmetic, a C call of the compiled solve, and it returns its
state as an unboxed tuple. A compiled plant calls it instead of numba's kernel, whose
dispatch (argument unboxing, the type match, the boxed result) cost a quarter of a
moving tick there.

Interpreted it is slower than numba's kernel and than :func:`~rt_ctrl.sim_plant.moreau.integrate`
itself: :func:`rt_ctrl.sim_plant.kernel.substeps_for` picks it only where it is compiled
(:data:`COMPILED`).
"""

from __future__ import annotations

import math
from typing import Final

from rt_ctrl.friction.stribeck import Stribeck
from rt_ctrl.friction.stribeck_slip import slip_speed

#: True where this module runs compiled (mypyc makes it an extension module, as black
#: tells its own compiled build: by the file's suffix).
COMPILED: Final = not __file__.endswith((".py", ".pyc"))


class StribeckSubsteps:
    """The substeps of one Stribeck law: ``integrate(q, v, tau, c, h, n, J, lag)``.

    Units as :func:`~rt_ctrl.sim_plant.moreau.integrate`: q [rad], v [rad/s], the
    torques tau and c [Nm], h [s], J [kg m^2/rad], lag [s]."""

    __slots__ = (
        "_b_n", "_b_p", "_beta_n", "_beta_p", "_dfs_n", "_dfs_p", "_fc_n", "_fc_p",
        "_fs_n", "_fs_p", "_vs_n", "_vs_p",
    )  # fmt: skip

    def __init__(self, law: Stribeck) -> None:
        p, n = law.positive, law.negative
        # the law's own flattening (Stribeck.__post_init__): the same Fs - Fc bits
        self._fs_p, self._fc_p, self._dfs_p = p.fs_nm, p.fc_nm, p.fs_nm - p.fc_nm
        self._vs_p, self._beta_p, self._b_p = p.vs_rad_s, p.beta, p.b_nms_rad
        self._fs_n, self._fc_n, self._dfs_n = n.fs_nm, n.fc_nm, n.fs_nm - n.fc_nm
        self._vs_n, self._beta_n, self._b_n = n.vs_rad_s, n.beta, n.b_nms_rad

    def sticks(self, torque_nm: float) -> bool:
        """:meth:`Stribeck.sticks` for a float: -Fs_neg <= torque <= Fs_pos."""
        return torque_nm <= self._fs_p and torque_nm >= -self._fs_n

    def integrate(
        self, q: float, v: float, tau: float, c: float, h: float, n: int, inertia: float, lag: float
    ) -> tuple[float, float, float]:
        """n substeps of h [s] with the (clamped) command c [Nm] held; (q, v, tau) after."""
        j_h = inertia / h
        fs_p = self._fs_p
        fs_n = self._fs_n
        t_mean = c
        decay = 0.0
        if lag != 0.0:
            decay = math.exp(-h / lag)
        for _ in range(n):
            if lag != 0.0:
                t_mean = c + (tau - c) * lag / h * (1.0 - decay)
                tau = c + (tau - c) * decay
            else:
                tau = c
            p = j_h * v + t_mean
            if p >= 0.0:
                if p <= fs_p:
                    v = 0.0
                    continue
                v = slip_speed(p, j_h, self._fc_p, self._dfs_p, self._vs_p, self._beta_p, self._b_p)
            else:
                if -p <= fs_n:
                    v = 0.0
                    continue
                v = -slip_speed(
                    -p, j_h, self._fc_n, self._dfs_n, self._vs_n, self._beta_n, self._b_n
                )
            q += h * v
        return q, v, tau
