"""The choice of the plant's kernel: pure Python/numpy, or compiled with numba (extra ``fast``).

The plant's hot path is the slip solve inside the substep loop
(:func:`rt_ctrl.sim_plant.moreau.integrate` calling
:meth:`rt_ctrl.friction.stribeck.Stribeck.slip_speed`): about half of a moving tick of
``rt-ctrl run`` and two thirds of a batched one. :mod:`rt_ctrl.sim_plant.kernel_numba`
holds the same arithmetic, operation for operation, as functions numba compiles:

* :func:`~rt_ctrl.sim_plant.kernel_numba.integrate_stribeck`:
  :func:`~rt_ctrl.sim_plant.moreau.integrate` with the
  Stribeck law's Newton written in (the plant, :class:`~rt_ctrl.sim_plant.plant.Plant`);
* :func:`~rt_ctrl.sim_plant.kernel_numba.advance_rows`: the same over a batch of runs,
  each with its own parameters, skipping a run at rest under a torque inside its
  stiction band (the batched simulator's numpy path, :mod:`rt_ctrl.simulation.batch_plant`).

The batched simulator's compiled path (:mod:`rt_ctrl.simulation.batch_kernel_numba`, the
whole tick loop of each run) calls ``integrate_stribeck`` from its own kernel, and is
chosen by the same switch.

No ``fastmath``: numba then keeps IEEE-754 order (no reassociation, no fused
multiply-add) and calls the C library's ``exp`` and ``pow`` as Python's ``math`` does, so
the compiled kernel gives the pure path's bits; tests/test_kernel.py checks the counts of
whole runs tick for tick, and the kernels' outputs bit for bit on random states.

Where the tick itself runs compiled (mypyc, :mod:`rt_ctrl.native`), the plant takes a
third form instead: :mod:`rt_ctrl.sim_plant.stribeck_substeps`, the same arithmetic in
plain floats, compiled with the plant (:func:`substeps_for`): numba's dispatch (the
arguments unboxed and matched to a signature, the result boxed) cost more than the
substeps inside it, and numba is then not imported at all.

The pure Python/numpy path stays the reference, and the default when numba is absent.
The environment variable ``RT_CTRL_KERNEL`` chooses: ``auto`` (the default: the float
kernel in the compiled tick, else numba's when it imports), ``python`` (never compiled)
or ``numba`` (numba's kernel, or an error when numba is missing). numba is imported on
the first plant that needs it, never at import time (``import numba`` costs about
0.35 s).

Compiled code is cached (``cache=True``): in ``$NUMBA_CACHE_DIR`` when it is set, else in
``__pycache__`` beside :mod:`~rt_ctrl.sim_plant.kernel_numba`, else, where that is not
writable (a read-only install), in numba's per-user cache ``~/.cache/numba``; where
nothing can be written the kernel is compiled afresh in each process (about 1.8 s of
CPU) and still runs. Both were tried from a wheel installed by root into a venv that
only root may write, run by another user: with a home directory, the cache went to
its ``~/.cache/numba`` (a second ``rt-ctrl run --duration 2`` took 1.5 instead of 3.1 s
of CPU); with ``HOME`` unwritable, the run compiled afresh (2.5 s of CPU) and ran.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np

from rt_ctrl.errors import ConfigError
from rt_ctrl.friction.law import FrictionLaw
from rt_ctrl.friction.stribeck import TABLE_4_1, Stribeck
from rt_ctrl.sim_plant import stribeck_substeps
from rt_ctrl.sim_plant.stribeck_substeps import StribeckSubsteps

#: The environment variable that chooses the kernel (see the module docstring).
KERNEL_ENV = "RT_CTRL_KERNEL"
CHOICES = ("auto", "python", "numba")

#: The layout of a law's parameter row (:func:`stribeck_row`).
ROW = ("fs+", "fc+", "dfs+", "vs+", "beta+", "b+", "fs-", "fc-", "dfs-", "vs-", "beta-", "b-")


def stribeck_row(law: Stribeck) -> np.ndarray:
    """The law's parameters as one float row in the order of :data:`ROW`."""
    out = []
    for br in (law.positive, law.negative):
        out += [br.fs_nm, br.fc_nm, br.fs_nm - br.fc_nm, br.vs_rad_s, br.beta, br.b_nms_rad]
    return np.array(out, dtype=np.float64)


