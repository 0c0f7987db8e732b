"""``coulomb``: dry friction of constant level Fc, set-valued at rest, no viscous part.

    F(v) = Fc sgn(v)  for v != 0,        F(0) in [-Fc_neg, +Fc_pos]

The breakaway torque is the Coulomb level itself (no stiction peak, no Stribeck
curve): the simplest model of the seed's chapter 2 (Fig. 2.2a). It reads
``model.positive.fc_nm`` and ``model.negative.fc_nm``; the slip solve is closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rt_ctrl.friction.stribeck import StribeckBranch


class CoulombLevels:
    """The dry part both Coulomb laws share: the level Fc per direction [Nm] (magnitudes),
    set-valued at rest, with no stiction peak (the breakaway torque is Fc)."""

    __slots__ = ()
    fc_pos_nm: float
    fc_neg_nm: float

    @property
    def fs_pos_nm(self) -> float:
        return self.fc_pos_nm

    @property
    def fs_neg_nm(self) -> float:
        return self.fc_neg_nm

    def sticks(self, torque_nm: Any) -> Any:
        return (torque_nm <= self.fc_pos_nm) & (torque_nm >= -self.fc_neg_nm)

    def dry(self, v: float) -> float:
        return self.fc_pos_nm if v > 0.0 else (-self.fc_neg_nm if v < 0.0 else 0.0)

    def dry_array(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return np.where(v > 0.0, self.fc_pos_nm, np.where(v < 0.0, -self.fc_neg_nm, 0.0))

    def max_unique_step_s(self, inertia_kgm2: float) -> float:
        return math.inf


@dataclass(frozen=True, slots=True)
class Coulomb(CoulombLevels):
    """Coulomb friction per direction [Nm] (magnitudes)."""

    name: ClassVar[str] = "coulomb"
    summary: ClassVar[str] = "constant dry friction Fc per direction, set-valued at rest"
    n_states: ClassVar[int] = 0
    model_keys: ClassVar[tuple[str, ...]] = ("fc_nm",)
    Params: ClassVar[type | None] = None

    fc_pos_nm: float
    fc_neg_nm: float

    @classmethod
    def from_model(
        cls, positive: StribeckBranch, negative: StribeckBranch, params: Any = None
    ) -> Coulomb:
        return cls(positive.fc_nm, negative.fc_nm)

    @property
    def observer_b_nms_rad(self) -> float:
        return 0.0

    def slip_force(self, v: float) -> float:
        return self.dry(v)

    def slip_force_array(self, v: np.ndarray) -> np.ndarray:
        return self.dry_array(v)

    def slip_speed(self, pabs: float, j_h: float, positive: bool) -> float:
        return (pabs - (self.fc_pos_nm if positive else self.fc_neg_nm)) / j_h

    def slip_speed_array(self, pabs: np.ndarray, j_h: float, positive: np.ndarray) -> np.ndarray:
        fc = np.where(positive, self.fc_pos_nm, self.fc_neg_nm)
        return np.maximum(pabs - fc, 0.0) / j_h

    def scaled(self, r: float) -> Coulomb:
        return Coulomb(r * self.fc_pos_nm, r * self.fc_neg_nm)

    def stribeck_branches(self) -> tuple[StribeckBranch, StribeckBranch]:
        """Stribeck branches with Fs = Fc (the curve is flat) and no viscous part."""
        return (
            StribeckBranch(self.fc_pos_nm, self.fc_pos_nm, 1.0, 1.0, 0.0),
            StribeckBranch(self.fc_neg_nm, self.fc_neg_nm, 1.0, 1.0, 0.0),
        )
