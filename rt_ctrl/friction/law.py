"""The friction-law extension point: what a law of the arm's friction gives its users.

Sign convention: friction opposes motion. The arm obeys ``J q'' = tau - F``, where F
is the law's whole friction torque [Nm], dry and viscous. A law is set-valued at
v = 0 (stiction): an arm at rest stays there while the applied torque lies in the
breakaway band ``[-fs_neg_nm, +fs_pos_nm]`` and friction takes it all up; it is
never smoothed. Its users:

* the plant's integrator (:mod:`rt_ctrl.sim_plant.moreau`, one Moreau-Jean kernel for
  every law): the stick test :meth:`FrictionLaw.sticks` on the step's momentum, and
  otherwise :meth:`FrictionLaw.slip_speed`, the implicit slip solve
  ``(J/h) w + S(w) = |P|`` for w > 0 (S the slip friction's magnitude, dry plus
  viscous, in the direction of P), in closed form where the law has one;
* the compensators, through :meth:`FrictionLaw.dry`: the single-valued dry friction
  at a velocity estimate, sgn(0) = 0 (no viscous part: the observer models that);
* the analysis, through the ``_array`` forms (numpy, vectorised) and, where the law
  is a Stribeck-type law (the seed's theory of critical gain and equilibrium sets),
  :meth:`FrictionLaw.stribeck_branches`.

A law is an immutable object built from the ``model`` section's per-direction
parameters (:class:`~rt_ctrl.friction.stribeck.StribeckBranch`, already the mean or
per-direction set and scaled) and its own section ``model.<name>`` if it has one
(``Params``). A new law is one module and one line in
:data:`rt_ctrl.plugins.FRICTION_LAWS` (docs/extending.md); a lab's own package
registers one under the entry point group ``rt_ctrl.friction_laws``.

Laws with internal states (``n_states > 0``: Dahl, LuGre, Bliman-Sorine) have no
set-valued stiction: at rest the friction is an elastic presliding force of their state.
They are :class:`DynamicFrictionLaw` objects too: the kernel hands them each substep
whole (:meth:`DynamicFrictionLaw.state_step`, the momentum balance and the state's
update solved together, implicitly), and the analysis integrates their state along an
imposed motion (:meth:`DynamicFrictionLaw.state_rhs`, :meth:`DynamicFrictionLaw.state_force`).
Their static methods describe their steady state: ``dry`` and ``slip_force`` the
friction after a long slide at constant speed, ``sticks`` the torques under which an arm
at rest comes to rest again after its presliding deflection. The static laws have no state.
"""

from __future__ import annotations

import enum
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np


class FrictionSet(enum.Enum):
    """Which of the model's parameters a law is built with."""

    MEAN = "mean"  #: the mean of both directions, as the seed's analysis uses
    ASYMMETRIC = "asymmetric"  #: per-direction parameters, as identified


@runtime_checkable
class FrictionLaw(Protocol):
    """A friction law with its parameters resolved (see the module docstring)."""

    #: the registry name (``plant.friction_law``, ``controller.friction_law``)
    name: ClassVar[str]
    #: one line for ``rt-ctrl laws``
    summary: ClassVar[str]
    #: internal states (presliding deflection and the like); 0 for a static law
    n_states: ClassVar[int]
    #: the ``model`` keys the law reads (per direction: ``positive.fs_nm`` etc.)
    model_keys: ClassVar[tuple[str, ...]]
    #: the law's own parameters, section ``model.<name>`` (a frozen dataclass), or None
    Params: ClassVar[type | None]

    @property
    def fs_pos_nm(self) -> float:
        """Breakaway torque for a push in the positive direction [Nm] (>= 0)."""
        ...

    @property
    def fs_neg_nm(self) -> float:
        """Breakaway torque for a push in the negative direction, as a magnitude [Nm]."""
        ...

    @property
    def observer_b_nms_rad(self) -> float:
        """The one viscous coefficient a linear observer uses [Nm s/rad] (the mean)."""
        ...

    def sticks(self, torque_nm: Any) -> Any:
        """An arm at rest stays at rest under ``torque_nm`` (float -> bool, array -> array)."""
        ...

    def dry(self, v: float) -> float:
        """Single-valued dry friction at velocity v [rad/s] -> [Nm], sgn(0) = 0."""
        ...

    def dry_array(self, v: np.ndarray) -> np.ndarray:
        """:meth:`dry` over an array of velocities."""
        ...

    def slip_force(self, v: float) -> float:
        """The whole friction torque while slipping at v != 0 [Nm], signed as v."""
        ...

    def slip_force_array(self, v: np.ndarray) -> np.ndarray:
        """:meth:`slip_force` over an array of velocities (0 where v == 0)."""
        ...

    def slip_speed(self, pabs: float, j_h: float, positive: bool) -> float:
        """w > 0 with ``j_h w + S(w) = pabs`` (S: slip friction's magnitude in that
        direction), for ``pabs`` beyond the breakaway torque of that direction."""
        ...

    def slip_speed_array(self, pabs: np.ndarray, j_h: float, positive: np.ndarray) -> np.ndarray:
        """:meth:`slip_speed` for arrays; where ``pabs`` is at or below the breakaway
        torque the result is 0."""
        ...

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        """Largest step h for which the slip solve has one root: J/h + dS/dw > 0 [s]."""
        ...

    def scaled(self, r: float) -> FrictionLaw:
        """This law with its dry friction times r (model error, the compensation scale)."""
        ...

    def stribeck_branches(self) -> tuple[Any, Any] | None:
        """(positive, negative) StribeckBranch where the law is one (the seed's theory)."""
        ...


@runtime_checkable
class DynamicFrictionLaw(FrictionLaw, Protocol):
    """A friction law with ``n_states`` internal states (docs/friction_models.md).

    A state is a tuple of ``n_states`` floats with the law's units (a bristle deflection
    [rad], a force [Nm]); the unloaded arm's is :meth:`initial_state`. Sign convention
    as above: the friction F opposes motion, ``J v' = tau - F(v, state)``.
    ``substeps`` is the law's default number of substeps per 1 ms control period
    (``plant.dynamic_substeps`` = 0): the fewest that keep the position within a few
    hundredths of a 17-bit count of the Radau reference (benchmarks/bench_friction_laws.py).
    """

    substeps: ClassVar[int]

    def initial_state(self) -> tuple[float, ...]:
        """The state of an unloaded contact (no deflection, no force)."""
        ...

    def state_step(
        self, v: float, state: tuple[float, ...], torque_nm: float, j_h: float, h: float
    ) -> tuple[float, tuple[float, ...]]:
        """One implicit substep of length h [s] of the arm with the torque held:
        ``(v_next, state_next)`` with ``j_h (v_next - v) + F = torque_nm`` (``j_h = J/h``),
        F the law's friction over the step, its state advanced over h at ``v_next``.
        Stable at any h (the stiff state is updated in closed form or implicitly)."""
        ...

    def state_rhs(self, v: float, state: tuple[float, ...]) -> tuple[float, ...]:
        """d state / dt at velocity v [rad/s] (the smooth ODE, for references)."""
        ...

    def state_force(self, v: float, state: tuple[float, ...]) -> float:
        """The whole friction torque [Nm] at velocity v and ``state`` (dry and viscous)."""
        ...

    def steady_state(self, v: float) -> tuple[float, ...]:
        """The state after a long slide at constant v != 0 (where state_rhs is 0)."""
        ...
