"""``karnopp``: the Stribeck law with Karnopp's zero-velocity band |v| < DV (seed, ch. 2).

Karnopp (1985) defines a band |v| < DV around zero velocity in which the friction
is the applied force saturated at the breakaway level, ``F = sat(T, Fs)``; outside
it friction is a static function of velocity, here the Stribeck law with viscous
friction. In the plant's Moreau-Jean step with momentum P = J v / h + T this means:

* |P| <= Fs of its direction: at rest (v = 0), as for the exact law;
* otherwise, if ``w = (|P| - Fs) / (J/h)`` (friction at its saturated level) is below
  DV the arm stays in the band at that speed; else it slips on the Stribeck branch
  (its root, clamped to DV where the viscous term would put it inside the band).

So an arm decelerating below DV with the torque inside the stiction band sticks
within a step or two, as zero-velocity detection intends. Karnopp's model keeps the
band's velocity frozen while |T| <= Fs (the arm would creep at up to DV); here the
momentum test at the next step brings it to rest instead: a stated simplification.

As a compensator's model (``controller.friction_law: karnopp``) the band is a dead
zone of the compensation: ``dry(v) = 0`` for |v| < DV, the Stribeck curve beyond.
The band's width is ``model.karnopp.dv_rad_s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rt_ctrl.friction.stribeck import Stribeck, StribeckBranch
from rt_ctrl.params import spec


@dataclass(frozen=True)
class KarnoppParams:
    """Section ``model.karnopp``."""

    dv_rad_s: float = spec(
        1e-3, "Karnopp's zero-velocity band DV [rad/s]", gt=0.0, le=10.0,
        why="a band beyond 10 rad/s is no zero-velocity band",
    )  # fmt: skip


@dataclass(frozen=True, slots=True)
class Karnopp:
    """The Stribeck law of ``stribeck`` with the zero-velocity band ``dv_rad_s``."""

    name: ClassVar[str] = "karnopp"
    summary: ClassVar[str] = (
        "Stribeck outside a zero-velocity band |v| < DV, inside it the applied torque "
        "saturated at Fs (Karnopp 1985)"
    )
    n_states: ClassVar[int] = 0
    model_keys: ClassVar[tuple[str, ...]] = (
        "fs_nm", "fc_nm", "vs_rad_s", "beta", "b_nms_rad", "karnopp.dv_rad_s",
    )  # fmt: skip
    Params: ClassVar[type | None] = KarnoppParams

    outside: Stribeck
    dv_rad_s: float

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> Karnopp:
        p = params if params is not None else KarnoppParams()
        return cls(Stribeck(positive, negative), p.dv_rad_s)

    @property
    def fs_pos_nm(self) -> float:
        return self.outside.fs_pos_nm

    @property
    def fs_neg_nm(self) -> float:
        return self.outside.fs_neg_nm

    @property
    def observer_b_nms_rad(self) -> float:
        return self.outside.observer_b_nms_rad

    def sticks(self, torque_nm: Any) -> Any:
        return self.outside.sticks(torque_nm)

    def dry(self, v: float) -> float:
        if -self.dv_rad_s < v < self.dv_rad_s:
            return 0.0
        return self.outside.dry(v)

    def dry_array(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return np.where(np.abs(v) < self.dv_rad_s, 0.0, self.outside.dry_array(v))

    def slip_force(self, v: float) -> float:
        # in the band the friction depends on the applied torque, which this has not;
        # the breakaway level is where a push leaves the band from
        if -self.dv_rad_s < v < self.dv_rad_s:
            return self.outside.fs_pos_nm if v > 0.0 else -self.outside.fs_neg_nm
        return self.outside.slip_force(v)

    def slip_force_array(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        band = np.where(v > 0.0, self.outside.fs_pos_nm, -self.outside.fs_neg_nm)
        inside = (np.abs(v) < self.dv_rad_s) & (v != 0.0)
        return np.where(inside, band, self.outside.slip_force_array(v))

    def slip_speed(self, pabs: float, j_h: float, positive: bool) -> float:
        fs = self.outside.fs_pos_nm if positive else self.outside.fs_neg_nm
        w = (pabs - fs) / j_h
        if w < self.dv_rad_s:
            return w
        w = self.outside.slip_speed(pabs, j_h, positive)
        return w if w >= self.dv_rad_s else self.dv_rad_s

    def slip_speed_array(self, pabs: np.ndarray, j_h: float, positive: np.ndarray) -> np.ndarray:
        fs = np.where(positive, self.outside.fs_pos_nm, self.outside.fs_neg_nm)
        w_band = np.maximum(pabs - fs, 0.0) / j_h
        w_out = np.maximum(self.outside.slip_speed_array(pabs, j_h, positive), self.dv_rad_s)
        return np.where(w_band < self.dv_rad_s, w_band, w_out)

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        return self.outside.max_unique_step_s(inertia_kgm2)

    def scaled(self, r: float) -> Karnopp:
        return Karnopp(self.outside.scaled(r), self.dv_rad_s)

    def stribeck_branches(self) -> None:
        """None: the band changes the rest points, so the seed's theory does not cover it."""
        return None
