"""The compiled plant kernel (sim_plant/kernel_numba.py, numba) against the pure path: the
same bits, whole runs tick for tick and the kernels on random states; the switch
RT_CTRL_KERNEL. Skipped where numba is not installed (the extra 'fast')."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from rt_ctrl.app import run_config
from rt_ctrl.config import load_config
from rt_ctrl.errors import ConfigError
from rt_ctrl.friction.law import FrictionSet
from rt_ctrl.friction.stribeck import TABLE_4_1, Stribeck, StribeckBranch
from rt_ctrl.sim_plant import kernel
from rt_ctrl.sim_plant.moreau import integrate
from rt_ctrl.sim_plant.plant import Plant, PlantParams
from rt_ctrl.simulation import batch_plant, batched

numba = pytest.importorskip("numba", reason="numba (the extra 'fast') is not installed")
from rt_ctrl.sim_plant import kernel_numba  # noqa: E402  (after the skip)

#: The default and others: moving, L, r, q0, friction scale and set, lag, noise, beta != 1.
CASES = {
    "default": [],
    "sine 0.5 rad 0.2 Hz": [
        "reference.kind=sine", "reference.amplitude_rad=0.5", "reference.frequency_hz=0.2"
    ],
    "r 1.3, L 73.5 (limit cycle)": ["controller.r=1.3", "controller.L=73.5"],
    "q0 -0.8, friction x1.3 asymmetric": [
        "plant.q0_rad=-0.8", "plant.friction_scale=1.3", "plant.friction_set=asymmetric"
    ],
    "lag 2 ms, noise 0.7 counts": [
        "plant.torque_lag_s=0.002", "plant.noise_counts=0.7", "plant.seed=7"
    ],
    "beta 0.7 / 1.6": ["model.positive.beta=0.7", "model.negative.beta=1.6",
                       "plant.friction_set=asymmetric"],
}  # fmt: skip

ODD = Stribeck(
    StribeckBranch(fs_nm=0.6, fc_nm=0.4, vs_rad_s=0.05, beta=0.7, b_nms_rad=0.08),
    StribeckBranch(fs_nm=0.5, fc_nm=0.38, vs_rad_s=0.09, beta=1.6, b_nms_rad=0.07),
)
LAWS = {"table": TABLE_4_1, "scaled": TABLE_4_1.scaled(1.3),
        "mean": TABLE_4_1.select(FrictionSet.MEAN), "beta != 1": ODD}  # fmt: skip


def _run(monkeypatch: pytest.MonkeyPatch, which: str, over: list[str]):
    monkeypatch.setenv(kernel.KERNEL_ENV, which)
    return run_config(load_config(None, [*over, "loop.duration_s=20"]))


@pytest.mark.parametrize("name", list(CASES))
def test_a_compiled_run_gives_the_pure_runs_counts_tick_for_tick(monkeypatch, name) -> None:
    pure = _run(monkeypatch, "python", CASES[name])
    fast = _run(monkeypatch, "numba", CASES[name])
    a, b = pure.log.ticks, fast.log.ticks
    assert len(a) == len(b) == 20000
    np.testing.assert_array_equal(a["counts"], b["counts"])
    assert a["u_nm"].tobytes() == b["u_nm"].tobytes()
    assert pure.summary["fault"] == fast.summary["fault"]


def test_the_runs_differ_from_each_other(monkeypatch) -> None:
    """The cases above are not one run (a comparison that cannot fail proves nothing)."""
    counts = [_run(monkeypatch, "numba", o).log.ticks["counts"][-1] for o in CASES.values()]
    assert len(set(counts)) >= 4


@pytest.mark.parametrize("name", list(LAWS))
def test_the_compiled_substeps_are_the_pure_ones_bit_for_bit(name) -> None:
    law = LAWS[name]
    row = kernel.stribeck_row(law)
    rng = np.random.default_rng(len(name))
    for _ in range(3000):
        q, v = rng.normal(0.0, 0.5), rng.choice([0.0, rng.normal(0.0, 0.3)])
        tau, c = rng.normal(0.0, 0.8), rng.normal(0.0, 1.2)
        n = int(rng.choice([1, 8, 16]))
        h = 1e-3 / n
        lag = float(rng.choice([0.0, 0.002]))
        want = integrate(q, v, tau, c, h, n, law, 0.026, lag)
        got = kernel_numba.integrate_stribeck(q, v, tau, c, h, n, 0.026, lag, row)
        assert np.array(got).tobytes() == np.array(want).tobytes()


def test_the_compiled_batch_plant_is_the_numpy_one_bit_for_bit(monkeypatch) -> None:
    rng = np.random.default_rng(5)
    n = 600
    laws = [LAWS[k] for k in rng.choice(list(LAWS), n)]
    inertia = rng.choice([0.026, 0.05], n)
    lag = rng.choice([0.0, 0.002], n)
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    fast = batch_plant.BatchPlant(laws, inertia, lag, 8)
    monkeypatch.setenv(kernel.KERNEL_ENV, "python")
    pure = batch_plant.BatchPlant(laws, inertia, lag, 8)
    assert fast.compiled and not pure.compiled
    state = [rng.normal(0.0, 0.5, n), np.where(rng.random(n) < 0.3, 0.0, rng.normal(0, 0.3, n)),
             rng.normal(0.0, 0.5, n)]  # fmt: skip
    s_fast = [x.copy() for x in state]
    s_pure = [x.copy() for x in state]
    live = rng.random(n) < 0.9
    for _ in range(50):
        cmd = rng.normal(0.0, 1.0, n)
        cmd[:50] = 0.3  # inside the band: the skip
        fast.advance(*s_fast, cmd, live, 1e-3)
        pure.advance(*s_pure, cmd, live, 1e-3)
        for a, b in zip(s_fast, s_pure, strict=True):
            assert a.tobytes() == b.tobytes()


def test_a_batch_compiled_gives_the_pure_batch(monkeypatch) -> None:
    # a batch shares its reference: the cases at the default set-point
    shared = [o for o in CASES.values() if not any(x.startswith("reference.") for x in o)]
    cfgs = [load_config(None, [*o, "loop.duration_s=5"]) for o in shared]
    monkeypatch.setenv(kernel.KERNEL_ENV, "python")
    pure = batched.simulate(cfgs, keep=True)
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    fast = batched.simulate(cfgs, keep=True)
    assert pure.counts.tobytes() == fast.counts.tobytes()
    assert pure.u_nm.tobytes() == fast.u_nm.tobytes()


def test_the_switch(monkeypatch) -> None:
    monkeypatch.setenv(kernel.KERNEL_ENV, "python")
    assert kernel.compiled() is None
    assert Plant(PlantParams(0.026, TABLE_4_1))._fast is None
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    assert kernel.compiled() is kernel_numba
    monkeypatch.delenv(kernel.KERNEL_ENV)
    assert kernel.compiled() is kernel_numba  # auto: compiled where numba imports
    # a law without a compiled kernel keeps the pure path
    coulomb = load_config(None, ["plant.friction_law=coulomb"]).plant_friction()
    assert kernel.for_law(coulomb) is None
    monkeypatch.setenv(kernel.KERNEL_ENV, "fastest")
    with pytest.raises(ConfigError, match="RT_CTRL_KERNEL: expected one of auto, python, numba"):
        kernel.compiled()


def test_without_numba_auto_is_pure_and_numba_is_refused(monkeypatch) -> None:
    monkeypatch.setattr(kernel, "_built", False)
    monkeypatch.setattr(kernel, "_compiled", None)
    monkeypatch.setitem(sys.modules, "rt_ctrl.sim_plant.kernel_numba", None)  # import fails
    monkeypatch.setenv(kernel.KERNEL_ENV, "auto")
    assert kernel.compiled() is None
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    with pytest.raises(ConfigError, match="numba is not installed"):
        kernel.compiled()


def test_no_fastmath() -> None:
    """fastmath would reassociate and fuse, and the bits would differ: never asked for."""
    for fn in (kernel_numba.slip_speed, kernel_numba.integrate_stribeck, kernel_numba.advance_rows):
        assert not fn.targetoptions.get("fastmath")
    assert math.isfinite(kernel_numba.slip_speed(1.0, 26.0, kernel.stribeck_row(TABLE_4_1), 0))


def test_without_a_writable_cache_the_kernel_is_compiled_uncached(monkeypatch) -> None:
    """numba refuses cache=True where no cache directory can be written (a read-only
    install with no home): the kernel is then compiled in each process, never refused."""
    real = numba.njit

    def njit(*args, cache=False, **kw):
        if cache:
            raise RuntimeError("cannot cache function: no locator available")
        return real(*args, cache=cache, **kw)

    monkeypatch.setattr(numba, "njit", njit)

    def twice(x: float) -> float:
        return 2.0 * x

    fn = kernel_numba._jit(twice)
    assert fn(1.5) == 3.0
    assert fn._cache.__class__.__name__ == "NullCache"


def test_warm_loads_both_kernels_with_the_callers_types(monkeypatch) -> None:
    """The local pool calls warm() before it forks: afterwards the plant's and the batch's
    calls find a compiled signature (no compile, no cache load in a worker)."""
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    kernel.warm()
    assert kernel_numba.integrate_stribeck.signatures
    before = list(kernel_numba.advance_rows.signatures)
    assert before
    fast = batch_plant.BatchPlant([TABLE_4_1] * 3, np.full(3, 0.026), np.zeros(3), 8)
    z = np.zeros(3)
    fast.advance(z.copy(), z + 0.1, z.copy(), z + 0.8, np.ones(3, dtype=bool), 1e-3)
    assert list(kernel_numba.advance_rows.signatures) == before  # the same types: no compile
    plant_sigs = list(kernel_numba.integrate_stribeck.signatures)
    Plant(PlantParams(0.026, TABLE_4_1)).advance(1e-3, 0.8)
    assert list(kernel_numba.integrate_stribeck.signatures) == plant_sigs
