"""The control-law extension point: what a law is, and what the safety shell gives it.

A control law turns the measured position into a torque command, once a tick. It
runs behind the one safety shell (:class:`rt_ctrl.control.firmware.Firmware`), which
owns everything that keeps the arm safe whatever the law does: the samples'
plausibility and unwrapping, missing and rejected samples, the fault latch, the
torque clamp, the soft limit and the non-finite check. The law sees only trusted
positions (the last accepted one is held over a bad sample) and returns a torque;
whatever it returns is clamped, and once a fault is latched the shell commands
exactly 0 Nm however the law goes on.

Sign convention: positive torque accelerates q positively; q and q_ref in rad, t and
dt in s, torques in Nm. The law reads no clock, does no I/O and allocates nothing
per tick (plain float arithmetic on attributes resolved at :meth:`ControlLaw.build`).

Per tick the shell calls ``update(q, q_ref, t, dt)``: dt is the time since the last
update (0 on the first one after :meth:`ControlLaw.reset`, which the shell calls with
the first trusted sample and again after an operator clears a fault). The law's
``signals`` name the attributes the record stores each tick beside the shell's q,
q_ref and u (``qhat_rad_s``, ``u_c_nm``, ...: a unit in every name). A law may stop
the run itself by calling the ``latch`` the shell hands it through :meth:`attach`
(the identification's experiments end their plan that way).

A new law is one module with a class like :class:`rt_ctrl.control.laws.pd_fc.PdFc`
and one line in :data:`rt_ctrl.plugins.CONTROL_LAWS` (docs/extending.md); a lab's
own package registers one under the entry point group ``rt_ctrl.control_laws``.
Its own parameters (``Params``, a frozen dataclass of :func:`rt_ctrl.params.spec`
fields) are the config section ``controller.<name>``, which ``--set`` reaches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

from rt_ctrl.control.safety import Fault

if TYPE_CHECKING:
    from rt_ctrl.config import Config


@dataclass(frozen=True, slots=True)
class Signal:
    """One named signal of a law for the record: ``name`` with its unit (``u_c_nm``),
    ``doc`` saying what it is with the unit in brackets, ``attr`` the law's attribute."""

    name: str
    doc: str
    attr: str


@runtime_checkable
class ControlLaw(Protocol):
    """A control law (see the module docstring)."""

    #: the registry name (``controller.law``)
    name: ClassVar[str]
    #: one line for ``rt-ctrl laws``
    summary: ClassVar[str]
    #: its own parameters, section ``controller.<name>`` (a frozen dataclass), or None
    Params: ClassVar[type | None]
    #: the shared keys it reads (``controller.kp``, ``model.inertia_kgm2``, ...)
    uses: ClassVar[tuple[str, ...]]
    #: its signals for the record, in order
    signals: ClassVar[tuple[Signal, ...]]

    @classmethod
    def build(cls, cfg: Config, params: Any) -> ControlLaw:
        """The law for a validated configuration and its own ``params`` (None if none)."""
        ...

    def reset(self, q_rad: float, t_s: float) -> None:
        """Start (or restart) at the trusted position q_rad [rad], at rest, at t_s [s]."""
        ...

    def update(self, q_rad: float, q_ref_rad: float, t_s: float, dt_s: float) -> float:
        """The torque command [Nm] for this tick (before the shell's clamp)."""
        ...


#: what a law may call to stop the run: latch(fault, reason)
Latch = Callable[[Fault, str], None]
