"""The Stribeck law's single-valued dry friction as a callable: what the compensators call.

``Stribeck.dry`` is an instance of :class:`StribeckDry`, made once per law from its
flattened constants. It is its own module so that the compiled tick
(:mod:`rt_ctrl.native`) compiles it with the laws that call it every tick: a compiled
law then calls compiled arithmetic, instead of an interpreted method that took 17 % of a
moving tick's instructions. Interpreted or compiled, the arithmetic is this one, and it
is :meth:`rt_ctrl.friction.stribeck.StribeckBranch.g`'s bit for bit
(tests/test_friction_laws.py).
"""

from __future__ import annotations

import math


class StribeckDry:
    """``dry(v)`` [Nm] at v [rad/s]: ``g(|v|) sgn(v)`` with sgn(0) = 0, where
    ``g(s) = Fc + (Fs - Fc) exp(-(s / vs) ** beta)`` of the branch in the direction of v.

    The arguments are each branch's (Fc, Fs - Fc, vs, beta) [Nm, Nm, rad/s, -]."""

    __slots__ = ("_beta_n", "_beta_p", "_dfs_n", "_dfs_p", "_fc_n", "_fc_p", "_vs_n", "_vs_p")

    def __init__(
        self,
        positive: tuple[float, float, float, float],
        negative: tuple[float, float, float, float],
    ) -> None:
        self._fc_p, self._dfs_p, self._vs_p, self._beta_p = positive
        self._fc_n, self._dfs_n, self._vs_n, self._beta_n = negative

    def __call__(self, v: float) -> float:
        if v > 0.0:
            fc, dfs, vs, beta = self._fc_p, self._dfs_p, self._vs_p, self._beta_p
            speed = v
        elif v < 0.0:
            fc, dfs, vs, beta = self._fc_n, self._dfs_n, self._vs_n, self._beta_n
            speed = -v
        else:
            return 0.0
        if beta == 1.0:  # the identified case: x ** 1.0 is x exactly, and a power is
            g = fc + dfs * math.exp(-(speed / vs))  # a generic call when compiled
        else:
            try:
                g = fc + dfs * math.exp(-((speed / vs) ** beta))
            except OverflowError:  # as in g: (|v|/vs)**beta beyond a float, g is Fc
                g = fc
        return g if v > 0.0 else -g

    def __reduce__(self) -> tuple[object, ...]:
        return (
            StribeckDry,
            (
                (self._fc_p, self._dfs_p, self._vs_p, self._beta_p),
                (self._fc_n, self._dfs_n, self._vs_n, self._beta_n),
            ),
        )
