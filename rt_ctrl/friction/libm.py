"""exp and pow over float64 arrays with the C library's bits, as the scalar loop has them.

The scalar loop computes friction with ``math.exp`` and ``**`` on floats: the C library's
exp and pow. The batched simulator and the vectorised friction curves promise the same
bits over arrays, and on most CPUs ``np.exp`` and ``np.power`` are the C library's too.
On a CPU with AVX-512, NumPy runs its own SIMD kernels instead: within an ulp of the
exact value, but not the C library's bits. On this project's 2-core AMD EPYC (AVX-512,
NumPy 2.4) 4.5 % of exp(x) for x in -20..5 and 5 % of x**y differed by an ulp, and
the batch's counts parted from the scalar loop's after a few thousand ticks.

So :func:`exp` and :func:`power` ask once per process whether NumPy's functions give the
C library's bits on a probe of a few thousand arguments (the ranges friction uses, and
beyond): where they do (every CPU without those kernels), they are NumPy's, at NumPy's
speed; where they do not, they map the C library's over the elements (Python's ``math``,
about 0.1 us an element). :func:`numpy_is_libm` says which.
"""

from __future__ import annotations

import math

import numpy as np

_PROBE_N = 4096
_numpy_is_libm: bool | None = None


def _exp1(x: float) -> float:
    try:
        return math.exp(x)
    except OverflowError:  # math raises where the C library returns inf
        return math.inf


def _pow1(x: float, y: float) -> float:
    try:
        return math.pow(x, y)
    except (ValueError, OverflowError, ZeroDivisionError):
        # the special values (0 ** -y = inf, an overflow, a negative base's nan): NumPy's,
        # which are the C standard's
        with np.errstate(all="ignore"):
            return float(np.power(np.float64(x), np.float64(y)))


def _probe() -> bool:
    rng = np.random.default_rng(20261225)
    x = np.concatenate([np.linspace(-40.0, 5.0, _PROBE_N), rng.uniform(-20.0, 2.0, _PROBE_N)])
    base = rng.uniform(0.0, 8.0, 2 * _PROBE_N)
    expo = rng.uniform(0.25, 3.0, 2 * _PROBE_N)
    with np.errstate(all="ignore"):
        e_np = np.exp(x)
        p_np = np.power(base, expo)
        p1_np = base**1.7
    e_c = np.array([_exp1(v) for v in x.tolist()])
    p_c = np.array([_pow1(a, b) for a, b in zip(base.tolist(), expo.tolist(), strict=True)])
    p1_c = np.array([_pow1(a, 1.7) for a in base.tolist()])
    pairs = ((e_np, e_c), (p_np, p_c), (p1_np, p1_c))
    return all(np.array_equal(a, b) for a, b in pairs)


def numpy_is_libm() -> bool:
    """True where NumPy's exp and pow give the C library's bits here (probed once)."""
    global _numpy_is_libm
    if _numpy_is_libm is None:
        _numpy_is_libm = _probe()
    return _numpy_is_libm


def exp(x: np.ndarray) -> np.ndarray:
    """e**x elementwise, each element bit for bit ``math.exp`` (inf where it overflows)."""
    if numpy_is_libm():
        return np.exp(x)
    a = np.asarray(x, dtype=np.float64)
    return np.fromiter(map(_exp1, a.ravel().tolist()), np.float64, a.size).reshape(a.shape)


def power(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """x**y elementwise (broadcast), each element bit for bit ``math.pow`` where that has a
    value, NumPy's special values (inf, nan) where it raises."""
    if numpy_is_libm():
        return np.power(x, y)
    a, b = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    flat = map(_pow1, a.ravel().tolist(), b.ravel().tolist())
    return np.fromiter(flat, np.float64, a.size).reshape(a.shape)


__all__ = ["exp", "numpy_is_libm", "power"]
