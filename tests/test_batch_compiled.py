"""The batch's compiled kernel (rt_ctrl/simulation/batch_kernel_numba.py) against its numpy
path (rt_ctrl/simulation/batch_numpy.py, the reference): mixed batches with faults mid-run,
noise, asymmetric friction, different L, r, q0, lag and beta, bit for bit in every kept
array and every statistic; the chunks, the progress, the switch. Skipped without numba."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from rt_ctrl.config import load_config
from rt_ctrl.control.safety import Fault
from rt_ctrl.sim_plant import kernel
from rt_ctrl.simulation import batch_compiled, batched

numba = pytest.importorskip("numba", reason="numba (the extra 'fast') is not installed")
from rt_ctrl.simulation import batch_kernel_numba as km  # noqa: E402  (after the skip)

#: Runs of one grid (4 s): moving and resting ones, noise, lag, and one fault of each kind
#: (soft limit mid-run, bad samples from a noisy encoder, a non-finite command).
MIXED = [
    [],
    ["controller.L=40"],
    ["controller.r=1.3", "controller.L=73.5"],
    ["controller.r=1.3", "controller.L=73.5", "plant.q0_rad=-0.3"],
    ["plant.q0_rad=-0.8", "controller.r=0.6", "plant.friction_scale=1.3"],
    ["controller.kp=100", "controller.kd=0.3"],
    ["plant.noise_counts=0.7", "plant.seed=7", "controller.r=1.3", "controller.L=73.5"],
    ["plant.noise_counts=2.5", "plant.seed=11"],
    ["plant.torque_lag_s=0.002", "controller.r=1.3", "controller.L=73.5"],
    ["model.inertia_kgm2=0.05", "plant.v0_rad_s=2.0"],
    ["controller.soft_limit_rad=0.6", "plant.q0_rad=0.5", "controller.r=1.8",
     "controller.L=73.5"],
    ["plant.noise_counts=3000", "plant.seed=3", "controller.max_bad_samples=2"],
    ["controller.kd=1e308"],
]  # fmt: skip
ASYMMETRIC = ["plant.friction_set=asymmetric", "controller.friction_set=asymmetric"]
BETA = ["model.positive.beta=0.7", "model.negative.beta=1.6"]


def _batch(extra: list[str], duration: float = 4.0) -> list:
    """MIXED, with ``extra`` on every other run (a batch of mixed laws)."""
    return [
        load_config(None, [*o, *(extra if i % 2 else []), f"loop.duration_s={duration!r}"])
        for i, o in enumerate(MIXED)
    ]


def _both(cfgs, **kw):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(kernel.KERNEL_ENV, "python")
        ref = batched.simulate(cfgs, path="numpy", **kw)
    return ref, batched.simulate(cfgs, path="compiled", **kw)


def _assert_same(a: batched.BatchResult, b: batched.BatchResult) -> None:
    for name in ("counts", "q_rad", "u_nm", "fault", "fault_tick"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert (a.ticks, a.period_s) == (b.ticks, b.period_s)
    for f in dataclasses.fields(a.stats):
        x, y = np.asarray(getattr(a.stats, f.name)), np.asarray(getattr(b.stats, f.name))
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f.name


@pytest.mark.parametrize("extra", [[], ASYMMETRIC, BETA], ids=["symmetric", "asymmetric", "beta"])
def test_the_compiled_batch_gives_the_numpy_batch_bit_for_bit(extra) -> None:
    cfgs = _batch(extra)
    ref, fast = _both(cfgs, keep=True, transient_s=1.0)
    _assert_same(ref, fast)
    # the batch is what it claims to be: faults of three kinds, one mid-run, and runs that
    # move, rest and cross (so that the statistics are not all zeros)
    faults = dict(zip(ref.fault.tolist(), ref.fault_tick.tolist(), strict=True))
    assert {int(Fault.SOFT_LIMIT), int(Fault.BAD_SAMPLES), int(Fault.NON_FINITE)} <= set(faults)
    assert faults[int(Fault.SOFT_LIMIT)] > 100
    assert (ref.fault == 0).sum() == len(cfgs) - 3
    assert (ref.stats.crossings >= 2).any() and ref.stats.rest_at_end.any()
    assert np.isnan(ref.u_nm).any()  # the non-finite run's firmware after its fault
    assert len({c.tobytes() for c in ref.counts.T}) == len(cfgs)


def test_a_batch_whose_runs_all_fault_stops_at_the_last_fault_on_both_paths() -> None:
    over = [["controller.soft_limit_rad=0.6", "plant.q0_rad=0.5", "controller.r=1.8",
             "controller.L=73.5"],
            ["plant.noise_counts=3000", "plant.seed=3", "controller.max_bad_samples=2"],
            ["controller.soft_limit_rad=0.55", "plant.q0_rad=0.5", "controller.r=1.9",
             "controller.L=73.5", "plant.noise_counts=0.5"]]  # fmt: skip
    cfgs = [load_config(None, [*o, "loop.duration_s=3"]) for o in over]
    ref, fast = _both(cfgs, keep=True)
    _assert_same(ref, fast)
    assert (ref.fault != 0).all()
    last = int(ref.fault_tick.max())
    assert 0 < last < ref.ticks - 1
    assert not ref.counts[last + 1 :].any()  # nothing after the batch stopped


@pytest.mark.parametrize("chunks", [1, 7, 1000])
def test_the_chunks_do_not_change_a_bit(monkeypatch, chunks) -> None:
    cfgs = _batch(ASYMMETRIC, duration=1.5)
    want = batched.simulate(cfgs, keep=True, path="compiled")
    monkeypatch.setattr(batch_compiled, "CHUNKS", chunks)
    monkeypatch.setattr(batch_compiled, "MIN_CHUNK", 1)
    calls: list[tuple[int, int]] = []
    got = batched.simulate(
        cfgs, keep=True, path="compiled", progress=lambda d, t: calls.append((d, t))
    )
    _assert_same(want, got)
    assert calls and calls[-1] == (1500, 1500) and len(calls) <= chunks
    assert all(a[0] < b[0] for a, b in itertools.pairwise(calls))


def test_the_statistics_without_keep_are_those_with_it() -> None:
    cfgs = _batch([], duration=2.0)
    a = batched.simulate(cfgs, keep=True, path="compiled")
    b = batched.simulate(cfgs, path="compiled")
    assert b.counts is None and b.u_nm is None
    for f in dataclasses.fields(a.stats):
        x, y = np.asarray(getattr(a.stats, f.name)), np.asarray(getattr(b.stats, f.name))
        assert x.tobytes() == y.tobytes(), f.name


def test_the_path_follows_the_kernel_switch(monkeypatch) -> None:
    monkeypatch.setenv(kernel.KERNEL_ENV, "python")
    assert batch_compiled.module() is None
    with pytest.raises(RuntimeError, match="not chosen"):
        batched.simulate([load_config(None, ["loop.duration_s=0.01"])], path="compiled")
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    assert batch_compiled.module() is km


def test_the_kernel_is_compiled_without_fastmath_and_keyed_on_the_plant_kernel() -> None:
    for fn in (km.dry, km.steps, km.run_ticks):
        assert not fn.targetoptions.get("fastmath")
    # the digest of the plant kernel's source is in the closure (numba's cache key)
    cells = [c.cell_contents for c in km.steps.py_func.__closure__]
    assert cells == [km._stamp()] and len(cells[0]) == 64
    assert [c.cell_contents for c in km.run_ticks.py_func.__closure__] == cells


def test_warm_loads_the_batch_kernel_with_the_callers_types(monkeypatch) -> None:
    monkeypatch.setenv(kernel.KERNEL_ENV, "numba")
    batch_compiled.warm()
    before = list(km.run_ticks.signatures)
    assert before
    cfgs = _batch(ASYMMETRIC, duration=0.05)
    batched.simulate(cfgs, keep=True)
    batched.simulate(cfgs)
    assert list(km.run_ticks.signatures) == before  # the same types: no compile


def test_two_threads_give_the_same_bits() -> None:
    """prange over the runs: a run's arithmetic does not depend on the thread that runs it
    (nor does the batch's end, the last run's fault)."""
    cfgs = _batch(ASYMMETRIC, duration=1.5)
    one = batched.simulate(cfgs, keep=True, path="compiled")
    two = batched.simulate(cfgs, keep=True, path="compiled", threads=2)
    _assert_same(one, two)
    ends = [load_config(None, [*MIXED[i], "loop.duration_s=1"]) for i in (10, 11, 12)]
    _assert_same(
        batched.simulate(ends, keep=True, path="compiled"),
        batched.simulate(ends, keep=True, path="compiled", threads=2),
    )
    assert km.use_threads(64) == numba.config.NUMBA_NUM_THREADS
    assert km.use_threads(0) == 1
