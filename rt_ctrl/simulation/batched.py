"""The firmware and the virtual rig of N runs stepped at once.

``rt-ctrl run`` on the in-process rig (lockstep) runs one configuration tick by tick
in floats: the rig integrates the arm to the tick's instant, samples the encoder,
the firmware's shell takes the sample, the control law makes a command, the rig
applies it from the next sync on (:mod:`rt_ctrl.sim_plant.rig`). Here the same
arithmetic runs over N configurations that share a time grid, so that a map or a
Monte Carlo study pays the per-tick costs of Python once for all its runs. Two paths,
the same bits (tests/test_batch_compiled.py):

* compiled (numba installed, ``RT_CTRL_KERNEL`` not ``python``; the default there):
  :mod:`rt_ctrl.simulation.batch_compiled`, one numba kernel runs each run's whole tick
  loop, run after run, a chunk of ticks at a time (optionally over threads);
* numpy (:mod:`rt_ctrl.simulation.batch_numpy`, the reference and the path without
  numba): all N runs a tick at a time as arrays, the arms in
  :mod:`rt_ctrl.simulation.batch_plant` (compiled there where numba is).

What both step, per run and tick:

* the plant: the Moreau-Jean kernel of :mod:`rt_ctrl.sim_plant.moreau` with the
  Stribeck law's slip solve (:meth:`rt_ctrl.friction.stribeck.Stribeck.slip_speed`),
  each run's Newton iteration stopping at its own iterate, as the scalar one does; a
  run at rest under a torque inside its stiction band skips the period, as
  :class:`~rt_ctrl.sim_plant.plant.Plant` does (exact); the command of the last tick
  applied from this one (the rig's one-period latency);
* the encoder: floor of the position in counts plus each run's own noise stream
  (``random.Random(plant.seed)``, drawn in the same order as the rig's encoder),
  the counter wrapped and unwrapped as the shell does;
* the law: ``pd_fc`` (observer, PD, compensation r Ff(qhat)) with the observer's
  coefficients of :meth:`~rt_ctrl.control.observer.ReducedOrderObserver.coefficients`
  for each step length the float time grid produces;
* the shell: the torque clamp, the soft limit and the non-finite check latch a fault
  (the run stops there, as the loop does).

The arithmetic is the scalar loop's operation for operation (IEEE-754 gives the same
bits for the same operations; numpy's exp and power are the C library's on this
build, numba calls the same), so the counts agree tick for tick: tests/test_batched.py
checks both paths against ``rt-ctrl run`` over 20 s for the default and five other cases.

Not modelled (the simplifications, said plainly): of the shell's plausibility checks
only the outer window (the speed limit plus the jump margin) and the count of bad
samples in a row; the trusted-state window and the stuck-sensor check are not run (on
the in-process rig no sample is implausible, the default run never trips them); no
record, no drive faults, no missing samples. Runs must share the time grid
(``loop.rate_hz``, ``loop.duration_s``), the reference, the encoder's resolution and
width and ``plant.substeps``; gains, friction (scale, set), inertia, torque limits,
lag, starts and noise may differ per run. Only ``pd_fc`` with Stribeck friction on
both sides declares itself vectorisable: other laws run in
:mod:`rt_ctrl.simulation.law_loop`. A run's fault ends its plant and its statistics;
its firmware is still evaluated (its kept arrays filled) until the batch's last run stops.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from rt_ctrl.config import Config
from rt_ctrl.control.safety import Fault
from rt_ctrl.errors import ConfigError, LawError
from rt_ctrl.friction.stribeck import Stribeck
from rt_ctrl.simulation import batch_compiled, batch_numpy
from rt_ctrl.simulation.batch_setup import BatchResult, finish, prepare

__all__ = ["SHARED_KEYS", "VECTORISED_LAWS", "BatchResult", "Fault", "check_vectorisable",
           "shared_values", "simulate"]  # fmt: skip

#: The control laws this module steps as arrays.
VECTORISED_LAWS = ("pd_fc",)

#: Keys every run of a batch must share (one time grid, one sensor, one reference).
SHARED_KEYS = (
    "loop.rate_hz", "loop.duration_s", "encoder.counts_per_rev", "encoder.wrap_bits",
    "plant.substeps", "reference",
)  # fmt: skip


def shared_values(cfg: Config) -> tuple:
    """The values of :data:`SHARED_KEYS` in ``cfg`` (runs of one batch share them)."""
    return (
        cfg.loop.rate_hz, cfg.loop.duration_s, cfg.encoder.counts_per_rev,
        cfg.encoder.wrap_bits, cfg.plant.substeps, cfg.reference,
    )  # fmt: skip


def check_vectorisable(cfg: Config) -> None:
    """Refuse (LawError, ConfigError) a configuration this module cannot step."""
    if cfg.controller.law not in VECTORISED_LAWS:
        raise LawError(
            f"control law {cfg.controller.law!r} is not vectorised (the batched firmware "
            f"steps {', '.join(VECTORISED_LAWS)}); run it with --method law"
        )
    for where, law in (("plant", cfg.plant_friction()), ("controller", cfg.compensator_friction())):
        if not isinstance(law, Stribeck):
            raise LawError(
                f"{where}.friction_law {law.name!r}: the batched firmware steps the stribeck "
                "law only"
            )
    if cfg.driver.kind != "sim":
        raise ConfigError("config", "driver.kind", f"expected sim (the in-process rig), got "
                          f"{cfg.driver.kind}")  # fmt: skip
    if cfg.encoder.wrap_bits > 62:
        raise ConfigError("config", "encoder.wrap_bits", "expected at most 62 for the batch")


def simulate(
    cfgs: Sequence[Config],
    *,
    transient_s: float | None = None,
    keep: bool = False,
    progress: Callable[[int, int], None] | None = None,
    path: str = "auto",
    threads: int = 1,
) -> BatchResult:
    """Run every configuration of ``cfgs`` for ``loop.duration_s`` at once (see the module
    docstring); the statistics over t >= ``transient_s`` (default: the second half).

    ``path``: ``auto`` (the compiled kernel where numba is chosen and installed, see
    :mod:`rt_ctrl.sim_plant.kernel`, else numpy), ``numpy`` (the reference) or
    ``compiled`` (refused where it is not available); the same bits on every path.
    ``threads``: the compiled path's threads (:mod:`rt_ctrl.simulation.batch_compiled`;
    the numpy path runs on one)."""
    if not cfgs:
        raise ValueError("no runs")
    if path not in ("auto", "numpy", "compiled"):
        raise ValueError(f"path: expected auto, numpy or compiled, got {path!r}")
    shared = shared_values(cfgs[0])
    for c in cfgs:
        check_vectorisable(c)
        if shared_values(c) != shared:
            raise ConfigError(
                "config", "/".join(SHARED_KEYS), "the same values for every run of a batch"
            )
    compiled = path == "compiled" or (path == "auto" and batch_compiled.module() is not None)
    b = prepare(cfgs, transient_s)
    # a run's NaN or overflow is its own business (the shell latches it): no warnings
    with np.errstate(all="ignore"):
        if compiled:
            out = batch_compiled.run(b, keep, progress, threads)
        else:
            out = batch_numpy.run(b, keep, progress)
        return finish(b, out)
