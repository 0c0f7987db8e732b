"""The one-link robot J q'' = tau - F(q') with exact set-valued friction.

Shape (as python-control's): immutable :class:`PlantParams`, a state tuple
``x = (q [rad], v [rad/s], tau [Nm])`` where ``tau`` is the torque the drive
actually applies, the right-hand side :func:`slip_rhs` of the smooth slip phases, and
a separate integrator, the Moreau-Jean kernel of :mod:`rt_ctrl.sim_plant.moreau`.
F is the friction law's whole friction torque (dry and viscous,
:mod:`rt_ctrl.friction.law`); it is never smoothed: stiction is a set-valued law
handled by time-stepping. The drive's first-order torque lag is integrated exactly
within each step; the accuracy of the whole against the event-driven reference
(:mod:`rt_ctrl.sim_plant.plant_reference`) is in docs/firmware.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rt_ctrl.friction.law import DynamicFrictionLaw, FrictionLaw
from rt_ctrl.sim_plant import kernel
from rt_ctrl.sim_plant.moreau import integrate, integrate_states


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Physical parameters of the virtual arm and its drive.

    inertia_kgm2: J [kg m^2/rad]; friction: the friction law acting on the arm
    (already the mean or asymmetric set, scaled); torque_limit_nm: the drive clamps
    its command to +-this [Nm]; torque_lag_s: first-order drive torque time constant
    [s], 0 = the command acts at once.
    """

    inertia_kgm2: float
    friction: FrictionLaw
    torque_limit_nm: float = math.inf
    torque_lag_s: float = 0.0


def slip_rhs(
    t: float, x: tuple[float, float, float], u: float, p: PlantParams
) -> tuple[float, float, float]:
    """Right-hand side dx/dt while the arm slips (v != 0); u is the commanded torque [Nm].

    Only valid away from v = 0, where friction is single-valued; sticking is the
    integrator's business (the Moreau kernel, or an event-driven scheme).
    """
    _, v, tau = x
    c = _clamp(u, p.torque_limit_nm)
    dtau = 0.0 if p.torque_lag_s == 0.0 else (c - tau) / p.torque_lag_s
    return (v, (tau - p.friction.slip_force(v)) / p.inertia_kgm2, dtau)


def _clamp(u: float, limit: float) -> float:
    return limit if u > limit else (-limit if u < -limit else u)


def moreau_step(
    x: tuple[float, float, float], u: float, h: float, p: PlantParams
) -> tuple[float, float, float]:
    """One Moreau-Jean step of length h [s] with command u [Nm] held; returns the next state."""
    c = _clamp(u, p.torque_limit_nm)
    return integrate(x[0], x[1], x[2], c, h, 1, p.friction, p.inertia_kgm2, p.torque_lag_s)


class Plant:
    """The arm's state advanced in periods of a held command (zero-order hold).

    ``advance(dt_s, u_nm)`` integrates dt_s with ``substeps`` Moreau-Jean steps.
    While stuck with a command inside the breakaway band and no lag transient,
    a whole period is skipped at once: that is exact, not an approximation.
    A law with internal states (``n_states > 0``) keeps them in ``friction_state``
    (its unloaded state at the start, or its steady state when starting at v0 != 0);
    it has no stiction to skip periods with.
    With the Stribeck law the substeps run in a compiled kernel (:mod:`rt_ctrl.sim_plant.kernel`:
    the same bits, ``RT_CTRL_KERNEL`` chooses): in the compiled tick its own float kernel
    (:mod:`rt_ctrl.sim_plant.stribeck_substeps`), else numba's where it is installed.
    """

    def __init__(
        self, params: PlantParams, q0_rad: float = 0.0, v0_rad_s: float = 0.0, substeps: int = 8
    ) -> None:
        if substeps < 1:
            raise ValueError("substeps must be >= 1")
        self.params = params
        self.substeps = substeps
        self._law = params.friction
        self._sticks = params.friction.sticks
        self._J = params.inertia_kgm2
        self._lag = params.torque_lag_s
        self._limit = params.torque_limit_nm
        self.q = float(q0_rad)
        self.v = float(v0_rad_s)
        self.tau = 0.0
        self.t = 0.0
        law = params.friction
        self._substeps = kernel.substeps_for(law)
        if self._substeps is not None:  # the compiled tick's own kernel: no numba at all
            self._fast, self._row = None, None
        else:
            self._fast, self._row = kernel.plant_kernel(law)
        self._dynamic: DynamicFrictionLaw | None = None
        #: the friction law's internal state (empty for a static law)
        self.friction_state: tuple[float, ...] = ()
        if law.n_states:
            if not isinstance(law, DynamicFrictionLaw):
                raise TypeError(f"friction law {law.name!r} has states but no state_step")
            self._dynamic = law
            self.friction_state = law.steady_state(self.v) if self.v != 0.0 else law.initial_state()

    @property
    def state(self) -> tuple[float, float, float]:
        return (self.q, self.v, self.tau)

    def advance(self, dt_s: float, u_nm: float) -> None:
        """Integrate dt_s [s] with the command u_nm [Nm] held (clamped to the torque limit)."""
        lim = self._limit
        c = lim if u_nm > lim else (-lim if u_nm < -lim else u_nm)
        if self._dynamic is not None:
            n = self.substeps
            self.q, self.v, self.friction_state, self.tau = integrate_states(
                self.q, self.v, self.friction_state, self.tau, c, dt_s / n, n,
                self._dynamic, self._J, self._lag,
            )  # fmt: skip
            self.t += dt_s
            return
        sub = self._substeps
        if sub is not None:
            if self.v == 0.0 and self.tau == c and sub.sticks(c):
                self.t += dt_s
                return
            n = self.substeps
            self.q, self.v, self.tau = sub.integrate(
                self.q, self.v, self.tau, c, dt_s / n, n, self._J, self._lag
            )
            self.t += dt_s
            return
        if self.v == 0.0 and self.tau == c and self._sticks(c):
            self.t += dt_s
            return
        n = self.substeps
        if self._fast is not None:
            self.q, self.v, self.tau = self._fast(
                self.q, self.v, self.tau, c, dt_s / n, n, self._J, self._lag, self._row
            )
        else:
            self.q, self.v, self.tau = integrate(
                self.q, self.v, self.tau, c, dt_s / n, n, self._law, self._J, self._lag
            )
        self.t += dt_s
