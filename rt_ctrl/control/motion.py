"""Motion as the control laws read it from the position alone: a velocity without a
model, and stillness from the counts.

Only the position is measured. A law with a friction model estimates the velocity
with :class:`~rt_ctrl.control.observer.ReducedOrderObserver` on the compensated
model (pd_fc); a law *without* one must not feed that observer its command, since the
observer would read the torque friction takes up while the arm sticks as
acceleration (0.5 Nm held on the thesis arm reads as 0.23 rad/s). It uses
:func:`velocity_filter` instead: the same observer on the model J q'' = 0, which is
the first-order filtered derivative qhat = L s / (s + L) q, exact under the same hold
(no bias at a constant speed beyond the hold's L h / 2; lag 1/L).

:class:`Stillness` tells rest from motion by the counts, as ``pd_fc_rest`` does:
"moved" is the count leaving +-``detect_counts`` of the mean count since the arm was
last seen still (robust to a count or so of encoder noise), "stuck" no such move for
``still_s``. Per tick it is a few float operations; it allocates nothing.
"""

from __future__ import annotations

import math

from rt_ctrl.control.observer import ReducedOrderObserver


def velocity_filter(L: float, hold: str = "zoh") -> ReducedOrderObserver:
    """The model-free velocity estimate L s / (s + L) q [rad/s]: propagate it with
    ``uc_nm = 0`` (the observer on J q'' = 0, unit inertia, no damping)."""
    return ReducedOrderObserver(1.0, 0.0, L, hold)


class Stillness:
    """Rest or motion from the counts (see the module docstring); ``update`` once a tick."""

    __slots__ = (
        "_cpr",
        "_detect",
        "_still_n",
        "_still_s",
        "_still_sum",
        "_t_still",
        "count",
        "moved",
        "rest_count",
        "stuck",
    )

    def __init__(self, counts_per_rev: int, detect_counts: float, still_s: float) -> None:
        self._cpr = counts_per_rev / (2.0 * math.pi)
        self._detect = detect_counts
        self._still_s = still_s
        self._t_still = 0.0
        self._still_sum = 0.0
        self._still_n = 0
        self.count = 0
        self.rest_count = 0.0  #: the mean count since the arm was last seen still
        self.moved = False  #: the count left the band around rest_count this tick
        self.stuck = False  #: no move for still_s

    def reset(self, q_rad: float, t_s: float) -> None:
        """At rest at q_rad [rad] from t_s [s] (the next still_s decide)."""
        self.count = round(q_rad * self._cpr)
        self.rest_count = float(self.count)
        self._t_still = t_s
        self._still_sum = 0.0
        self._still_n = 0
        self.moved = False
        self.stuck = False

    def restart(self, t_s: float) -> None:
        """Count the still time from t_s again (after the law itself moved the arm)."""
        self._t_still = t_s
        self._still_sum = 0.0
        self._still_n = 0
        self.stuck = False

    def update(self, q_rad: float, t_s: float) -> None:
        count = round(q_rad * self._cpr)
        self.count = count
        n = self._still_n
        d = count - (self._still_sum / n if n else self.rest_count)
        moved = d > self._detect or -d > self._detect
        if moved:
            self.rest_count = float(count)
            self._t_still = t_s
            self._still_sum = 0.0
            self._still_n = 0
        self._still_sum += count
        self._still_n += 1
        self.rest_count = self._still_sum / self._still_n
        self.moved = moved
        self.stuck = t_s - self._t_still >= self._still_s