# ---------------------------------------------------------------- the choice and the build


_compiled: ModuleType | None = None
_built = False


def choice() -> str:
    """The kernel asked for by ``RT_CTRL_KERNEL`` (``auto`` when unset)."""
    value = os.environ.get(KERNEL_ENV, "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise ConfigError(
            "environment", KERNEL_ENV, f"expected one of {', '.join(CHOICES)}, got {value!r}"
        )
    return value


def compiled() -> ModuleType | None:
    """The compiled kernels, or None where the choice or the install says pure Python."""
    global _compiled, _built
    want = choice()
    if want == "python":
        return None
    if not _built:
        try:
            _compiled = importlib.import_module("rt_ctrl.sim_plant.kernel_numba")
        except ImportError:  # numba absent: the pure path
            _compiled = None
        _built = True
    if _compiled is None and want == "numba":
        raise ConfigError(
            "environment", KERNEL_ENV,
            "numba is not installed (pip install 'rt-ctrl[fast]'), or set it to auto/python",
        )  # fmt: skip
    return _compiled


def for_law(law: FrictionLaw) -> ModuleType | None:
    """The compiled kernels where they integrate ``law`` (the Stribeck law), else None."""
    if type(law) is not Stribeck:
        return None
    return compiled()


def substeps_for(law: FrictionLaw) -> StribeckSubsteps | None:
    """The compiled float kernel of the Stribeck law's substeps, or None.

    Chosen (under ``auto``) where the tick runs compiled (:mod:`rt_ctrl.native`): there
    :class:`~rt_ctrl.sim_plant.stribeck_substeps.StribeckSubsteps` is C arithmetic called
    directly by the compiled plant, without numba's dispatch, and numba is never
    imported. ``RT_CTRL_KERNEL=numba`` keeps numba's kernel (to compare the two), and
    ``python`` the pure path; interpreted, it is never chosen (it is slower than both)."""
    if type(law) is not Stribeck or not stribeck_substeps.COMPILED or choice() != "auto":
        return None
    return StribeckSubsteps(law)


def plant_kernel(law: FrictionLaw) -> tuple[Callable[..., tuple[float, float, float]] | None, Any]:
    """The compiled ``integrate_stribeck`` and the law's parameter row, or (None, None).

    Called once per plant: the first call in a process loads (or compiles) the kernel
    here, before any loop runs, so that no tick pays for it."""
    compiled = for_law(law)
    if compiled is None:
        return None, None
    row = stribeck_row(law)  # type: ignore[arg-type]
    _load(compiled)
    return compiled.integrate_stribeck, row


def _load(compiled: ModuleType) -> None:
    # one call of each kernel with the callers' argument types: loads them from the cache
    # (or compiles them) now
    row = stribeck_row(TABLE_4_1)
    compiled.integrate_stribeck(0.0, 0.0, 0.0, 0.0, 1.0, 1, 1.0, 0.0, row)
    z = np.zeros(1)
    compiled.advance_rows(
        z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(1, dtype=bool), 1.0, 1, z + 1.0, z,
        row[None, :].copy(),
    )  # fmt: skip


def warm() -> None:
    """Load the compiled kernels now, where they are chosen and installed (else nothing):
    a pool calls it before it forks, so that its workers inherit the loaded kernels
    instead of each paying for the load (about 0.7 s of CPU a process)."""
    c = compiled()
    if c is not None:
        _load(c)
