"""``coulomb_viscous``: Coulomb friction plus viscous friction, set-valued at rest.

    F(v) = Fc sgn(v) + b v  for v != 0,        F(0) in [-Fc_neg, +Fc_pos]

The seed's chapter 2 (Fig. 2.2b). It reads ``model.<direction>.fc_nm`` and
``b_nms_rad``; the slip solve is closed form: w = (|P| - Fc) / (J/h + b).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rt_ctrl.friction.coulomb import CoulombLevels
from rt_ctrl.friction.stribeck import StribeckBranch


@dataclass(frozen=True, slots=True)
class CoulombViscous(CoulombLevels):
    """Coulomb level [Nm] and viscous coefficient [Nm s/rad] per direction."""

    name: ClassVar[str] = "coulomb_viscous"
    summary: ClassVar[str] = "Coulomb Fc plus viscous b per direction, set-valued at rest"
    n_states: ClassVar[int] = 0
    model_keys: ClassVar[tuple[str, ...]] = ("fc_nm", "b_nms_rad")
    Params: ClassVar[type | None] = None

    fc_pos_nm: float
    fc_neg_nm: float
    b_pos_nms_rad: float
    b_neg_nms_rad: float

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> CoulombViscous:
        return cls(positive.fc_nm, negative.fc_nm, positive.b_nms_rad, negative.b_nms_rad)

    @property
    def observer_b_nms_rad(self) -> float:
        return 0.5 * (self.b_pos_nms_rad + self.b_neg_nms_rad)

    def slip_force(self, v: float) -> float:
        return self.dry(v) + (self.b_pos_nms_rad if v > 0.0 else self.b_neg_nms_rad) * v

    def slip_force_array(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        b = np.where(v > 0.0, self.b_pos_nms_rad, self.b_neg_nms_rad)
        return self.dry_array(v) + b * v

    def slip_speed(self, pabs: float, j_h: float, positive: bool) -> float:
        if positive:
            return (pabs - self.fc_pos_nm) / (j_h + self.b_pos_nms_rad)
        return (pabs - self.fc_neg_nm) / (j_h + self.b_neg_nms_rad)

    def slip_speed_array(self, pabs: np.ndarray, j_h: float, positive: np.ndarray) -> np.ndarray:
        fc = np.where(positive, self.fc_pos_nm, self.fc_neg_nm)
        b = np.where(positive, self.b_pos_nms_rad, self.b_neg_nms_rad)
        return np.maximum(pabs - fc, 0.0) / (j_h + b)

    def scaled(self, r: float) -> CoulombViscous:
        return CoulombViscous(
            r * self.fc_pos_nm, r * self.fc_neg_nm, self.b_pos_nms_rad, self.b_neg_nms_rad
        )

    def stribeck_branches(self) -> tuple[StribeckBranch, StribeckBranch]:
        """Stribeck branches with Fs = Fc (the curve is flat) and this law's b."""
        return (
            StribeckBranch(self.fc_pos_nm, self.fc_pos_nm, 1.0, 1.0, self.b_pos_nms_rad),
            StribeckBranch(self.fc_neg_nm, self.fc_neg_nm, 1.0, 1.0, self.b_neg_nms_rad),
        )
